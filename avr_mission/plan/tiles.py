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
:func:`plan_tile` runs one task from its folder, so any engine that can run a function over
folders can run them. Here a ``multiprocessing`` pool runs ``tiles.jobs`` at a
time. ``OUT/plan.json`` (format ``avr-mission-tiled-plan``) lists the tiles, the flights in
battery-swap order and the site coverage. Everything is staged: an interrupted run leaves
nothing in OUT.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import multiprocessing
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from avr_mission import __version__
from avr_mission.config import Config, config_from_dict, config_to_dict
from avr_mission.errors import AvrMissionError, ConfigError, PlanError, TileError
from avr_mission.export import MISSION_FILE
from avr_mission.fileio import StagedDir, atomic_write_text
from avr_mission.geo import Origin
from avr_mission.plan import memory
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

__all__ = [
    "Tile",
    "TiledResult",
    "clip_mesh",
    "cut_site",
    "find_home",
    "layout",
    "plan_site",
    "plan_tile",
    "plan_tiled_to_dir",
    "tile_config",
    "write_tasks",
]

log = logging.getLogger(__name__)

TILED_FORMAT = "avr-mission-tiled-plan"
TILED_VERSION = 1
DEFAULT_AUTO_TILE_M = 250.0
"""Tile side when a site is tiled because of its size and no tile size is given."""
SHARE_KEYS = (
    "share_seen",
    "share_kappa_ge_t",
    "share_reconstructable",
    "share_q_ge_qstar",
    "share_open",
    "share_open_seen",
)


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


def plan_tile(folder: str | Path, plot: bool = True) -> dict[str, Any]:
    """Run one tile task: ``folder/task.json`` + ``folder/proxy.ply`` -> the plan outputs and
    ``folder/tile.json``. Returns what tile.json holds."""
    from avr_mission import quality
    from avr_mission.plan import repair
    from avr_mission.plan.pipeline import plan_to_dir, resolved_params

    folder = Path(folder)
    task = json.loads((folder / "task.json").read_text(encoding="utf-8"))
    cfg = config_from_dict(task["config"], source=str(folder / "task.json"))
    core = tuple(task["core_enu_m"])
    t0 = time.perf_counter()
    memory.reset_peak_rss()  # run in the site's process (a single tile): measure this tile's peak
    result = plan_to_dir(folder / "proxy.ply", cfg, folder, plot=plot)
    index, fq = result.index, result.face_quality
    c = index.face_centers
    in_core = (c[:, 0] >= core[0]) & (c[:, 0] < core[2]) & (c[:, 1] >= core[1])
    in_core &= c[:, 1] < core[3]
    area = index.face_areas * in_core
    p = resolved_params(cfg)
    rep: dict[str, Any] = dict(
        quality.quality_report(
            fq,
            area,
            cfg.planning.min_views_per_face,
            p["q_star"],
            cfg.planning.triangulation_min_deg,
            cfg.planning.triangulation_max_deg,
        )
    )
    open_mask = repair.open_faces(index, seed=cfg.planning.seed)
    open_area = float(area[open_mask].sum())
    rep["share_open"] = open_area / float(area.sum()) if area.sum() > 0 else 0.0
    seen_open = float(area[open_mask & (np.asarray(fq.kappa) > 0)].sum())
    rep["share_open_seen"] = seen_open / open_area if open_area > 0 else 0.0
    missions = sorted(f.name for f in result.files if f.suffix == ".plan")
    summary = {
        "id": task["id"],
        "core_area_m2": float(area.sum()),
        "coverage": {k: rep[k] for k in SHARE_KEYS},
        "views": len(result.plan.views),
        "home_enu_m": list(cfg.site.home_enu_m),
        "takeoff": task["takeoff"],
        "missions": missions,
        "flight_time_s": _flight_times(folder, missions),
        "faces": len(index.face_areas),
        "memory_estimate_gib": result.plan.mesh.get("memory_estimate_gib"),
        "memory_peak_gib": round(memory.peak_rss_bytes() / memory.GIB, 3),
        "time_s": round(time.perf_counter() - t0, 2),
    }
    atomic_write_text(folder / "tile.json", json.dumps(summary, indent=1) + "\n")
    return summary


