"""safety.py: unsafe views are dropped with reasons; every re-routed tour is really safe."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import trimesh

from avr_mission.errors import ConfigError, PlanError
from avr_mission.mesh import prepare_proxy
from avr_mission.model import View, Waypoint
from avr_mission.plan import routing, safety
from avr_mission.raycast import SceneIndex

C = 2.0


@pytest.fixture(scope="module")
def index() -> SceneIndex:
    """A 10 m cube on x, y in [-5, 5], z in [0, 10], and a canopy (z 4..4.5) east of it."""
    house = trimesh.creation.box((10, 10, 10))
    house.apply_translation((0, 0, 5))
    canopy = trimesh.creation.box((10, 10, 0.5))
    canopy.apply_translation((15, 0, 4.25))
    posts = []
    for y in (-4, 4):
        p = trimesh.creation.box((0.3, 0.3, 4))
        p.apply_translation((19, y, 2))
        posts.append(p)
    return SceneIndex(prepare_proxy(trimesh.util.concatenate([house, canopy, *posts]), 1.0))


def _true_min_distance(index: SceneIndex, pts: np.ndarray) -> np.ndarray:
    _, dist, _ = trimesh.proximity.closest_point(index.mesh, pts)
    return dist


def _assert_really_safe(index: SceneIndex, wps: list[Waypoint], lim: safety.SafetyLimits) -> None:
    """Independent check: dense samples on every segment, exact trimesh distances."""
    p = np.array([w.position_enu_m for w in wps])
    t = np.linspace(0, 1, 200)
    for a, b in itertools.pairwise(p):
        pts = a + t[:, None] * (b - a)
        assert _true_min_distance(index, pts).min() >= C - 1e-6, (a, b)
    assert (p[:, 2] >= lim.min_alt_m).all() and (p[:, 2] <= lim.max_alt_m).all()


def test_check_views_drops_each_unsafe_view_with_its_reason(index: SceneIndex) -> None:
    lim = safety.SafetyLimits(
        C, 1.0, 40.0, geofence_en=np.array([[-40, -40], [40, -40], [40, 40], [-40, 40]])
    )
    views = [
        View(i, 0, p, (1.0, 0.0, 0.0))
        for i, p in enumerate(
            [
                (-8.0, 0, 5),
                (0, 0, 5),
                (-6.0, 0, 5),
                (-20, 0, 50),
                (15, 0, 3.2),
                (-8, 0, 0.5),
                (60, 0, 5),
                (15, 0, 1.8),
            ]
        )
    ]
    kept, dropped = routing.check_views(index, views, lim)
    assert [v.id for v in kept] == [0, 7]
    reasons = {d["id"]: d["reason"] for d in dropped}
    assert reasons[1].startswith("inside the proxy")
    assert reasons[2] == "clearance 1.00 m < 2.00 m"
    assert reasons[3] == "above max altitude z 40.0 m (z 50.0 m)"
    assert reasons[4] == "clearance 0.80 m < 2.00 m"
    assert reasons[5] == "below min altitude z 1.0 m (z 0.5 m)"
    assert reasons[6] == "outside geofence"
    assert dropped[0]["position_enu_m"] == [0.0, 0.0, 5.0]
    assert (_true_min_distance(index, np.array([v.position_enu_m for v in kept])) >= C).all()


STOPS = [
    Waypoint((-10, 0, 5)),
    Waypoint((0, -8, 5), 1),
    Waypoint((15, 0, 1.8), 2),
    Waypoint((15, 0, 8), 3),
    Waypoint((0, 8, 5), 4),
    Waypoint((-10, 0, 5)),
]


@pytest.mark.parametrize("max_alt", [40.0, 11.0])
def test_route_tour_keeps_order_and_makes_every_segment_safe(
    index: SceneIndex, max_alt: float
) -> None:
    lim = safety.SafetyLimits(C, 1.0, max_alt)
    assert safety.check_path(index, STOPS, lim), "the straight tour is unsafe"
    route = routing.route_tour(index, STOPS, lim)
    assert [w for w in route if w.view_id is not None] == [w for w in STOPS if w.view_id]
    assert route[0] == STOPS[0] and route[-1] == STOPS[-1]
    assert all(w.view_id is None for w in route if w not in STOPS)
    assert len(route) > len(STOPS)
    assert safety.check_path(index, route, lim) == []
    _assert_really_safe(index, route, lim)


def test_safe_legs_are_left_alone(index: SceneIndex) -> None:
    lim = safety.SafetyLimits(C, 1.0, 40.0)
    stops = [Waypoint((-10, -10, 5)), Waypoint((-10, 10, 5), 7), Waypoint((-10, -10, 5))]
    assert routing.route_tour(index, stops, lim) == stops


def test_geofence_and_ceiling_leave_no_route(index: SceneIndex) -> None:
    fence = np.array([[-12, -6.5], [12, -6.5], [12, 6.5], [-12, 6.5]])
    lim = safety.SafetyLimits(C, 1.0, 11.0, geofence_en=fence)
    stops = [Waypoint((-8, 0, 5), 1), Waypoint((8, 0, 8), 2)]
    with pytest.raises(PlanError) as info:
        routing.route_tour(index, stops, lim)
    msg = str(info.value)
    assert "stop 0 (view 1)" in msg and "stop 1 (view 2)" in msg and "\n" not in msg


def test_route_tour_rejects_an_unsafe_stop(index: SceneIndex) -> None:
    lim = safety.SafetyLimits(C, 1.0, 40.0)
    with pytest.raises(PlanError, match=r"tour stop 1 \(view 9\).*clearance"):
        routing.route_tour(index, [Waypoint((-10, 0, 5)), Waypoint((-6, 0, 5), 9)], lim)


def test_check_path_names_waypoint_and_rule(index: SceneIndex) -> None:
    fence = np.array([[-30, -30], [30, -30], [30, 30], [-30, 30]])
    lim = safety.SafetyLimits(C, 1.0, 40.0, geofence_en=fence)
    wps = [
        Waypoint((-10, 0, 5)),
        Waypoint((10, 0, 12)),
        Waypoint((10, 0, 45)),
        Waypoint((40, 0, 12)),
        Waypoint((-10, 20, 12)),
    ]
    issues = safety.check_path(index, wps, lim)
    assert (0, "segment 0->1: comes closer than 2.00 m to the proxy") in issues
    assert (2, "waypoint 2: above max altitude z 40.0 m (z 45.0 m)") in issues
    assert (1, "segment 1->2: leaves the altitude band") in issues
    assert (3, "waypoint 3: outside geofence") in issues
    assert (3, "segment 3->4: leaves the geofence") in issues
    assert [i for i, _ in issues] == sorted(i for i, _ in issues)


def test_non_convex_geofence_segment_check(index: SceneIndex) -> None:
    u_shape = np.array(
        [[-40, -40], [40, -40], [40, 40], [30, 40], [30, -30], [-30, -30], [-30, 40], [-40, 40]]
    )
    lim = safety.SafetyLimits(C, 1.0, 40.0, geofence_en=u_shape)
    wps = [Waypoint((-35, 35, 20)), Waypoint((35, 35, 20))]
    assert safety.check_path(index, wps, lim) == [(0, "segment 0->1: leaves the geofence")]
    route = routing.route_tour(index, wps, lim)
    assert safety.check_path(index, route, lim) == []


def test_limits_validation() -> None:
    with pytest.raises(ConfigError, match="clearance_m"):
        safety.SafetyLimits(0.0, 1.0, 10.0)
    with pytest.raises(ConfigError, match="min_altitude_m"):
        safety.SafetyLimits(1.0, 10.0, 10.0)
    with pytest.raises(ConfigError, match="geofence"):
        safety.SafetyLimits(1.0, 1.0, 10.0, geofence_en=np.array([[0, 0], [1, 1], [0, 1], [1, 0]]))


def test_view_enclosed_by_the_proxy_is_unreachable() -> None:
    room = trimesh.creation.box((12.0, 12.0, 12.0))
    room.apply_translation((0, 0, 8))
    room.invert()  # a closed room seen from inside: every wall faces the view
    index = SceneIndex(prepare_proxy(room, 1.5))
    lim = safety.SafetyLimits(C, 1.0, 40.0)
    views = [
        View(0, 0, (0.0, 0.0, 8.0), (1.0, 0.0, 0.0)),
        View(1, 0, (0.0, 0.0, 20.0), (0.0, 0.0, -1.0)),
    ]
    kept, dropped = routing.check_views(index, views, lim)
    assert [v.id for v in kept] == [1]
    assert dropped[0]["reason"].startswith("unreachable: enclosed by the proxy")
