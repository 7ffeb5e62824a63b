"""The simulated vehicle against what real PX4 v1.15 sent (../shared/px4-reference/).

The recorded AVAILABLE_MODES reply and the message-rate table of a real SITL flight are the
reference: the simulator must use PX4's custom_mode values, send no message type PX4 does not
send on the API link, send the ones MAVSDK relies on, and send PX4's low-rate status messages
at PX4's rates (simulated time). High-rate streams (attitude, position) are deliberately capped
to spare the CPU and must stay at >= 10 Hz.
"""

from __future__ import annotations

import collections
import json
from collections.abc import Iterator
from pathlib import Path

import pytest

from avr_mission.sim import modes
from tests.test_sim_support import Gcs, autopilot_ready, make_vehicle

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "px4-reference"

MAVSDK_NEEDS = {
    "HEARTBEAT",
    "SYS_STATUS",
    "GPS_RAW_INT",
    "GLOBAL_POSITION_INT",
    "ATTITUDE_QUATERNION",
    "HOME_POSITION",
    "EXTENDED_SYS_STATE",
    "BATTERY_STATUS",
    "MISSION_CURRENT",
    "GIMBAL_DEVICE_ATTITUDE_STATUS",
    "GIMBAL_MANAGER_STATUS",
    "VFR_HUD",
    "LOCAL_POSITION_NED",
}
"""Streams MAVSDK's Telemetry, Mission, Gimbal and health checks subscribe to."""

STATUS_AT_PX4_RATE = {
    "HEARTBEAT",
    "HOME_POSITION",
    "EXTENDED_SYS_STATE",
    "BATTERY_STATUS",
    "MISSION_CURRENT",
    "GIMBAL_DEVICE_ATTITUDE_STATUS",
    "GIMBAL_MANAGER_STATUS",
    "SYSTEM_TIME",
    "CURRENT_MODE",
    "ESTIMATOR_STATUS",
}
HIGH_RATE = {"ATTITUDE_QUATERNION", "GLOBAL_POSITION_INT"}

pytestmark = [
    pytest.mark.timeout(60),
    pytest.mark.skipif(not REFERENCE.exists(), reason="../shared/px4-reference not present"),
]


@pytest.fixture(scope="module")
def recorded_rates_hz() -> dict[str, float]:
    table = json.loads((REFERENCE / "message_rates.json").read_text())
    return {
        r["type"]: r["mean_rate_hz"]
        for r in table["rows"]
        if r["link"] == "api" and r["dir"] == "from_px4" and r["periodic"]
    }


@pytest.fixture(scope="module")
def simulated_rates_hz() -> Iterator[dict[str, float]]:
    gcs = Gcs()
    try:
        with make_vehicle(gcs.port, speed=10, ekf_ready_s=1.0) as sim:
            assert gcs.wait("HEARTBEAT", autopilot_ready, timeout_s=6.0) is not None
            t0 = sim.t_s
            msgs = gcs.pump(3.0)
            span_s = sim.t_s - t0
        counts = collections.Counter(m.get_type() for m in msgs if m.get_srcComponent() == 1)
        yield {name: n / span_s for name, n in counts.items()}
    finally:
        gcs.close()


def test_custom_modes_are_the_recorded_ones() -> None:
    recorded = json.loads((REFERENCE / "available_modes.json").read_text())["modes"]
    by_name = {m["px4_mode"]: m["custom_mode"] for m in recorded}
    assert by_name["AUTO.MISSION"] == modes.MISSION_MODE
    assert by_name["AUTO.LOITER"] == modes.HOLD_MODE
    assert by_name["AUTO.RTL"] == modes.RTL_MODE
    assert by_name["AUTO.TAKEOFF"] == modes.TAKEOFF_MODE
    assert by_name["AUTO.LAND"] == modes.LAND_MODE
    assert by_name["POSCTL.POSCTL"] == modes.POSCTL_MODE


def test_no_invented_messages_and_every_one_mavsdk_needs(
    simulated_rates_hz: dict[str, float], recorded_rates_hz: dict[str, float]
) -> None:
    sent = set(simulated_rates_hz)
    assert sent <= set(recorded_rates_hz), sent - set(recorded_rates_hz)
    assert sent >= MAVSDK_NEEDS, MAVSDK_NEEDS - sent


def test_status_messages_at_px4_rates(
    simulated_rates_hz: dict[str, float], recorded_rates_hz: dict[str, float]
) -> None:
    for name in sorted(STATUS_AT_PX4_RATE):
        assert simulated_rates_hz[name] == pytest.approx(recorded_rates_hz[name], rel=0.3), name
    for name in sorted(HIGH_RATE):
        assert 10.0 <= simulated_rates_hz[name] <= recorded_rates_hz[name] * 1.1, name
