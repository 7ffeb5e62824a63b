"""Splitting long tours for the flight-time budget: consecutive photos, home to home, each
mission within budget, blocked legs flown over the top."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from avr_mission.export import prepare_missions, write_missions
from avr_mission.export.items import MAV_CMD_NAV_TAKEOFF, MAV_CMD_NAV_WAYPOINT
from avr_mission.export.qgc import read_plan
from avr_mission.export.split import usable_budget_s
from avr_mission.export.timing import (
    ACCEPTANCE_WAIT_S,
    RADII_M,
    arrival_waits_s,
    flight_time_s,
    horizontal_time_s,
    leg_times_s,
    motions,
)
from avr_mission.export.validate import validate_plan_file
from tests.test_export_fixtures import make_config, ring_plan

TOWER_EN = np.array([20.0, 15.0])
TOWER_RADIUS_M = 5.0
TOWER_TOP_M = 18.0


def tower_check(enu: np.ndarray) -> list[tuple[int, str]]:
    """Flags every path point that ends a leg passing through a cylindrical tower."""
    out = []
    for k in range(1, len(enu)):
        s = np.linspace(0.0, 1.0, 400)[:, None]
        pts = enu[k - 1] + s * (enu[k] - enu[k - 1])
        hit = (np.linalg.norm(pts[:, :2] - TOWER_EN, axis=1) < TOWER_RADIUS_M) & (
            pts[:, 2] < TOWER_TOP_M
        )
        if hit.any():
            out.append((k, "leg passes through the tower"))
    return out


def test_timing_tables_fly_each_motion_as_the_simulated_px4() -> None:
    cfg = make_config(planning={"cruise_speed_m_s": 5.0}, mission={"accel_m_s2": 3.0})
    m = motions(cfg)
    # past the tables a longer leg adds its excess at cruise speed; never quicker for longer
    t = horizontal_time_s([100.0, 200.0], cfg)
    assert t[1] - t[0] == pytest.approx(100.0 / 5.0, rel=1e-6)
    assert np.all(np.diff(m.horizontal(np.linspace(0.0, 150.0, 301))) >= 0.0)
    # a 2 m hop: PX4 pauses, starts under its jerk limit and creeps in at MPC_XY_TRAJ_P, far
    # slower than the closed formula 2 sqrt(d / a) (1.6 s)
    assert float(horizontal_time_s(2.0, cfg)) > 3.0
    assert 0.3 <= m.acceptance_wait_s <= 1.5  # the wandering estimate, at 0.5 m
    # a turn in place at MPC_YAWRAUTO_MAX (45 deg/s), settled within MIS_YAW_ERR (1 deg)
    assert 3.5 <= float(m.turn(180.0)) <= 6.0
    nan = math.nan
    path = [[0, 0, 10], [0, 0, 40], [0, 0, 10], [100, 0, 10], [100, 0, 10]]
    legs = leg_times_s(path, cfg, [nan, nan, nan, 0.0, 180.0])
    wait = m.acceptance_wait_s
    # at the climb speed, plus PX4's jerk-limited start (1.7 s to 3 m/s at MPC_JERK_AUTO 4) and
    # its braking into the altitude (MPC_ACC_UP_MAX), about 2.5 s in all
    assert 30.0 / 3.0 + 0.5 <= legs[0] - wait <= 30.0 / 3.0 + 3.5
    assert legs[1] - wait == pytest.approx(30.0 / 1.0, abs=1.5)  # descent speed
    assert legs[2] == pytest.approx(float(t[0]) + wait)
    assert legs[3] == pytest.approx(float(m.turn(180.0)))  # turning in place: no wait
    t_all = flight_time_s(path, [0, 0, 0, 2.0, 1.0], cfg, (0, 0, 0))
    # climb to the first point, the legs, holds and delays, back home (100 m), land
    legs_s = float(leg_times_s(path, cfg).sum())
    assert t_all == pytest.approx(10 / 3.0 + legs_s + 3.0 + float(t[0]) + 10 / 1.0)


def test_the_acceptance_wait_is_what_the_wandering_vehicle_takes() -> None:
    """The table tools/acceptance_wait.py measured (3000 arrivals) against 300 seeded
    arrivals of today's simulated vehicle: a change to its estimator errors shows here."""
    assert RADII_M[1] == 0.5
    waits = arrival_waits_s(make_config(), 0.5, 300)
    assert abs(float(waits.mean()) - ACCEPTANCE_WAIT_S[1]) <= 0.3
    assert float(np.median(waits)) < 0.5 * ACCEPTANCE_WAIT_S[1]  # heavy-tailed: rare long waits
    assert list(ACCEPTANCE_WAIT_S) == sorted(ACCEPTANCE_WAIT_S, reverse=True)  # wider: sooner


