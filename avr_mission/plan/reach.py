"""What the plan reaches of what can be reached, and what closure would cost.

Shares are of the open area (faces some ray can leave, :func:`repair.open_faces`):
``share_open_reachable`` is what some safe candidate of the search (or a planned view) sees,
an estimate of the upper bound under this config's clearance, altitude band and geofence;
``share_open_done`` is what the plan covers with |kappa| >= t and Q >= Q*. The rest of the
open area is listed by main reason. When the budget B binds, the views (and flights, at the
config's flight-time budget) that closure needs at this d are estimated from the search.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from avr_mission import quality
from avr_mission.config import Config
from avr_mission.model import View, Waypoint
from avr_mission.plan.repair import RepairResult
from avr_mission.raycast import SceneIndex


def reach_report(
    index: SceneIndex,
    fq: quality.FaceQuality,
    open_mask: np.ndarray,
    search: RepairResult,
    views: list[View],
    waypoints: list[Waypoint],
    home_enu_m: tuple[float, float, float],
    cfg: Config,
    q_star: float,
) -> dict[str, Any]:
    """The ``quality.reach`` entry of plan.json.

    Returns
    -------
    dict
        "share_open_reachable", "share_open_done", "done_of_reachable" (in [0, 1]);
        "unreachable" {reason: share of the open area}; "budget_binds" (bool),
        "views_for_closure" (int or None when more than the search counted),
        "flights_for_closure", "share_open_done_at_closure" (estimates), and the search's
        own counts under "search".
    """
    t = cfg.planning.min_views_per_face
    areas = index.face_areas
    open_area = float(areas[open_mask].sum())
    done = open_mask & (np.asarray(fq.kappa) >= t) & (np.asarray(fq.quality) >= q_star)
    reach = search.reachable | done
    share_reach = float(areas[reach].sum()) / open_area if open_area > 0 else 0.0
    share_done = float(areas[done].sum()) / open_area if open_area > 0 else 0.0
    n_views = len(views)
    budget = cfg.planning.view_budget
    closure = search.closure_new_views
    binds = closure is None or n_views - len(search.views) + closure > budget
    views_needed = None if closure is None else n_views - len(search.views) + closure
    pre_done = float(areas[open_mask].sum()) - float(areas[open_mask & search.deficient_mask].sum())
    at_closure = (pre_done + search.done_m2_at_closure) / open_area if open_area > 0 else 0.0
    per_view_s = _seconds_per_view(views, waypoints, n_views, home_enu_m, cfg)
    from avr_mission.export.split import usable_budget_s

    flights = (
        None
        if views_needed is None
        else max(1, math.ceil(views_needed * per_view_s / usable_budget_s(cfg)))
    )
    return {
        "share_open_reachable": share_reach,
        "share_open_done": share_done,
        "done_of_reachable": share_done / share_reach if share_reach > 0 else 0.0,
        "unreachable": {
            k: v / open_area for k, v in search.unreachable_m2.items() if open_area > 0
        },
        "budget_binds": bool(binds),
        "views_for_closure": views_needed,
        "flights_for_closure": flights,
        "seconds_per_view": per_view_s,
        "share_open_done_at_closure": min(max(at_closure, share_done), 1.0),
        "search": search.report(),
    }


def _seconds_per_view(
    views: list[View],
    waypoints: list[Waypoint],
    n_views: int,
    home_enu_m: tuple[float, float, float],
    cfg: Config,
) -> float:
    """Flight time of the plan's path per view (legs, holds and capture delays included)."""
    from avr_mission.export.timing import flight_time_s

    if n_views == 0 or not waypoints:
        return 0.0
    path = np.array([w.position_enu_m for w in waypoints], dtype=np.float64)
    holds = np.array(
        [
            cfg.mission.hold_s + cfg.mission.capture_delay_s if w.view_id is not None else 0.0
            for w in waypoints
        ]
    )
    holds[-1] += cfg.mission.rtl_delay_s
    yaw = {v.id: v.yaw_deg for v in views}
    yaws = np.array(
        [math.nan if w.view_id is None else yaw.get(w.view_id, math.nan) for w in waypoints]
    )
    return flight_time_s(path, holds, cfg, home_enu_m, yaws) / n_views


def summary_rows(q: dict[str, Any]) -> list[tuple[str, str]]:
    """Rows of the ``plan`` summary about reach and budget (empty for an old plan.json)."""
    r = q.get("reach")
    if not r:
        return []
    rows = [
        (
            "reachable",
            f"{100 * r['share_open_reachable']:.1f} % of the open area can be seen by a safe "
            f"view; the plan covers {100 * r['share_open_done']:.1f} % with |kappa| >= t and "
            f"Q >= Q* ({100 * r['done_of_reachable']:.1f} % of the reachable)",
        )
    ]
    if r["unreachable"]:
        rows.append(
            (
                "not reachable",
                "\n".join(
                    f"{100 * v:.1f} %: {k}" for k, v in r["unreachable"].items() if v >= 0.0005
                ),
            )
        )
    if r["budget_binds"]:
        need = r["views_for_closure"]
        text = (
            f"B binds: closure needs about {need} views in {r['flights_for_closure']} "
            f"flight(s) (about {r['seconds_per_view']:.0f} s per view), covering about "
            f"{100 * r['share_open_done_at_closure']:.1f} % of the open area; "
            f"B buys {100 * r['share_open_done']:.1f} %"
            if need is not None
            else "B binds: closure needs more views than the search counted; "
            f"B buys {100 * r['share_open_done']:.1f} % of the open area"
        )
        rows.append(("budget", text))
    return rows
