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
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
import trimesh
from numpy.typing import NDArray

from avr_mission import __version__, observed, quality
from avr_mission import config as cfgmod
from avr_mission.config import Config
from avr_mission.export import MISSION_FILE
from avr_mission.fileio import StagedDir, atomic_write_text
from avr_mission.geo import LocalFrame, Origin
from avr_mission.model import Rectangle, View, jsonable
from avr_mission.nextvisit import regions as regmod
from avr_mission.nextvisit import tiles as ntiles
from avr_mission.nextvisit.newviews import find_new_views, plan_new_views, plan_tiles
from avr_mission.nextvisit.reconstruction import CapturedViews, load_proxy, read_reconstruction
from avr_mission.nextvisit.result import SHARE_KEYS, NextResult, face_quality_of, open_shares
from avr_mission.plan import bridges, repair, viewgraph
from avr_mission.plan.avr_plan import fitted_config
from avr_mission.plan.method_base import (
    StageTimer,
    fit_gimbal,
    write_plan_files,
)
from avr_mission.plan.params import resolved_params
from avr_mission.plan.safety import check_takeoff_column, safety_limits
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

NEXT_FORMAT = "avr-mission next 1"

__all__ = ["NEXT_FORMAT", "SHARE_KEYS", "NextResult", "next_visit", "open_shares", "visits_table"]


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
    nx = cfg.next
    with timer.stage("load"):
        rec = read_reconstruction(recon_dir, cfg)
        tiling = ntiles.read_tiling(rec.report, cfg.site.home_enu_m)
        edge = cfg.planning.remesh_edge_m or resolved_params(cfg)["d_m"] / 4.0
        proxy, evidence = load_proxy(rec.proxy_path, edge)
    with timer.stage("distance"):
        cfg, distance = judged_band(rec.views, proxy, cfg, tiled=tiling is not None)
    p = resolved_params(cfg)
    d, eps_d, t, q_star = p["d_m"], p["eps_d_m"], int(p["t"]), p["q_star"]
    with timer.stage("index"):
        index = SceneIndex(proxy)
    space = observed.beside(rec.proxy_path)
    limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)), space)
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
        fq_taken = face_quality_of(vis_taken, index, taken.positions_enu_m, cfg)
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
        "d_m": d,
        "eps_d_m": eps_d,
        "gsd_cm": p["gsd_cm"],
        "budget": p["budget"],
        "distance": distance,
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
            new_views, rects = find_new_views(
                index, taken, fq_taken, why, planned, open_mask, cfg, space
            )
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
                result.tiles = plan_tiles(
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
                    space,
                )
        elif new_views:
            result.plan_result = plan_new_views(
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
                space,
            )
            plan = result.plan_result.plan
            with timer.stage("view graph"):
                order = [v.id for v in plan.views]
                plan.quality["view_graph"] = viewgraph.plan_report(
                    index, plan.views, cfg, order, earlier
                )
                plan.quality["bridges"] = bridge_report
                if distance.get("fit"):
                    plan.quality["distance_fit"] = distance["fit"]
            write_plan_files(result.plan_result, cfg, stage.path, timer, plot=plot)
        result.timings_s = timer.stages
        _write_verdict(result, rec.folder, stage.path)
        names = sorted(x.name for x in stage.path.iterdir())
    result.files = [out / n for n in names]
    return result


def judged_band(
    taken: CapturedViews, proxy: trimesh.Trimesh, cfg: Config, tiled: bool = False
) -> tuple[Config, dict[str, Any]]:
    """The config whose band d +- eps_d ``next`` judges the photos in and plans its views in,
    and where that band came from (next.json's ``quality.distance``).

    The band of the latest visit whose mission says what it was planned in (its log's
    ``distance_band``): a plan whose d ``planning.fit_distance_to_budget`` raised took its
    photos for that band, and judged at the config's d they would count for nothing (the
    benchmark's plant: visit 2 planned at d = 17.4 m, judged at 10 m +- 2.1, 1.4 % good,
    "converged"). Without one (visits flown before missions carried it, surveys only), the
    d ``plan`` would fit to this proxy (:func:`fitted_config`; not for a tiled site, whose
    tiles each fit their own), else the config's."""
    asked = resolved_params(cfg)["d_m"]
    out = cfg
    extra: dict[str, Any] = {"source": "the config"}
    last = taken.last_band()
    if last is not None:
        k, d, eps = last
        out = cfgmod.replace(cfg, "planning", distance_m=d, distance_tolerance_m=eps, gsd_cm=None)
        extra = {"source": f"visit {k + 1} ({taken.visit_names[k]}): its mission's band"}
    elif not tiled:
        fitted, fit = fitted_config(proxy, cfg)
        if fit is not None:
            out = fitted
            extra = {
                "source": "planning.fit_distance_to_budget on this proxy (no visit says its band)",
                "fit": fit,
            }
    p = resolved_params(out)
    return out, {"asked_d_m": asked, "d_m": p["d_m"], "eps_d_m": p["eps_d_m"], **extra}


def _share(index: SceneIndex, mask: NDArray[np.bool_], open_mask: NDArray[np.bool_]) -> float:
    total = float(index.face_areas[open_mask].sum())
    return float(index.face_areas[mask & open_mask].sum()) / total if total > 0 else 0.0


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
        fq = face_quality_of(vis[:, upto].tocsr(), index, taken.positions_enu_m[upto], cfg)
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
