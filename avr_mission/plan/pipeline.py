"""The ``plan`` stage: proxy mesh -> views and a safe tour -> plan.json and mission files.

Reads as the paper's pipeline: clusters, adaptive viewing rectangles, viewing grids, safety,
budget, quality, tour, re-routing. Each step is a call into its own module.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission import __version__, mesh, quality
from avr_mission.config import Config, config_to_dict
from avr_mission.errors import PlanError
from avr_mission.export import MISSION_FILE
from avr_mission.fileio import StagedDir
from avr_mission.geo import LocalFrame, Origin, geofence_enu
from avr_mission.model import Plan, Rectangle, TourReport, View, Waypoint
from avr_mission.plan import (
    avr,
    bridges,
    budget,
    grid,
    memory,
    reach,
    repair,
    routing,
    safety,
    tour,
    viewgraph,
)
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

Point = tuple[float, float, float]


@dataclass
class PlanResult:
    """What one planning run produced."""

    plan: Plan
    proxy: trimesh.Trimesh
    index: SceneIndex
    """Ray and distance index of the (remeshed) proxy, with the routing lattice it cached."""
    face_quality: quality.FaceQuality
    files: list[Path] = field(default_factory=list)
    budget_report: dict[str, Any] = field(default_factory=dict)


class StageTimer:
    def __init__(self, progress: Callable[[str], None] | None = None) -> None:
        self.stages: dict[str, float] = {}
        self.progress = progress

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        log.info("%s ...", name)
        if self.progress is not None:
            self.progress(name)
        try:
            yield
        except MemoryError:
            raise memory.PlanMemoryError(
                f"ran out of memory in the {name} stage; set planning.memory_limit_gib to "
                "what this machine can give, or plan in tiles (plan --tile-m)"
            ) from None
        self.stages[name] = round(time.perf_counter() - t0, 4)
        log.info(
            "%s done in %.2f s (peak memory so far %.2f GiB)",
            name,
            self.stages[name],
            memory.peak_rss_bytes() / memory.GIB,
        )


def resolved_params(cfg: Config) -> dict[str, float]:
    """The paper's parameters after defaults: d, eps_d, r, Q*, theta range, t, B."""
    pl = cfg.planning
    d = pl.resolved_distance_m(cfg.camera)
    return {
        "d_m": d,
        "eps_d_m": pl.resolved_tolerance_m(d),
        "r_m": pl.resolved_resolution_m(d),
        "photo_spacing_m": pl.resolved_photo_spacing_m(d),
        "q_star": pl.resolved_quality_threshold(d),
        "theta_min_deg": pl.triangulation_min_deg,
        "theta_max_deg": pl.triangulation_max_deg,
        "t": pl.min_views_per_face,
        "budget": pl.view_budget,
        "gsd_cm": 100.0 * cfg.camera.gsd_m(d),
    }


def safety_limits(cfg: Config, frame: LocalFrame) -> safety.SafetyLimits:
    """Clearance, altitude band and geofence from the config, in the local frame."""
    home_z = cfg.site.home_enu_m[2]
    return safety.SafetyLimits(
        clearance_m=cfg.planning.clearance_m,
        min_alt_m=home_z + cfg.planning.min_altitude_m,
        max_alt_m=home_z + cfg.planning.max_altitude_m,
        geofence_en=geofence_enu(cfg.site, frame),
    )


@dataclass
class Site:
    """The proxy prepared for planning, shared by every method (ours and the baselines)."""

    proxy: trimesh.Trimesh
    """The remeshed proxy, local ENU metres."""
    index: SceneIndex
    limits: safety.SafetyLimits
    origin: Origin
    home_enu_m: NDArray[np.float64]
    """(3,) float, the take-off point."""
    home_air_enu_m: NDArray[np.float64]
    """(3,) float, the take-off point at mission.takeoff_altitude_m: where tours start."""
    memory_estimate_gib: float = 0.0
    """The plan's estimated peak memory (:func:`memory.estimate_plan`)."""