def test_split_missions_cover_the_photos_in_order_each_within_budget(tmp_path: Path) -> None:
    cfg = make_config(mission={"flight_time_budget_s": 200.0, "battery_reserve_fraction": 0.25})
    plan = ring_plan(cfg, n_views=24, radius_m=60.0)
    paths = write_missions(plan, cfg, tmp_path)
    plans = [p for p in paths if p.suffix == ".plan"]
    assert len(plans) >= 2
    assert [p.name for p in plans] == [f"mission_{k}.plan" for k in range(1, len(plans) + 1)]
    usable = usable_budget_s(cfg)
    assert usable == 150.0
    photos: list[int] = []
    for k, p in enumerate(plans, start=1):
        q = validate_plan_file(p, cfg)  # re-check as before upload: every rule, budget too
        meta = json.loads(p.read_text())["avrMission"]
        assert (meta["missionIndex"], meta["missionCount"]) == (k, len(plans))
        assert 0 < meta["estimatedFlightTime_s"] <= usable
        assert q.items[0].command == MAV_CMD_NAV_TAKEOFF
        last_wp = [it for it in q.items if it.command == MAV_CMD_NAV_WAYPOINT][-1]
        assert (last_wp.params[4], last_wp.params[5]) == pytest.approx(
            q.home_lat_lon_amsl[:2], abs=1e-9
        )
        assert q.photos, "no empty mission"
        photos += q.photo_view_ids
    assert photos == plan.photo_order
    # the split was needed: one mission would not fit
    single = make_config()
    whole, _ = prepare_missions(plan, single)
    assert len(whole) == 1 and whole[0].estimated_flight_time_s > usable
    assert len(plans) >= math.ceil(whole[0].estimated_flight_time_s / usable) - 1


def test_first_and_last_missions_keep_the_planned_way_out_and_home(tmp_path: Path) -> None:
    cfg = make_config(mission={"flight_time_budget_s": 160.0})
    plan = ring_plan(cfg, n_views=16, radius_m=50.0)
    missions, _ = prepare_missions(plan, cfg)
    assert len(missions) >= 2
    # the tour's transit after every 4th view survives inside its mission
    planned_transits = [w.position_enu_m for w in plan.waypoints[1:-1] if w.view_id is None]
    flown = np.vstack([m.path_enu_m for m in missions])
    for p in planned_transits:
        assert np.linalg.norm(flown - p, axis=1).min() < 1e-3


def test_blocked_straight_legs_go_over_the_top(tmp_path: Path) -> None:
    """A tower stands between home and the views; the planner's own way out and home climb
    over it (transits at 24 m); the split missions' own legs must do the same."""
    from avr_mission.model import Waypoint

    cfg = make_config(mission={"flight_time_budget_s": 150.0})
    plan = ring_plan(cfg, n_views=24, radius_m=15.0, z_m=12.0, center_en=(60.0, 45.0))
    plan.waypoints.insert(1, Waypoint((0.0, 0.0, 24.0)))
    plan.waypoints.insert(len(plan.waypoints) - 1, Waypoint((0.0, 0.0, 24.0)))
    assert tower_check(np.array([w.position_enu_m for w in plan.waypoints[1:-1]])) == []
    paths = write_missions(plan, cfg, tmp_path, path_check=tower_check)  # validated with it
    missions, _ = prepare_missions(plan, cfg, path_check=tower_check)
    assert len(missions) >= 2
    over = [
        m
        for m in missions[1:]
        if np.any(
            np.isclose(m.path_enu_m[1:3, 2], 24.0)
            & (np.linalg.norm(m.path_enu_m[1:3, :2], axis=1) < 1e-6)
        )
    ]
    assert over, "a later mission must climb over the tower on its way out"
    for m in missions:
        assert tower_check(m.path_enu_m) == []
    for m in over:  # it climbed because the straight leg to its first view is blocked
        assert tower_check(np.array([m.path_enu_m[0], m.path_enu_m[3]])) != []
    assert len([p for p in paths if p.suffix == ".plan"]) == len(missions)
    for p in paths:
        if p.suffix == ".plan":
            validate_plan_file(p, cfg, path_check=tower_check)
            assert read_plan(p).photos
