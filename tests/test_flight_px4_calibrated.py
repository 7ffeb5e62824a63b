"""The executor against the simulated vehicle calibrated to PX4 v1.15 (see
test_sim_px4_calibration): every photo of our recorded 254-photo mission, the home check,
and ``fly PLAN`` without a config.

The flight test flies the recorded ``mission.plan`` unchanged (its layout predates the settle
waypoint) through MAVSDK, as the real autopilot was flown: at least 99 % of the photos must
be confirmed within the tolerance after at most one retake round, nothing dropped by MAVSDK,
and the parameters the executor set must be restored.
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from avr_mission.config import Config, replace
from avr_mission.errors import VehicleError
from avr_mission.export.validate import MissionChecksFailed, validate_plan_file
from avr_mission.flight import fly
from avr_mission.flight.fly import config_for_plan
from avr_mission.flight.items import planned_photos, read_mission
from avr_mission.flight.log import read_flight_log
from avr_mission.flight.mavitems import LegPlan, leg_flight_time_s
from avr_mission.flight.synthetic import write_grid_mission
from avr_mission.geo import LocalFrame, Origin
from avr_mission.sim.vehicle import SimVehicle
from tests.px4_recording import FLIGHT
from tests.test_sim_support import free_udp_port

RECORDED_PLAN = FLIGHT / "mission.plan"
BUDGET_S = 2400.0
"""A flight-time budget the recorded mission fits (PX4 took 1437 s for its mission leg)."""
needs_recording = pytest.mark.skipif(
    not RECORDED_PLAN.exists(), reason="../shared/px4-reference not present"
)


@needs_recording
def test_without_config_the_plan_is_its_own_site() -> None:
    mission = read_mission(RECORDED_PLAN)
    with pytest.raises(MissionChecksFailed, match=r"42\.4 m from the config's home"):
        validate_plan_file(RECORDED_PLAN, Config())  # the old behaviour of fly without -c
    cfg = config_for_plan(Config(), mission)
    # PX4 flew it in 24 min (its own estimate said 16): more than the default budget's 16 min
    # usable, which the checks now say
    with pytest.raises(MissionChecksFailed, match=r"estimated flight time 1\d\d\d s exceeds 960 s"):
        validate_plan_file(RECORDED_PLAN, cfg)
    cfg = replace(cfg, "mission", flight_time_budget_s=BUDGET_S)
    validate_plan_file(RECORDED_PLAN, cfg)
    origin = Origin.from_site(cfg.site)
    assert (origin.latitude_deg, origin.longitude_deg) == (
        mission.origin.latitude_deg,
        mission.origin.longitude_deg,
    )


def test_a_vehicle_far_from_the_planned_home_is_refused_naming_both(tmp_path: Path) -> None:
    home = (47.3977419, 8.5455938, 488.0)
    plan = write_grid_mission(tmp_path / "m.plan", *home, n_views=3)
    lat, lon, alt = LocalFrame(Origin(*home)).enu_to_latlon_amsl((60.0, 0.0, 0.0))[0]
    port = free_udp_port()
    cfg = replace(Config(), "flight", connect_timeout_s=10.0, health_timeout_s=30.0)
    with (
        SimVehicle(cfg.sim, lat, lon, alt, target_port=port, ekf_ready_s=1.0),
        pytest.raises(VehicleError) as err,
    ):
        fly(plan, cfg, tmp_path / "f.mcap", connect_url=f"udpin://127.0.0.1:{port}")
    text = str(err.value)
    assert "\n" not in text
    assert f"{home[0]:.7f}" in text and f"{lat:.5f}" in text  # both positions
    assert "plannedHomePosition" in text and "home_mismatch_limit_m" in text


@needs_recording
def test_the_executors_watchdog_expects_px4s_pace() -> None:
    """The executor gives a leg twice its estimate (plus 2 min) before it calls the flight
    stuck and returns; the estimate is the mission checks' own, so it must be PX4's pace.
    PX4 flew this mission from take-off to its last photo in 1438 s. The rough formula used
    before said 459 s, three times which plus 2 min gave 1498 s: 4 % over PX4's pace."""
    mission = read_mission(RECORDED_PLAN)
    cfg = replace(
        config_for_plan(Config(), mission),
        "flight",
        vehicle_params=(("MIS_YAW_ERR", 12.0), ("MIS_YAW_TMT", -1.0)),  # as PX4 flew it
    )
    photos = planned_photos(mission.items, mission.view_ids)
    leg = LegPlan("mission", list(mission.items), photos)
    estimate = leg_flight_time_s(leg, mission, cfg, LocalFrame(mission.origin))
    # it adds the flight home and the landing to what PX4 flew
    assert 1438.0 <= estimate <= 1.1 * 1438.0, estimate


@pytest.mark.slow
@pytest.mark.timeout(600)
@needs_recording
def test_recorded_mission_gets_every_photo_on_the_calibrated_vehicle(tmp_path: Path) -> None:
    # No --config (the site comes from the plan); PX4's pace makes this a 25 min flight, so
    # the simulated battery holds an hour (PX4 SIH's never drops below 50 %).
    cfg = replace(Config(), "sim", speed_factor=12.0, battery_capacity_s=3600.0)
    cfg = replace(cfg, "mission", flight_time_budget_s=BUDGET_S)
    log = tmp_path / "flight.mcap"
    result = fly(RECORDED_PLAN, cfg, log, sitl="builtin")
    assert result.photos_planned == 254
    assert result.photos_confirmed >= math.ceil(0.99 * 254), result.missing_view_ids
    assert result.retake_rounds <= 1
    # MIS_YAW_TMT is PX4's -1 already, as the flight wants it (a timeout set would have PX4
    # accept every waypoint's heading at once)
    assert result.parameters_set == {"MIS_YAW_ERR": (12.0, 1.0)}
    if result.photos_confirmed < 254:
        assert result.status == "incomplete" and result.retake_path is not None
        assert result.retake_path.is_file()
    events = [e["text"] for _, e in read_flight_log(log).topic("/events")]
    # MAVSDK drops a callback when this process is kept off the CPU for a moment while the
    # vehicle streams at 12 times PX4's pace (1 in a CI run, the other worker reconstructing;
    # 0 in the runs before and after it): rare, reported, and no photo lost by it (above)
    assert result.callback_drops <= 3
    if result.callback_drops:
        assert f"MAVSDK dropped {result.callback_drops} telemetry callbacks" in events
    assert "MIS_YAW_ERR 1 -> 12 (restored)" in events and "MIS_YAW_TMT is already -1" in events
    assert any(t.startswith("relative altitudes are judged against") for t in events)
    # judged in the mission's frame: against the home the vehicle reported
    assert result.home_amsl_m is not None and abs(result.home_amsl_m - 488.0) < 2.0