def prepare_site(
    proxy: trimesh.Trimesh, cfg: Config, timer: StageTimer | None = None, name: str = "proxy"
) -> Site:
    """Remesh the proxy to d / 4 (or planning.remesh_edge_m), index it, check the take-off.

    The plan's peak memory is estimated first (:func:`memory.check_plan_memory`), so a proxy
    that would not fit is refused before anything large is allocated.
    """
    timer = timer or StageTimer()
    d = resolved_params(cfg)["d_m"]
    origin = Origin.from_site(cfg.site)
    limits = safety_limits(cfg, LocalFrame(origin))
    home = np.asarray(cfg.site.home_enu_m, dtype=np.float64)
    home_air = home + np.array([0.0, 0.0, cfg.mission.takeoff_altitude_m])
    edge = cfg.planning.remesh_edge_m if cfg.planning.remesh_edge_m is not None else d / 4.0
    estimate = memory.check_plan_memory(proxy, cfg, edge, name=name)
    with timer.stage("remesh"):
        proxy = mesh.prepare_proxy(proxy, edge)
    with timer.stage("index"):
        index = SceneIndex(proxy)
    check_takeoff_column(index, home, home_air, limits, cfg)
    return Site(proxy, index, limits, origin, home, home_air, round(estimate.peak_gib, 3))


def build_rectangles(
    index: SceneIndex, cfg: Config, timer: StageTimer | None = None
) -> tuple[list[Rectangle], NDArray[np.int64], int]:
    """Clusters and their adaptive viewing rectangles: (rectangles, face labels, clusters)."""
    timer = timer or StageTimer()
    p = resolved_params(cfg)
    pl = cfg.planning
    with timer.stage("clusters"):
        area = float(index.face_areas.sum())
        k = pl.clusters or avr.auto_cluster_count(area, p["d_m"])
        k = min(k, len(index.face_centers))
        labels = avr.cluster_faces(index.face_centers, index.face_areas, k, pl.seed)
    with timer.stage("rectangles"):
        rects, labels = avr.build_rectangles(
            index.face_centers, index.face_normals, index.face_areas, labels, p["d_m"], p["r_m"]
        )
    return rects, labels, int(k)


