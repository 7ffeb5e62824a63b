"""The simulated vehicle flies our 254-photo mission as real PX4 v1.15.4 did (no kinder).

The recorded flight (../shared/px4-reference/project-mission-flight/) is the reference. The raw
vehicle flies the recorded ``mission.plan`` as uploaded, over pymavlink and UDP, with no help
from our executor (no settle waypoint, photos judged per PX4 capture), and the distributions at
the trigger must match the recording within the margins below:

- horizontal error from the planned position: PX4 accepts the photo waypoint at 0.5 m and
  creeps in at MPC_XY_TRAJ_P, so after the 1 s hold it is ~0.28 m short (p90 0.43 m);
- heading error: the hold runs from position arrival and the heading is accepted within
  MIS_YAW_ERR (12 deg), so photos after a long turn are taken still turning (p90 8.6 deg);
- the share of photos outside the executor's tolerance (1 m, 2 deg) when judged right;
- the vertical scatter: PX4 brakes into a photo's altitude and its climb rate wanders, so the
  photos sit 0.17 m (std) about their height, low after a climb and high after a descent;
- the vertical offset mechanism: the photos sit at relative altitude above the home PX4 set
  (at arming, again at take-off) from noisy GPS, not above the plannedHomePosition;
- the pace: the mission leg takes as long as PX4's (1423 s from the first photo to the last),
  with as many slow photos: PX4's estimate wanders, so the 0.5 m acceptance radius can take
  seconds to reach (12 % of the photos came more than 8 s after the one before).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from avr_mission.config import Config, SimConfig, replace
from avr_mission.export.qgc import read_plan
from avr_mission.export.validate import check_items
from avr_mission.flight.fly import config_for_plan
from avr_mission.flight.items import GLOBAL_FRAMES, planned_photos, read_mission
from avr_mission.geo import LocalFrame, Origin
from avr_mission.sim import modes
from avr_mission.sim.vehicle import SimVehicle
from tests.px4_recording import (
    FLIGHT,
    PhotoFigures,
    describe,
    recorded_figures,
    recorded_photo_times_s,
    simulated_figures,
    simulated_photo_times_s,
)
from tests.test_sim_support import Gcs, MissionItemSpec, arm_and_start

SPEED = 60.0
"""Simulated seconds per wall second: the raw vehicle alone keeps up with this."""
SEED = 3

pytestmark = [
    pytest.mark.slow,
    pytest.mark.timeout(300),
    pytest.mark.skipif(not FLIGHT.exists(), reason="../shared/px4-reference not present"),
]


def _specs() -> list[MissionItemSpec]:
    mission = read_mission(FLIGHT / "mission.plan")
    out = []
    for it in mission.items:
        p = it.params
        if it.frame in GLOBAL_FRAMES:
            x, y = round(p[4] * 1e7), round(p[5] * 1e7)
        else:
            x = 0 if math.isnan(p[4]) else int(p[4])
            y = 0 if math.isnan(p[5]) else int(p[5])
        out.append(MissionItemSpec(it.frame, it.command, p[0], p[1], p[2], p[3], x, y, p[6]))
    return out


@pytest.fixture(scope="module")
def raw_flight() -> tuple[SimVehicle, list[object]]:
    return fly_raw(SEED)


def fly_raw(seed: int) -> tuple[SimVehicle, list[object]]:
    """Fly the recorded mission.plan on the bare simulated vehicle; (vehicle, its captures)."""
    mission = read_mission(FLIGHT / "mission.plan")
    gcs = Gcs()
    sim = SimVehicle(
        SimConfig(speed_factor=SPEED, seed=seed),
        mission.home_lat_deg,
        mission.home_lon_deg,
        mission.home_alt_amsl_m,
        target_port=gcs.port,
        ekf_ready_s=2.0,
    )
    try:
        with sim:
            gcs.pump(0.3)
            assert gcs.upload(_specs(), timeout_s=30.0) == 0
            arm_and_start(gcs)
            done = gcs.pump_until(
                lambda: sim.nav.mission_finished or sim.nav.mode == modes.RTL_MODE, 240.0
            )
            assert done, f"mission not finished at item {sim.current_seq}"
            landed = gcs.pump_until(lambda: sim.landed_state == modes.ON_GROUND, 30.0)
            assert landed, "no landing after the mission's return to launch"
            return sim, sim.captures  # type: ignore[return-value]
    finally:
        gcs.close()


def _figures_of(captures: list[object], home_amsl_m: float) -> PhotoFigures:
    """The simulated flight's figures at the trigger, judged against ``home_amsl_m``."""
    mission = read_mission(FLIGHT / "mission.plan")
    return simulated_figures(
        captures,  # type: ignore[arg-type]
        planned_photos(mission.items, mission.view_ids),
        LocalFrame(mission.origin),
        mission.home_alt_amsl_m,
        home_amsl_m,
    )