def _flight_times(folder: Path, missions: list[str]) -> list[float]:
    from avr_mission.export.qgc import read_plan

    return [float(read_plan(folder / m).meta.get("estimatedFlightTime_s", 0.0)) for m in missions]


@dataclass
class TiledResult:
    """What a tiled plan wrote."""

    manifest: dict[str, Any]
    out: Path
    files: list[Path]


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


def cut_site(
    proxy: trimesh.Trimesh,
    cfg: Config,
    tile_m: float,
    limit_bytes: float | None = None,
    name: str = "the proxy",
    reserved_bytes: float = 0.0,
) -> tuple[list[Tile], list[TilePart], float]:
    """The tiles over ``proxy``, and for each tile holding surface in its core: its proxy
    (clipped to its fence + clearance), its take-off, its config and its memory estimate;
    and the overlap.

    Take-offs are decided here, before any tile is planned (:func:`assign_takeoffs`): a
    tile's own clear ground spot, else a neighbour's within the flight-time budget, else the
    site home; a tile none of them serves raises :class:`PlanError` at once.

    With ``limit_bytes``, raise :class:`memory.PlanMemoryError` before cutting when the cut
    itself would not fit (:func:`cut_need_bytes`), and at the first tile estimated above what
    ``reserved_bytes`` (the process that holds the site) leaves of it, before cutting the rest."""
    tiles, overlap, d = _site_layout(proxy, cfg, tile_m)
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
        est = memory.estimate_plan(part, tile_config(cfg, tile, None), edge)
        if limit_bytes is not None and est.peak_bytes > limit_bytes - reserved_bytes:
            _refuse_tile(name, tile, tile_m, est, limit_bytes, reserved_bytes)
        clipped[tile.id] = part
    by_id = {t.id: t for t in tiles}
    spots: dict[int, tuple[float, float, float] | None] = {}
    for tid, part in clipped.items():
        spots[tid] = None
        if cfg.tiles.home != "site":
            try:
                spots[tid] = find_home(part, tile_config(cfg, by_id[tid], None), by_id[tid].core)
            except PlanError as exc:
                log.info("tile %s: %s; it takes off elsewhere", by_id[tid].name, exc)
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
            part = clip_mesh(proxy, box) or part
        est = memory.estimate_plan(part, tcfg, edge)
        if limit_bytes is not None and est.peak_bytes > limit_bytes - reserved_bytes:
            _refuse_tile(name, tile, tile_m, est, limit_bytes, reserved_bytes)
        parts.append(TilePart(tile, part, tcfg, est, takeoff))
    return tiles, parts, overlap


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
) -> TiledResult:
    """Plan the site of ``mesh_path`` in tiles of ``tile_m`` metres into ``out_dir``.

    ``progress(text, done, total)`` is called as tiles start and finish. Raises
    :class:`memory.PlanMemoryError` before any work when one tile would not fit the memory
    limit (with a smaller tile size to use).
    """

    t0 = time.perf_counter()
    proxy, info = loaded or memory.load_proxy(mesh_path, cfg)
    limit = memory.memory_limit_bytes(cfg)
    n_in = len(proxy.faces)
    # this process keeps the site while the tiles run: they share what it leaves of the limit
    holder = memory.site_holder_bytes(n_in)
    tiles_limit = max(limit - holder, 0.0)
    tiles, parts, overlap = cut_site(proxy, cfg, tile_m, limit, str(mesh_path), holder)
    if not parts:
        raise PlanError(f"{mesh_path}: no tile holds any surface of the proxy")
    worst = max(parts, key=lambda x: x.estimate.peak_bytes)
    want = jobs or cfg.tiles.jobs
    fit = max(1, int(tiles_limit // worst.estimate.peak_bytes))
    n_jobs = max(1, min(want, fit, len(parts)))
    if n_jobs < want:
        log.warning(
            "planning %d tiles at a time, not %d: each may take %.1f GiB of the %.1f GiB "
            "left of the %.1f GiB limit by the site's %.1f GiB",
            n_jobs,
            want,
            worst.estimate.peak_gib,
            tiles_limit / memory.GIB,
            limit / memory.GIB,
            holder / memory.GIB,
        )
    out = Path(out_dir)
    with StagedDir(out, stale=MISSION_FILE) as stage:
        folders = write_tasks(parts, stage.path, tiles_limit / n_jobs)
        del parts
        cut_peak = memory.peak_rss_bytes()
        summaries = _run_tasks(folders, n_jobs, plot, progress)
        manifest = _manifest(tiles, summaries, cfg, info, tile_m, overlap, n_jobs)
        manifest["memory"] = _memory_report(summaries, limit, holder, cut_peak, n_jobs)
        manifest["timings_s"] = {"total": round(time.perf_counter() - t0, 2)}
        atomic_write_text(stage.path / "plan.json", json.dumps(manifest, indent=1) + "\n")
        names = sorted(x.name for x in stage.path.iterdir())
    return TiledResult(manifest=manifest, out=out, files=[out / n for n in names])


def _site_layout(
    proxy: trimesh.Trimesh, cfg: Config, tile_m: float
) -> tuple[list[Tile], float, float]:
    """The tiles over ``proxy``'s footprint, their overlap and the viewing distance d."""
    from avr_mission.plan.pipeline import resolved_params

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


def _memory_report(
    summaries: list[dict[str, Any]], limit: float, holder: float, cut_peak: float, jobs: int
) -> dict[str, Any]:
    """Estimates against measured peaks: this process (``holder``: its estimate, the site
    held; ``cut_peak``: measured after the cut) and the tiles'."""
    gib = memory.GIB
    est = max(float(s["memory_estimate_gib"] or 0.0) for s in summaries)
    peak = max(float(s.get("memory_peak_gib") or 0.0) for s in summaries)
    return {
        "limit_gib": round(limit / gib, 3),
        "site_estimate_gib": round(holder / gib, 3),
        "site_peak_gib": round(cut_peak / gib, 3),
        "tile_estimate_max_gib": round(est, 3),
        "tile_peak_max_gib": round(peak, 3),
        "tiles_over_estimate": sum(
            1
            for s in summaries
            if (s.get("memory_peak_gib") or 0.0) > (s["memory_estimate_gib"] or 0.0)
        ),
        "machine_estimate_gib": round(holder / gib + jobs * est, 3),
    }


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


def _run_tasks(
    folders: list[Path],
    jobs: int,
    plot: bool,
    progress: Callable[[str, int, int], None] | None,
) -> list[dict[str, Any]]:
    total = len(folders)
    report = progress or (lambda text, done, n: None)
    if total == 1:
        report(f"tile {folders[0].name}", 0, total)
        return [_plan_task((str(folders[0]), plot))[1]]
    ctx = multiprocessing.get_context("spawn")
    results: dict[str, dict[str, Any]] = {}
    # a fresh process per tile, even one at a time: a process that planned a tile keeps
    # some of its heap, and the next tile's peak would start from there, above its estimate.
    # Leaving the block (done, a failed tile, Ctrl-C) terminates the tiles still running.
    with ctx.Pool(processes=jobs, maxtasksperchild=1) as pool:
        report(f"{jobs} tile{'s' if jobs > 1 else ''} at a time", 0, total)
        tasks = [(str(f), plot) for f in folders]
        for name, summary in pool.imap_unordered(_plan_task, tasks):
            results[name] = summary
            report(f"tile {name} done", len(results), total)
    return [results[f.name] for f in folders]


def _manifest(
    tiles: list[Tile],
    summaries: list[dict[str, Any]],
    cfg: Config,
    info: dict[str, Any],
    tile_m: float,
    overlap: float,
    jobs: int,
) -> dict[str, Any]:
    by_id = {t.id: t for t in tiles}
    rows: list[dict[str, Any]] = []
    flights: list[dict[str, Any]] = []
    for s in summaries:
        t = by_id[s["id"]]
        rows.append(
            {
                "id": t.id,
                "ij": list(t.ij),
                "folder": f"tiles/{t.name}",
                "plan": f"tiles/{t.name}/plan.json",
                "core_enu_m": list(t.core),
                "planned_enu_m": list(t.planned),
                "fence_enu_m": list(t.fence),
                **{k: s[k] for k in s if k not in {"id"}},
            }
        )
        for name, secs in zip(s["missions"], s["flight_time_s"], strict=True):
            flights.append(
                {
                    "order": len(flights) + 1,
                    "tile": t.id,
                    "mission": f"tiles/{t.name}/{name}",
                    "home_enu_m": s["home_enu_m"],
                    "estimated_flight_time_s": secs,
                }
            )
    area = np.array([s["core_area_m2"] for s in summaries])
    total = float(area.sum())
    coverage = {
        k: float(sum(s["coverage"][k] * a for s, a in zip(summaries, area, strict=True)) / total)
        if total > 0
        else 0.0
        for k in SHARE_KEYS
    }
    # share_open_seen is a share of the open area, not of all the area
    open_area = np.array(
        [s["coverage"]["share_open"] * a for s, a in zip(summaries, area, strict=True)]
    )
    if open_area.sum() > 0:
        seen = [s["coverage"]["share_open_seen"] for s in summaries]
        coverage["share_open_seen"] = float(np.dot(seen, open_area) / open_area.sum())
    return {
        "format": TILED_FORMAT,
        "version": TILED_VERSION,
        "software": f"avr-mission {__version__}",
        "tile_m": tile_m,
        "overlap_m": overlap,
        "home": cfg.tiles.home,
        "jobs": jobs,
        "origin": Origin.from_site(cfg.site).to_json(),
        "mesh": info,
        "params": config_to_dict(cfg),
        "area_m2": total,
        "views": int(sum(s["views"] for s in summaries)),
        "coverage": coverage,
        "tiles": rows,
        "takeoff_spots": _takeoff_spots(summaries),
        "flights": flights,
    }


def _takeoff_spots(summaries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The site's take-off spots and the tiles that fly from each (tiles share a spot when
    a core has no clear ground of its own, or with tiles.home = "site")."""
    spots: dict[tuple[float, ...], dict[str, Any]] = {}
    for s in summaries:
        t = s["takeoff"]
        key = tuple(round(float(v), 3) for v in t["spot_enu_m"])
        row = spots.setdefault(
            key,
            {"spot_enu_m": t["spot_enu_m"], "found_in": t["from_tile"], "tiles": []},
        )
        if t["source"] == "site":
            row["found_in"] = "site"
        row["tiles"].append(s["id"])
    return [{**row, "shared": len(row["tiles"]) > 1} for row in spots.values()]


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

    from avr_mission.plan.pipeline import plan_to_dir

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

        return plan_tiled_to_dir(
            mesh_path, cfg, out_dir, size, plot=plot, loaded=loaded, progress=report
        )


def print_tiled_summary(result: TiledResult, console: Any) -> None:
    """The table a user sees after a tiled ``avr-mission plan``: per tile and the site."""
    from rich.table import Table

    m = result.manifest
    t = Table(
        title=f"avr-mission plan: {len(m['tiles'])} tiles of {m['tile_m']:,.0f} m "
        f"(overlap {m['overlap_m']:.1f} m, homes {m['home']}, {m['jobs']} at a time)",
        title_justify="left",
    )
    for col in ("tile", "core E, N (m)", "views", "flights", "seen %", "recon %", "open seen %"):
        t.add_column(col, overflow="fold")
    t.add_column("s", justify="right")
    for row in m["tiles"]:
        c, cov = row["core_enu_m"], row["coverage"]
        t.add_row(
            row["folder"].removeprefix("tiles/"),
            f"{c[0]:,.0f}..{c[2]:,.0f}, {c[1]:,.0f}..{c[3]:,.0f}",
            str(row["views"]),
            str(len(row["missions"])),
            f"{100 * cov['share_seen']:.1f}",
            f"{100 * cov['share_reconstructable']:.1f}",
            f"{100 * cov['share_open_seen']:.1f}",
            f"{row['time_s']:.0f}",
        )
    cov = m["coverage"]
    t.add_row(
        "site",
        f"{m['area_m2']:,.0f} m²",
        str(m["views"]),
        str(len(m["flights"])),
        f"{100 * cov['share_seen']:.1f}",
        f"{100 * cov['share_reconstructable']:.1f}",
        f"{100 * cov['share_open_seen']:.1f}",
        f"{m['timings_s']['total']:.0f}",
        style="bold",
    )
    console.print(t)
    minutes = sum(f["estimated_flight_time_s"] for f in m["flights"]) / 60.0
    console.print(
        f"{len(m['flights'])} flights in battery-swap order (plan.json 'flights'), about "
        f"{minutes:.0f} min in the air; files in {result.out}"
    )
