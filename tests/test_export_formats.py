"""Mission files: item layout, round trips of .plan / .waypoints / KML, and the readers that
pilots' tools use (MAVSDK's QGC importer over real UDP, pymavlink's mavwp, fastkml)."""

from __future__ import annotations

import asyncio
import json
import math
import os
import threading
from pathlib import Path

import numpy as np
import pytest

from avr_mission.export import mission_file_band, plan_sha256, prepare_missions, write_missions
from avr_mission.export.items import (
    FRAME_GLOBAL,
    FRAME_GLOBAL_RELATIVE_ALT,
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
    MAV_CMD_IMAGE_START_CAPTURE,
    MAV_CMD_NAV_DELAY,
    MAV_CMD_NAV_RETURN_TO_LAUNCH,
    MAV_CMD_NAV_TAKEOFF,
    MAV_CMD_NAV_WAYPOINT,
)
from avr_mission.export.kml import read_kml
from avr_mission.export.qgc import read_plan
from avr_mission.export.wpl import read_wpl
from avr_mission.geo import LocalFrame, Origin
from avr_mission.model import Plan, View
from tests.test_export_fixtures import make_config, ring_plan

os.environ.setdefault("MAVLINK20", "1")

SITES = {
    "relative": {
        "altitude_reference": "relative",
        "home_enu_m": [5.0, -3.0, 1.5],
        "geoid_separation_m": 47.3,
    },
    "amsl": {
        "altitude_reference": "amsl",
        "home_enu_m": [-4.0, 2.0, 0.5],
        "geoid_separation_m": 47.3,
        "origin_height_datum": "ellipsoid",
    },
}


@pytest.fixture(params=sorted(SITES))
def written(request: pytest.FixtureRequest, tmp_path: Path):
    cfg = make_config(site=SITES[request.param])
    plan = ring_plan(cfg, n_views=16)
    paths = write_missions(plan, cfg, tmp_path)
    return cfg, plan, paths


def test_write_missions_writes_the_four_formats(written) -> None:
    _, _, paths = written
    names = [p.name for p in paths]
    assert names == ["mission.plan", "mission.waypoints", "mission.kml", "mission.kmz"]
    assert all(p.stat().st_size > 0 for p in paths)
    assert not [p for p in paths[0].parent.iterdir() if p.name.startswith(".")]


def test_item_layout_follows_architecture(written) -> None:
    cfg, plan, paths = written
    doc = json.loads(paths[0].read_text())
    assert doc["fileType"] == "Plan" and doc["version"] == 1
    m = doc["mission"]
    assert (m["version"], m["firmwareType"], m["vehicleType"]) == (2, 12, 2)
    assert all(it["type"] == "SimpleItem" for it in m["items"])
    q = read_plan(paths[0])
    cmds = [it.command for it in q.items]
    nav = FRAME_GLOBAL_RELATIVE_ALT if cfg.site.altitude_reference == "relative" else FRAME_GLOBAL
    assert cmds[:3] == [
        MAV_CMD_NAV_TAKEOFF,
        MAV_CMD_DO_CHANGE_SPEED,
        MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
    ]
    assert q.items[0].frame == nav and q.items[0].params[6] == pytest.approx(
        cfg.mission.takeoff_altitude_m
        if nav == FRAME_GLOBAL_RELATIVE_ALT
        else q.home_lat_lon_amsl[2] + cfg.mission.takeoff_altitude_m,
        abs=1e-6,
    )
    assert q.items[2].params[:2] == (-2.0, -2.0)
    assert cmds[-3:] == [
        MAV_CMD_NAV_DELAY,
        MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE,
        MAV_CMD_NAV_RETURN_TO_LAUNCH,
    ]
    assert q.items[-3].params[0] == cfg.mission.rtl_delay_s
    assert q.items[-2].params[:2] == (-3.0, -3.0)
    captures = [i for i, c in enumerate(cmds) if c == MAV_CMD_IMAGE_START_CAPTURE]
    assert len(captures) == len(plan.views)
    for i in captures:
        # gimbal, arrive waypoint (no hold), settle waypoint (same place and heading, hold)
        assert cmds[i - 3 : i] == [
            MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW,
            MAV_CMD_NAV_WAYPOINT,
            MAV_CMD_NAV_WAYPOINT,
        ]
        wp, arrive, gimbal, cap = q.items[i - 1], q.items[i - 2], q.items[i - 3], q.items[i]
        assert arrive.params[0] == 0.0 and arrive.params[1:] == wp.params[1:]
        assert wp.frame == nav and wp.params[0] >= cfg.mission.hold_s
        assert wp.params[1] == cfg.mission.acceptance_radius_m and math.isfinite(wp.params[3])
        assert gimbal.params[1] == 0.0 and gimbal.params[4] == 12.0
        assert cap.params[:4] == (0.0, 0.0, 1.0, 0.0)
    transits = [
        it for it in q.items if it.command == MAV_CMD_NAV_WAYPOINT and math.isnan(it.params[3])
    ]
    assert len(transits) == sum(w.view_id is None for w in plan.waypoints[1:-1]) + 1
    meta = doc["avrMission"]
    assert meta["photoViewIds"] == plan.photo_order
    assert (meta["missionIndex"], meta["missionCount"]) == (1, 1)
    assert meta["planSha256"] == plan_sha256(plan)
    assert 0 < meta["estimatedFlightTime_s"] < cfg.mission.flight_time_budget_s


