"""The ``next`` stage: a reconstruction -> the next visit's plan.json and mission files.

Reads as the loop step of the paper: the quality of every face of the new proxy under the
photos actually taken, the low-quality regions (with the reconstruction's evidence), new
views for those regions only (the planner's repair search, the photos taken counting as the
existing views), then the planner's tour, routing and validated mission export. When the
target is met or the last visit gained too little, it says so and writes no mission.
"""

from __future__ import annotations

import csv
import io
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import trimesh
from numpy.typing import NDArray

from avr_mission import __version__, mesh, quality
from avr_mission.config import Config, config_to_dict, replace
from avr_mission.errors import PlanError
from avr_mission.export import MISSION_FILE
from avr_mission.fileio import StagedDir, atomic_write_text
from avr_mission.geo import LocalFrame, Origin
from avr_mission.model import Plan, Rectangle, View, jsonable
from avr_mission.nextvisit import regions as regmod
from avr_mission.nextvisit import tiles as ntiles
from avr_mission.nextvisit.reconstruction import CapturedViews, load_proxy, read_reconstruction
from avr_mission.plan import bridges, repair, tour, viewgraph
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

FloatArray = NDArray[np.float64]

NEXT_FORMAT = "avr-mission next 1"
SHARE_KEYS = ("seen", "kappa_ge_t", "q_ge_qstar", "ok", "reconstructable")
"""Columns of the visits table, shares of the visible area: seen by a photo, by t photos,
Q >= Q*, both of these ("ok"), and the planner's reconstructable (t photos, a pair inside the
triangulation range, Q >= Q*)."""


@dataclass
class NextResult:
    """What one ``next`` run decided."""

    status: str
    """"planned", "target met", "converged" or "nothing reachable"."""
    reason: str
    """One sentence for the user."""
    visits: list[dict[str, Any]]
    """The per-visit table (one row per visit so far, plus the planned one)."""
    regions: list[dict[str, Any]]
    quality_now: dict[str, Any]
    plan_result: PlanResult | None = None
    """The plan of the new views (an untiled reconstruction's; None on a tiled one)."""
    tiles: list[dict[str, Any]] | None = None
    """On a tiled reconstruction, one row per tile: its views, planned regions and their
    area, its take-off spot and missions (``OUT/tiles/NNN/``); None on an untiled one."""
    files: list[Path] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status != "planned"

    @property
    def new_views(self) -> int:
        """How many new views the next visit takes (over every tile)."""
        if self.tiles is not None:
            return int(sum(r["views"] for r in self.tiles))
        return len(self.plan_result.plan.views) if self.plan_result is not None else 0


def open_shares(
    fq: quality.FaceQuality,
    areas: FloatArray,
    open_mask: NDArray[np.bool_],
    t: int,
    q_star: float,
) -> dict[str, float]:
    """Shares of the visible area (:data:`SHARE_KEYS`) under one face quality."""
    total = float(areas[open_mask].sum())
    k_ok = np.asarray(fq.kappa) >= t
    q_ok = np.asarray(fq.quality) >= q_star
    masks = {
        "seen": np.asarray(fq.kappa) >= 1,
        "kappa_ge_t": k_ok,
        "q_ge_qstar": q_ok,
        "ok": k_ok & q_ok,
        "reconstructable": k_ok & q_ok & np.asarray(fq.pair_in_range),
    }
    return {
        f"share_{k}": float(areas[m & open_mask].sum()) / total if total > 0 else 0.0
        for k, m in masks.items()
    }


