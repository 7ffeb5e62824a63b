"""The simulated vehicle on the wire: heartbeat, start-up, commands, parameters, gimbal, flights.

A pymavlink ground station talks to it over real UDP on 127.0.0.1.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest
from pymavlink.dialects.v20 import development as mavlink

from avr_mission.config import SimConfig
from avr_mission.errors import VehicleError
from avr_mission.sim import SimVehicle
from avr_mission.sim.params import decode_value
from tests.test_sim_support import (
    HOME,
    NAN,
    VIEWS,
    Gcs,
    MissionItemSpec,
    View,
    angle_diff_deg,
    arm_and_start,
    autopilot_ready,
    dist,
    layout_mission,
    make_vehicle,
)

pytestmark = pytest.mark.timeout(90)
M = mavlink


@pytest.fixture()
def gcs() -> Iterator[Gcs]:
    g = Gcs()
    yield g
    g.close()


def test_heartbeat_is_px4_and_status_goes_uninit_to_standby(gcs):
    with make_vehicle(gcs.port, speed=10, ekf_ready_s=30.0) as sim:
        hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1)
        assert hb is not None
        assert (hb.type, hb.autopilot, hb.mavlink_version) == (
            M.MAV_TYPE_QUADROTOR,
            M.MAV_AUTOPILOT_PX4,
            3,
        )
        assert (hb.custom_mode, hb.base_mode) == (0x03040000, 29)  # AUTO.LOITER, disarmed
        assert hb.system_status == M.MAV_STATE_UNINIT
        assert gcs.wait("GLOBAL_POSITION_INT", timeout_s=0.3) is None  # EKF not ready yet
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        ready = gcs.wait("HEARTBEAT", autopilot_ready, timeout_s=6.0)
        assert ready is not None and sim.health_ok
        status = gcs.wait("SYS_STATUS")
        assert status is not None and status.onboard_control_sensors_health & 0x10000020
        home = gcs.wait("HOME_POSITION", timeout_s=3.0)
        # PX4 sets home from its noisy GPS (recorded: 0.2 m horizontally, 0.5 m in altitude)
        assert home is not None
        assert abs(home.latitude - round(HOME[0] * 1e7)) < 100  # ~1 m
        assert abs(home.longitude - round(HOME[1] * 1e7)) < 150
        assert abs(home.altitude - round(HOME[2] * 1000)) < 2500
        cam = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 100)
        assert cam is not None and cam.type == M.MAV_TYPE_CAMERA


def test_requests_are_answered_like_px4(gcs):
    with make_vehicle(gcs.port):
        assert gcs.wait("HEARTBEAT") is not None
        ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        version = next(m for _, m in gcs.received if m.get_type() == "AUTOPILOT_VERSION")
        assert version.capabilities == 59647
        ack = gcs.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_CAMERA_INFORMATION)
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED  # compid 1 is no camera
        ack = gcs.command(
            M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_CAMERA_INFORMATION, target_comp=100
        )
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        info = next(m for _, m in gcs.received if m.get_type() == "CAMERA_INFORMATION")
        assert (info.resolution_h, info.resolution_v) == (4000, 3000)
        assert info.get_srcComponent() == 100
        ack = gcs.command(M.MAV_CMD_REQUEST_CAMERA_SETTINGS, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
        ack = gcs.command(31000, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
        gcs.send(M.MAVLink_ping_message(123456, 7, 0, 0))
        pong = gcs.wait("PING", lambda m: m.target_system == 245)
        assert pong is not None and (pong.time_usec, pong.seq) == (123456, 7)


def test_parameters_read_and_set_bytewise(gcs):
    with make_vehicle(gcs.port) as sim:
        assert gcs.wait("HEARTBEAT") is not None
        gcs.send(M.MAVLink_param_request_read_message(1, 1, b"TRIG_INTERFACE", -1))
        pv = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "TRIG_INTERFACE")
        assert pv is not None and pv.param_type == M.MAV_PARAM_TYPE_INT32
        assert decode_value(pv.param_value, pv.param_type) == 3
        gcs.send(
            M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 5.0, M.MAV_PARAM_TYPE_REAL32)
        )
        pv = gcs.wait("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT")
        assert pv is not None and pv.param_value == 5.0
        assert sim.params["MIS_TAKEOFF_ALT"] == 5.0
        gcs.send(M.MAVLink_param_request_list_message(1, 1))
        gcs.pump(0.5)
        names = {m.param_id for _, m in gcs.received if m.get_type() == "PARAM_VALUE"}
        assert {"RTL_RETURN_ALT", "MNT_MODE_IN", "NAV_ACC_RAD"} <= names


def test_gimbal_obeys_only_the_controller(gcs):
    with make_vehicle(gcs.port) as sim:
        assert gcs.wait("HEARTBEAT") is not None
        ack = gcs.command(
            M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -60, 0, float("nan"), float("nan"), 12, 0, 0
        )
        assert ack is not None and ack.result == M.MAV_RESULT_DENIED
        ack = gcs.command(M.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE, -2, -2, -1, -1, 0, 0, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        ack = gcs.command(
            M.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW, -60, 20, float("nan"), float("nan"), 12, 0, 0
        )
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert sim.wait_for(lambda s: abs(s.gimbal_pitch_deg + 60) < 0.01, timeout_s=3)
        status = gcs.wait("GIMBAL_MANAGER_STATUS", lambda m: m.primary_control_sysid == 245)
        assert status is not None and status.primary_control_compid == 190
        mount = gcs.wait("MOUNT_ORIENTATION", lambda m: abs(m.pitch + 60) < 0.01)
        assert mount is not None and mount.yaw == pytest.approx(20.0)


def test_takeoff_land_and_auto_disarm(gcs):
    with make_vehicle(gcs.port, speed=20) as sim:
        assert gcs.wait("HEARTBEAT", autopilot_ready)
        gcs.send(
            M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", 5.0, M.MAV_PARAM_TYPE_REAL32)
        )
        assert gcs.wait("PARAM_VALUE") is not None
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        ack = gcs.command(M.MAV_CMD_NAV_TAKEOFF)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert sim.wait_for(lambda s: s.mode == "HOLD" and s.landed_state == 2, timeout_s=10)
        assert sim.position_enu_m[2] == pytest.approx(5.0, abs=0.8)
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0)
        assert ack is not None and ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED  # in air
        ack = gcs.command(M.MAV_CMD_NAV_LAND)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert sim.wait_for(lambda s: not s.armed, timeout_s=15)
        texts = [t for _, _, t in sim.statustexts]
        assert texts.index("Landing detected") < texts.index("Disarmed by landing")
        assert sim.mode == "HOLD" and sim.position_enu_m[2] == pytest.approx(0.0, abs=0.05)


def test_preflight_auto_disarm_when_armed_and_idle(gcs):
    with make_vehicle(gcs.port, speed=20) as sim:
        assert gcs.wait("HEARTBEAT", autopilot_ready)
        ack = gcs.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        hb = gcs.wait("HEARTBEAT", lambda m: m.base_mode == 157)
        assert hb is not None and hb.system_status == M.MAV_STATE_ACTIVE
        assert sim.wait_for(lambda s: not s.armed, timeout_s=5)  # COM_DISARM_PRFLT 10 s sim
        assert "Disarmed by auto preflight disarming" in [t for _, _, t in sim.statustexts]


def test_mission_flight_reports_progress_captures_and_returns(gcs):
    """The ARCHITECTURE layout flown end to end with an ideal trigger (no latency)."""
    with make_vehicle(gcs.port, speed=25, trigger_latency_s=0.0) as sim:
        assert gcs.wait("HEARTBEAT", autopilot_ready)
        items = layout_mission(VIEWS, transit=[(20.0, 8.0, 11.0)])
        assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
        arm_and_start(gcs)
        assert gcs.pump_until(lambda: not sim.armed and sim.landed_state == 1, timeout_s=40)
        msgs = [m for _, m in gcs.received]
        reached = [m.seq for m in msgs if m.get_type() == "MISSION_ITEM_REACHED"]
        # MISSION_ITEM_REACHED names the last DO item after each NAV item (PX4).
        nav = [i for i, it in enumerate(items) if it.command in (16, 20, 22, 93)]
        expected = {
            max(
                j
                for j in range(i, len(items))
                if all(items[k].command not in (16, 20, 22, 93) for k in range(i + 1, j + 1))
            )
            for i in nav
        }
        assert set(reached) == expected
        current = [m.seq for m in msgs if m.get_type() == "MISSION_CURRENT"]
        assert current == sorted(current) and current[-1] == len(items) - 1
        captured = [m for m in msgs if m.get_type() == "CAMERA_IMAGE_CAPTURED"]
        triggers = [m for m in msgs if m.get_type() == "CAMERA_TRIGGER"]
        autopilot = [m for m in captured if m.get_srcComponent() == 1]
        camera = [m for m in captured if m.get_srcComponent() == 100]
        assert [m.image_index for m in autopilot] == [0, 1, 2] == [m.seq for m in triggers]
        assert [m.image_index for m in camera] == [0, 1, 2]
        assert all(m.capture_result == 1 for m in captured)
        assert [t.time_usec for t in triggers] == [m.time_boot_ms * 1000 for m in autopilot]
        forwarded = [
            m
            for m in msgs
            if m.get_type() == "COMMAND_LONG" and m.command == M.MAV_CMD_IMAGE_START_CAPTURE
        ]
        assert [(m.target_system, m.target_component) for m in forwarded] == [(1, 100)] * 3
        for cap, view in zip(sim.captures, VIEWS, strict=True):
            assert dist(cap.pose.pos_enu_m, view.enu_m) < 1.0
            assert abs(cap.pose.gimbal_pitch_deg - view.pitch_deg) < 2.0
        texts = [t for _, _, t in sim.statustexts]
        order = [
            texts.index(t)
            for t in (
                "Mission finished, loitering",
                "RTL: land at destination",
                "Landing detected",
                "Disarmed by landing",
            )
            if t in texts
        ]
        assert order == sorted(order) and len(order) >= 3
        assert any(t.startswith("RTL: start return at") for t in texts)
        assert texts[-1] == "Disarmed by landing"
        assert dist(sim.position_enu_m, (0.0, 0.0, 0.0)) < 2.5


def test_stop_leaves_no_thread_and_the_port_can_be_reused(gcs):
    sim = make_vehicle(gcs.port).start()
    port = sim.port
    sim.stop()
    assert not any(t.name == f"sim-vehicle-{port}" for t in threading.enumerate())
    again = SimVehicle(SimConfig(), *HOME, target_port=gcs.port, bind_port=port)
    again.stop()


def test_bad_construction_raises_vehicle_error(gcs):
    with pytest.raises(VehicleError, match="home"):
        SimVehicle(SimConfig(), 123.0, 8.0, 400.0)
    with pytest.raises(VehicleError, match="no parameter"):
        SimVehicle(SimConfig(), *HOME, params={"NOT_A_PARAM": 1.0})
    sim = make_vehicle(gcs.port)
    try:
        with pytest.raises(VehicleError, match="cannot bind"):
            SimVehicle(SimConfig(), *HOME, bind_port=sim.port)
    finally:
        sim.stop()


@pytest.mark.parametrize("settle_delay_s", [0.0, 0.5])
def test_px4_trigger_latency_and_the_do_items_after_a_photo(gcs, settle_delay_s):
    """PX4 fires the trigger 0.08-0.25 s after the photo item, but runs the DO items after it
    at once: with the next view's gimbal command right behind the photo item, the photo gets
    the next command's angle (CAMERA_IMAGE_CAPTURED.q) and a gimbal already slewing. A short
    NAV_DELAY after each photo item lets the trigger fire first."""
    with make_vehicle(gcs.port, speed=25, trigger_latency_s=0.15) as sim:
        items = layout_mission(VIEWS, settle_delay_s=settle_delay_s)
        assert gcs.wait("HEARTBEAT") is not None
        assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
        arm_and_start(gcs)
        assert gcs.pump_until(lambda: not sim.armed and sim.landed_state == 1, timeout_s=40)
        caps = sim.captures
        assert len(caps) == len(VIEWS)
        commanded = [c.pose.commanded_pitch_deg for c in caps]
        if settle_delay_s == 0.0:
            assert commanded[:2] == [VIEWS[1].pitch_deg, VIEWS[2].pitch_deg]
            assert abs(caps[0].pose.gimbal_pitch_deg - VIEWS[0].pitch_deg) > 5.0
        else:
            assert commanded == [v.pitch_deg for v in VIEWS]
            for cap, view in zip(caps, VIEWS, strict=True):
                assert abs(cap.pose.gimbal_pitch_deg - view.pitch_deg) < 2.0
                assert dist(cap.pose.pos_enu_m, view.enu_m) < 1.0


def test_amsl_frames_yaw_along_track_and_hold_at_mission_end(gcs):
    """Frame 0 (AMSL) items, a NaN-yaw waypoint flown facing along the track, no RTL item:
    PX4 switches itself to Hold when the mission is done; gimbal items without a prior
    CONFIGURE are ignored."""
    with make_vehicle(gcs.port, speed=25, trigger_latency_s=0.0) as sim:
        items = layout_mission(VIEWS[:1])
        wp = next(it for it in items if it.command == 16)
        east = layout_mission([View((40.0, 0.0, 10.0), 0.0, 0.0)])[4]
        amsl = [
            MissionItemSpec(0, 22, 0, 0, 0, NAN, wp.x, wp.y, HOME[2] + 8.0),
            MissionItemSpec(2, 1000, -70.0, 0.0, NAN, NAN, 12),  # no CONFIGURE first
            MissionItemSpec(0, 16, 0, 1.0, 0, NAN, east.x, east.y, HOME[2] + 8.0),
            MissionItemSpec(2, 2000, 0, 0, 1, 0, 0, 0, NAN),
            MissionItemSpec(2, 93, 1.0, -1, -1, -1),
        ]
        assert gcs.wait("HEARTBEAT") is not None
        assert gcs.upload(amsl) == M.MAV_MISSION_ACCEPTED
        assert [it.frame for it in sim.mission_items][:3] == [5, 2, 5]
        arm_and_start(gcs)
        assert gcs.pump_until(
            lambda: "Mission finished, loitering" in [t for _, _, t in sim.statustexts],
            timeout_s=30,
        )
        assert gcs.pump_until(lambda: sim.mode == "HOLD", timeout_s=2)
        assert sim.armed and sim.landed_state == 2
        (cap,) = sim.captures
        # AMSL 8 m above home; accepted within param2 = 1 m as PX4 does, then the hold
        assert dist(cap.pose.pos_enu_m, (40.0, 0.0, 8.0)) < 1.2
        # faced east, the track: PX4 accepts the heading within MIS_YAW_ERR (12 deg)
        assert angle_diff_deg(cap.pose.vehicle_yaw_deg, 90.0) < 12.0
        assert cap.pose.gimbal_pitch_deg == 0.0 and sim.gimbal.ignored_commands == 1
        ack = gcs.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert gcs.pump_until(lambda: not sim.armed, timeout_s=30)
        assert dist(sim.position_enu_m, (0.0, 0.0, 0.0)) < 2.5


def test_transit_corners_are_flown_through_at_px4s_corner_speed(gcs):
    """PX4 passes a waypoint without hold on the arc tangent to both legs within its acceptance
    radius, at sqrt(MPC_ACC_HOR x MPC_XY_TRAJ_P x radius x tan(opening / 2)) (1.35 m/s at a
    45 deg turn and 0.5 m, 0.87 m/s at 90 deg), and its triplet's next setpoint skips the DO
    items in between (the recording, seq 108), so a transit before a photo's gimbal item is
    flown through too. The vehicle once took the turn from its wandering estimate (2.6 m/s
    through this 45 deg corner in one run, 0.09 m/s in another) and stopped at every transit
    before a gimbal item."""
    with make_vehicle(gcs.port, speed=40, trigger_latency_s=0.0) as sim:
        trace: list[tuple[int, tuple[float, float, float], float]] = []
        step = sim.nav.step

        def traced(t_s: float, dt_s: float) -> None:
            step(t_s, dt_s)
            trace.append(
                (sim.nav.current_seq, sim.nav.body.est_pos_enu_m, sim.nav.body.ground_speed_m_s)
            )

        sim.nav.step = traced  # type: ignore[method-assign]
        views = [View((0.0, 20.0, 10.0), -90.0, 0.0), View((40.0, 40.0, 10.0), -90.0, 90.0)]
        corners = [(10.0, 30.0, 10.0), (30.0, 30.0, 10.0), (30.0, 40.0, 10.0)]
        items = layout_mission(views, transit=corners)
        assert gcs.wait("HEARTBEAT") is not None
        assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
        arm_and_start(gcs)
        assert gcs.pump_until(lambda: len(sim.captures) == 2, timeout_s=60)
    transits = [i for i, it in enumerate(items) if it.command == 16 and it.p1 == 0]
    assert [items[s + 1].command for s in transits] == [16, 16, 1000]
    passed = []
    for seq, corner in zip(transits, corners, strict=True):
        rows = [r for r in trace if r[0] == seq]
        passed.append(min(rows, key=lambda r: dist(r[1][:2], corner[:2]))[2])
    assert 0.6 <= passed[0] <= 2.0  # 45 deg
    assert 0.4 <= passed[1] <= 1.5 and 0.4 <= passed[2] <= 1.5  # 90 deg, the last before a DO


def test_a_paused_mission_continued_takes_the_view_before_the_pause_again(gcs):
    """PX4 v1.15 (mission_base.cpp, MissionBase::on_activation): continued after a pause whose
    last camera item was an IMAGE_START_CAPTURE, the mission goes back to the position item
    before the pause, reaches it twice (its hold runs twice) and replays the cached capture
    item beside running it: two photos of that view at once. Recorded: resume at 2609.3 s,
    back to seq 524 (1 s hold), triggers 343 and 344 48 ms apart at 2612.8 s."""
    with make_vehicle(gcs.port, speed=40, trigger_latency_s=0.0) as sim:
        items = layout_mission(VIEWS, settle_delay_s=20.0)
        assert gcs.wait("HEARTBEAT") is not None
        assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
        arm_and_start(gcs)
        assert gcs.pump_until(lambda: len(sim.captures) == 3, timeout_s=60)
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 3)  # pause: AUTO.LOITER
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        paused_at = sim.nav.current_seq
        assert items[paused_at].command == 93  # in the settle delay after the last photo
        assert gcs.pump_until(lambda: sim.nav.mode_name == "HOLD", timeout_s=5)
        resumed_s = sim.nav.t_s
        ack = gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4)  # continue: AUTO.MISSION
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        assert gcs.pump_until(lambda: len(sim.captures) == 5, timeout_s=30)
        again = sim.captures[3:]
    capture_item = paused_at - 1
    assert items[capture_item].command == 2000 and items[capture_item - 1].command == 16
    assert [c.pose.mission_seq for c in again] == [capture_item, capture_item]
    assert again[0].pose.t_s == again[1].pose.t_s  # one resume, two photos
    hold_s = items[capture_item - 1].p1
    assert again[0].pose.t_s - resumed_s >= 2 * hold_s  # reached twice
    last = VIEWS[-1]
    assert dist(again[0].pose.pos_enu_m, last.enu_m) < 1.0
