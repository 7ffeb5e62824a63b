"""What every planning method shares: ours (:mod:`avr_plan`) and the baselines
(:mod:`avr_mission.plan.baselines`) import it, and :mod:`pipeline` only picks one of them.

- the prepared site (:class:`Site`, :func:`prepare_site`: remeshed and indexed proxy, safety
  limits, take-off) and the stage timer (:class:`StageTimer`);
- the steps more than one method runs: clusters and rectangles (:func:`build_rectangles`),
  the gimbal limits (:func:`fit_gimbal`), blind views (:func:`drop_blind_views`), the paper's
  quality model (:func:`evaluate_quality`), the tour and its obstacle-safe routing
  (:func:`tour_and_route`);
- the tail a baseline's :class:`Candidate` goes through (:func:`finish_plan`: the safety
  checks, gimbal, quality, tour, routing, view graph) and the equal photo count record
  (:func:`count_rule`);
- the files every plan ends in (:func:`write_plan_files`: plan.json, quality.ply, the
  validated mission files, plan.png).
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
import scipy.sparse as sp
import trimesh
from numpy.typing import NDArray

from avr_mission import __version__, mesh, observed, quality
from avr_mission.config import Config, config_to_dict
from avr_mission.errors import PlanError
from avr_mission.geo import LocalFrame, Origin
from avr_mission.model import Plan, Rectangle, TourReport, View, Waypoint
from avr_mission.plan import avr, memory, repair, routing, safety, tour, viewgraph
from avr_mission.plan.params import resolved_params
from avr_mission.plan.safety import check_takeoff_column, safety_limits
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
        # a stage run again (ours' passes from a raised d) adds its time
        self.stages[name] = round(self.stages.get(name, 0.0) + time.perf_counter() - t0, 4)
        log.info(
            "%s done in %.2f s (peak memory so far %.2f GiB)",
            name,
            self.stages[name],
            memory.peak_rss_bytes() / memory.GIB,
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

    ``name`` is the proxy's file: a reconstruction's ``proxy.ply`` brings the grid of what it
    reconstructed (:mod:`avr_mission.observed`), and no view or leg may be under its photos
    over ground with no reconstructed surface.

    The plan's peak memory is estimated first (:func:`memory.check_plan_memory`), so a proxy
    that would not fit is refused before anything large is allocated.
    """
    timer = timer or StageTimer()
    d = resolved_params(cfg)["d_m"]
    origin = Origin.from_site(cfg.site)
    # a reconstruction's proxy.ply: its grid bounds where the views and legs may be
    path = Path(name)
    space = observed.beside(path) if path.suffix == ".ply" and path.is_file() else None
    limits = safety_limits(cfg, LocalFrame(origin), space)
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
            index.face_centers,
            index.face_normals,
            index.face_areas,
            labels,
            p["d_m"],
            p["r_m"],
            p["eps_d_m"],
        )
    return rects, labels, int(k)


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


def tour_and_route(
    index: SceneIndex,
    views: list[View],
    rects: list[Rectangle],
    cfg: Config,
    limits: safety.SafetyLimits,
    timer: StageTimer | None = None,
    links: sp.spmatrix | None = None,
) -> tuple[list[int], TourReport, list[Waypoint]]:
    """The tour through ``views`` from home (at take-off altitude) back to home, re-routed
    around the proxy where a straight transit is unsafe.

    ``links``: the view graph's links between ``views`` (in their order); the tour then keeps
    consecutive photos linked at ``matching.tour_link_weight`` x d metres per pair that is not
    (:func:`tour.plan_tour`).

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
            links=links,
            link_weight_m=cfg.matching.tour_link_weight * p["d_m"],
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


COUNT_TOLERANCE = 0.05
"""Equal photo count: a plan's photo count is within this share of the target."""


def count_rule(target: int | None, n: int, why_not: str = "") -> dict[str, Any]:
    """The equal-count record of plan.json's ``method``: target, count, whether it holds."""
    if target is None:
        return {"target_views": None, "views": n, "count_within_tolerance": None}
    ok = abs(n - target) <= COUNT_TOLERANCE * target
    note = "" if ok else why_not or f"{n} views, not within 5 % of {target}"
    return {
        "target_views": int(target),
        "views": int(n),
        "count_tolerance": COUNT_TOLERANCE,
        "count_within_tolerance": bool(ok),
        "count_note": note,
    }


def within(target: int, n: int) -> bool:
    """Whether ``n`` meets the equal-count rule for ``target``."""
    return abs(n - target) <= COUNT_TOLERANCE * target


class Candidate:
    """What a baseline planned, before the shared tail.

    Attributes
    ----------
    name : the method's name (one of :data:`METHODS`)
    views : the views, ids unique
    order : "fixed" (``stops`` is the method's own flight order), "points" (a tour through
        free views) or "rects" (a tour over the rectangles the views lie on)
    stops : for "fixed": home, photo and transit waypoints in flight order, home
    rects : for "rects": the rectangles named by the views' ``rect_id``
    info : the method's settings and what it chose, recorded in plan.json's ``method``
    why_not : why the count could not be reached, when it was not
    """

    def __init__(
        self,
        name: str,
        views: list[View],
        order: str,
        info: dict[str, Any],
        stops: list[Waypoint] | None = None,
        rects: list[Rectangle] | None = None,
        why_not: str = "",
    ) -> None:
        if order not in ("fixed", "points", "rects"):
            raise PlanError(f"{name}: unknown tour order {order!r}")
        self.name, self.views, self.order, self.info = name, views, order, info
        self.stops, self.rects, self.why_not = stops or [], rects or [], why_not


