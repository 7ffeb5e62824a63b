"""Large sites planned in tiles: cut the proxy, plan every tile on its own, one site summary.

A site wider than one plan can hold in memory (or than ``tiles.auto_above_m``) is cut into
square tiles. Each tile has

- a *core*: the tiles' cores partition the site's ground plan, so every face's centroid lies
  in exactly one core (coverage is counted there, once);
- a *planned box*: the core grown by the overlap (at least d) into its neighbours, so the
  surfaces at a tile edge are seen from both sides;
- a *geofence*: the planned box grown by d + eps_d, which keeps every view and transit of the
  tile inside it; and the tile's proxy is the site proxy clipped to the geofence grown by the
  clearance, so every obstacle near the flown paths is in the tile's proxy.

Each tile is one task with file inputs and outputs, ``OUT/tiles/NN/``: ``task.json`` (the
tile's config, core, boxes) and ``proxy.ply`` in, the ordinary ``plan`` outputs (plan.json,
mission files, quality.ply, plan.png) and ``tile.json`` (its core coverage) out;
:func:`plan_tile` (:mod:`avr_mission.plan.tile_run`) runs one task from its folder, so any
engine that can run a function over folders can run them. Here Dask distributed runs them
(:mod:`avr_mission.plan.tile_cluster`): an embedded local cluster of ``tiles.jobs`` worker
processes, or a running cluster (``cluster.scheduler``); a task carries its folder's inputs
and returns its outputs as bytes. ``OUT/plan.json`` (format ``avr-mission-tiled-plan``,
:mod:`avr_mission.plan.tile_site`) lists the tiles, their take-off spots, the flights in
battery-swap order and the site coverage. Everything is staged: an interrupted run leaves
nothing in OUT.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import io
import json
import logging
import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from avr_mission.config import Config, config_to_dict
from avr_mission.errors import AvrMissionError, ConfigError, PlanError, TileError
from avr_mission.export import MISSION_FILE
from avr_mission.fileio import StagedDir, atomic_write_text
from avr_mission.plan import memory, tile_cluster, tile_site
from avr_mission.plan.params import resolved_params
from avr_mission.plan.pipeline import plan_to_dir
from avr_mission.plan.tile_layout import (
    Takeoff,
    Tile,
    assign_takeoffs,
    clip_mesh,
    find_home,
    grow,
    layout,
    tile_config,
)
from avr_mission.plan.tile_run import own_spot, plan_tile
from avr_mission.plan.tile_site import TILED_FORMAT, TiledResult, print_tiled_summary

__all__ = [
    "TILED_FORMAT",
    "Tile",
    "TiledResult",
    "clip_mesh",
    "cut_site",
    "find_home",
    "layout",
    "plan_site",
    "plan_tile",
    "plan_tiled_to_dir",
    "print_tiled_summary",
    "tile_config",
    "write_tasks",
]

log = logging.getLogger(__name__)

DEFAULT_AUTO_TILE_M = 250.0
"""Tile side when a site is tiled because of its size and no tile size is given."""


def tile_size_m(cfg: Config, footprint_m: float, tile_m: float | None) -> float | None:
    """The tile side to use: ``--tile-m``, else tiles.size_m, else the auto size above
    tiles.auto_above_m, else None (no tiles)."""
    if tile_m is not None:
        if not (tile_m > 0 and math.isfinite(tile_m)):
            raise PlanError(f"--tile-m {tile_m}: must be a positive number of metres")
        return tile_m
    if cfg.tiles.size_m is not None:
        return cfg.tiles.size_m
    if footprint_m > cfg.tiles.auto_above_m:
        return DEFAULT_AUTO_TILE_M
    return None


@dataclass
class TilePart:
    """One tile with surface in its core, as the cut leaves it for planning."""

    tile: Tile
    proxy: trimesh.Trimesh
    """The site proxy clipped to the tile's fence + clearance (and the way to its take-off)."""
    config: Config
    """The tile's config (its geofence, its home = the take-off spot)."""
    estimate: memory.MemoryEstimate
    takeoff: Takeoff


SpotFinder = Callable[
    [list[tuple[Tile, trimesh.Trimesh, Config]]], dict[int, tuple[float, float, float] | None]
]
"""(tile, clipped proxy, tile config) for each tile -> its own clear spot, None where none."""


def find_spots_here(
    items: list[tuple[Tile, trimesh.Trimesh, Config]],
) -> dict[int, tuple[float, float, float] | None]:
    """Each tile's own clear take-off spot (:func:`find_home`), None where its core has none;
    one after the other in this process."""
    out: dict[int, tuple[float, float, float] | None] = {}
    for tile, part, tcfg in items:
        out[tile.id] = own_spot(part, tcfg, tile)
    return out


