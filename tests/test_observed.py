"""The grid of what a reconstruction reconstructed (observed.py) and what plan makes of it:
views and legs under the photos, over ground with no reconstructed surface, are unsafe."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from avr_mission import observed
from avr_mission.config import config_from_dict
from avr_mission.errors import ReconstructionError
from avr_mission.geo import LocalFrame, Origin
from avr_mission.mesh import prepare_proxy
from avr_mission.model import View, Waypoint
from avr_mission.plan import routing, safety
from avr_mission.raycast import SceneIndex


def _space() -> observed.ObservedSpace:
    """A 40 x 40 x 20 m box of 1 m voxels from (-20, -20, -1): the ground (z -1..0) occupied,
    the air above it free, except over x 5..12, y -10..10 (no surface reconstructed, nothing
    seen free) and over x < -10, where the ground is there but the air up to z 11 was not
    seen."""
    states = np.full((40, 40, 20), observed.FREE, np.uint8)
    states[:, :, 0] = observed.OCCUPIED
    states[25:32, 10:30, :] = observed.UNKNOWN
    states[:10, :, 1:12] = observed.UNKNOWN
    return observed.ObservedSpace(states, np.array([-20.0, -20.0, -1.0]), 1.0)


def test_unseen_is_under_the_photos_over_ground_with_no_surface() -> None:
    space = _space()
    assert space.top_z == 19.0
    pts = np.array(
        [
            [0.0, 0.0, 8.0],  # seen free
            [10.0, 0.0, 8.0],  # no surface below, not seen free
            [10.0, 0.0, 25.0],  # above the photos
            [30.0, 0.0, 8.0],  # beside the box
            [-15.0, 0.0, 5.0],  # not seen free, but over a reconstructed surface
        ]
    )
    assert space.state_at(pts).tolist() == [
        observed.FREE,
        observed.UNKNOWN,
        -1,
        -1,
        observed.UNKNOWN,
    ]
    assert space.unseen(pts).tolist() == [False, True, False, False, False]


def test_the_grid_is_written_whole_and_read_back(tmp_path: Path) -> None:
    space = _space()
    (tmp_path / "proxy.ply").write_bytes(b"ply")
    space.save(tmp_path / observed.FILE)
    back = observed.beside(tmp_path / "proxy.ply")
    assert back is not None and np.array_equal(back.states, space.states)
    assert np.allclose(back.origin_enu_m, space.origin_enu_m) and back.voxel_m == 1.0
    assert not list(tmp_path.glob("*.tmp*"))
    assert observed.beside(tmp_path / "elsewhere" / "proxy.ply") is None
    (tmp_path / observed.FILE).write_bytes(b"not a grid")
    with pytest.raises(ReconstructionError, match=f"{observed.FILE}: not an observed-space grid"):
        observed.beside(tmp_path / "proxy.ply")


def test_plan_on_a_reconstruction_keeps_views_and_legs_where_the_photos_saw() -> None:
    ground = trimesh.creation.box((40.0, 40.0, 1.0))
    ground.apply_translation((0.0, 0.0, -0.5))
    index = SceneIndex(prepare_proxy(ground, 2.0))
    lim = safety.SafetyLimits(2.0, 1.0, 60.0, observed=_space())
    free = safety.SafetyLimits(2.0, 1.0, 60.0)
    views = [
        View(id=0, rect_id=0, position_enu_m=(0.0, 0.0, 8.0), look_enu=(0.0, 0.0, -1.0)),
        View(id=1, rect_id=0, position_enu_m=(10.0, 0.0, 8.0), look_enu=(0.0, 0.0, -1.0)),
        View(id=2, rect_id=0, position_enu_m=(-5.0, 5.0, 8.0), look_enu=(0.0, 0.0, -1.0)),
    ]
    kept, dropped = routing.check_views(index, views, lim)
    assert [v.id for v in kept] == [0, 2]
    assert [d["id"] for d in dropped] == [1] and safety.UNSEEN in dropped[0]["reason"]
    assert len(routing.check_views(index, views, free)[0]) == 3  # the proxy alone: all safe
    # a leg across the unseen ground is not safe; above the photos it is
    a, b = np.array([[0.0, 0.0, 8.0]]), np.array([[3.0, 15.0, 8.0]])
    across = np.array([[0.0, 0.0, 8.0], [8.0, 0.0, 8.0]])
    assert safety.segments_ok(index, a, b, lim).all()
    assert not safety.segments_ok(index, across[:1], np.array([[12.0, 0.0, 8.0]]), lim).any()
    assert safety.segments_ok(
        index, np.array([[0.0, 0.0, 21.0]]), np.array([[12.0, 0.0, 21.0]]), lim
    ).all()
    path = [Waypoint(position_enu_m=(0.0, 0.0, 8.0)), Waypoint(position_enu_m=(10.0, 0.0, 8.0))]
    broken = safety.check_path(index, path, lim)
    assert sorted({i for i, r in broken if safety.UNSEEN in r}) == [0, 1]  # the leg, the stop
    # two views either side of the unseen ground: the tour goes round it or above the photos
    stops = [Waypoint(position_enu_m=(0.0, 0.0, 8.0)), Waypoint(position_enu_m=(16.0, 0.0, 8.0))]
    route = routing.route_tour(index, stops, lim)
    assert len(route) > 2 and safety.check_path(index, route, lim) == []


def test_home_takes_off_over_ground_no_photo_looked_at() -> None:
    cfg = config_from_dict({"site": {"home_enu_m": [10.0, 0.0, 0.0]}}, source="<test>")
    ground = trimesh.creation.box((40.0, 40.0, 1.0))
    ground.apply_translation((0.0, 0.0, -0.5))
    index = SceneIndex(prepare_proxy(ground, 2.0))
    lim = safety.safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)), _space())
    home = np.array([10.0, 0.0, 0.0])
    safety.check_takeoff_column(index, home, home + np.array([0.0, 0.0, 10.0]), lim, cfg)
    # the rest of the unreconstructed ground is still out of bounds
    assert lim.observed is not None
    assert lim.observed.unseen(np.array([[10.0, 0.0, 8.0], [10.0, 6.0, 8.0]])).tolist() == [
        False,
        True,
    ]