def next_visit(
    recon_dir: str | Path, cfg: Config, out_dir: str | Path, plot: bool = True
) -> NextResult:
    """The ``next`` stage: plan the next visit of a reconstruction into ``out_dir``.

    Always writes ``next.json`` (the verdict, the visits table and the low-quality regions)
    and ``visits.csv``; when new views are needed also ``plan.json``, ``quality.ply``,
    ``plan.png`` (unless ``plot`` is False) and the mission files, as ``plan`` does. Everything
    appears together at the end; nothing is written on an error.
    """
    timer = StageTimer()
    p = resolved_params(cfg)
    d, eps_d, t, q_star = p["d_m"], p["eps_d_m"], int(p["t"]), p["q_star"]
    nx = cfg.next
    with timer.stage("load"):
        rec = read_reconstruction(recon_dir, cfg)
        tiling = ntiles.read_tiling(rec.report, cfg.site.home_enu_m)
        edge = cfg.planning.remesh_edge_m or d / 4.0
        proxy, evidence = load_proxy(rec.proxy_path, edge)
    with timer.stage("index"):
        index = SceneIndex(proxy)
    limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)))
    home = np.asarray(cfg.site.home_enu_m, dtype=np.float64)
    check_takeoff_column(
        index, home, home + np.array([0.0, 0.0, cfg.mission.takeoff_altitude_m]), limits, cfg
    )
    taken = rec.views
    with timer.stage("quality"):
        open_mask = repair.open_faces(index, seed=cfg.planning.seed)
        vis_taken = quality.visibility(
            index, taken.positions_enu_m, taken.looks_enu, taken.camera, d, eps_d
        )
        fq_taken = _face_quality(vis_taken, index, taken.positions_enu_m, cfg)
        min_density = regmod.density_threshold(
            evidence, nx.min_point_density_per_m2, nx.min_dense_density_share
        )
        unobserved = evidence["unobserved"] > 0.5 if "unobserved" in evidence else None
        why = regmod.deficiency(
            fq_taken,
            evidence["point_density_per_m2"],
            open_mask,
            t,
            q_star,
            min_density,
            unobserved,
        )
        labels = regmod.connected_regions(proxy, why.any)
        visits = visits_table(index, vis_taken, taken, open_mask, cfg)
        good = open_mask & ~why.any
        open_area = float(index.face_areas[open_mask].sum())
        share_good = float(index.face_areas[good].sum()) / open_area if open_area else 0.0
        visits[-1]["share_supported"] = _share(index, open_mask & ~why.thin_support, open_mask)
        visits[-1]["share_good"] = share_good
    quality_now = {
        **open_shares(fq_taken, index.face_areas, open_mask, t, q_star),
        "share_supported": visits[-1]["share_supported"],
        "share_good": share_good,
        "area_visible_m2": open_area,
        "area_unobserved_m2": float(index.face_areas[why.unobserved].sum()),
        "min_point_density_per_m2": min_density,
        "photos": len(taken.names),
        "photos_registered": int(taken.registered.sum()),
    }
    status, reason = _verdict(visits, share_good, nx.target_share, nx.min_gain)
    planned = np.isin(
        labels,
        [
            r["id"]
            for r in regmod.region_table(proxy, labels, why, evidence, nx.min_region_area_m2)
            if r["planned"]
        ],
    )
    new_views: list[View] = []
    rects: list[Rectangle] = []
    bridge_report: dict[str, Any] = {}
    earlier = (taken.positions_enu_m[taken.registered], taken.looks_enu[taken.registered])
    if status == "planned":
        with timer.stage("repair"):
            new_views, rects = _new_views(index, taken, fq_taken, why, planned, open_mask, cfg)
        if new_views and cfg.matching.bridge:
            with timer.stage("bridges"):
                budget = cfg.next.view_budget or cfg.planning.view_budget
                new_views, rects, bridge_report = bridges.apply_bridges(
                    index, new_views, rects, [], cfg, limits, budget, earlier
                )
                new_views = [fit_gimbal(v, cfg) for v in new_views]
        if not new_views:
            status = "nothing reachable"
            reason = (
                f"{int(planned.sum())} faces in low-quality regions, but no safe view within "
                "the distance band sees any of them; no mission written"
            )
    vis_new = (
        quality.visibility(
            index,
            [v.position_enu_m for v in new_views],
            [v.look_enu for v in new_views],
            cfg.camera,
            d,
            eps_d,
        )
        if new_views
        else sp.csr_matrix((len(index.face_areas), 0), dtype=bool)
    )
    region_rows = regmod.region_table(proxy, labels, why, evidence, nx.min_region_area_m2, vis_new)
    result = NextResult(status, reason, visits, region_rows, quality_now)
    out = Path(out_dir)
    with StagedDir(out, stale=MISSION_FILE) as stage:
        if new_views and tiling is not None:
            with timer.stage("tiles"):
                result.tiles = _plan_tiles(
                    index,
                    proxy,
                    rec.proxy_path,
                    taken,
                    (vis_taken, vis_new),
                    (new_views, rects),
                    open_mask,
                    result,
                    cfg,
                    tiling,
                    {"earlier": earlier, "bridges": bridge_report},
                    stage.path,
                    plot,
                )
        elif new_views:
            result.plan_result = _plan(
                index,
                proxy,
                rec.proxy_path,
                taken,
                vis_taken,
                vis_new,
                new_views,
                rects,
                open_mask,
                result,
                cfg,
                timer,
            )
            plan = result.plan_result.plan
            with timer.stage("view graph"):
                order = [v.id for v in plan.views]
                plan.quality["view_graph"] = viewgraph.plan_report(
                    index, plan.views, cfg, order, earlier
                )
                plan.quality["bridges"] = bridge_report
            write_plan_files(result.plan_result, cfg, stage.path, timer, plot=plot)
        result.timings_s = timer.stages
        _write_verdict(result, rec.folder, stage.path)
        names = sorted(x.name for x in stage.path.iterdir())
    result.files = [out / n for n in names]
    return result


