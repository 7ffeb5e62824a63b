"""Tile tasks on Dask distributed: an embedded ``LocalCluster`` or a running scheduler.

A task carries its inputs (the contents of the tile folder's ``task.json`` and ``proxy.ply``)
and returns its outputs (the contents of every file the tile's plan wrote), so no shared
filesystem is assumed: the client writes them into OUT's staged folder. On the worker each task
runs in a fresh process (:mod:`avr_mission.plan.tile_task`).

Memory is a Dask resource, :data:`MEMORY` (bytes): a task asks for its tile's estimated peak
(:func:`memory.estimate_plan`), so no worker runs more tiles at once than its memory holds. The
embedded cluster's workers hold the limit's share each; a worker of a running cluster holds
what it was started with (``dask worker ADDR --resources MEMORY=8e9``), else 80 % of its
memory limit (or of the memory available to it), declared when the plan connects. A worker
that dies mid-task has its task run again elsewhere by Dask (``distributed.scheduler.
allowed-failures`` times); a task that fails for bad input stops the run.
"""

from __future__ import annotations

import logging
import socket
import tempfile
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

from avr_mission.cluster import (
    MEMORY,
    WorkerTally,
    as_finished,
    client_for,
    dashboard,
    killed_worker,
    run_child,
    worker_label,
)
from avr_mission.config import Config
from avr_mission.errors import AvrMissionError, ClusterError, TileError

__all__ = ["MEMORY", "client_for", "dashboard", "find_spots", "run_tile", "run_tiles"]

log = logging.getLogger(__name__)

INPUTS = ("task.json", "proxy.ply")
"""A tile task's input files (the folder's contents it carries)."""
WORKER_SHARE = 0.8
"""Share of a worker's memory declared as its MEMORY when it was started without one."""


def run_tile(inputs: dict[str, bytes], plot: bool) -> dict[str, Any]:
    """The Dask task: one tile from its input files' contents to its output files' contents.

    Returns ``{"files": {name: bytes}, "host": ...}``. Raises the tile's own
    :class:`AvrMissionError` when its input is bad, RuntimeError when its process crashed."""
    from avr_mission.plan.tile_task import NO_PLOT

    with tempfile.TemporaryDirectory(prefix="avr-tile-") as tmp:
        folder = Path(tmp)
        for name, data in inputs.items():
            (folder / name).write_bytes(data)
        args = [] if plot else [NO_PLOT]
        run_child("avr_mission.plan.tile_task", folder, args, "tile")
        files = {
            p.name: p.read_bytes()
            for p in sorted(folder.iterdir())
            if p.is_file() and p.name not in inputs
        }
    return {"files": files, "host": socket.gethostname(), "worker": worker_label()}


async def _declare_memory(dask_worker: Any, share: float) -> float:
    """On a worker started without MEMORY: declare ``share`` of its memory limit (or of the
    memory available to it) as MEMORY; returns the bytes."""
    from avr_mission.plan import memory

    limit = float(getattr(dask_worker, "memory_manager", dask_worker).memory_limit or 0.0)
    held = share * (limit if limit > 0 else memory.available_bytes())
    await dask_worker.set_resources(**{MEMORY: held})
    return held


def worker_memory(client: Any) -> dict[str, tuple[float, int]]:
    """Each worker's MEMORY (bytes) and thread count, declaring MEMORY where it is missing."""
    workers = client.scheduler_info(n_workers=-1)["workers"]
    out: dict[str, tuple[float, int]] = {}
    missing = [a for a, w in workers.items() if MEMORY not in (w.get("resources") or {})]
    declared = client.run(_declare_memory, WORKER_SHARE, workers=missing) if missing else {}
    for addr, w in workers.items():
        held = declared.get(addr, (w.get("resources") or {}).get(MEMORY, 0.0))
        out[addr] = (float(held), int(w.get("nthreads") or 1))
    return out


def _spot(ply: bytes, config: dict[str, Any], tile: Any) -> tuple[float, float, float] | None:
    """The Dask task of one tile's own take-off spot, from its clipped proxy's bytes."""
    import io

    import trimesh

    from avr_mission.config import config_from_dict
    from avr_mission.plan.tile_run import own_spot

    part = trimesh.load(io.BytesIO(ply), file_type="ply", process=False)
    if not isinstance(part, trimesh.Trimesh):
        raise TypeError(f"tile {tile.name}: its clipped proxy did not load as one mesh")
    return own_spot(part, config_from_dict(config, source=f"tile {tile.name}"), tile)


def find_spots(
    client: Any, items: list[tuple[Any, Any, Config]]
) -> dict[int, tuple[float, float, float] | None]:
    """:func:`tiles.find_spots_here` on the cluster's workers, all tiles at once."""
    from avr_mission.config import config_to_dict

    futures = [
        client.submit(
            _spot,
            part.export(file_type="ply"),
            config_to_dict(tcfg),
            tile,
            key=f"avr-spot-{tile.name}-{uuid.uuid4().hex[:8]}",
            pure=False,
        )
        for tile, part, tcfg in items
    ]
    spots = client.gather(futures)
    return {tile.id: spot for (tile, _, _), spot in zip(items, spots, strict=True)}


def run_tiles(
    client: Any,
    folders: list[Path],
    need_bytes: dict[str, float],
    plot: bool,
    report: Callable[[str, int, int], None],
) -> dict[str, dict[str, Any]]:
    """Submit every tile folder's task, write each tile's outputs into its folder as it
    finishes; returns ``{folder name: {"host": ...}}``.

    The first tile that fails for bad input raises :class:`TileError` (naming it) and cancels
    the rest; a tile whose workers kept dying raises :class:`ClusterError`."""
    run = uuid.uuid4().hex[:8]
    futures: dict[Any, str] = {}
    by_name = {f.name: f for f in folders}
    for f in folders:
        inputs = {n: (f / n).read_bytes() for n in INPUTS}
        fut = client.submit(
            run_tile,
            inputs,
            plot,
            key=f"avr-tile-{f.name}-{run}",
            resources={MEMORY: need_bytes[f.name]},
            pure=False,
        )
        futures[fut] = f.name
    out: dict[str, dict[str, Any]] = {}
    tally = WorkerTally()
    for done, (name, result) in enumerate(as_finished(client, futures, _failure), start=1):
        folder = by_name[name]
        for fname, data in result["files"].items():
            (folder / fname).write_bytes(data)  # inside OUT's staged folder
        out[name] = {"host": result["host"]}
        report(tally.add(result.get("worker"), f"tile {name} done"), done, len(folders))
    return out


def _failure(name: str, exc: BaseException | None) -> BaseException:
    if isinstance(exc, AvrMissionError):
        return TileError(name, exc)
    if killed_worker(exc):
        return ClusterError(
            f"tile {name}: every worker that took it died ({exc}); look for workers killed "
            "for memory, or raise distributed.scheduler.allowed-failures"
        )
    return exc if exc is not None else RuntimeError(f"tile {name}: cancelled")
