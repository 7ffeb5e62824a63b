"""Fault injection in the simulated vehicle: outage, packet loss, lost triggers, low battery."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import development as mavlink

from avr_mission.errors import ConfigError
from avr_mission.sim.faults import Faults, LinkGate, parse_faults
from tests.test_sim_support import (
    VIEWS,
    Gcs,
    View,
    arm_and_start,
    layout_mission,
    make_vehicle,
)

pytestmark = pytest.mark.timeout(90)
M = mavlink


FAR_VIEWS = [
    View((40.0, 0.0, 10.0), -45.0, 0.0),
    View((40.0, 40.0, 12.0), -90.0, 90.0),
    View((0.0, 40.0, 10.0), -30.0, 180.0),
]
"""Legs long enough that the mission is still flying when the outage ends."""


def flown(gcs: Gcs, sim, timeout_s: float = 40.0) -> bool:
    return gcs.pump_until(lambda: not sim.armed and sim.landed_state == 1, timeout_s)


def test_link_outage_silences_both_ways_while_the_mission_goes_on():
    gcs = Gcs()
    try:
        # The outage starts 25 sim s (2.5 wall s) after boot: time enough to upload and arm.
        with make_vehicle(
            gcs.port, speed=10, trigger_latency_s=0.0, faults=Faults(link_outage=(25.0, 10.0))
        ) as sim:
            assert gcs.wait("HEARTBEAT") is not None
            assert gcs.upload(layout_mission(FAR_VIEWS)) == M.MAV_MISSION_ACCEPTED
            arm_and_start(gcs)
            assert sim.t_s < 25.0, "the machine was too slow to arm before the outage"
            assert gcs.pump_until(lambda: sim.t_s > 25.3, timeout_s=5)
            seq_before, pos_before = sim.current_seq, sim.position_enu_m
            start = sim.t_s
            gcs.pump(0.2)
            t0 = len(gcs.received)
            gcs.send(
                M.MAVLink_command_long_message(
                    1, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 0, 0, 0, 0, 0, 0, 0
                )
            )
            assert gcs.pump_until(lambda: sim.t_s > 33.5, timeout_s=5)  # outage ends at 35
            during = [m for _, m in gcs.received[t0:]]
            assert sim.t_s - start > 7.0
            assert during == []  # nothing came through
            assert sim.mode == "MISSION"  # the RTL sent during the outage never arrived
            moved = math.dist(sim.position_enu_m, pos_before)
            assert sim.current_seq > seq_before or moved > 5.0  # it flew on
            assert gcs.wait("HEARTBEAT", timeout_s=2.0) is not None  # back after the outage
            assert flown(gcs, sim)
            assert len(sim.captures) == len(FAR_VIEWS)
            assert sim.link.gate.dropped > 0
    finally:
        gcs.close()


def test_packet_loss_drops_about_that_fraction():
    gcs = Gcs()
    try:
        with make_vehicle(gcs.port, speed=10, faults=Faults(packet_loss=0.4, seed=3)) as sim:
            gcs.pump(2.0)
            sent = sim.link.sent + sim.link.gate.dropped
            got = len(gcs.received)
            assert 0.45 < got / sent < 0.75
    finally:
        gcs.close()


def test_dropped_trigger_leaves_no_capture_and_the_rest_continue():
    gcs = Gcs()
    try:
        with make_vehicle(
            gcs.port, speed=25, trigger_latency_s=0.0, faults=Faults(drop_triggers=(1,))
        ) as sim:
            assert gcs.wait("HEARTBEAT") is not None
            items = layout_mission(VIEWS)
            assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
            arm_and_start(gcs)
            assert flown(gcs, sim)
            photo_items = [i for i, it in enumerate(items) if it.command == 2000]
            caps = sim.captures
            assert [c.image_index for c in caps] == [0, 1]
            assert [c.pose.mission_seq for c in caps] == [photo_items[0], photo_items[2]]
            wire = [
                m
                for _, m in gcs.received
                if m.get_type() == "CAMERA_IMAGE_CAPTURED" and m.get_srcComponent() == 1
            ]
            assert [m.image_index for m in wire] == [0, 1]
            assert len(sim.camera_captures) == 2  # the camera never heard of the lost one
    finally:
        gcs.close()


def test_photo_directly_before_rtl_is_lost_with_the_px4_trigger_latency():
    gcs = Gcs()
    try:
        with make_vehicle(gcs.port, speed=25, trigger_latency_s=0.15) as sim:
            assert gcs.wait("HEARTBEAT") is not None
            items = layout_mission(VIEWS[:1], rtl_delay_s=0.0)
            items = [it for it in items if it.command != 93]  # capture right before RTL
            assert gcs.upload(items) == M.MAV_MISSION_ACCEPTED
            arm_and_start(gcs)
            assert flown(gcs, sim)
            assert sim.captures == []
    finally:
        gcs.close()


def test_low_battery_drops_the_charge_and_warns():
    gcs = Gcs()
    try:
        with make_vehicle(
            gcs.port, speed=20, faults=Faults(low_battery_at_s=5.0, low_battery_percent=12.0)
        ) as sim:
            assert gcs.wait("BATTERY_STATUS", lambda m: m.battery_remaining == 100) is not None
            low = gcs.wait("BATTERY_STATUS", lambda m: m.battery_remaining <= 12, timeout_s=3)
            assert low is not None and low.charge_state == M.MAV_BATTERY_CHARGE_STATE_LOW
            status = gcs.wait("SYS_STATUS", lambda m: m.battery_remaining <= 12)
            assert status is not None
            warn = [
                m
                for _, m in gcs.received
                if m.get_type() == "STATUSTEXT" and "Low battery" in m.text
            ]
            assert len(warn) == 1 and warn[0].severity == M.MAV_SEVERITY_WARNING
            assert sim.mode == "HOLD" and not sim.armed  # on the ground: no failsafe action
    finally:
        gcs.close()


def test_critical_battery_in_flight_lands_as_com_low_bat_act_2():
    gcs = Gcs()
    try:
        with make_vehicle(
            gcs.port, speed=25, faults=Faults(low_battery_at_s=12.0, low_battery_percent=6.0)
        ) as sim:
            assert gcs.wait("HEARTBEAT") is not None
            assert gcs.upload(layout_mission(VIEWS)) == M.MAV_MISSION_ACCEPTED
            arm_and_start(gcs)
            assert gcs.pump_until(lambda: sim.mode == "LAND", timeout_s=5)
            assert flown(gcs, sim)
            assert "Critical battery level! Land now" in [t for _, _, t in sim.statustexts]
    finally:
        gcs.close()


def test_parse_faults_round_trip_and_errors():
    f = parse_faults(["outage=60:20", "loss=0.1", "drop=3,7", "low-battery=120:9", "seed=4"])
    assert f == Faults(
        link_outage=(60.0, 20.0),
        packet_loss=0.1,
        drop_triggers=(3, 7),
        low_battery_at_s=120.0,
        low_battery_percent=9.0,
        seed=4,
    )
    assert parse_faults([]) == Faults()
    for bad in (["nope=1"], ["outage=5"], ["loss=x"], ["loss=1.5"], ["drop=-1"], ["outage"]):
        with pytest.raises(ConfigError, match="fault"):
            parse_faults(bad)


def test_gate_outage_window_is_half_open():
    gate = LinkGate(Faults(link_outage=(10.0, 5.0)))
    assert [gate.passes(t) for t in (9.99, 10.0, 14.99, 15.0)] == [True, False, False, True]
    assert gate.dropped == 2
