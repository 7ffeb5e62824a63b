"""Multicopter kinematics for the simulated vehicle: a point mass under PX4-like limits.

Positions are ENU metres relative to home (x east, y north, z up); yaw is degrees clockwise
from north. The position controller turns a :class:`Setpoint` into a velocity demand with a
braking profile, tracks it under acceleration limits, and yaws under a rate limit. Wind pushes
the vehicle until the controller's wind estimate catches up, the battery drains with time
and air speed, and the estimator's horizontal position error (what GPS noise does to PX4's EKF) is a
seeded first-order Gauss-Markov process: the vehicle flies its *estimated* position to the
setpoint, so its true position is off by that error.

With a PX4 parameter table (:class:`~avr_mission.sim.params.Params`) the limits are PX4's, as
measured in ``px4-reference/project-mission-flight`` (PX4 v1.15.4 SIH, our 254-photo mission):

- horizontal acceleration MPC_ACC_HOR (3 m/s^2) with its rate of change limited by
  MPC_JERK_AUTO (4 m/s^3), cruise MPC_XY_CRUISE, and PX4's braking speed before a stop
  (:func:`braking_speed_m_s`), so a long leg ends without overshooting the waypoint: the
  recording's 12 m leg peaks at 3.9 m/s and takes 7.8 s to the 0.5 m radius (simulated 4.4 m/s,
  6.7 s; the braking of a constant deceleration overshot by 0.3 m at 5.1 m/s in 4.3 s);
- the last metres before a stop are flown at MPC_XY_TRAJ_P (0.5 /s) times the distance: the
  recording approaches a photo waypoint at 0.5 m/s from 0.9 m and 0.25 m/s at the trigger, so
  after a 0.5 m acceptance radius and a 1 s hold the vehicle is still 0.27 m (median) short;
  it sets off ``_START_DELAY_S`` after the setpoint moves on;
- vertically a trajectory brakes into the target altitude the same way (MPC_ACC_UP_MAX,
  MPC_ACC_DOWN_MAX, MPC_JERK_AUTO) and the vehicle tracks it at MPC_Z_P, against a climb-rate
  error (``SimConfig.climb_bias_m_s``): the recording's photos scatter 0.17 m about their
  height, 0.17 m low after a climb of over 1 m and high after a descent, and its take-off
  brakes into its altitude over the last 1.5 m;
- the yaw setpoint turns at MPC_YAWRAUTO_MAX (45 deg/s) and stops at the target, and the
  vehicle follows it with a limited yaw acceleration (``_YAW_ACCEL_DEG_S2``) that overshoots
  by 14 deg after a long turn, as ``vehicle_attitude`` shows at the photos taken off heading.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass
from typing import TYPE_CHECKING

from avr_mission.config import SimConfig

if TYPE_CHECKING:
    from avr_mission.sim.params import Params

GRAVITY_M_S2 = 9.80665
_POSITION_GAIN_1_S = 1.8
"""Proportional gain from position error to velocity demand near the setpoint."""
_VELOCITY_TAU_S = 0.25
"""Time constant of velocity tracking before the acceleration limit."""
_WIND_ESTIMATE_TAU_S = 2.0
"""How fast the controller learns the wind (integrator time constant)."""
_DRAG_1_S = 0.12
"""Linear drag: tilt needed to hold an air speed, as acceleration per m/s."""
_NOISE_TAU_S = 5.0
"""Correlation time of the estimator position error."""
_START_DELAY_S = 0.5
"""After the setpoint moves to a new waypoint the vehicle only coasts this long before it
accelerates: the recorded legs between photo waypoints take 0.5 s longer than a vehicle that
sets off at once (median 4.3 s from item start to the trigger for 1-2 m legs), and the
recorded speed in the first 0.5 s after a new setpoint stays at the arrival crawl (0.2 m/s)."""
_YAW_GAIN_1_S = 4.0
"""Yaw error to yaw-rate gain of the attitude loop (fitted to the recorded yaw traces)."""
_YAW_RATE_TAU_S = 0.1
"""Time constant of the yaw rate following its command."""
_YAW_ACCEL_DEG_S2 = 72.0
"""Largest change of the yaw rate: a 45 deg/s turn overshoots its target by 14 deg, peaks
0.5 s after crossing it and is back within 2 deg 0.8 s later, as ``vehicle_attitude`` shows
in the recording (fitted; PX4's MPC_YAWRAUTO_ACC is 60)."""


@dataclass
class Setpoint:
    """Where the position controller should take the vehicle."""

    pos_enu_m: tuple[float, float, float]
    """Target position, ENU metres from home (of the *estimated* position)."""
    speed_m_s: float
    """Horizontal cruise speed towards it, m/s."""
    arrive_speed_m_s: float = 0.0
    """Horizontal speed allowed on arrival (0 = stop there; > 0 = fly through)."""
    yaw_deg: float | None = None
    """Heading to hold, degrees clockwise from north; None = face along the track while moving
    (PX4's MPC_YAW_MODE 0) and keep the heading otherwise."""
    climb_m_s: float = 3.0
    """Largest upward speed, m/s."""
    descend_m_s: float = 1.5
    """Largest downward speed, m/s."""


def braking_speed_m_s(jerk: float, accel: float, distance_m: float, final_m_s: float) -> float:
    """The fastest a vehicle may fly ``distance_m`` before a point it must pass at ``final_m_s``
    (PX4's ``computeMaxSpeedFromDistance``): it brakes at ``accel`` after the 2 accel / jerk it
    takes to build that deceleration up, so v^2 + (4 accel^2 / jerk) v = 2 accel d + v_f^2.
    Without a jerk limit (``jerk`` infinite, or <= 0) that is v^2 = 2 accel d + v_f^2."""
    b = 4.0 * accel * accel / jerk if 0.0 < jerk < math.inf else 0.0
    c = 2.0 * accel * distance_m + final_m_s * final_m_s
    return max(0.5 * (-b + math.sqrt(b * b + 4.0 * c)), final_m_s)


def _limit_acceleration(
    acc: list[float],
    prev: list[float],
    short_m_s: float,
    limit_m_s2: float,
    jerk: float,
    dt_s: float,
) -> list[float]:
    """``acc`` (a horizontal or vertical acceleration demand) within ``limit_m_s2`` and, with a
    jerk limit (``jerk`` finite and > 0), within what that limit can take back by the time the
    velocity is ``short_m_s`` further on (PX4's jerk-limited trajectory does not overshoot its
    speed), changed from ``prev`` by no more than ``jerk`` x ``dt_s``."""
    jerk_limited = 0.0 < jerk < math.inf
    if jerk_limited:
        limit_m_s2 = min(limit_m_s2, math.sqrt(2.0 * jerk * short_m_s))
    size = math.hypot(*acc)
    if size > limit_m_s2:
        acc = [a * limit_m_s2 / size for a in acc]
    if jerk_limited and dt_s > 0:
        change = [a - p for a, p in zip(acc, prev, strict=True)]
        d = math.hypot(*change)
        if d > jerk * dt_s:
            acc = [p + c * jerk * dt_s / d for p, c in zip(prev, change, strict=True)]
    return acc


def _gauss_markov(
    value: float, dt_s: float, sigma: float, tau_s: float, rng: random.Random
) -> float:
    """One ``dt_s`` step of a first-order Gauss-Markov process of steady spread ``sigma`` and
    correlation time ``tau_s`` (unchanged, and no draw, when ``sigma`` <= 0)."""
    if sigma <= 0.0:
        return value
    a = dt_s / tau_s
    return value - value * a + sigma * math.sqrt(2.0 * a) * rng.gauss(0.0, 1.0)


def wrap_180(angle_deg: float) -> float:
    """Wrap an angle to [-180, 180) degrees."""
    return (angle_deg + 180.0) % 360.0 - 180.0


class Multicopter:
    """State and one-step integration of the simulated quadrotor.

    Parameters
    ----------
    cfg
        Limits, wind, noise and battery of the simulation.
    params
        PX4 parameters (MPC_ACC_HOR, MPC_JERK_AUTO, MPC_XY_TRAJ_P, MPC_YAWRAUTO_MAX), read at
        every step so a PARAM_SET takes effect at once; None: the limits of ``cfg`` alone.
    """

    def __init__(self, cfg: SimConfig, params: Params | None = None) -> None:
        self.cfg = cfg
        self.params = params
        self.pos_enu_m = [0.0, 0.0, 0.0]
        """True position, ENU metres from home."""
        self.vel_enu_m_s = [0.0, 0.0, 0.0]
        """True ground velocity, ENU m/s."""
        self.accel_enu_m_s2 = [0.0, 0.0, 0.0]
        """Last commanded acceleration, ENU m/s^2 (sets the tilt)."""
        self.yaw_deg = 0.0
        """Heading, degrees clockwise from north, in [0, 360)."""
        self.yaw_rate_deg_s = 0.0
        self.roll_deg = 0.0
        self.pitch_deg = 0.0
        """Body pitch, negative = nose down."""
        self.on_ground = True
        self.battery_fraction = 1.0
        """Remaining charge, 0..1."""
        self._last_target: tuple[float, float, float] | None = None
        self._since_target_s = 0.0
        self.yaw_sp_deg: float | None = None
        """The yaw setpoint after PX4's rate limit (None: none yet)."""
        self._wind_est = [0.0, 0.0]
        self._est_error_m = [0.0, 0.0, 0.0]
        self._vel_error_m_s = [0.0, 0.0, 0.0]
        self._z_traj: list[float] | None = None
        """PX4's vertical trajectory [altitude m, climb rate m/s] that the vehicle tracks at
        MPC_Z_P (None: on the ground; it starts from the vehicle's own state)."""
        self._rng = random.Random(cfg.seed)
        self._vel_rng = random.Random(f"{cfg.seed}/velocity")
        self._climb_rng = random.Random(f"{cfg.seed}/vertical velocity")

    # ------------------------------------------------------------------ estimates
    @property
    def est_pos_enu_m(self) -> tuple[float, float, float]:
        """Estimated position (true + estimator error), ENU metres: what PX4 reports."""
        p, e = self.pos_enu_m, self._est_error_m
        return (p[0] + e[0], p[1] + e[1], p[2] + e[2])

    @property
    def ground_speed_m_s(self) -> float:
        return math.hypot(self.vel_enu_m_s[0], self.vel_enu_m_s[1])

    def _param(self, name: str, fallback: float) -> float:
        return self.params[name] if self.params is not None else fallback

    @property
    def accel_limit_m_s2(self) -> float:
        """Horizontal acceleration limit: MPC_ACC_HOR, at most ``cfg.max_accel_m_s2``."""
        return min(self.cfg.max_accel_m_s2, self._param("MPC_ACC_HOR", self.cfg.max_accel_m_s2))

    def _vertical_accel_m_s2(self, upward: float) -> float:
        """Vertical acceleration limit towards ``upward``'s sign: MPC_ACC_UP_MAX up,
        MPC_ACC_DOWN_MAX down, at most ``cfg.max_accel_m_s2``."""
        name = "MPC_ACC_UP_MAX" if upward > 0 else "MPC_ACC_DOWN_MAX"
        return min(self.cfg.max_accel_m_s2, self._param(name, self.cfg.max_accel_m_s2))

    @property
    def yaw_rate_limit_deg_s(self) -> float:
        """Yaw rate of the setpoint: MPC_YAWRAUTO_MAX, at most ``cfg.max_yaw_rate_deg_s``."""
        cfg_max = self.cfg.max_yaw_rate_deg_s
        return min(cfg_max, self._param("MPC_YAWRAUTO_MAX", cfg_max))

    # ------------------------------------------------------------------ stepping
    def step(self, dt_s: float, sp: Setpoint | None, armed: bool) -> None:
        """Advance by ``dt_s`` simulated seconds towards ``sp`` (None = stay / idle)."""
        self._step_noise(dt_s)
        est = self.est_pos_enu_m
        if not armed or sp is None or (self.on_ground and sp.pos_enu_m[2] - est[2] <= 0.05):
            self._rest(dt_s, armed)
            return
        self.on_ground = False
        ex, ey, ez = (sp.pos_enu_m[0] - est[0], sp.pos_enu_m[1] - est[1], sp.pos_enu_m[2] - est[2])
        cfg = self.cfg
        acc_max = self.accel_limit_m_s2
        brake = 0.7 * acc_max
        dist_h = math.hypot(ex, ey)
        speed_h = min(sp.speed_m_s, cfg.max_speed_m_s)
        jerk = self._param("MPC_JERK_AUTO", math.inf)
        jerk_limited = math.isfinite(jerk) and jerk > 0
        v_h = min(
            speed_h,
            braking_speed_m_s(
                jerk, acc_max if jerk_limited else brake, dist_h, sp.arrive_speed_m_s
            ),
        )
        if sp.arrive_speed_m_s <= 0.0:
            v_h = min(v_h, self._param("MPC_XY_TRAJ_P", _POSITION_GAIN_1_S) * dist_h)
        if self.params is not None:
            if self._last_target != sp.pos_enu_m:
                self._last_target = sp.pos_enu_m
                self._since_target_s = 0.0
            self._since_target_s += dt_s
            if self._since_target_s < _START_DELAY_S:  # PX4 is still re-planning: coast
                v_h = min(v_h, self.ground_speed_m_s)
        vdx, vdy = (ex / dist_h * v_h, ey / dist_h * v_h) if dist_h > 1e-9 else (0.0, 0.0)
        up, down = min(sp.climb_m_s, cfg.max_climb_m_s), min(sp.descend_m_s, cfg.max_climb_m_s)
        if jerk_limited:
            vdz = self._track_vertical_trajectory(dt_s, sp.pos_enu_m[2], est[2], jerk, up, down)
        else:
            v_z_mag = min(math.sqrt(2.0 * brake * abs(ez)), _POSITION_GAIN_1_S * abs(ez))
            vdz = min(v_z_mag, up) if ez > 0 else -min(v_z_mag, down)
        # Track the demand in the air frame (the controller subtracts its wind estimate).
        wind_e, wind_n = cfg.wind_m_s
        air = [self.vel_enu_m_s[0] - wind_e, self.vel_enu_m_s[1] - wind_n, self.vel_enu_m_s[2]]
        air_cmd = [vdx - self._wind_est[0], vdy - self._wind_est[1], vdz]
        # the velocity loop holds the *estimated* velocity, off the true one by its error
        seen = [a + e for a, e in zip(air, self._vel_error_m_s, strict=True)]
        acc = [(c - a) / _VELOCITY_TAU_S for c, a in zip(air_cmd, seen, strict=True)]
        prev = self.accel_enu_m_s2
        acc[:2] = _limit_acceleration(
            acc[:2], prev[:2], math.dist(air_cmd[:2], seen[:2]), acc_max, jerk, dt_s
        )
        if jerk_limited:
            short_z = air_cmd[2] - seen[2]
            acc[2:] = _limit_acceleration(
                acc[2:], prev[2:], abs(short_z), self._vertical_accel_m_s2(short_z), jerk, dt_s
            )
        acc[2] = max(-cfg.max_accel_m_s2, min(cfg.max_accel_m_s2, acc[2]))
        air = [a + da * dt_s for a, da in zip(air, acc, strict=True)]
        self.vel_enu_m_s = [air[0] + wind_e, air[1] + wind_n, air[2]]
        self.accel_enu_m_s2 = acc
        for i in range(3):
            self.pos_enu_m[i] += self.vel_enu_m_s[i] * dt_s
        for i, w in enumerate((wind_e, wind_n)):
            self._wind_est[i] += (w - self._wind_est[i]) * min(1.0, dt_s / _WIND_ESTIMATE_TAU_S)
        if self.pos_enu_m[2] <= 0.0 and self.vel_enu_m_s[2] <= 0.0:
            self.pos_enu_m[2] = 0.0
            self.on_ground = True
            self.vel_enu_m_s = [0.0, 0.0, 0.0]
        self._step_yaw(dt_s, sp, math.hypot(vdx, vdy), (vdx, vdy))
        self._set_tilt(acc, air)
        self._drain(dt_s, in_air=not self.on_ground, air_speed_m_s=math.hypot(air[0], air[1]))

    def _track_vertical_trajectory(
        self, dt_s: float, target_m: float, est_m: float, jerk: float, up: float, down: float
    ) -> float:
        """The climb-rate demand of PX4's vertical control: a trajectory brakes into the target
        altitude as into a position (MPC_ACC_UP_MAX / MPC_ACC_DOWN_MAX, MPC_JERK_AUTO, no faster
        than ``up`` / ``down``), and the vehicle tracks it with its rate plus MPC_Z_P times the
        estimate's distance from it. The recording's 2 m steps between photos are 0.3-0.5 m
        short of their height at 3 s, and its estimate holds within 0.13 m (std) of a level
        photo's height against a climb-rate error of 0.11 m/s."""
        if self._z_traj is None:
            self._z_traj = [est_m, self.vel_enu_m_s[2]]
        z, v = self._z_traj
        gap = target_m - z
        want = braking_speed_m_s(jerk, self._vertical_accel_m_s2(gap), abs(gap), 0.0)
        want = min(want, up) if gap > 0 else -min(want, down)
        step = self._vertical_accel_m_s2(want - v) * dt_s
        v += max(-step, min(step, want - v))
        z += v * dt_s
        self._z_traj = [z, v]
        demand = v + self._param("MPC_Z_P", _POSITION_GAIN_1_S) * (z - est_m)
        return max(-down, min(up, demand))

    def _rest(self, dt_s: float, armed: bool) -> None:
        """On the ground (or idle): no motion; an armed vehicle still draws idle power."""
        self._z_traj = None
        if self.pos_enu_m[2] <= 0.05:
            self.pos_enu_m[2] = 0.0
            self.on_ground = True
        self.vel_enu_m_s = [0.0, 0.0, 0.0]
        self.accel_enu_m_s2 = [0.0, 0.0, 0.0]
        self.yaw_rate_deg_s = 0.0
        self.yaw_sp_deg = None
        self.roll_deg = self.pitch_deg = 0.0
        if armed:
            self._drain(dt_s, in_air=False, air_speed_m_s=0.0)

    def _step_yaw(
        self, dt_s: float, sp: Setpoint, track_speed_m_s: float, track: tuple[float, float]
    ) -> None:
        target = sp.yaw_deg
        if target is None and track_speed_m_s > 1.0:
            target = math.degrees(math.atan2(track[0], track[1]))
        if target is None:
            target = self.yaw_sp_deg if self.yaw_sp_deg is not None else self.yaw_deg
        if self.params is None:  # an ideal rate-limited yaw
            err = wrap_180(target - self.yaw_deg)
            max_step = self.cfg.max_yaw_rate_deg_s * dt_s
            step = max(-max_step, min(max_step, err))
            self.yaw_deg = (self.yaw_deg + step) % 360.0
            self.yaw_rate_deg_s = step / dt_s if dt_s > 0 else 0.0
            return
        # PX4: the setpoint turns at MPC_YAWRAUTO_MAX; the vehicle follows with a lag.
        if self.yaw_sp_deg is None:
            self.yaw_sp_deg = self.yaw_deg
        err_sp = wrap_180(target - self.yaw_sp_deg)
        max_step = self.yaw_rate_limit_deg_s * dt_s
        step = max(-max_step, min(max_step, err_sp))
        self.yaw_sp_deg = (self.yaw_sp_deg + step) % 360.0
        sp_rate = step / dt_s if dt_s > 0 else 0.0
        cmd = sp_rate + _YAW_GAIN_1_S * wrap_180(self.yaw_sp_deg - self.yaw_deg)
        d_rate = (cmd - self.yaw_rate_deg_s) * min(1.0, dt_s / _YAW_RATE_TAU_S)
        limit = _YAW_ACCEL_DEG_S2 * dt_s
        self.yaw_rate_deg_s += max(-limit, min(limit, d_rate))
        self.yaw_deg = (self.yaw_deg + self.yaw_rate_deg_s * dt_s) % 360.0

    def _set_tilt(self, acc: list[float], air: list[float]) -> None:
        """Roll and pitch that produce the horizontal acceleration plus drag compensation."""
        yaw = math.radians(self.yaw_deg)
        fx = acc[0] + _DRAG_1_S * air[0]
        fy = acc[1] + _DRAG_1_S * air[1]
        forward = fx * math.sin(yaw) + fy * math.cos(yaw)
        right = fx * math.cos(yaw) - fy * math.sin(yaw)
        self.pitch_deg = -math.degrees(math.atan2(forward, GRAVITY_M_S2))
        self.roll_deg = math.degrees(math.atan2(right, GRAVITY_M_S2))

    def _drain(self, dt_s: float, in_air: bool, air_speed_m_s: float) -> None:
        load = 0.05
        if in_air:
            load = 1.0 + 0.3 * (air_speed_m_s / max(self.cfg.max_speed_m_s, 1e-6)) ** 2
        self.battery_fraction = max(
            0.0, self.battery_fraction - load * dt_s / self.cfg.battery_capacity_s
        )

    def draw_estimator_errors(self) -> None:
        """Start the estimator's position and velocity errors from their steady spread (as if
        the vehicle had flown for a while) instead of zero."""
        for i in range(2):
            self._est_error_m[i] = self._rng.gauss(0.0, self.cfg.gps_noise_m)
            self._vel_error_m_s[i] = self._vel_rng.gauss(0.0, self.cfg.velocity_bias_m_s)
        self._vel_error_m_s[2] = self._climb_rng.gauss(0.0, self.cfg.climb_bias_m_s)

    def _step_noise(self, dt_s: float) -> None:
        cfg = self.cfg
        vel = self._vel_error_m_s
        for i in range(2):
            vel[i] = _gauss_markov(
                vel[i], dt_s, cfg.velocity_bias_m_s, cfg.velocity_bias_tau_s, self._vel_rng
            )
        vel[2] = _gauss_markov(
            vel[2], dt_s, cfg.climb_bias_m_s, cfg.climb_bias_tau_s, self._climb_rng
        )
        for i in range(2):  # horizontal; the altitude's GPS noise shows in the home instead
            self._est_error_m[i] = _gauss_markov(
                self._est_error_m[i], dt_s, cfg.gps_noise_m, _NOISE_TAU_S, self._rng
            )