def test_plan_round_trip_photo_poses_within_1cm_and_0_1deg(written) -> None:
    cfg, plan, paths = written
    missions, frame = prepare_missions(plan, cfg)
    planned = missions[0].photos
    q = read_plan(paths[0])
    assert len(q.photos) == len(planned) == len(plan.views)
    views = plan.view_by_id()
    home = frame.latlon_amsl_to_enu([q.home_lat_lon_amsl])[0]
    np.testing.assert_allclose(home, plan.home_enu_m, atol=1e-3)
    home_h = q.home_lat_lon_amsl[2] + frame.origin.geoid_separation_m
    for got, want in zip(q.photos, planned, strict=True):
        assert got.view_id == want.view_id and got.item_index == want.item_index
        assert got.alt_reference == cfg.site.altitude_reference
        assert got.yaw_deg == pytest.approx(want.yaw_deg, abs=0.1)
        assert got.gimbal_pitch_deg == pytest.approx(want.gimbal_pitch_deg, abs=0.1)
        assert got.gimbal_yaw_deg == 0.0
        h = (
            got.alt_m + home_h
            if got.alt_reference == "relative"
            else got.alt_m + frame.origin.geoid_separation_m
        )
        enu = frame.geodetic_to_enu([[got.latitude_deg, got.longitude_deg, h]])[0]
        v = views[got.view_id]
        assert np.linalg.norm(enu - v.position_enu_m) < 0.01
        if math.hypot(v.look_enu[0], v.look_enu[1]) > 1e-6:
            d_yaw = (got.yaw_deg - v.yaw_deg + 180.0) % 360.0 - 180.0
            assert abs(d_yaw) < 0.1
        assert got.gimbal_pitch_deg == pytest.approx(v.pitch_deg, abs=0.1)