def plan_views(
    proxy: trimesh.Trimesh,
    cfg: Config,
    mesh_info: dict[str, Any] | None = None,
    timer: StageTimer | None = None,
) -> PlanResult:
    """Plan views and a safe tour on an already loaded proxy mesh.

    Parameters
    ----------
    proxy
        Proxy mesh in local ENU metres (z up), as returned by :func:`mesh.load_mesh`.
    cfg
        The validated mission config.
    mesh_info
        Facts about the mesh file recorded in plan.json (see :func:`mesh.mesh_facts`).
    """
    timer = timer or StageTimer()
    mesh_info = dict(mesh_info or {})
    p = resolved_params(cfg)
    d, eps_d, r = p["d_m"], p["eps_d_m"], p["r_m"]
    pl = cfg.planning
    site = prepare_site(proxy, cfg, timer, name=str(mesh_info.get("path", "proxy")))
    proxy, index, limits = site.proxy, site.index, site.limits
    origin, home = site.origin, site.home_enu_m
    rects, labels, k = build_rectangles(index, cfg, timer)
    with timer.stage("grids"):
        views = grid.build_views(
            rects,
            labels,
            index.face_centers,
            index.face_normals,
            index.face_areas,
            cfg.camera,
            d,
            eps_d,
            r,
            along_m=p["photo_spacing_m"],
        )
    n_grid = len(views)
    with timer.stage("safety"):
        views, dropped = safety.check_views(index, views, limits)
    if not views:
        reasons = sorted({x["reason"].split(" ")[0] for x in dropped})
        raise PlanError(
            f"no view can be placed safely ({n_grid} grid views, all dropped: "
            f"{', '.join(reasons) or 'none generated'}); check planning.clearance_m, "
            "the altitude limits and the geofence"
        )
    with timer.stage("useful"):
        views = [fit_gimbal(v, cfg) for v in views]
        views, blind = drop_blind_views(index, views, cfg)
        dropped += blind
    if not views:
        raise PlanError(
            f"none of the {n_grid} grid views sees a face of the proxy from the "
            f"distance band d +- eps_d = {d:.2f} +- {eps_d:.2f} m; check "
            "planning.distance_m against the size of the proxy"
        )
    budget_report: dict[str, Any] = {}
    if len(views) > pl.view_budget:
        with timer.stage("budget"):
            kept, budget_report = budget.thin_views(
                index,
                views,
                rects,
                cfg.camera,
                d,
                eps_d,
                r,
                pl.min_views_per_face,
                p["q_star"],
                pl.triangulation_min_deg,
                pl.triangulation_max_deg,
                pl.view_budget,
            )
            kept_ids = {v.id for v in kept}
            dropped += [
                {
                    "id": v.id,
                    "position_enu_m": list(v.position_enu_m),
                    "reason": f"view budget B = {pl.view_budget}",
                }
                for v in views
                if v.id not in kept_ids
            ]
            views = kept
    with timer.stage("quality"):
        fq, qreport = evaluate_quality(index, views, cfg)
    with timer.stage("repair"):
        open_mask = repair.open_faces(index, seed=pl.seed)
        search = repair.repair_views(
            index,
            views,
            fq,
            cfg.camera,
            d,
            eps_d,
            pl.min_views_per_face,
            p["q_star"],
            limits,
            open_mask,
            max_new=pl.view_budget - len(views),
            first_id=max(v.id for v in views) + 1 + len(dropped) + n_grid,
            first_rect_id=max(rc.id for rc in rects) + 1,
            seed=pl.seed,
            pitch_range_deg=(cfg.gimbal.pitch_min_deg, cfg.gimbal.pitch_max_deg),
            theta_range_deg=(pl.triangulation_min_deg, pl.triangulation_max_deg),
        )
        new_views = [fit_gimbal(v, cfg) for v in search.views]
        n_repair = len(new_views)
        if new_views:
            views, rects = views + new_views, rects + search.rects
            fq, qreport = evaluate_quality(index, views, cfg)
    bridge_report: dict[str, Any] = {}
    if cfg.matching.bridge:
        with timer.stage("bridges"):
            views, rects, bridge_report = bridges.apply_bridges(
                index, views, rects, dropped, cfg, limits, pl.view_budget, in_band=True
            )
            views = [fit_gimbal(v, cfg) for v in views]
            if bridge_report["bridges"]:
                fq, qreport = evaluate_quality(index, views, cfg)
    order, report, waypoints = tour_and_route(index, views, rects, cfg, limits, timer)
    with timer.stage("view graph"):
        qreport["view_graph"] = viewgraph.plan_report(index, views, cfg, order)
        qreport["bridges"] = bridge_report
    by_id = {v.id: v for v in views}
    flown = tour.path_length(np.array([w.position_enu_m for w in waypoints]))
    qreport["flown_path_length_m"] = flown
    qreport["transit_waypoints"] = sum(1 for w in waypoints[1:-1] if w.view_id is None)
    qreport["grid_views"] = n_grid
    qreport["repair_views"] = n_repair
    open_area = float(index.face_areas[open_mask].sum())
    # faces that any view could see (some ray leaves the scene from them)
    qreport["share_open"] = open_area / float(index.face_areas.sum())
    seen_open = index.face_areas[open_mask & (np.asarray(fq.kappa) > 0)].sum()
    qreport["share_open_seen"] = float(seen_open) / open_area if open_area > 0 else 0.0
    qreport["reach"] = reach.reach_report(
        index, fq, open_mask, search, views, waypoints, _t3(home), cfg, p["q_star"]
    )
    params = config_to_dict(cfg)
    params["resolved"] = p
    params["clusters_used"] = int(k)
    plan = Plan(
        rectangles=rects,
        views=[by_id[i] for i in order],
        waypoints=waypoints,
        tour=report,
        origin=origin.to_json(),
        home_enu_m=_t3(home),
        params=params,
        quality=qreport,
        dropped_views=dropped,
        mesh=mesh_info | {"memory_estimate_gib": site.memory_estimate_gib},
        timings_s=timer.stages,
        software=f"avr-mission {__version__}",
    )
    return PlanResult(
        plan=plan, proxy=proxy, index=index, face_quality=fq, budget_report=budget_report
    )


def tour_and_route(
    index: SceneIndex,
    views: list[View],
    rects: list[Rectangle],
    cfg: Config,
    limits: safety.SafetyLimits,
    timer: StageTimer | None = None,
) -> tuple[list[int], TourReport, list[Waypoint]]:
    """The tour through ``views`` from home (at take-off altitude) back to home, re-routed
    around the proxy where a straight transit is unsafe.

    Returns
    -------
    (photo order as view ids, the tour report, the flown waypoints from home to home)
    """
    timer = timer or StageTimer()
    p = resolved_params(cfg)
    pl = cfg.planning
    home_air = np.asarray(cfg.site.home_enu_m, dtype=np.float64) + np.array(
        [0.0, 0.0, cfg.mission.takeoff_altitude_m]
    )
    with timer.stage("tour"):
        order, report = tour.plan_tour(
            views,
            rects,
            tuple(home_air),
            p["d_m"],
            p["r_m"],
            improve=pl.improve_tour,
            seed=pl.seed,
        )
    with timer.stage("routing"):
        by_id = {v.id: v for v in views}
        stops = (
            [Waypoint(_t3(home_air))]
            + [Waypoint(by_id[i].position_enu_m, i) for i in order]
            + [Waypoint(_t3(home_air))]
        )
        waypoints = routing.route_tour(index, stops, limits)
    return order, report, waypoints


