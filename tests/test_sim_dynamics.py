"""Multicopter kinematics of the simulator: limits hold, setpoints are reached, noise is seeded."""

from __future__ import annotations

import math
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st

from avr_mission.config import SimConfig
from avr_mission.sim.dynamics import Multicopter, Setpoint
from avr_mission.sim.gimbal import Gimbal, euler_to_quaternion
from avr_mission.sim.params import Params

DT = 0.02


def calm(**kwargs: Any) -> SimConfig:
    """No estimator error: the vehicle flies exactly where it believes it is."""
    return SimConfig(gps_noise_m=0.0, velocity_bias_m_s=0.0, climb_bias_m_s=0.0, **kwargs)


def fly(body: Multicopter, sp: Setpoint, seconds: float) -> list[tuple[float, ...]]:
    trace: list[tuple[float, ...]] = []
    for _ in range(int(seconds / DT)):
        prev_v = list(body.vel_enu_m_s)
        prev_yaw = body.yaw_deg
        body.step(DT, sp, armed=True)
        acc_h = math.hypot(body.vel_enu_m_s[0] - prev_v[0], body.vel_enu_m_s[1] - prev_v[1]) / DT
        dyaw = abs((body.yaw_deg - prev_yaw + 180) % 360 - 180) / DT
        trace.append((body.ground_speed_m_s, body.vel_enu_m_s[2], acc_h, dyaw))
    return trace


@settings(max_examples=15, deadline=None)
@given(
    x=st.floats(-60, 60),
    y=st.floats(-60, 60),
    z=st.floats(2, 30),
    speed=st.floats(1, 15),
    yaw=st.floats(0, 359),
)
def test_limits_hold_and_the_setpoint_is_reached(x, y, z, speed, yaw):
    cfg = calm()
    body = Multicopter(cfg)
    sp = Setpoint((x, y, z), speed, yaw_deg=yaw, climb_m_s=3.0, descend_m_s=1.5)
    trace = fly(body, sp, math.dist((0, 0, 0), (x, y, z)) / min(speed, 1.5) + 15.0)
    assert max(t[0] for t in trace) <= min(speed, cfg.max_speed_m_s) + 1e-6
    assert max(t[1] for t in trace) <= cfg.max_climb_m_s + 1e-6
    assert max(t[2] for t in trace) <= cfg.max_accel_m_s2 + 1e-6
    assert max(t[3] for t in trace) <= cfg.max_yaw_rate_deg_s + 1e-6
    assert math.dist(body.pos_enu_m, (x, y, z)) < 0.05
    assert abs((body.yaw_deg - yaw + 180) % 360 - 180) < 0.01


def test_wind_is_rejected_after_a_transient():
    body = Multicopter(calm(wind_m_s=(4.0, -2.0)))
    sp = Setpoint((0.0, 0.0, 10.0), 5.0)
    fly(body, sp, 5.0)
    assert math.dist(body.pos_enu_m, (0.0, 0.0, 10.0)) > 0.15  # the wind pushed it away
    fly(body, sp, 30.0)
    assert math.dist(body.pos_enu_m, (0.0, 0.0, 10.0)) < 0.05
    assert abs(body.roll_deg) + abs(body.pitch_deg) > 1.0  # leaning into the wind


def test_battery_drains_in_flight_and_idles_on_the_ground():
    cfg = calm(battery_capacity_s=100.0)
    body = Multicopter(cfg)
    for _ in range(50):
        body.step(DT, None, armed=True)
    assert body.battery_fraction > 0.999
    fly(body, Setpoint((0.0, 0.0, 5.0), 5.0), 10.0)
    assert 0.88 < body.battery_fraction < 0.92


def test_estimator_error_has_the_configured_size_and_is_seeded():
    def run(seed: int) -> tuple[float, list[float]]:
        body = Multicopter(SimConfig(gps_noise_m=0.5, seed=seed))
        errs = []
        for _ in range(20000):
            body.step(DT, None, armed=False)
            errs.append(body.est_pos_enu_m[0] - body.pos_enu_m[0])
        return math.sqrt(sum(e * e for e in errs) / len(errs)), errs[-5:]

    rms, tail = run(1)
    assert 0.3 < rms < 0.7
    assert run(1)[1] == tail and run(2)[1] != tail


def test_the_velocity_error_makes_a_holding_vehicle_wander_about_its_setpoint():
    """PX4's estimated velocity is off by a slowly changing error (0.2 m/s); the velocity loop
    holds the estimate, so a vehicle told to hold a point drifts and is pulled back at
    MPC_XY_TRAJ_P: its estimate is outside a 0.5 m acceptance radius a good part of the time
    (28-33 % over three seeds), which is why PX4 can take seconds to accept a waypoint."""

    def run(seed: int, sigma: float) -> list[float]:
        body = Multicopter(SimConfig(gps_noise_m=0.0, velocity_bias_m_s=sigma, seed=seed), Params())
        body.pos_enu_m = [0.0, 0.0, 10.0]
        body.on_ground = False
        sp = Setpoint((0.0, 0.0, 10.0), 5.0, yaw_deg=0.0)
        off = []
        for _ in range(30_000):  # 10 min
            body.step(DT, sp, armed=True)
            est = body.est_pos_enu_m
            off.append(math.hypot(est[0], est[1]))
        return off

    off = run(1, 0.2)
    share = sum(d > 0.5 for d in off) / len(off)
    assert 0.15 < share < 0.5
    assert max(off) < 3.0
    assert run(1, 0.2)[-5:] == off[-5:] and run(2, 0.2)[-5:] != off[-5:]  # seeded
    assert max(run(1, 0.0)) < 1e-9  # no error: it holds the point exactly


