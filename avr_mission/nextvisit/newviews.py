"""The next visit's new views: found in the deficient regions (:func:`find_new_views`), their
predicted quality with the photos taken (:func:`predict_quality`), and their plan, untiled
(:func:`plan_new_views`) or per tile of a tiled site (:func:`plan_tiles`)."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import trimesh
from numpy.typing import NDArray

from avr_mission import __version__, mesh, quality
from avr_mission.config import Config, config_to_dict, replace
from avr_mission.errors import PlanError
from avr_mission.fileio import atomic_write_text
from avr_mission.geo import LocalFrame, Origin
from avr_mission.model import Plan, Rectangle, View, jsonable
from avr_mission.nextvisit import regions as regmod
from avr_mission.nextvisit import tiles as ntiles
from avr_mission.nextvisit.reconstruction import CapturedViews
from avr_mission.nextvisit.result import NextResult, face_quality_of, open_shares, t3
from avr_mission.observed import ObservedSpace
from avr_mission.plan import repair, tour, viewgraph
from avr_mission.plan.method_base import (
    PlanResult,
    StageTimer,
    fit_gimbal,
    tour_and_route,
    write_plan_files,
)
from avr_mission.plan.params import resolved_params
from avr_mission.plan.safety import check_takeoff_column, safety_limits
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)


def plan_tiles(
    index: SceneIndex,
    proxy: trimesh.Trimesh,
    proxy_path: Path,
    taken: CapturedViews,
    vis: tuple[sp.csr_matrix, sp.csr_matrix],
    found: tuple[list[View], list[Rectangle]],
    open_mask: NDArray[np.bool_],
    result: NextResult,
    cfg: Config,
    tiling: ntiles.Tiling,
    extra: dict[str, Any],
    folder: Path,
    plot: bool,
    space: ObservedSpace | None = None,
) -> list[dict[str, Any]]:
    """Write the next visit per tile into ``folder``: ``tiles/NNN/`` (an ordinary plan of the
    tile's new views, toured from the tile's take-off spot) for each tile with new views, and
    the site ``plan.json`` listing them. Returns one row per tile of the layout."""
    from avr_mission.export.qgc import read_plan

    new_views, rects = found
    fq, base = predict_quality(index, taken, vis[0], vis[1], new_views, open_mask, result, cfg)
    which = ntiles.tile_of([v.position_enu_m[:2] for v in new_views], tiling)
    planned = [r for r in result.regions if r["planned"]]
    region_tile = ntiles.tile_of([r["centroid_enu_m"][:2] for r in planned], tiling)
    rows: list[dict[str, Any]] = []
    for k, tile in enumerate(tiling.tiles):
        mine = [v for v, w in zip(new_views, which, strict=True) if w == k]
        regs = [r for r, w in zip(planned, region_tile, strict=True) if w == k]
        row: dict[str, Any] = {
            "id": tile.id,
            "tile": tile.name,
            "ij": list(tile.ij),
            "folder": f"tiles/{tile.name}",
            "plan": f"tiles/{tile.name}/plan.json" if mine else None,
            "core_enu_m": list(tile.core),
            "views": len(mine),
            "regions": len(regs),
            "area_m2": float(sum(r["area_m2"] for r in regs)),
            "home_enu_m": list(tile.home_enu_m),
            "takeoff": tile.takeoff,
            "missions": [],
            "flight_time_s": [],
        }
        rows.append(row)
        if not mine:
            continue
        tcfg = replace(cfg, "site", home_enu_m=tile.home_enu_m)
        limits = safety_limits(tcfg, LocalFrame(Origin.from_site(tcfg.site)), space)
        home = np.asarray(tile.home_enu_m, dtype=np.float64)
        air = home + np.array([0.0, 0.0, cfg.mission.takeoff_altitude_m])
        try:
            check_takeoff_column(index, home, air, limits, tcfg)
        except PlanError as exc:
            where = f"its take-off spot in {tiling.plan}" if tiling.plan else "the site home"
            raise PlanError(f"tile {tile.name} ({where}): {exc}") from None
        ids = {v.rect_id for v in mine}
        trects = [r for r in rects if r.id in ids]
        timer = StageTimer()
        toured = tour_and_route(index, mine, trects, tcfg, limits, timer)
        pr = plan_of_views(index, proxy, proxy_path, mine, trects, toured, fq, base, tcfg, timer)
        plan = pr.plan
        with timer.stage("view graph"):
            order = [v.id for v in plan.views]
            plan.quality["view_graph"] = viewgraph.plan_report(
                index, plan.views, tcfg, order, extra["earlier"]
            )
            plan.quality["bridges"] = extra["bridges"]
            plan.quality["tile"] = {
                k: row[k] for k in ("id", "tile", "core_enu_m", "home_enu_m", "takeoff")
            }
        sub = folder / "tiles" / tile.name
        sub.mkdir(parents=True)
        write_plan_files(pr, tcfg, sub, timer, plot=plot)
        row["missions"] = sorted(f.name for f in sub.iterdir() if f.suffix == ".plan")
        row["flight_time_s"] = [
            float(read_plan(sub / m).meta.get("estimatedFlightTime_s", 0.0))
            for m in row["missions"]
        ]
        row["flown_path_length_m"] = plan.quality["flown_path_length_m"]
        row["timings_s"] = timer.stages
    written = [r for r in rows if r["views"]]
    doc = ntiles.site_plan(
        tiling, written, Origin.from_site(cfg.site).to_json(), config_to_dict(cfg)
    )
    text = json.dumps(doc, indent=1, allow_nan=False, default=jsonable)
    atomic_write_text(folder / "plan.json", text + "\n")
    return rows


def find_new_views(
    index: SceneIndex,
    taken: CapturedViews,
    fq_taken: quality.FaceQuality,
    why: regmod.Deficiency,
    planned: NDArray[np.bool_],
    open_mask: NDArray[np.bool_],
    cfg: Config,
    space: ObservedSpace | None = None,
) -> tuple[list[View], list[Rectangle]]:
    """New views for the planned regions, by the planner's search until closure.

    First the faces the quality model finds short (|kappa| < t or Q < Q*), with the photos
    taken as the existing views. Then, with what is left of the budget, the faces with thin
    point support that the model finds covered: the photos that saw them gave no points, so
    they do not count there; only the new views do (the search counts views itself, so this
    is a second search with the new views as the existing ones). The frontier's faces
    (``unobserved``) that the photos taken already face go with them: those photos saw no
    depth there.
    """
    p = resolved_params(cfg)
    pl = cfg.planning
    existing = [
        View(id=i, rect_id=-1, position_enu_m=t3(pos), look_enu=t3(look))
        for i, (pos, look) in enumerate(zip(taken.positions_enu_m, taken.looks_enu, strict=True))
    ]
    budget = cfg.next.view_budget or pl.view_budget
    limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)), space)
    short = (why.few_views | why.low_quality) & planned
    thin_only = (why.thin_support | why.unobserved) & planned & ~short
    new_views: list[View] = []
    rects: list[Rectangle] = []
    for base, deficient in ((existing, short), ([], thin_only)):
        budget_left = budget - len(new_views)
        if not deficient.any() or budget_left <= 0:
            continue
        search = repair.repair_views(
            index,
            base + new_views,
            fq_taken,
            cfg.camera,
            p["d_m"],
            p["eps_d_m"],
            int(p["t"]),
            p["q_star"],
            limits,
            open_mask,
            max_new=budget_left,
            first_id=len(existing) + len(new_views),
            first_rect_id=len(rects),
            seed=pl.seed,
            pitch_range_deg=(cfg.gimbal.pitch_min_deg, cfg.gimbal.pitch_max_deg),
            theta_range_deg=(pl.triangulation_min_deg, pl.triangulation_max_deg),
            deficient=deficient,
        )
        new_views += [fit_gimbal(v, cfg) for v in search.views]
        rects += search.rects
    log.info("%d new views in %d rectangles", len(new_views), len(rects))
    return new_views, rects


def plan_new_views(
    index: SceneIndex,
    proxy: trimesh.Trimesh,
    proxy_path: Path,
    taken: CapturedViews,
    vis_taken: sp.csr_matrix,
    vis_new: sp.csr_matrix,
    new_views: list[View],
    rects: list[Rectangle],
    open_mask: NDArray[np.bool_],
    result: NextResult,
    cfg: Config,
    timer: StageTimer,
    space: ObservedSpace | None = None,
) -> PlanResult:
    """The next visit's :class:`Plan`: the new views, their tour and the predicted quality
    (``space``: the reconstruction's grid, :mod:`avr_mission.observed`)."""
    limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)), space)
    order, report, waypoints = tour_and_route(index, new_views, rects, cfg, limits, timer)
    fq, base = predict_quality(index, taken, vis_taken, vis_new, new_views, open_mask, result, cfg)
    return plan_of_views(
        index, proxy, proxy_path, new_views, rects, (order, report, waypoints), fq, base, cfg, timer
    )


