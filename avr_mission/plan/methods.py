"""Planning methods: ours and the baselines it is compared with, at equal photo count.

``avr`` is ours (adaptive viewing rectangles, :func:`pipeline.plan_views`). The baselines
(:mod:`avr_mission.plan.baselines`) only decide where the photos are and in which order; this
module runs every one of them through the same tail as ours: the safety checks (clearance,
altitude band, geofence, reachability), the gimbal limits, the paper's quality model, the tour
(their own order where the method flies one, else the tour of :mod:`tour`), obstacle-safe
routing, and, in :func:`pipeline.plan_to_dir`, the same mission export and validation.

Equal photo count: a target count (``--views N`` or ``--match PLAN_JSON``) scales every method
(the overlaps of the grid-like ones, the subsample of the uniform grid, the stop of the greedy
selection, the budget B of ours). The rule holds when the planned count is within
:data:`COUNT_TOLERANCE` of the target; where a method cannot reach it, ``plan.json``'s
``method`` says so and why.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from avr_mission import __version__
from avr_mission import config as cfgmod
from avr_mission.config import Config, config_to_dict
from avr_mission.errors import ConfigError, PlanError
from avr_mission.model import Plan, Rectangle, TourReport, View, Waypoint
from avr_mission.plan import repair, routing, safety, tour, viewgraph
from avr_mission.plan.pipeline import (
    PlanResult,
    Site,
    StageTimer,
    evaluate_quality,
    fit_gimbal,
    plan_views,
    prepare_site,
    resolved_params,
)

log = logging.getLogger(__name__)

METHODS = ("avr", "zigzag", "oblique", "structure-scan", "uniform-grid", "gvs")
"""Every planner ``avr-mission plan --method`` runs; "avr" (ours) is the default."""
COUNT_TOLERANCE = 0.05
"""Equal photo count: a plan's photo count is within this share of the target."""


def target_from_plan(path: str | Path) -> int:
    """The photo count of a plan.json (``--match``): the target for the other methods."""
    n = len(Plan.read(path).views)
    if n < 1:
        raise ConfigError(f"{path}: --match needs a plan with at least one view")
    return n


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