def check_takeoff_column(
    index: SceneIndex,
    home: NDArray[np.float64],
    home_air: NDArray[np.float64],
    limits: safety.SafetyLimits,
    cfg: Config,
) -> None:
    """Raise :class:`PlanError` when the vertical take-off (and RTL landing) column at home
    comes closer than the clearance to the proxy: home under a roof, a canopy or a tree.

    The column is checked from a quarter clearance above the height where both the altitude
    band and the clearance from the ground under home apply (below that the vehicle is still
    leaving the ground) up to the take-off altitude.
    """
    lo = home.copy()
    lo[2] = max(limits.min_alt_m, home[2] + limits.clearance_m) + 0.25 * limits.clearance_m
    if lo[2] >= home_air[2]:
        return
    ok = safety.segments_ok(index, lo[None, :], home_air[None, :], limits)
    if not bool(ok[0]):
        face, dist = index.first_hit(lo[None, :], np.array([[0.0, 0.0, 1.0]]))
        over = (
            f"; the proxy is {lo[2] - home[2] + dist[0]:.1f} m above home"
            if face[0] >= 0 and lo[2] + dist[0] <= home_air[2] + limits.clearance_m
            else ""
        )
        raise PlanError(
            f"{cfg.source}: site.home_enu_m = {list(cfg.site.home_enu_m)}: the vertical take-off "
            f"to mission.takeoff_altitude_m = {cfg.mission.takeoff_altitude_m} m comes closer "
            f"than planning.clearance_m = {cfg.planning.clearance_m} m to the proxy{over}; move "
            "home to open ground"
        )


def fit_gimbal(view: View, cfg: Config) -> View:
    """Re-orient a view whose pitch the gimbal cannot reach to the nearest pitch limit.

    The yaw is kept (the vehicle turns); the view is then checked for what it still sees like
    any other view, so one that sees nothing at the reachable pitch is dropped and reported.
    """
    lo, hi = cfg.gimbal.pitch_min_deg, cfg.gimbal.pitch_max_deg
    pitch = view.pitch_deg
    if lo <= pitch <= hi:
        return view
    new_pitch = math.radians(min(max(pitch, lo), hi))
    yaw = math.radians(view.yaw_deg)
    look = (
        math.cos(new_pitch) * math.sin(yaw),
        math.cos(new_pitch) * math.cos(yaw),
        math.sin(new_pitch),
    )
    return dataclasses.replace(view, look_enu=look)


def drop_blind_views(
    index: SceneIndex, views: list[View], cfg: Config
) -> tuple[list[View], list[dict[str, Any]]]:
    """Remove views for which Vis(f, s) = 0 on every face (occluded, or only sky in view)."""
    p = resolved_params(cfg)
    pos = np.array([v.position_enu_m for v in views], dtype=np.float64).reshape(-1, 3)
    look = np.array([v.look_enu for v in views], dtype=np.float64).reshape(-1, 3)
    vis = quality.visibility(index, pos, look, cfg.camera, p["d_m"], p["eps_d_m"])
    seen = np.asarray(vis.sum(axis=0)).ravel()
    kept = [v for v, n in zip(views, seen, strict=True) if n > 0]
    blind = [
        {
            "id": v.id,
            "position_enu_m": list(v.position_enu_m),
            "reason": "sees no face (occluded or outside the distance band)",
        }
        for v, n in zip(views, seen, strict=True)
        if n == 0
    ]
    return kept, blind


