"""Planned photos from mission items, and sub-missions along the planned route."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from avr_mission.errors import MissionFormatError, MissionValidationError
from avr_mission.flight.items import (
    IMAGE_START_CAPTURE,
    NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF,
    NAV_WAYPOINT,
    check_items,
    planned_photos,
    read_mission,
    route_with_photos,
    write_mission,
)
from avr_mission.flight.synthetic import write_grid_mission


@pytest.fixture
def mission(tmp_path: Path):
    path = write_grid_mission(tmp_path / "m.plan", n_views=7, transits=True)
    return read_mission(path)


def test_planned_photos_follow_the_layout(mission) -> None:
    photos = planned_photos(mission.items, mission.view_ids)
    assert [p.view_id for p in photos] == list(range(100, 107))
    for p in photos:
        wp, cap = mission.items[p.waypoint_index], mission.items[p.item_index]
        assert wp.command == NAV_WAYPOINT and cap.command == IMAGE_START_CAPTURE
        assert p.item_index == p.waypoint_index + 1
        assert p.gimbal_index == p.waypoint_index - 1
        assert (p.latitude_deg, p.longitude_deg, p.alt_m) == wp.params[4:7]
        assert p.alt_reference == "relative"
        assert p.gimbal_pitch_deg == mission.items[p.gimbal_index].params[0]
        assert p.camera_yaw_deg == pytest.approx(p.vehicle_yaw_deg)
    check_items(mission.items, "m.plan")


def test_forward_remainder_passes_taken_views(mission) -> None:
    photos = planned_photos(mission.items, mission.view_ids)
    items, sub = route_with_photos(mission.items, photos, {2, 4})
    assert [p.view_id for p in sub] == [102, 104]
    assert [p.source_index for p in sub] == [2, 4]
    assert items[0].command == NAV_TAKEOFF and items[-1].command == NAV_RETURN_TO_LAUNCH
    assert [it.seq for it in items] == list(range(len(items)))
    # the route keeps every planned waypoint up to the last wanted view, in order
    orig_wps = [it.params[4:7] for it in mission.items if it.command == NAV_WAYPOINT]
    new_wps = [it.params[4:7] for it in items if it.command == NAV_WAYPOINT]
    assert new_wps == orig_wps[: len(new_wps)]
    assert new_wps[-1] == (photos[4].latitude_deg, photos[4].longitude_deg, photos[4].alt_m)
    # taken views are flown through: no hold, heading free
    passed = [
        it
        for it in items
        if it.command == NAV_WAYPOINT
        and it.params[4:7] == mission.items[photos[0].waypoint_index].params[4:7]
    ]
    assert passed[0].params[0] == 0.0 and math.isnan(passed[0].params[3])
    check_items(tuple(items), "sub")


def test_reverse_retake_flies_back_from_the_end(mission) -> None:
    photos = planned_photos(mission.items, mission.view_ids)
    items, sub = route_with_photos(mission.items, photos, {1, 6}, in_air=True, reverse=True)
    assert [p.view_id for p in sub] == [106, 101]
    assert not any(it.command == NAV_TAKEOFF for it in items)
    wps = [it.params[4:7] for it in items if it.command == NAV_WAYPOINT]
    orig = [it.params[4:7] for it in mission.items if it.command == NAV_WAYPOINT]
    start = orig.index(mission.items[photos[1].waypoint_index].params[4:7])
    assert wps == list(reversed(orig[start:]))
    for p in sub:  # each retaken photo keeps its gimbal aim and heading
        src = photos[p.source_index]
        assert (p.gimbal_pitch_deg, p.vehicle_yaw_deg) == (
            src.gimbal_pitch_deg,
            src.vehicle_yaw_deg,
        )
        assert items[p.gimbal_index].command == 1000


def test_written_sub_mission_reads_back(mission, tmp_path: Path) -> None:
    photos = planned_photos(mission.items, mission.view_ids)
    items, sub = route_with_photos(mission.items, photos, {3, 5, 6})
    out = write_mission(tmp_path / "rest.plan", mission, items, sub, kind="remainder")
    again = read_mission(out)
    assert again.view_ids == (103, 105, 106)
    back = planned_photos(again.items, again.view_ids)
    assert [(p.latitude_deg, p.longitude_deg, p.alt_m) for p in back] == [
        (p.latitude_deg, p.longitude_deg, p.alt_m) for p in sub
    ]
    assert json.loads(out.read_text())["avrMission"]["derivedFrom"]["sourcePhotoIndex"] == [3, 5, 6]


def test_bad_files_are_named(tmp_path: Path) -> None:
    with pytest.raises(MissionFormatError, match="not found"):
        read_mission(tmp_path / "nope.plan")
    bad = tmp_path / "bad.plan"
    bad.write_text("{")
    with pytest.raises(MissionFormatError, match="not a JSON"):
        read_mission(bad)
    p = write_grid_mission(tmp_path / "m.plan", n_views=2)
    raw = json.loads(p.read_text())
    raw["mission"]["items"][4]["type"] = "ComplexItem"
    p.write_text(json.dumps(raw))
    with pytest.raises(MissionFormatError, match=r"items\[4\].*ComplexItem"):
        read_mission(p)


def test_capture_without_waypoint_and_no_return_fail_validation(tmp_path: Path) -> None:
    p = write_grid_mission(tmp_path / "m.plan", n_views=2)
    m = read_mission(p)
    with pytest.raises(MissionValidationError, match="photoViewIds lists 3"):
        planned_photos(m.items, (1, 2, 3))
    no_rtl = tuple(it for it in m.items if it.command != NAV_RETURN_TO_LAUNCH)
    with pytest.raises(MissionValidationError, match="never returns"):
        check_items(no_rtl, "m.plan")
    caps = tuple(it for it in m.items if it.command not in (NAV_WAYPOINT, NAV_TAKEOFF))
    with pytest.raises(MissionValidationError, match="before any waypoint"):
        planned_photos(caps)