def test_raw_vehicle_matches_the_recording(raw_flight: tuple[SimVehicle, list[object]]) -> None:
    sim, captures = raw_flight
    takeoff_home = [h for h in sim.nav.home_updates if h[1] == "take-off"][-1][2]
    got = _figures_of(captures, takeoff_home)
    ref = recorded_figures()
    print("recorded :", describe(ref))
    print("simulated:", describe(got))
    assert len(got.horizontal_m) >= 250  # every photo item fired (a trigger can be dropped)
    # horizontal error at the trigger: median 0.28 m, p90 0.43 m recorded
    assert abs(np.median(got.horizontal_m) - np.median(ref.horizontal_m)) <= 0.1
    assert abs(np.percentile(got.horizontal_m, 90) - np.percentile(ref.horizontal_m, 90)) <= 0.15
    # heading error at the trigger: p90 7.6 deg, 27 of 251 photos > 5 deg recorded
    assert abs(np.percentile(got.heading_deg, 90) - np.percentile(ref.heading_deg, 90)) <= 4.0
    # The shares below vary from run to run even with the seed: the vehicle steps at a fixed
    # rate, but when the GCS arms it (wall clock) shifts the GPS walk and so every acceptance.
    # Measured over runs: 36 to 48 of 254 photos more than 5 deg off (27 of 251 recorded) and
    # 13 to 19 % outside the tolerance (11.2 %): the simulated vehicle is harsher than PX4 by a
    # few points, never kinder, and kinder is what must not pass.
    off_heading = (got.heading_deg > 5).mean() - (ref.heading_deg > 5).mean()
    assert -0.03 <= off_heading <= 0.12
    assert got.heading_deg.max() <= 20.0  # accepted within MIS_YAW_ERR plus the overshoot
    # share outside the executor's tolerance (judged against the vehicle's home)
    assert -0.03 <= got.outside_tolerance() - ref.outside_tolerance() <= 0.12


def test_raw_vehicle_flies_the_mission_at_px4s_pace(
    raw_flight: tuple[SimVehicle, list[object]],
) -> None:
    _, captures = raw_flight
    got = simulated_photo_times_s(captures)  # type: ignore[arg-type]
    ref = recorded_photo_times_s()
    assert len(ref) == 254 and len(got) >= 250
    span_got, span_ref = got[-1] - got[0], ref[-1] - ref[0]
    slow_got, slow_ref = (np.diff(got) > 8.0).mean(), (np.diff(ref) > 8.0).mean()
    print(f"mission leg: simulated {span_got:.0f} s, recorded {span_ref:.0f} s")
    print(f"photos > 8 s after the one before: simulated {slow_got:.3f}, recorded {slow_ref:.3f}")
    # Over seeds 3-7 the simulated leg took 1348-1486 s (mean 1417 s) and 8.7-17.4 % of its
    # photos were slow; before the velocity error was modelled it took 1210 s, with 0.4 %.
    assert 0.93 * span_ref <= span_got <= 1.12 * span_ref
    assert 0.5 * slow_ref <= slow_got <= 2.0 * slow_ref
    assert abs(np.median(np.diff(got)) - np.median(np.diff(ref))) <= 0.5