def finish_plan(
    site: Site,
    cfg: Config,
    cand: Candidate,
    target_views: int | None,
    mesh_info: dict[str, Any] | None,
    timer: StageTimer,
) -> PlanResult:
    """The tail every method shares: safety, gimbal, quality, tour, routing -> PlanResult."""
    p = resolved_params(cfg)
    n_planned = len(cand.views)
    with timer.stage("safety"):
        views, dropped = routing.check_views(site.index, cand.views, site.limits)
    if not views:
        raise PlanError(
            f"--method {cand.name}: none of its {n_planned} views can be placed safely; check "
            "planning.clearance_m, the altitude limits and the geofence"
        )
    views = [fit_gimbal(v, cfg) for v in views]
    with timer.stage("quality"):
        fq, qreport = evaluate_quality(site.index, views, cfg)
    home_air = _t3(site.home_air_enu_m)
    with timer.stage("tour"):
        report: TourReport
        if cand.order == "fixed":
            keep = {v.id for v in views}
            stops = [Waypoint(home_air)]
            stops += [w for w in cand.stops[1:-1] if w.view_id is None or w.view_id in keep]
            stops.append(Waypoint(home_air))
            report = tour.fixed_order_report(np.array([w.position_enu_m for w in stops]))
        elif cand.order == "rects":
            order_ids, report = tour.plan_tour(
                views,
                cand.rects,
                home_air,
                p["d_m"],
                p["r_m"],
                improve=cfg.planning.improve_tour,
                seed=cfg.planning.seed,
            )
            by_id = {v.id: v for v in views}
            stops = [Waypoint(home_air)]
            stops += [Waypoint(by_id[i].position_enu_m, i) for i in order_ids]
            stops.append(Waypoint(home_air))
        else:
            pos = np.array([v.position_enu_m for v in views], dtype=np.float64)
            idx, report = tour.plan_point_tour(pos, home_air, improve=cfg.planning.improve_tour)
            stops = [Waypoint(home_air)]
            stops += [Waypoint(views[int(k)].position_enu_m, views[int(k)].id) for k in idx]
            stops.append(Waypoint(home_air))
    with timer.stage("routing"):
        waypoints = routing.route_tour(site.index, stops, site.limits)
    by_id = {v.id: v for v in views}
    photo_order = [w.view_id for w in waypoints if w.view_id is not None]
    with timer.stage("view graph"):
        qreport["view_graph"] = viewgraph.plan_report(site.index, views, cfg, photo_order)
    open_mask = repair.open_faces(site.index, seed=cfg.planning.seed)
    qreport |= path_and_open_report(site.index, fq, waypoints, n_planned, 0, open_mask)
    rect_ids = {v.rect_id for v in views}
    plan = site_plan(
        site,
        cfg,
        [rc for rc in cand.rects if rc.id in rect_ids],
        [by_id[i] for i in photo_order],
        waypoints,
        report,
        qreport,
        dropped,
        mesh_info,
        timer,
        clusters_used=int(cand.info.get("clusters_used", 0)),
    )
    plan.method = {
        "name": cand.name,
        **cand.info,
        **count_rule(target_views, len(views), cand.why_not),
    }
    if target_views is not None and not within(target_views, len(views)):
        log.warning("%s: %s", cand.name, plan.method["count_note"])
    return PlanResult(plan=plan, proxy=site.proxy, index=site.index, face_quality=fq)


def path_and_open_report(
    index: SceneIndex,
    fq: quality.FaceQuality,
    waypoints: list[Waypoint],
    n_grid: int,
    n_repair: int,
    open_mask: NDArray[np.bool_],
) -> dict[str, Any]:
    """What every method's quality report gives after its view graph, in plan.json's order:
    the flown path length, the transit waypoints, the grid and repair views, the share of the
    area that is open (some ray leaves the scene from it, :func:`repair.open_faces`) and the
    share of that seen by a view."""
    open_area = float(index.face_areas[open_mask].sum())
    seen_open = index.face_areas[open_mask & (np.asarray(fq.kappa) > 0)].sum()
    return {
        "flown_path_length_m": tour.path_length(np.array([w.position_enu_m for w in waypoints])),
        "transit_waypoints": sum(1 for w in waypoints[1:-1] if w.view_id is None),
        "grid_views": n_grid,
        "repair_views": n_repair,
        "share_open": open_area / float(index.face_areas.sum()),
        "share_open_seen": float(seen_open) / open_area if open_area > 0 else 0.0,
    }


def site_plan(
    site: Site,
    cfg: Config,
    rects: list[Rectangle],
    views: list[View],
    waypoints: list[Waypoint],
    report: TourReport,
    qreport: dict[str, Any],
    dropped: list[dict[str, Any]],
    mesh_info: dict[str, Any] | None,
    timer: StageTimer,
    clusters_used: int,
) -> Plan:
    """The :class:`Plan` of a method on ``site``: ``views`` in photo order, the config with
    its resolved parameters, the mesh facts with the memory estimate, the stage timings."""
    params = config_to_dict(cfg)
    params["resolved"] = resolved_params(cfg)
    params["clusters_used"] = int(clusters_used)
    return Plan(
        rectangles=rects,
        views=views,
        waypoints=waypoints,
        tour=report,
        origin=site.origin.to_json(),
        home_enu_m=_t3(site.home_enu_m),
        params=params,
        quality=qreport,
        dropped_views=dropped,
        mesh=dict(mesh_info or {}) | {"memory_estimate_gib": site.memory_estimate_gib},
        timings_s=timer.stages,
        software=f"avr-mission {__version__}",
    )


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