def count_safe(site: Site, points: np.ndarray) -> int:
    """How many points keep the altitude band, the geofence and the clearance: the count a
    search for overlaps aims at (the full checks, reachability included, follow in
    :func:`finish_plan`)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return 0
    lim = site.limits
    ok = (p[:, 2] >= lim.min_alt_m) & (p[:, 2] <= lim.max_alt_m)
    if lim.fence is not None:
        import shapely

        ok &= shapely.contains_xy(lim.fence, p[:, 0], p[:, 1])
    c = lim.clearance_m
    ok &= site.index.distance_to_surface(p, exact_below_m=c) >= c
    return int(ok.sum())


def within(target: int, n: int) -> bool:
    """Whether ``n`` meets the equal-count rule for ``target``."""
    return abs(n - target) <= COUNT_TOLERANCE * target


def plan_method(
    proxy: trimesh.Trimesh,
    cfg: Config,
    method: str = "avr",
    target_views: int | None = None,
    mesh_info: dict[str, Any] | None = None,
    timer: StageTimer | None = None,
) -> PlanResult:
    """Plan with ``method`` on a loaded proxy, scaled to ``target_views`` photos if given."""
    if method not in METHODS:
        raise ConfigError(f"--method {method!r}: choose one of {', '.join(METHODS)}")
    if target_views is not None and target_views < 1:
        raise ConfigError(f"--views {target_views}: need at least one view")
    timer = timer or StageTimer()
    if method == "avr":
        run_cfg = cfg
        if target_views is not None:
            run_cfg = cfgmod.replace(cfg, "planning", view_budget=int(target_views))
        result = plan_views(proxy, run_cfg, mesh_info, timer)
        n = len(result.plan.views)
        result.plan.method = {
            "name": "avr",
            **count_rule(
                target_views,
                n,
                f"adaptive viewing rectangles need only {n} views here: planning.view_budget "
                f"B = {target_views} caps the count but does not add views",
            ),
        }
        return result
    from avr_mission.plan.baselines import BASELINES

    site = prepare_site(proxy, cfg, timer, name=str((mesh_info or {}).get("path", "proxy")))
    candidate = BASELINES[method](site, cfg, target_views, timer)
    return finish_plan(site, cfg, candidate, target_views, mesh_info, timer)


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
        views, dropped = safety.check_views(site.index, cand.views, site.limits)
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
    qreport["flown_path_length_m"] = tour.path_length(
        np.array([w.position_enu_m for w in waypoints])
    )
    qreport["transit_waypoints"] = sum(1 for w in waypoints[1:-1] if w.view_id is None)
    qreport["grid_views"] = n_planned
    qreport["repair_views"] = 0
    open_mask = repair.open_faces(site.index, seed=cfg.planning.seed)
    open_area = float(site.index.face_areas[open_mask].sum())
    qreport["share_open"] = open_area / float(site.index.face_areas.sum())
    seen_open = site.index.face_areas[open_mask & (np.asarray(fq.kappa) > 0)].sum()
    qreport["share_open_seen"] = float(seen_open) / open_area if open_area > 0 else 0.0
    params = config_to_dict(cfg)
    params["resolved"] = p
    params["clusters_used"] = int(cand.info.get("clusters_used", 0))
    rect_ids = {v.rect_id for v in views}
    plan = Plan(
        rectangles=[rc for rc in cand.rects if rc.id in rect_ids],
        views=[by_id[i] for i in photo_order],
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
        method={
            "name": cand.name,
            **cand.info,
            **count_rule(target_views, len(views), cand.why_not),
        },
    )
    if target_views is not None and not within(target_views, len(views)):
        log.warning("%s: %s", cand.name, plan.method["count_note"])
    return PlanResult(plan=plan, proxy=site.proxy, index=site.index, face_quality=fq)


CountFn = Callable[[float, float], int]


def match_overlaps(
    count: CountFn, target: int, front0: float, side0: float, overlap_max: float = 0.95
) -> tuple[float, float, int, bool]:
    """Front and side overlaps whose photo count meets ``target`` within the tolerance.

    A grid is scaled as a pilot scales it: both gaps between photos (``1 - overlap``) grow or
    shrink by one factor, so the config's ratio of photo spacing to line spacing stays
    (``front0`` / ``side0``). The factor is found by bisection, as the count falls with it.
    Each overlap stops at 0 or ``overlap_max``; past that only the other one moves. Where the
    count jumps over the tolerance between two factors (a line more or less), the front
    overlap alone is bisected, at side overlaps nearest the bracket's. The first pair within
    :data:`COUNT_TOLERANCE` is returned, else the closest count found.

    Returns
    -------
    front, side : the overlaps, in [0, overlap_max]
    n : the photo count they give
    ok : whether ``n`` is within the tolerance of ``target``
    """
    gap_f, gap_s = max(1.0 - front0, 1e-3), max(1.0 - side0, 1e-3)
    cache: dict[tuple[float, float], int] = {}
    best: list[tuple[float, float, int]] = []

    def tried(front: float, side: float) -> int:
        if (front, side) not in cache:
            cache[(front, side)] = count(front, side)
            n = cache[(front, side)]
            if not best or abs(n - target) < abs(best[0][2] - target):
                best[:] = [(front, side, n)]
        return cache[(front, side)]

    def scaled(k: float) -> tuple[float, float]:
        def one(gap: float) -> float:
            return float(np.clip(1.0 - gap * k, 0.0, overlap_max))

        return one(gap_f), one(gap_s)

    # from both overlaps at overlap_max (most photos) to both at 0 (fewest)
    k_lo = (1.0 - overlap_max) / max(gap_f, gap_s)
    k_hi = 1.0 / min(gap_f, gap_s)
    for k in (k_lo, k_hi):
        if within(target, tried(*scaled(k))):
            return (*best[0], True)
    if tried(*scaled(k_lo)) < target or tried(*scaled(k_hi)) > target:
        return (*best[0], False)
    for _ in range(40):
        mid = 0.5 * (k_lo + k_hi)
        n = tried(*scaled(mid))
        if within(target, n):
            return (*best[0], True)
        k_lo, k_hi = (mid, k_hi) if n > target else (k_lo, mid)
        if k_hi - k_lo < 1e-6 * k_hi:
            break
    # a line more or less jumps past the tolerance: the front overlap alone, at side
    # overlaps nearest the bracket's (steps of 0.01)
    side_k = scaled(k_lo)[1]
    sides = np.round(np.arange(0.0, overlap_max + 1e-9, 0.01), 2)
    for side in sides[np.argsort(np.abs(sides - side_k), kind="stable")].tolist():
        lo, hi = 0.0, overlap_max
        if tried(lo, side) > target or tried(hi, side) < target:
            continue
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            n = tried(mid, side)
            if within(target, n):
                return (*best[0], True)
            lo, hi = (mid, hi) if n < target else (lo, mid)
            if hi - lo < 1e-6:
                break
    return (*best[0], within(target, best[0][2]))


def _t3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