def evaluate_quality(
    index: SceneIndex, views: list[View], cfg: Config
) -> tuple[quality.FaceQuality, dict[str, Any]]:
    """Vis, kappa, Theta and Q of every face for ``views``, and the area-weighted report."""
    p = resolved_params(cfg)
    pos = np.array([v.position_enu_m for v in views], dtype=np.float64).reshape(-1, 3)
    look = np.array([v.look_enu for v in views], dtype=np.float64).reshape(-1, 3)
    vis = quality.visibility(index, pos, look, cfg.camera, p["d_m"], p["eps_d_m"])
    fq = quality.face_quality(
        vis,
        index,
        pos,
        theta_range_deg=(cfg.planning.triangulation_min_deg, cfg.planning.triangulation_max_deg),
    )
    rep = quality.quality_report(
        fq,
        index.face_areas,
        cfg.planning.min_views_per_face,
        p["q_star"],
        cfg.planning.triangulation_min_deg,
        cfg.planning.triangulation_max_deg,
    )
    rep["face_view_pairs"] = int(vis.nnz)
    return fq, rep


def plan_to_dir(
    mesh_path: str | Path,
    cfg: Config,
    out_dir: str | Path,
    plot: bool = True,
    write_missions: bool = True,
    loaded: tuple[trimesh.Trimesh, dict[str, Any]] | None = None,
    progress: Callable[[str], None] | None = None,
    method: str = "avr",
    target_views: int | None = None,
) -> PlanResult:
    """The ``plan`` stage: load the proxy, plan, and write every artefact into ``out_dir``.

    ``loaded`` is the proxy and its facts when already loaded (:func:`memory.load_proxy`);
    ``progress(stage)`` is called as each stage starts.
    Writes ``plan.json``, ``quality.ply``, ``plan.png`` (unless ``plot`` is False) and the
    mission files. Everything is staged and moved in at the end, so a failure leaves nothing.
    ``method`` picks the planner (ours, "avr", or a baseline of :mod:`methods`) and
    ``target_views`` the photo count every method is scaled to (equal photo count).
    """
    from avr_mission.plan import methods

    timer = StageTimer(progress)
    with timer.stage("load"):
        proxy, info = loaded or memory.load_proxy(mesh_path, cfg)
    result = methods.plan_method(proxy, cfg, method, target_views, info, timer)
    out = Path(out_dir)
    with StagedDir(out, stale=MISSION_FILE) as stage:
        write_plan_files(result, cfg, stage.path, timer, plot=plot, write_missions=write_missions)
        names = sorted(x.name for x in stage.path.iterdir())
    result.files = [out / n for n in names]
    return result


def write_plan_files(
    result: PlanResult,
    cfg: Config,
    folder: Path,
    timer: StageTimer,
    plot: bool = True,
    write_missions: bool = True,
) -> None:
    """Write ``plan.json``, ``quality.ply``, the validated mission files and ``plan.png``
    (unless ``plot`` is False) of a planning result into ``folder`` (a staging folder)."""
    from avr_mission.export import write_missions as export_missions
    from avr_mission.plan import plot as plotmod

    with timer.stage("write"):
        result.plan.write(folder / "plan.json")
        plotmod.write_quality_ply(
            result.proxy,
            result.face_quality,
            resolved_params(cfg)["q_star"],
            folder / "quality.ply",
        )
        if write_missions:
            index = result.index
            limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)))
            export_missions(
                result.plan,
                cfg,
                folder,
                path_check=_path_checker(index, limits),
                route=_leg_router(index, limits),
            )
    if plot:
        with timer.stage("plot"):
            plotmod.plot_plan(
                result.proxy, result.plan, folder / "plan.png", face_quality=result.face_quality
            )
    result.plan.timings_s = timer.stages
    # measured, beside the estimate: the process's peak so far (since the tile began, in tiles)
    result.plan.mesh["memory_peak_gib"] = round(memory.peak_rss_bytes() / memory.GIB, 3)
    result.plan.write(folder / "plan.json")


def _path_checker(
    index: SceneIndex, limits: safety.SafetyLimits
) -> Callable[[NDArray[np.float64]], list[tuple[int, str]]]:
    def check(enu: NDArray[np.float64]) -> list[tuple[int, str]]:
        wps = [Waypoint(_t3(p)) for p in np.asarray(enu, dtype=np.float64)]
        return safety.check_path(index, wps, limits)

    return check


def _leg_router(
    index: SceneIndex, limits: safety.SafetyLimits
) -> Callable[[Point, Point], list[Point]]:
    """A safe leg between two points (the intermediate transit points), by routing.route_tour."""

    def route(a: Point, b: Point) -> list[Point]:
        wps = routing.route_tour(index, [Waypoint(a), Waypoint(b)], limits)
        return [w.position_enu_m for w in wps[1:-1]]

    return route


def _t3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