def test_wpl_round_trip_and_mavwp_loads_same_items(written) -> None:
    from pymavlink import mavwp

    _, _, paths = written
    q = read_plan(paths[0])
    home, items = read_wpl(paths[1])
    assert home[:2] == pytest.approx(q.home_lat_lon_amsl[:2], abs=1e-9)
    assert home[2] == pytest.approx(q.home_lat_lon_amsl[2], abs=1e-4)
    assert len(items) == len(q.items)
    loader = mavwp.MAVWPLoader()
    assert loader.load(str(paths[1])) == len(q.items) + 1
    w0 = loader.wp(0)
    assert (w0.frame, w0.command) == (0, MAV_CMD_NAV_WAYPOINT)
    assert (w0.x, w0.y) == pytest.approx(q.home_lat_lon_amsl[:2], abs=1e-9)
    assert w0.z == pytest.approx(q.home_lat_lon_amsl[2], abs=1e-4)
    for k, (ours, mine) in enumerate(zip(q.items, items, strict=True)):
        w = loader.wp(k + 1)
        assert type(w).__name__ == "MAVLink_mission_item_message"
        assert (w.seq, w.command, w.frame) == (k + 1, ours.command, ours.frame)
        assert (mine.command, mine.frame) == (ours.command, ours.frame)
        got = (w.param1, w.param2, w.param3, w.param4, w.x, w.y, w.z)
        tolerances = (1e-6, 1e-6, 1e-6, 1e-6, 1e-9, 1e-9, 1e-4)  # degrees for x, y
        for a, b, c, tol in zip(got, mine.params, ours.params, tolerances, strict=True):
            if math.isnan(c):
                assert math.isnan(a) and math.isnan(b)
            else:
                assert a == pytest.approx(c, abs=tol) and b == pytest.approx(c, abs=tol)


def test_kml_parses_with_fastkml(written) -> None:
    cfg, _, paths = written
    q = read_plan(paths[0])
    line, mode, photos = read_kml(paths[2])
    want_mode = "relativeToGround" if cfg.site.altitude_reference == "relative" else "absolute"
    assert mode == want_mode
    pos = [it.params[4:7] for it in q.items if it.is_position]
    n_positions = sum(a != b for a, b in zip([None, *pos], pos, strict=False))  # arrive+settle: 1
    assert len(line) == n_positions + 2  # up from home ... down to home
    assert line[0][:2] == pytest.approx((q.home_lat_lon_amsl[1], q.home_lat_lon_amsl[0]))
    assert line[-1] == line[0]
    assert len(photos) == len(q.photos)
    for ph, want in zip(photos, q.photos, strict=True):
        assert ph.altitude_mode == want_mode
        assert (ph.longitude_deg, ph.latitude_deg) == pytest.approx(
            (want.longitude_deg, want.latitude_deg), abs=1e-9
        )
        assert ph.alt_m == pytest.approx(want.alt_m, abs=1e-3)
        assert ph.heading_deg == pytest.approx(want.yaw_deg, abs=1e-6)
        assert ph.tilt_deg == pytest.approx(90.0 + want.gimbal_pitch_deg, abs=1e-6)
        assert f"view {want.view_id}" in ph.name


def test_plan_sha256_identifies_the_plan_json(tmp_path: Path) -> None:
    cfg = make_config()
    plan = ring_plan(cfg)
    sha = plan_sha256(plan)
    back = Plan.read(plan.write(tmp_path / "plan.json"))
    assert plan_sha256(back) == sha
    back.timings_s = {"plan": 1.5}  # filled in after the export: not part of the identity
    assert plan_sha256(back) == sha
    back.waypoints = back.waypoints[:-2] + back.waypoints[-1:]
    assert plan_sha256(back) != sha


def _heartbeat_autopilot(conn, stop: threading.Event) -> None:
    from pymavlink import mavutil

    while not stop.is_set():
        conn.mav.heartbeat_send(
            mavutil.mavlink.MAV_TYPE_QUADROTOR, mavutil.mavlink.MAV_AUTOPILOT_PX4, 0, 0, 3
        )
        conn.recv_match(blocking=True, timeout=0.1)


async def _mavsdk_import(path: Path):
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1)
    port = conn.port.getsockname()[1]
    stop = threading.Event()
    thread = threading.Thread(target=_heartbeat_autopilot, args=(conn, stop), daemon=True)
    thread.start()
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as m:
            await m.add_any_connection(f"udpout://127.0.0.1:{port}")
            system = await m.first_autopilot(timeout_s=15.0)
            assert system is not None, "no heartbeat from the test autopilot"
            return await MissionRawAsync(system).import_qgroundcontrol_mission(str(path))
    finally:
        stop.set()
        thread.join(timeout=2)
        conn.close()


