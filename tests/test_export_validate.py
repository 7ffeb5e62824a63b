"""Every validation rule triggered by a crafted bad plan or .plan file; nothing is written."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from avr_mission.errors import MissionValidationError
from avr_mission.export import write_missions
from avr_mission.export.items import MAV_CMD_IMAGE_START_CAPTURE, MAV_CMD_NAV_WAYPOINT
from avr_mission.export.validate import MissionChecksFailed, validate_plan_file
from avr_mission.model import Waypoint
from tests.test_export_fixtures import make_config, ring_plan


def _fails(plan, cfg, out: Path, path_check=None) -> MissionChecksFailed:
    with pytest.raises(MissionChecksFailed) as info:
        write_missions(plan, cfg, out, path_check=path_check)
    assert not out.exists() or not [p for p in out.iterdir()], "nothing may be written"
    return info.value


def _move_view(plan, view_id: int, z: float) -> None:
    for i, w in enumerate(plan.waypoints):
        if w.view_id == view_id:
            p = w.position_enu_m
            plan.waypoints[i] = Waypoint((p[0], p[1], z), view_id)


def test_altitude_above_max_names_item_waypoint_and_rule(tmp_path: Path) -> None:
    cfg = make_config()
    plan = ring_plan(cfg, n_views=8)
    _move_view(plan, 3, 130.0)
    err = _fails(plan, cfg, tmp_path / "out")
    arrive, settle = err.violations
    assert arrive.rule == settle.rule == "altitude"
    # view 3 is the 4th photo: take-off, speed, gimbal, then 5 items per view (pitch/yaw,
    # arrive and settle waypoints, photo, capture delay) -> its waypoints are items
    # 3 + 3 * 5 + 1 = 19 and 20, path rows 7 and 8 (take-off, then two per view)
    assert (arrive.item_index, arrive.waypoint_index) == (19, 7)
    assert (settle.item_index, settle.waypoint_index) == (20, 8)
    assert re.search(
        r"mission\.plan item 19 \(waypoint 7\): altitude 130\.0 m above "
        r"max_altitude_m 120\.0",
        str(err),
    )


def test_altitude_below_min(tmp_path: Path) -> None:
    cfg = make_config(planning={"min_altitude_m": 5.0})
    plan = ring_plan(cfg, n_views=8)
    plan.waypoints.insert(2, Waypoint((30.0, 10.0, 2.0)))
    err = _fails(plan, cfg, tmp_path / "out")
    assert [v.rule for v in err.violations] == ["altitude"]
    assert "below min_altitude_m 5.0" in str(err) and "(waypoint 3)" in str(err)


def test_waypoint_outside_geofence(tmp_path: Path) -> None:
    cfg = make_config(site={"geofence_enu_m": [[-30, -30], [100, -30], [100, 100], [-30, 100]]})
    plan = ring_plan(cfg, n_views=8)
    plan.waypoints.insert(3, Waypoint((140.0, 30.0, 12.0)))
    err = _fails(plan, cfg, tmp_path / "out")
    rules = {(v.rule, v.waypoint_index) for v in err.violations}
    assert ("geofence", 5) in rules  # take-off, two waypoints per view, then the transit
    assert "outside the geofence (40.0 m beyond its edge)" in str(err)


def test_leg_leaving_a_concave_geofence(tmp_path: Path) -> None:
    from avr_mission.model import View

    # a U-shaped fence: both ends of a leg inside, the leg crosses the notch
    fence = [
        [-30, -30],
        [110, -30],
        [110, 110],
        [70, 110],
        [70, 40],
        [45, 40],
        [45, 110],
        [-30, 110],
    ]
    cfg = make_config(site={"geofence_enu_m": fence})
    plan = ring_plan(cfg, n_views=0)
    view = View(0, 0, (100.0, 20.0, 12.0), (0.0, 1.0, 0.0))
    home = plan.waypoints[0]
    plan.views = [view]
    plan.waypoints = [
        home,
        Waypoint((30.0, 80.0, 12.0)),
        Waypoint((90.0, 80.0, 12.0)),
        Waypoint(view.position_enu_m, 0),
        home,
    ]
    err = _fails(plan, cfg, tmp_path / "out")
    assert [v.rule for v in err.violations] == ["geofence"]
    assert "item 4 (waypoint 2): the leg from waypoint 1 to 2 leaves the geofence" in str(err)


def test_clearance_from_path_check(tmp_path: Path) -> None:
    cfg = make_config()
    plan = ring_plan(cfg, n_views=8)
    box_lo, box_hi = np.array([55.0, 20.0, 0.0]), np.array([70.0, 45.0, 20.0])

    def path_check(enu: np.ndarray) -> list[tuple[int, str]]:
        inside = np.all((enu >= box_lo) & (enu <= box_hi), axis=1)
        return [
            (int(i), "1.2 m from the proxy, below clearance_m 2.0") for i in np.flatnonzero(inside)
        ]

    err = _fails(plan, cfg, tmp_path / "out", path_check=path_check)
    assert {v.rule for v in err.violations} == {"clearance"}
    v = err.violations[0]
    assert v.waypoint_index == 1 and v.item_index == 4  # view 0 at (65, 30)
    assert "mission.plan item 4 (waypoint 1): 1.2 m from the proxy" in str(err)


def test_item_count_above_max_items(tmp_path: Path) -> None:
    cfg = make_config(mission={"max_items": 30})
    err = _fails(ring_plan(cfg, n_views=12), cfg, tmp_path / "out")
    assert [v.rule for v in err.violations] == ["item_count"]
    assert "exceed mission.max_items 30" in str(err)


def test_flight_time_over_budget_in_a_plan_file(tmp_path: Path) -> None:
    cfg = make_config()
    paths = write_missions(ring_plan(cfg, n_views=12), cfg, tmp_path)
    small = make_config(mission={"flight_time_budget_s": 100.0})
    with pytest.raises(MissionChecksFailed) as info:
        validate_plan_file(paths[0], small)
    assert [v.rule for v in info.value.violations] == ["flight_time"]
    assert "exceeds 80 s" in str(info.value)
    assert validate_plan_file(paths[0], cfg).photos


def test_a_single_view_beyond_the_budget_cannot_be_split(tmp_path: Path) -> None:
    cfg = make_config(mission={"flight_time_budget_s": 200.0})
    plan = ring_plan(cfg, n_views=4, center_en=(700.0, 0.0))
    with pytest.raises(MissionValidationError, match=r"alone needs \d+ s .* usable 160 s"):
        write_missions(plan, cfg, tmp_path / "out")
    assert not (tmp_path / "out").exists()


def _edit_plan(path: Path, edit) -> Path:
    doc = json.loads(path.read_text())
    edit(doc["mission"]["items"], doc)
    out = path.with_name("edited.plan")
    out.write_text(json.dumps(doc))
    return out


@pytest.mark.parametrize(
    ("lat", "lon", "expect"),
    [
        (95.0, 8.5, "is not a valid latitude, longitude"),
        (0.0, 0.0, "position is 0/0"),
        (None, 8.5, "is not a finite number"),
    ],
)
def test_invalid_coordinates(tmp_path: Path, lat, lon, expect: str) -> None:
    cfg = make_config()
    paths = write_missions(ring_plan(cfg, n_views=6), cfg, tmp_path)

    def edit(items, _doc):
        wp = [it for it in items if it["command"] == MAV_CMD_NAV_WAYPOINT][2]
        wp["params"][4], wp["params"][5] = lat, lon

    with pytest.raises(MissionChecksFailed) as info:
        validate_plan_file(_edit_plan(paths[0], edit), cfg)
    assert {v.rule for v in info.value.violations} == {"coordinates"}
    assert expect in str(info.value) and "(waypoint 3)" in str(info.value)


def test_layout_photo_before_rtl_and_gimbal_without_control(tmp_path: Path) -> None:
    cfg = make_config()
    paths = write_missions(ring_plan(cfg, n_views=6), cfg, tmp_path)

    def edit(items, _doc):
        del items[-5:-1]  # no capture delay, way home, delay or release: photo right before RTL
        del items[2]  # no gimbal control taken

    with pytest.raises(MissionChecksFailed) as info:
        validate_plan_file(_edit_plan(paths[0], edit), cfg)
    msgs = [v.message for v in info.value.violations]
    assert all(v.rule == "layout" for v in info.value.violations)
    assert any("photo directly before return to launch" in m for m in msgs)
    assert sum("before the mission takes gimbal control" in m for m in msgs) == 7


def test_photo_view_ids_must_match_photos(tmp_path: Path) -> None:
    from avr_mission.errors import MissionFormatError

    cfg = make_config()
    paths = write_missions(ring_plan(cfg, n_views=6), cfg, tmp_path)

    def edit(items, doc):
        i = next(k for k, it in enumerate(items) if it["command"] == MAV_CMD_IMAGE_START_CAPTURE)
        del items[i]

    with pytest.raises(MissionFormatError, match="lists 7 views but the mission takes 6"):
        validate_plan_file(_edit_plan(paths[0], edit), cfg)


def test_home_must_be_the_configs_home(tmp_path: Path) -> None:
    cfg = make_config()
    paths = write_missions(ring_plan(cfg, n_views=6), cfg, tmp_path)
    moved = make_config(site={"home_enu_m": [10.0, 0.0, 0.0]})
    with pytest.raises(MissionChecksFailed) as info:
        validate_plan_file(paths[0], moved)
    assert [v.rule for v in info.value.violations] == ["home"]
    assert "10.0 m from the config's home" in str(info.value)


def test_plan_made_with_another_site_is_refused(tmp_path: Path) -> None:
    cfg = make_config()
    plan = ring_plan(cfg, n_views=4)
    other = make_config(site={"origin_latitude_deg": 47.5})
    with pytest.raises(MissionValidationError, match="differs from the config's site origin"):
        write_missions(plan, other, tmp_path / "out")


def test_valid_file_passes_and_reports_estimate(tmp_path: Path) -> None:
    cfg = make_config(site={"geofence_enu_m": [[-40, -40], [120, -40], [120, 120], [-40, 120]]})
    paths = write_missions(ring_plan(cfg, n_views=10), cfg, tmp_path)
    q = validate_plan_file(paths[0], cfg, path_check=lambda enu: [])
    assert len(q.photos) == 11
    assert math.isfinite(q.meta["estimatedFlightTime_s"])