def predict_quality(
    index: SceneIndex,
    taken: CapturedViews,
    vis_taken: sp.csr_matrix,
    vis_new: sp.csr_matrix,
    new_views: list[View],
    open_mask: NDArray[np.bool_],
    result: NextResult,
    cfg: Config,
) -> tuple[quality.FaceQuality, dict[str, Any]]:
    """The predicted face quality under the photos taken and all the new views, and its
    report; appends the planned visit's row to ``result.visits``."""
    p = resolved_params(cfg)
    pl = cfg.planning
    positions = np.vstack([taken.positions_enu_m, [v.position_enu_m for v in new_views]])
    fq = face_quality_of(sp.hstack([vis_taken, vis_new]).tocsr(), index, positions, cfg)
    qreport: dict[str, Any] = dict(
        quality.quality_report(
            fq,
            index.face_areas,
            pl.min_views_per_face,
            p["q_star"],
            pl.triangulation_min_deg,
            pl.triangulation_max_deg,
        )
    )
    predicted = open_shares(fq, index.face_areas, open_mask, int(p["t"]), p["q_star"])
    result.visits.append(
        {
            "visit": len(result.visits) + 1,
            "name": "next (planned)",
            "photos": len(new_views),
            "registered": None,
            "photos_so_far": len(taken.names) + len(new_views),
            **predicted,
        }
    )
    rest = {
        "share_open": float(index.face_areas[open_mask].sum() / index.face_areas.sum()),
        "share_open_seen": predicted["share_seen"],
        "existing_photos": len(taken.names),
        "visits": result.visits,
        "regions": result.regions,
        "next": {"status": result.status, "reason": result.reason, **result.quality_now},
    }
    return fq, {"quality": qreport, "rest": rest}