def test_mavsdk_imports_plan_with_our_items(tmp_path: Path) -> None:
    cfg = make_config(site={"geofence_enu_m": [[-60, -60], [160, -60], [160, 160], [-60, 160]]})
    plan = ring_plan(cfg, n_views=8)
    paths = write_missions(plan, cfg, tmp_path)
    q = read_plan(paths[0])
    data = asyncio.run(_mavsdk_import(paths[0]))
    got = data.mission_items
    assert len(got) == len(q.items)
    assert len(data.geofence_items) == 4 and len(data.rally_items) == 0
    for k, (m, ours) in enumerate(zip(got, q.items, strict=True)):
        assert (m.seq, m.command, m.frame, m.autocontinue) == (k, ours.command, ours.frame, 1)
        for a, b in zip(
            (m.param1, m.param2, m.param3, m.param4, m.z),
            (*ours.params[:4], ours.params[6]),
            strict=True,
        ):
            assert (math.isnan(a) and math.isnan(b)) or a == pytest.approx(b, abs=1e-4)
        if ours.is_position:
            assert m.x == round(ours.params[4] * 1e7) and m.y == round(ours.params[5] * 1e7)
        else:
            assert (m.x, m.y) == (int(ours.params[4]), int(ours.params[5]))


def test_views_outside_gimbal_limits_are_dropped_with_a_reason(tmp_path: Path) -> None:
    cfg = make_config(gimbal={"pitch_min_deg": -85.0, "pitch_max_deg": 20.0})
    up = View(
        100, 0, (10.0, 40.0, 6.0), (0.0, math.cos(math.radians(40)), math.sin(math.radians(40)))
    )
    plan = ring_plan(cfg, n_views=6, extra_views=[up])
    paths = write_missions(plan, cfg, tmp_path)
    q = read_plan(paths[0])
    dropped = {d["id"]: d["reason"] for d in q.meta["droppedViews"]}
    assert set(dropped) == {6, 100}  # the nadir view (-90 < -85) and the one looking up
    assert "above gimbal.pitch_max_deg" in dropped[100]
    assert "below gimbal.pitch_min_deg" in dropped[6]
    assert q.photo_view_ids == [v for v in plan.photo_order if v not in dropped]
    assert all(-85.0 <= p.gimbal_pitch_deg <= 20.0 for p in q.photos)
    # the dropped views' positions are still flown (as transits) so the path is unchanged
    _, frame = prepare_missions(plan, cfg)
    home_h = q.home_lat_lon_amsl[2] + frame.origin.geoid_separation_m
    flown = frame.geodetic_to_enu(
        [
            [it.params[4], it.params[5], it.params[6] + home_h]
            for it in q.items
            if it.command == MAV_CMD_NAV_WAYPOINT
        ]
    )
    for vid in dropped:
        pos = plan.view_by_id()[vid].position_enu_m
        assert np.linalg.norm(flown - pos, axis=1).min() < 0.01


def test_nadir_view_heads_along_the_leg_flown_into_it(tmp_path: Path) -> None:
    cfg = make_config()
    plan = ring_plan(cfg, n_views=5)
    missions, _ = prepare_missions(plan, cfg)
    nadir = plan.view_by_id()[5]
    prev = plan.waypoints[[w.view_id for w in plan.waypoints].index(5) - 1].position_enu_m
    want = (
        math.degrees(
            math.atan2(nadir.position_enu_m[0] - prev[0], nadir.position_enu_m[1] - prev[1])
        )
        % 360.0
    )
    pose = next(p for p in missions[0].photos if p.view_id == 5)
    assert pose.gimbal_pitch_deg == -90.0
    assert pose.yaw_deg == pytest.approx(want, abs=1e-6)