def cut_site(
    proxy: trimesh.Trimesh,
    cfg: Config,
    tile_m: float,
    limit_bytes: float | None = None,
    name: str = "the proxy",
    reserved_bytes: float = 0.0,
    check_tiles: bool = True,
    find_spots: SpotFinder | None = None,
) -> tuple[list[Tile], list[TilePart], float]:
    """The tiles over ``proxy``, and for each tile holding surface in its core: its proxy
    (clipped to its fence + clearance), its take-off, its config and its memory estimate;
    and the overlap.

    Take-offs are decided here, before any tile is planned (:func:`assign_takeoffs`): a
    tile's own clear ground spot, else a neighbour's within the flight-time budget, else the
    site home; a tile none of them serves raises :class:`PlanError` at once.

    With ``limit_bytes``, raise :class:`memory.PlanMemoryError` before cutting when the cut
    itself would not fit (:func:`cut_need_bytes`), and at the first tile estimated above what
    ``reserved_bytes`` (the process that holds the site) leaves of it, before cutting the rest
    (unless ``check_tiles`` is False: the tiles are planned on other machines).
    ``find_spots`` finds the tiles' own take-off spots (default :func:`find_spots_here`, in
    this process; :func:`tile_cluster.find_spots` on a cluster)."""
    tiles, overlap, d = _site_layout(proxy, cfg, tile_m)
    tile_limit = limit_bytes if check_tiles else None
    if limit_bytes is not None:
        need = _cut_need(proxy, tiles, cfg)
        if need > limit_bytes:
            raise memory.PlanMemoryError(
                f"{name}: cutting this {len(proxy.faces):,}-face site into tiles of "
                f"{tile_m:,.0f} m needs about {need / memory.GIB:.1f} GiB, above the limit of "
                f"{limit_bytes / memory.GIB:.1f} GiB (planning.memory_limit_gib); decimate the "
                "mesh or cut it into parts and plan each"
            )
    edge = cfg.planning.remesh_edge_m or d / 4.0
    clipped: dict[int, trimesh.Trimesh] = {}
    for tile in tiles:
        part = clip_mesh(proxy, _clip_box(tile, cfg))
        if part is None or not _has_core_faces(part, tile.core):
            log.info("tile %s holds no surface; skipped", tile.name)
            continue
        part = _as_written(part)
        est = memory.estimate_plan(part, tile_config(cfg, tile, None), edge)
        if tile_limit is not None and est.peak_bytes > tile_limit - reserved_bytes:
            _refuse_tile(name, tile, tile_m, est, tile_limit, reserved_bytes)
        clipped[tile.id] = part
    by_id = {t.id: t for t in tiles}
    spots: dict[int, tuple[float, float, float] | None] = dict.fromkeys(clipped)
    if cfg.tiles.home != "site" and clipped:
        items = [(by_id[k], part, tile_config(cfg, by_id[k], None)) for k, part in clipped.items()]
        spots = (find_spots or find_spots_here)(items)
    takeoffs = assign_takeoffs(tiles, spots, cfg)
    parts: list[TilePart] = []
    for tid, part in clipped.items():
        tile, takeoff = by_id[tid], takeoffs[tid]
        tcfg = tile_config(cfg, tile, takeoff.spot_enu_m)
        if takeoff.source != "own":  # the tile's proxy and fence must hold the way from home
            hx, hy = takeoff.spot_enu_m[0], takeoff.spot_enu_m[1]
            m = 2.0 * cfg.planning.clearance_m + d
            box = _clip_box(tile, cfg)
            box = (
                min(box[0], hx - m),
                min(box[1], hy - m),
                max(box[2], hx + m),
                max(box[3], hy + m),
            )
            fence = (box[0] + 1.0, box[1] + 1.0, box[2] - 1.0, box[3] - 1.0)
            tcfg = tile_config(cfg, dataclasses.replace(tile, fence=fence), takeoff.spot_enu_m)
            grown = clip_mesh(proxy, box)
            part = part if grown is None else _as_written(grown)
        est = memory.estimate_plan(part, tcfg, edge)
        if tile_limit is not None and est.peak_bytes > tile_limit - reserved_bytes:
            _refuse_tile(name, tile, tile_m, est, tile_limit, reserved_bytes)
        parts.append(TilePart(tile, part, tcfg, est, takeoff))
    return tiles, parts, overlap