def _plan_tiles(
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
) -> list[dict[str, Any]]:
    """Write the next visit per tile into ``folder``: ``tiles/NNN/`` (an ordinary plan of the
    tile's new views, toured from the tile's take-off spot) for each tile with new views, and
    the site ``plan.json`` listing them. Returns one row per tile of the layout."""
    from avr_mission.export.qgc import read_plan

    new_views, rects = found
    fq, base = _predict(index, taken, vis[0], vis[1], new_views, open_mask, result, cfg)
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
        limits = safety_limits(tcfg, LocalFrame(Origin.from_site(tcfg.site)))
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
        pr = _plan_of(index, proxy, proxy_path, mine, trects, toured, fq, base, tcfg, timer)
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


def _share(index: SceneIndex, mask: NDArray[np.bool_], open_mask: NDArray[np.bool_]) -> float:
    total = float(index.face_areas[open_mask].sum())
    return float(index.face_areas[mask & open_mask].sum()) / total if total > 0 else 0.0


def _face_quality(
    vis: sp.csr_matrix, index: SceneIndex, positions: Any, cfg: Config
) -> quality.FaceQuality:
    pl = cfg.planning
    return quality.face_quality(
        vis,
        index,
        positions,
        theta_range_deg=(pl.triangulation_min_deg, pl.triangulation_max_deg),
    )


def visits_table(
    index: SceneIndex,
    vis_taken: sp.csr_matrix,
    taken: CapturedViews,
    open_mask: NDArray[np.bool_],
    cfg: Config,
) -> list[dict[str, Any]]:
    """One row per visit: its photos, the photos so far, and the shares of the visible area
    (:data:`SHARE_KEYS`) under all photos up to and including that visit."""
    p = resolved_params(cfg)
    rows = []
    vis = vis_taken.tocsc()
    for k, name in enumerate(taken.visit_names):
        upto = np.flatnonzero(taken.visit <= k)
        fq = _face_quality(vis[:, upto].tocsr(), index, taken.positions_enu_m[upto], cfg)
        mine = taken.visit == k
        rows.append(
            {
                "visit": k + 1,
                "name": name,
                "photos": int(mine.sum()),
                "registered": int((mine & taken.registered).sum()),
                "photos_so_far": len(upto),
                **open_shares(fq, index.face_areas, open_mask, int(p["t"]), p["q_star"]),
            }
        )
    return rows


