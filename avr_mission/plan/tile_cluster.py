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

import contextlib
import logging
import os
import pickle
import socket
import subprocess
import sys
import tempfile
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from avr_mission.config import Config
from avr_mission.errors import AvrMissionError, ClusterError, TileError

log = logging.getLogger(__name__)

MEMORY = "MEMORY"
"""The Dask worker resource that holds memory, in bytes."""
INPUTS = ("task.json", "proxy.ply")
"""A tile task's input files (the folder's contents it carries)."""
WORKER_SHARE = 0.8
"""Share of a worker's memory declared as its MEMORY when it was started without one."""


def run_tile(inputs: dict[str, bytes], plot: bool) -> dict[str, Any]:
    """The Dask task: one tile from its input files' contents to its output files' contents.

    Returns ``{"files": {name: bytes}, "host": ...}``. Raises the tile's own
    :class:`AvrMissionError` when its input is bad, RuntimeError when its process crashed."""
    from avr_mission.plan.tile_task import ERROR_FILE, FAILED, NO_PLOT

    root = str(Path(__file__).resolve().parents[2])  # the task's process runs this code
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    with tempfile.TemporaryDirectory(prefix="avr-tile-") as tmp:
        folder = Path(tmp)
        for name, data in inputs.items():
            (folder / name).write_bytes(data)
        cmd = [sys.executable, "-m", "avr_mission.plan.tile_task", str(folder)]
        proc = subprocess.run(
            cmd + ([] if plot else [NO_PLOT]), capture_output=True, text=True, env=env
        )
        error = folder / ERROR_FILE
        if proc.returncode == FAILED and error.exists():
            raise pickle.loads(error.read_bytes())
        if proc.returncode != 0:
            tail = proc.stderr.strip().splitlines()[-20:]
            raise RuntimeError(f"tile process exited {proc.returncode}:\n" + "\n".join(tail))
        files = {
            p.name: p.read_bytes()
            for p in sorted(folder.iterdir())
            if p.is_file() and p.name not in inputs
        }
    return {"files": files, "host": socket.gethostname()}


@contextlib.contextmanager
def client_for(cfg: Config, jobs: int, worker_bytes: float) -> Iterator[Any]:
    """A Dask client: to ``cluster.scheduler`` when set, else to an embedded LocalCluster of
    ``jobs`` worker processes (one thread each) holding ``worker_bytes`` of MEMORY each.
    Leaving the block closes the client and an embedded cluster (its workers end)."""
    from distributed import Client, LocalCluster

    addr, wait_s = cfg.cluster.scheduler, cfg.cluster.connect_timeout_s
    # distributed logs its life at INFO on its own logger; a tile's failure is reported once,
    # by the plan, not by every component that saw it
    logging.getLogger("distributed").setLevel(max(logging.WARNING, log.getEffectiveLevel()))
    if not addr:
        with (
            LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                memory_limit=0,  # memory is the MEMORY resource; the tile runs in a child
                resources={MEMORY: worker_bytes},
                host="127.0.0.1",
                dashboard_address=":0",
                silence_logs=logging.CRITICAL,
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client
        return
    try:
        client = Client(addr, timeout=wait_s)
    except (OSError, TimeoutError) as exc:
        raise ClusterError(
            f"cluster.scheduler {addr}: no Dask scheduler answered within {wait_s:g} s "
            f"({type(exc).__name__}); start one with `dask scheduler` or drop --scheduler"
        ) from exc
    with client:
        try:
            client.wait_for_workers(1, timeout=wait_s)
        except TimeoutError as exc:
            raise ClusterError(
                f"cluster.scheduler {addr}: no worker joined within {wait_s:g} s; start "
                f"workers with `dask worker {addr} --nthreads 1`"
            ) from exc
        yield client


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


def dashboard(client: Any) -> str:
    """The cluster's dashboard address, or a line saying it has none."""
    services = client.scheduler_info(n_workers=0).get("services") or {}
    return str(client.dashboard_link) if "dashboard" in services else "no dashboard"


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
    from distributed import as_completed

    run = uuid.uuid4().hex[:8]
    futures: dict[Any, Path] = {}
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
        futures[fut] = f
    total, done = len(folders), 0
    out: dict[str, dict[str, Any]] = {}
    try:
        for fut in as_completed(list(futures)):
            folder = futures[fut]
            if fut.status != "finished":
                raise _failure(folder.name, fut.exception())
            result = fut.result()
            for name, data in result["files"].items():
                (folder / name).write_bytes(data)  # inside OUT's staged folder
            out[folder.name] = {"host": result["host"]}
            done += 1
            report(f"tile {folder.name} done", done, total)
    finally:
        client.cancel(list(futures), force=True)
    return out


def _failure(name: str, exc: BaseException | None) -> BaseException:
    from distributed.scheduler import KilledWorker

    if isinstance(exc, AvrMissionError):
        return TileError(name, exc)
    if isinstance(exc, KilledWorker):
        return ClusterError(
            f"tile {name}: every worker that took it died ({exc}); look for workers killed "
            "for memory, or raise distributed.scheduler.allowed-failures"
        )
    return exc if exc is not None else RuntimeError(f"tile {name}: cancelled")
