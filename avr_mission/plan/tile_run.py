"""One tile's work, in whatever process runs it: plan a tile task's folder
(:func:`plan_tile`) and find a tile's own take-off spot (:func:`own_spot`).

:mod:`avr_mission.plan.tiles` cuts the site and gathers the tiles; the engines that run these
(:mod:`avr_mission.plan.tile_cluster` on Dask workers, :mod:`avr_mission.plan.tile_task` in a
child process, or the site's own process) import them from here.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from avr_mission import quality
from avr_mission.config import Config, config_from_dict
from avr_mission.errors import PlanError
from avr_mission.export.qgc import read_plan
from avr_mission.fileio import atomic_write_text
from avr_mission.plan import memory, repair
from avr_mission.plan.params import resolved_params
from avr_mission.plan.pipeline import plan_to_dir
from avr_mission.plan.tile_layout import Tile, find_home
from avr_mission.plan.tile_site import SHARE_KEYS

log = logging.getLogger(__name__)


def plan_tile(folder: str | Path, plot: bool = True) -> dict[str, Any]:
    """Run one tile task: ``folder/task.json`` + ``folder/proxy.ply`` -> the plan outputs and
    ``folder/tile.json``. Returns what tile.json holds."""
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
    return [float(read_plan(folder / m).meta.get("estimatedFlightTime_s", 0.0)) for m in missions]


def own_spot(part: trimesh.Trimesh, tcfg: Config, tile: Tile) -> tuple[float, float, float] | None:
    """:func:`find_home` on the tile's clipped proxy, None (logged) where its core has none."""
    try:
        return find_home(part, tcfg, tile.core)
    except PlanError as exc:
        log.info("tile %s: %s; it takes off elsewhere", tile.name, exc)
        return None