def _as_written(part: trimesh.Trimesh) -> trimesh.Trimesh:
    """``part`` as its task's proxy.ply holds it (PLY keeps float32 vertices), so that what is
    decided at the cut (take-off spots) is decided on the mesh the tile is planned on, here or
    on any worker."""
    data = part.export(file_type="ply")
    if not isinstance(data, bytes):
        raise TypeError("a clipped tile proxy did not export as PLY bytes")
    back = trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    if not isinstance(back, trimesh.Trimesh):
        raise TypeError("a clipped tile proxy did not read back as one mesh")
    return back


def _refuse_tile(
    name: str,
    tile: Tile,
    tile_m: float,
    est: memory.MemoryEstimate,
    limit: float,
    reserved: float,
) -> None:
    left = max(limit - reserved, 0.0)
    smaller = memory.suggest_tile_m(est, tile_m, left)
    held = f", of which the whole site holds {reserved / memory.GIB:.1f} GiB" if reserved else ""
    raise memory.PlanMemoryError(
        f"{name}: tile {tile.name} of {tile_m:,.0f} m needs {est.describe()}, above the limit "
        f"of {limit / memory.GIB:.1f} GiB{held} (planning.memory_limit_gib); if the mesh is not in "
        f"metres scale it (plan --scale, mesh.unit), or use smaller tiles (plan --tile-m "
        f"{min(smaller, 0.7 * tile_m):,.0f}) or a coarser planning.remesh_edge_m"
    )


def plan_tiled_to_dir(
    mesh_path: str | Path,
    cfg: Config,
    out_dir: str | Path,
    tile_m: float,
    jobs: int | None = None,
    plot: bool = True,
    loaded: tuple[trimesh.Trimesh, dict[str, Any]] | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    notify: Callable[[str], None] | None = None,
) -> TiledResult:
    """Plan the site of ``mesh_path`` in tiles of ``tile_m`` metres into ``out_dir``.

    The tiles are Dask tasks (:mod:`tile_cluster`): on an embedded cluster of ``jobs`` (else
    tiles.jobs) worker processes, or on the running cluster at cluster.scheduler. A site of
    one tile is planned in this process. ``progress(text, done, total)`` is called as tiles
    finish, ``notify(line)`` once with the cluster and its dashboard. Raises
    :class:`memory.PlanMemoryError` before any work when one tile would not fit the memory
    limit (with a smaller tile size to use), or no worker's memory holds the largest tile.
    """
    t0 = time.perf_counter()
    report = progress or (lambda text, done, n: None)
    proxy, info = loaded or memory.load_proxy(mesh_path, cfg)
    limit = memory.memory_limit_bytes(cfg)
    external = bool(cfg.cluster.scheduler)
    # this process keeps the site while the tiles run: on this machine, they share what it
    # leaves of the limit; on a running cluster each worker's MEMORY bounds them
    holder = memory.site_holder_bytes(len(proxy.faces))
    tiles_limit = max(limit - holder, 0.0)
    out = Path(out_dir)
    cluster: dict[str, Any] = {"scheduler": cfg.cluster.scheduler or "embedded"}
    with contextlib.ExitStack() as stack:
        client = None
        finder: SpotFinder = find_spots_here
        if external:  # a running cluster also finds the tiles' own take-off spots
            client = stack.enter_context(tile_cluster.client_for(cfg, 0, 0.0))
            finder = functools.partial(tile_cluster.find_spots, client)
        spots_s = [0.0]

        def timed(items: list[tuple[Tile, trimesh.Trimesh, Config]]) -> Any:
            t = time.perf_counter()
            found = finder(items)
            spots_s[0] += time.perf_counter() - t
            return found

        tiles, parts, overlap = cut_site(
            proxy, cfg, tile_m, limit, str(mesh_path), holder, not external, timed
        )
        if not parts:
            raise PlanError(f"{mesh_path}: no tile holds any surface of the proxy")
        cut_s = time.perf_counter() - t0
        worst = max(parts, key=lambda x: x.estimate.peak_bytes)
        n_jobs = _jobs(jobs or cfg.tiles.jobs, tiles_limit, worst, len(parts), external)
        need = {p.tile.name: p.estimate.peak_bytes for p in parts}
        per_tile = tiles_limit / n_jobs
        if len(parts) > 1 or external:
            if client is None:
                client = stack.enter_context(tile_cluster.client_for(cfg, n_jobs, per_tile))
            if external:
                held = tile_cluster.worker_memory(client)
                per_tile = _check_workers(held, worst, str(mesh_path), tile_m)
                n_jobs = sum(threads for _, threads in held.values())
            cluster |= {"workers": n_jobs, "dashboard": tile_cluster.dashboard(client)}
            if notify is not None:
                notify(
                    f"Dask cluster {cluster['scheduler']}: {n_jobs} worker thread"
                    f"{'s' if n_jobs > 1 else ''}, dashboard {cluster['dashboard']}"
                )
        stage = stack.enter_context(StagedDir(out, stale=MISSION_FILE))
        folders = write_tasks(parts, stage.path, per_tile)
        del parts
        cut_peak = memory.peak_rss_bytes()
        report(f"{n_jobs} tile{'s' if n_jobs > 1 else ''} at a time", 0, len(folders))
        t_tiles = time.perf_counter()
        if client is None:
            _plan_task((str(folders[0]), plot))
            hosts = {folders[0].name: {"host": socket.gethostname()}}
        else:
            hosts = tile_cluster.run_tiles(client, folders, need, plot, report)
        summaries = [
            json.loads((f / "tile.json").read_text(encoding="utf-8")) | hosts[f.name]
            for f in folders
        ]
        manifest = tile_site.manifest(tiles, summaries, cfg, info, tile_m, overlap, n_jobs)
        manifest["cluster"] = cluster
        manifest["memory"] = tile_site.memory_report(summaries, limit, holder, cut_peak, n_jobs)
        manifest["timings_s"] = {
            "load_and_cut": round(cut_s, 2),
            "takeoff_spots": round(spots_s[0], 2),
            "tiles": round(time.perf_counter() - t_tiles, 2),
            "total": round(time.perf_counter() - t0, 2),
        }
        atomic_write_text(stage.path / "plan.json", json.dumps(manifest, indent=1) + "\n")
        names = sorted(x.name for x in stage.path.iterdir())
    return TiledResult(manifest=manifest, out=out, files=[out / n for n in names])