def _verdict(
    visits: list[dict[str, Any]], share_good: float, target: float, min_gain: float
) -> tuple[str, str]:
    """Whether the loop stops: the target met, or the last visit gained too little."""
    if share_good >= target:
        return "target met", (
            f"{100 * share_good:.1f} % of the visible area is good (target "
            f"{100 * target:.1f} %); no further visit needed"
        )
    if len(visits) >= 2:
        gain = visits[-1]["share_ok"] - visits[-2]["share_ok"]
        if gain < min_gain:
            return "converged", (
                f"visit {visits[-1]['visit']} raised the share of the visible area with t "
                f"views and Q >= Q* by {100 * gain:.1f} points (< next.min_gain = "
                f"{100 * min_gain:.1f}); quality has converged at {100 * share_good:.1f} % "
                "good"
            )
    return "planned", (
        f"{100 * share_good:.1f} % of the visible area is good (target {100 * target:.1f} "
        "%); new views for the low-quality regions"
    )


def _new_views(
    index: SceneIndex,
    taken: CapturedViews,
    fq_taken: quality.FaceQuality,
    why: regmod.Deficiency,
    planned: NDArray[np.bool_],
    open_mask: NDArray[np.bool_],
    cfg: Config,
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
        View(id=i, rect_id=-1, position_enu_m=_t3(pos), look_enu=_t3(look))
        for i, (pos, look) in enumerate(zip(taken.positions_enu_m, taken.looks_enu, strict=True))
    ]
    budget = cfg.next.view_budget or pl.view_budget
    limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)))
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


def _plan(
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
) -> PlanResult:
    """The next visit's :class:`Plan`: the new views, their tour and the predicted quality."""
    limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)))
    order, report, waypoints = tour_and_route(index, new_views, rects, cfg, limits, timer)
    fq, base = _predict(index, taken, vis_taken, vis_new, new_views, open_mask, result, cfg)
    return _plan_of(
        index, proxy, proxy_path, new_views, rects, (order, report, waypoints), fq, base, cfg, timer
    )


def _predict(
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
    fq = _face_quality(sp.hstack([vis_taken, vis_new]).tocsr(), index, positions, cfg)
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


def _plan_of(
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
        home_enu_m=_t3(cfg.site.home_enu_m),
        params=params,
        quality=qreport,
        mesh=mesh.mesh_facts(proxy, proxy_path),
        timings_s=timer.stages,
        software=f"avr-mission {__version__}",
    )
    return PlanResult(plan=plan, proxy=proxy, index=index, face_quality=fq)


def _write_verdict(result: NextResult, recon: Path, folder: Path) -> None:
    """``next.json`` and ``visits.csv``."""
    doc = {
        "format": NEXT_FORMAT,
        "software": f"avr-mission {__version__}",
        "reconstruction": str(recon),
        "status": result.status,
        "converged": result.converged,
        "reason": result.reason,
        "quality": result.quality_now,
        "visits": result.visits,
        "regions": result.regions,
        "plan": "plan.json" if result.plan_result is not None or result.tiles else None,
        "timings_s": result.timings_s,
    }
    if result.tiles is not None:
        doc["tiles"] = result.tiles
    text = json.dumps(doc, indent=1, allow_nan=False, default=jsonable)
    atomic_write_text(folder / "next.json", text + "\n")
    buf = io.StringIO()
    cols = ["visit", "name", "photos", "registered", "photos_so_far"] + [
        f"share_{k}" for k in SHARE_KEYS
    ]
    cols += ["share_supported", "share_good"]
    writer = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for row in result.visits:
        writer.writerow({k: (f"{v:.4f}" if isinstance(v, float) else v) for k, v in row.items()})
    atomic_write_text(folder / "visits.csv", buf.getvalue())


def _t3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