def test_hold_covers_gimbal_slew_left_after_a_short_leg(tmp_path: Path) -> None:
    cfg = make_config(gimbal={"slew_rate_deg_s": 10.0}, mission={"hold_s": 0.5})
    down = View(0, 0, (20.0, 20.0, 15.0), (0.0, 0.0, -1.0))
    level = View(1, 0, (20.0, 20.5, 15.0), (0.0, 1.0, 0.0))
    plan = ring_plan(cfg, n_views=0, extra_views=[down, level])
    plan.views = [down, level]
    plan.waypoints = [
        plan.waypoints[0],
        *[w for w in plan.waypoints if w.view_id in (0, 1)],
        plan.waypoints[-1],
    ]
    plan.waypoints[1:3] = [
        type(plan.waypoints[0])(down.position_enu_m, 0),
        type(plan.waypoints[0])(level.position_enu_m, 1),
    ]
    missions, _ = prepare_missions(plan, cfg)
    items = missions[0].items
    holds = [
        it.params[0]
        for it in items
        if it.command == MAV_CMD_NAV_WAYPOINT and math.isfinite(it.params[3]) and it.params[0] > 0
    ]  # the settle waypoints (the arrive waypoint before each has no hold)
    # 90 deg at 10 deg/s = 9 s; the 0.5 m leg takes ~1 s, so ~8 s more than hold_s
    assert holds[1] > 7.5 and holds[1] < 9.6
    assert holds[1] == pytest.approx(round(holds[1], 1))


def test_split_then_single_export_removes_stale_mission_files(tmp_path: Path) -> None:
    cfg_small = make_config(mission={"flight_time_budget_s": 150.0})
    plan = ring_plan(cfg_small, n_views=16)
    first = write_missions(plan, cfg_small, tmp_path)
    assert len(first) >= 6 and first[0].name == "mission_1.plan"
    (tmp_path / "notes.txt").write_text("keep me")
    second = write_missions(plan, make_config(), tmp_path)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted([p.name for p in second] + ["notes.txt"])


def test_frame_round_trip_matches_local_frame(written) -> None:
    _, plan, paths = written
    frame = LocalFrame(Origin.from_json(plan.origin))
    q = read_plan(paths[0])
    home = frame.enu_to_latlon_amsl(np.array(plan.home_enu_m))[0]
    assert q.home_lat_lon_amsl == pytest.approx(tuple(home), abs=1e-9)


def test_the_mission_carries_the_band_its_views_were_planned_in(tmp_path: Path) -> None:
    """``avrMission.distanceBand``: the d +- eps_d of the plan (raised by the budget's fit or
    not), which ``next`` judges the photos in; none for a plan without a quality band."""
    cfg = make_config(site=SITES["relative"])
    plan = ring_plan(cfg, n_views=8)
    bare = write_missions(plan, cfg, tmp_path / "bare")[0]
    assert bare.suffix == ".plan" and "distanceBand" not in read_plan(bare).meta
    assert mission_file_band(bare) is None

    plan.params["resolved"] = {"d_m": 14.5, "eps_d_m": 3.0}
    path = write_missions(plan, cfg, tmp_path / "raised")[0]
    assert read_plan(path).meta["distanceBand"] == {"d_m": 14.5, "eps_d_m": 3.0}
    assert mission_file_band(path, plan.photo_order) == {"d_m": 14.5, "eps_d_m": 3.0}
    assert mission_file_band(path, plan.photo_order[1:]) is None  # not the photos flown

    # a mission written before missions carried the band: the plan.json it was exported from
    doc = json.loads(path.read_text())
    del doc["avrMission"]["distanceBand"]
    path.write_text(json.dumps(doc))
    assert mission_file_band(path) is None  # no plan.json beside it
    plan.write(path.parent / "plan.json")
    assert mission_file_band(path, plan.photo_order) == {"d_m": 14.5, "eps_d_m": 3.0}
    plan.params["resolved"] = {"d_m": 9.0, "eps_d_m": 2.0}  # another plan.json now
    plan.write(path.parent / "plan.json")
    assert mission_file_band(path) is None