def _jobs(want: int, tiles_limit: float, worst: TilePart, n_tiles: int, external: bool) -> int:
    """Tiles planned at once on the embedded cluster: ``want``, fewer when the limit left by
    the site does not hold that many of the largest tile."""
    fit = max(1, int(tiles_limit // worst.estimate.peak_bytes))
    n_jobs = max(1, min(want, fit, n_tiles))
    if n_jobs < want and not external:
        log.warning(
            "planning %d tiles at a time, not %d: each may take %.1f GiB of the %.1f GiB "
            "left of the limit by the site",
            n_jobs,
            want,
            worst.estimate.peak_gib,
            tiles_limit / memory.GIB,
        )
    return n_jobs


def _check_workers(
    held: dict[str, tuple[float, int]], worst: TilePart, name: str, tile_m: float
) -> float:
    """The most MEMORY one worker holds; :class:`memory.PlanMemoryError` when none holds
    the largest tile, before anything starts."""
    addr, (most, _) = max(held.items(), key=lambda kv: kv[1][0])
    if worst.estimate.peak_bytes > most:
        smaller = memory.suggest_tile_m(worst.estimate, tile_m, most)
        raise memory.PlanMemoryError(
            f"{name}: tile {worst.tile.name} of {tile_m:,.0f} m needs "
            f"{worst.estimate.describe()}, but the largest of the cluster's {len(held)} "
            f"workers ({addr}) holds {most / memory.GIB:.2f} GiB (its MEMORY resource); start "
            "workers with more (dask worker ... --resources "
            f"MEMORY={worst.estimate.peak_bytes:.3g})"
            f" or use smaller tiles (plan --tile-m {min(smaller, 0.7 * tile_m):,.0f})"
        )
    return most


def _site_layout(
    proxy: trimesh.Trimesh, cfg: Config, tile_m: float
) -> tuple[list[Tile], float, float]:
    """The tiles over ``proxy``'s footprint, their overlap and the viewing distance d."""
    p = resolved_params(cfg)
    d = p["d_m"]
    overlap = max(cfg.tiles.overlap_m or d, d)
    return layout(proxy.bounds[:, :2], tile_m, overlap, d + p["eps_d_m"]), overlap, d


def _clip_box(tile: Tile, cfg: Config) -> tuple[float, float, float, float]:
    """The box a tile's proxy is clipped to: its fence grown by the clearance and 1 m."""
    return grow(tile.fence, cfg.planning.clearance_m + 1.0)


def _cut_need(proxy: trimesh.Trimesh, tiles: list[Tile], cfg: Config) -> float:
    """:func:`memory.cut_bytes` of cutting ``proxy`` into ``tiles`` (each clipped to
    :func:`_clip_box`, as :func:`cut_site` clips)."""
    bounds = np.asarray(proxy.bounds[:, :2], dtype=np.float64)
    site_area = max(float(np.prod(bounds[1] - bounds[0])), 1e-9)
    boxes = [_clip_box(t, cfg) for t in tiles]
    held = sum((b[2] - b[0]) * (b[3] - b[1]) for b in boxes)
    return memory.cut_bytes(len(proxy.faces), held / site_area)


def cut_need_bytes(proxy: trimesh.Trimesh, cfg: Config, tile_m: float) -> float:
    """The estimated peak of cutting ``proxy`` into tiles of ``tile_m`` (the site and every
    tile's clipped proxy held together), which :func:`cut_site` refuses above the limit."""
    return _cut_need(proxy, _site_layout(proxy, cfg, tile_m)[0], cfg)


def write_tasks(parts: list[TilePart], root: Path, limit_per_tile_bytes: float) -> list[Path]:
    """Write each tile's task folder ``root/tiles/NNN/`` (task.json + proxy.ply)."""
    folders = []
    for p in parts:
        tile, part, tcfg = p.tile, p.proxy, p.config
        folder = root / "tiles" / tile.name
        folder.mkdir(parents=True)
        part.export(folder / "proxy.ply")
        limited = dataclasses.replace(
            tcfg.planning, memory_limit_gib=limit_per_tile_bytes / memory.GIB
        )
        task = {
            "format": "avr-mission-tile-task",
            "id": tile.id,
            "core_enu_m": list(tile.core),
            "takeoff": p.takeoff.to_json(),
            "config": config_to_dict(dataclasses.replace(tcfg, planning=limited)),
            "inputs": ["proxy.ply", "task.json"],
            "outputs": ["plan.json", "tile.json", "quality.ply", "mission*.plan"],
        }
        atomic_write_text(folder / "task.json", json.dumps(task, indent=1) + "\n")
        folders.append(folder)
    return folders


def _has_core_faces(part: trimesh.Trimesh, core: tuple[float, float, float, float]) -> bool:
    c = np.asarray(part.triangles_center)
    return bool(
        (
            (c[:, 0] >= core[0]) & (c[:, 0] < core[2]) & (c[:, 1] >= core[1]) & (c[:, 1] < core[3])
        ).any()
    )


def _plan_task(task: tuple[str, bool]) -> tuple[str, dict[str, Any]]:
    folder, plot = task
    name = Path(folder).name
    try:
        return name, plan_tile(folder, plot)
    except AvrMissionError as exc:  # bad input: name the tile, one line
        raise TileError(name, exc) from exc


def _t3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def plan_site(
    mesh_path: str | Path,
    cfg: Config,
    out_dir: str | Path,
    tile_m: float | None = None,
    plot: bool = True,
    console: Any = None,
    method: str = "avr",
    target_views: int | None = None,
) -> Any:
    """The ``plan`` command: one plan, or tiles when asked or when the site is wide.

    ``method`` and ``target_views`` are those of :func:`pipeline.plan_to_dir`; the baselines
    plan a site in one piece.

    Returns a :class:`pipeline.PlanResult` or a :class:`TiledResult`. Shows rich progress
    (per stage, per tile) on ``console`` when given.
    """
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    loaded = memory.load_proxy(mesh_path, cfg)
    ext = np.asarray(loaded[0].extents)
    size = tile_size_m(cfg, float(max(ext[0], ext[1])), tile_m)
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=True, disable=console is None) as bar:
        if size is None:
            task = bar.add_task("plan", total=None)
            return plan_to_dir(
                mesh_path,
                cfg,
                out_dir,
                plot=plot,
                loaded=loaded,
                progress=lambda stage: bar.update(task, description=f"plan: {stage}"),
                method=method,
                target_views=target_views,
            )
        if method != "avr":
            raise ConfigError(
                f"--method {method}: the baselines plan a site in one piece, but this one is "
                f"planned in tiles of {size:g} m; give a larger --tile-m or tiles.auto_above_m"
            )
        task = bar.add_task("tiles", total=None)

        def report(text: str, done: int, total: int) -> None:
            bar.update(task, description=text, completed=done, total=total)

        def notify(line: str) -> None:
            if console is not None:
                bar.console.print(line, highlight=False)

        return plan_tiled_to_dir(
            mesh_path,
            cfg,
            out_dir,
            size,
            plot=plot,
            loaded=loaded,
            progress=report,
            notify=notify,
        )