def plan_of_views(
    index: SceneIndex,
    proxy: trimesh.Trimesh,
    proxy_path: Path,
    views: list[View],
    rects: list[Rectangle],
    toured: tuple[list[int], Any, list[Any]],
    fq: quality.FaceQuality,
    base: dict[str, Any],
    cfg: Config,
    timer: StageTimer,
) -> PlanResult:
    """The :class:`Plan` of ``views`` (all the new views, or one tile's) on their tour
    ``toured`` from ``cfg``'s home, with the predicted quality of the whole next visit."""
    order, report, waypoints = toured
    qreport = dict(base["quality"])
    qreport.update(
        {
            "flown_path_length_m": tour.path_length(
                np.array([w.position_enu_m for w in waypoints])
            ),
            "transit_waypoints": sum(1 for w in waypoints[1:-1] if w.view_id is None),
            "grid_views": 0,
            "repair_views": len(views),
            **base["rest"],
        }
    )
    params = config_to_dict(cfg)
    params["resolved"] = resolved_params(cfg)
    by_id = {v.id: v for v in views}
    plan = Plan(
        rectangles=rects,
        views=[by_id[i] for i in order],
        waypoints=waypoints,
        tour=report,
        origin=Origin.from_site(cfg.site).to_json(),
        home_enu_m=t3(cfg.site.home_enu_m),
        params=params,
        quality=qreport,
        mesh=mesh.mesh_facts(proxy, proxy_path),
        timings_s=timer.stages,
        software=f"avr-mission {__version__}",
    )
    return PlanResult(plan=plan, proxy=proxy, index=index, face_quality=fq)