def test_gimbal_slews_at_its_rate_and_reports_the_commanded_angles():
    g = Gimbal(slew_deg_s=90.0)
    g.configure(-2, -2, (1, 1))
    assert g.pitch_yaw(-90.0, 30.0, 12, (1, 1))
    g.step(0.5)
    assert (g.pitch_deg, g.yaw_deg) == (-45.0, 30.0)
    g.step(0.5)
    assert g.pitch_deg == -90.0
    w, _, y, _ = euler_to_quaternion(0.0, -45.0, 0.0)
    assert (round(w, 4), round(y, 4)) == (0.9239, -0.3827)  # PX4's recorded q for -45
    g.configure(-3, -3, (9, 9))  # someone else cannot release it
    assert g.primary == (1, 1)
    assert not g.pitch_yaw(0.0, 0.0, 12, (245, 190))


@settings(max_examples=25, deadline=None)
@given(length=st.floats(1.0, 60.0), bearing=st.floats(0.0, 359.0), bias=st.floats(0.0, 0.4))
def test_a_long_leg_stops_at_its_waypoint_as_px4_brakes(length, bearing, bias):
    # PX4 brakes before a stop on a jerk-limited trajectory: it neither passes the waypoint nor
    # its cruise speed. A vehicle that braked at a constant deceleration and met the jerk limit
    # only when it got there ran 0.3 m past a 12 m leg's waypoint at 5.1 m/s, and 1.4 m past a
    # 14 m one with a velocity error of 0.4 m/s (2 sigma), so its photo there was off by that
    # after the 1 s hold: what failed test_dropped_triggers_are_reflown_before_landing in CI.
    cfg = calm()
    body = Multicopter(cfg, Params({}))
    body.pos_enu_m = [0.0, 0.0, 20.0]
    body.on_ground = False
    ux, uy = math.sin(math.radians(bearing)), math.cos(math.radians(bearing))
    body._vel_error_m_s = [-bias * ux, -bias * uy, 0.0]  # the true velocity runs ahead by ``bias``
    goal = (length * ux, length * uy, 20.0)
    sp = Setpoint(goal, 5.0, yaw_deg=bearing)
    along, speed, arrived = [], [], None
    for i in range(int((length / 2.0 + 15.0) / DT)):
        body.step(DT, sp, armed=True)
        p = body.est_pos_enu_m
        along.append(p[0] * ux + p[1] * uy)
        speed.append(body.ground_speed_m_s)
        if arrived is None and math.hypot(goal[0] - p[0], goal[1] - p[1]) <= 0.5:
            arrived = i
    assert arrived is not None
    end_of_hold = along[min(arrived + int(1.0 / DT), len(along) - 1)]
    assert abs(end_of_hold - length) <= 0.5  # still within the acceptance radius
    if bias == 0.0:
        assert max(along) <= length + 0.05
    assert max(speed) <= 5.0 + abs(bias) + 0.05


@settings(max_examples=10, deadline=None)
@given(step=st.sampled_from([-3.5, -2.0, 2.0, 3.5]), across=st.floats(0.0, 2.0))
def test_a_photos_altitude_is_braked_into_as_px4_does(step, across):
    # PX4's jerk-limited trajectory brakes into a new altitude as into a position (MPC_ACC_UP_MAX,
    # MPC_ACC_DOWN_MAX, MPC_JERK_AUTO), so the last half metre takes seconds: after a 2 m step
    # between photos the recording is still 0.3-0.5 m away at 3 s and 0.1-0.3 m at 4 s, when
    # PX4 has accepted the waypoint (NAV_MC_ALT_RAD 0.8 m) and held it for 1 s. A vehicle that
    # closed in at 1.8 /s was 0.04 m away at 3 s: every photo sat at its planned height.
    cfg = calm()
    body = Multicopter(cfg, Params({}))
    body.pos_enu_m = [0.0, 0.0, 20.0]
    body.on_ground = False
    sp = Setpoint((across, 0.0, 20.0 + step), 5.0, climb_m_s=3.0, descend_m_s=1.5)
    fly(body, sp, 3.0)
    assert 0.1 * abs(step) <= abs(20.0 + step - body.pos_enu_m[2]) <= 0.35 * abs(step)
    fly(body, sp, 12.0)
    assert abs(20.0 + step - body.pos_enu_m[2]) < 0.02