def test_the_flight_time_estimate_is_what_the_vehicle_flies(
    raw_flight: tuple[SimVehicle, list[object]],
) -> None:
    """Take-off to landing against the estimate the mission checks use (with PX4's own
    MIS_YAW_ERR, as the raw vehicle flies): the plan's own figure, from a formula without
    turns or PX4's approach, was 933 s for this mission."""
    sim, _ = raw_flight
    said = {text: t for t, _, text in sim.statustexts_log}
    flown = said["Landing detected"] - said["Takeoff detected"]
    plan = read_plan(FLIGHT / "mission.plan")
    cfg = replace(
        config_for_plan(Config(), read_mission(FLIGHT / "mission.plan")),
        "flight",
        vehicle_params=(("MIS_YAW_ERR", 12.0), ("MIS_YAW_TMT", -1.0)),
    )
    _, estimated = check_items(
        plan.items, plan.home_lat_lon_amsl, cfg, LocalFrame(Origin.from_site(cfg.site))
    )
    print(f"take-off to landing: flown {flown:.0f} s, estimated {estimated:.0f} s")
    assert abs(estimated - flown) <= 0.1 * flown


def test_vertical_offset_is_the_home_set_from_noisy_gps(
    raw_flight: tuple[SimVehicle, list[object]],
) -> None:
    sim, captures = raw_flight
    planned = read_mission(FLIGHT / "mission.plan").home_alt_amsl_m
    updates = sim.nav.home_updates
    assert [why for _, why, _ in updates][:2] == ["arming", "take-off"]  # as PX4 (2953, 2954)
    arming, takeoff = updates[0][2], updates[1][2]
    assert arming != takeoff
    assert abs(arming - planned) < 2.0 and abs(takeoff - planned) < 2.0  # sigma 0.5 m
    got = _figures_of(captures, takeoff)
    ref = recorded_figures()
    # recorded: -0.45 m against the plan, ~0 against the home at take-off
    assert abs(ref.vertical_vs_plan_m.mean() - (ref.home_amsl_m - planned)) <= 0.1
    assert abs(got.vertical_vs_plan_m.mean() - (takeoff - planned)) <= 0.1
    assert abs(got.vertical_vs_home_m.mean()) <= 0.1


def test_vertical_scatter_at_the_trigger_matches_the_recording(
    raw_flight: tuple[SimVehicle, list[object]],
) -> None:
    """PX4 brakes into a photo's altitude as into its position and its estimate wanders
    vertically too: against the home at take-off, the recorded photos scatter 0.17 m (0.13 m
    after a level leg), sit 0.17 m low after a climb of over 1 m and 0.17 m high after such a
    descent. A vehicle that holds its altitude exactly (std 0.004 m, as this one did) is kinder."""
    sim, captures = raw_flight
    got = _figures_of(captures, sim.nav.home_updates[1][2])
    ref = recorded_figures()
    print("vertical vs home: PX4", _vertical(ref), "| simulated", _vertical(got))
    assert abs(got.vertical_vs_home_m.std() - ref.vertical_vs_home_m.std()) <= 0.05
    for f in (ref, got):
        level = np.abs(f.climb_m) < 0.2
        assert 0.08 <= f.vertical_vs_home_m[level].std() <= 0.2
        assert -0.35 <= f.vertical_vs_home_m[f.climb_m > 1.0].mean() <= -0.1
        assert 0.03 <= f.vertical_vs_home_m[f.climb_m < -1.0].mean() <= 0.3


def _vertical(f: PhotoFigures) -> str:
    v, c = f.vertical_vs_home_m, f.climb_m
    return (
        f"std {v.std():.3f} m, level legs {v[np.abs(c) < 0.2].std():.3f} m, after climbs "
        f"{v[c > 1.0].mean():+.3f} m, after descents {v[c < -1.0].mean():+.3f} m"
    )
