"""Flight-time estimate of a mission, the one formula used by splitting and validation.

Every waypoint is flown as a stop. A leg has three motions from rest, which PX4 flies at once
and accepts when all are done: the horizontal distance (within the acceptance radius), the
height change (within NAV_MC_ALT_RAD) and the turn to the waypoint's heading (within
MIS_YAW_ERR, given up after MIS_YAW_TMT). A leg takes the longest of the three.

Each motion's time against its size comes from a table made by stepping the simulated
vehicle's dynamics (:mod:`avr_mission.sim.dynamics`, calibrated against the recorded PX4 v1.15
flight in ``px4-reference``): the re-planning pause after each new setpoint, the jerk- and
acceleration-limited start, the cruise and PX4's slow proportional approach (MPC_XY_TRAJ_P).
The tables take the mission's cruise speed, ``mission.accel_m_s2`` as MPC_ACC_HOR, its climb
and descent speeds, the executor's MIS_YAW_ERR and MIS_YAW_TMT (``flight.vehicle_params``)
and PX4's defaults for the rest. Every stop after a move also waits for PX4's wandering estimate
to come within the acceptance radius: the mean over seeded arrivals with the estimator errors
of :class:`~avr_mission.config.SimConfig`'s defaults (0.96 s at 0.5 m, measured offline:
:data:`ACCEPTANCE_WAIT_S`).

Add the take-off climb, the holds and delays, the flight home and the landing. Wind is not
modelled: the battery reserve covers it.

On the recorded flight's 251 photo-to-photo legs this predicts 1419 s where PX4 took 1399 s
(by leg length: 1-2 m 5.39 s against 5.42 s flown, 4-8 m 7.35 s against 5.94 s, 10 legs).
The closed formula it replaced (``d / v + v / a`` per leg, no turns) estimated the whole
mission at 933 s, and PX4 flew its mission leg in 1437 s.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from avr_mission.config import Config, SimConfig
from avr_mission.errors import ConfigError

STEP_S = 0.02
"""Step of the tabulated motions (the simulated vehicle's own step)."""
_TABLE_MAX_M = 64.0
"""Longest tabulated distance or height change; longer ones add the excess at full speed."""
_LIMIT_S = 600.0
"""A motion not done after this long is taken as this long (a vehicle that never settles)."""
_ALT_RAD_M = 0.8
"""PX4's NAV_MC_ALT_RAD: the height counts as reached within this."""
_SAME_PLACE_M = 0.01
"""A point this close to the last one is reached as soon as the last one is."""
_WAIT_LEG_M = 2.0
RADII_M = (0.25, 0.5, 1.0, 2.0, 4.0)
ACCEPTANCE_WAIT_S = (3.80, 0.96, 0.01, 0.0, 0.0)
"""Mean wait PX4's wandering estimate adds before a stop's acceptance radius (``RADII_M``) is
reached, seconds, as ``tools/acceptance_wait.py`` measured it (3000 seeded arrivals per radius;
the radii of 2 and 4 m came out at -0.12 and -0.22 s and are kept at 0). The waits are
heavy-tailed (at 0.5 m: median 0.21 s, p90 3.94 s), so a few hundred arrivals give too small
a mean: 0.73 s from 48."""
_PX4_YAW_ERR_DEG = 12.0
_PX4_YAW_TMT_S = -1.0


def _speeds(cfg: Config) -> tuple[float, float, float, float]:
    m = cfg.mission
    for key in ("climb_speed_m_s", "descent_speed_m_s", "accel_m_s2"):
        if getattr(m, key) <= 0:
            raise ConfigError(f"{cfg.source}: mission.{key} = {getattr(m, key)}: must be > 0")
    return cfg.planning.cruise_speed_m_s, m.accel_m_s2, m.climb_speed_m_s, m.descent_speed_m_s


@dataclasses.dataclass(frozen=True)
class Motions:
    """Time of each motion of a stop-to-stop leg against its size, tabulated."""

    size_m: NDArray[np.float64]
    """(k,) distances and height changes of the tables, metres."""
    horizontal_s: NDArray[np.float64]
    up_s: NDArray[np.float64]
    down_s: NDArray[np.float64]
    turn_deg: NDArray[np.float64]
    """(j,) heading changes of the turn table, degrees (0..180)."""
    turn_s: NDArray[np.float64]
    acceptance_wait_s: float
    """Mean time PX4's wandering estimate adds before a stop's acceptance radius is reached."""
    speeds_m_s: tuple[float, float, float]
    """(cruise, climb, descent): the slope of each table past its end."""
    yaw_timeout_s: float
    """MIS_YAW_TMT: the heading is given up on this long after the position is reached (<= 0:
    never)."""

    def horizontal(self, d_m: ArrayLike) -> NDArray[np.float64]:
        return _lookup(self.size_m, self.horizontal_s, self.speeds_m_s[0], d_m)

    def vertical(self, dz_m: ArrayLike) -> NDArray[np.float64]:
        dz = np.asarray(dz_m, dtype=np.float64)
        up = _lookup(self.size_m, self.up_s, self.speeds_m_s[1], np.maximum(dz, 0.0))
        down = _lookup(self.size_m, self.down_s, self.speeds_m_s[2], np.maximum(-dz, 0.0))
        return np.where(dz >= 0.0, up, down)

    def turn(self, dyaw_deg: ArrayLike) -> NDArray[np.float64]:
        d = np.abs(np.asarray(dyaw_deg, dtype=np.float64))
        return np.interp(np.nan_to_num(d, nan=0.0), self.turn_deg, self.turn_s)


def _lookup(
    size: NDArray[np.float64], t: NDArray[np.float64], slope_m_s: float, x: ArrayLike
) -> NDArray[np.float64]:
    x = np.asarray(x, dtype=np.float64)
    inside = np.interp(np.minimum(x, size[-1]), size, t)
    return inside + np.maximum(x - size[-1], 0.0) / slope_m_s


@dataclasses.dataclass(frozen=True)
class _Vehicle:
    """What a tabulated leg is flown with."""

    cruise_m_s: float
    accel_m_s2: float
    climb_m_s: float
    descent_m_s: float
    acceptance_m: float
    yaw_err_deg: float


def _vehicle(cfg: Config, acceptance_m: float | None = None) -> _Vehicle:
    v, a, up, down = _speeds(cfg)
    params = dict(cfg.flight.vehicle_params)
    acc = cfg.mission.acceptance_radius_m if acceptance_m is None else acceptance_m
    return _Vehicle(v, a, up, down, acc, float(params.get("MIS_YAW_ERR", _PX4_YAW_ERR_DEG)))


def _fly_leg(
    veh: _Vehicle, target: tuple[float, float, float], yaw_deg: float, seed: int | None = None
) -> float:
    """Seconds from rest until PX4 would accept a waypoint at ``target`` (ENU offset, metres)
    with heading ``yaw_deg``: the calm simulated vehicle, or with ``seed`` the one with PX4's
    estimator errors (SimConfig's defaults), drawn from their steady spread."""
    from avr_mission.sim.dynamics import Multicopter, Setpoint, wrap_180
    from avr_mission.sim.params import Params

    px4 = SimConfig()
    sim = dataclasses.replace(
        px4,
        gps_noise_m=0.0 if seed is None else px4.gps_noise_m,
        velocity_bias_m_s=0.0 if seed is None else px4.velocity_bias_m_s,
        climb_bias_m_s=0.0 if seed is None else px4.climb_bias_m_s,
        seed=0 if seed is None else seed,
        wind_m_s=(0.0, 0.0),
        max_speed_m_s=max(veh.cruise_m_s, px4.max_speed_m_s),
        max_climb_m_s=max(veh.climb_m_s, veh.descent_m_s),
        max_accel_m_s2=max(veh.accel_m_s2, px4.max_accel_m_s2),
    )
    body = Multicopter(sim, Params({"MPC_ACC_HOR": veh.accel_m_s2}))
    body.pos_enu_m = [0.0, 0.0, 100.0]
    body.on_ground = False
    body.draw_estimator_errors()
    goal = (target[0], target[1], 100.0 + target[2])
    sp = Setpoint(
        goal, veh.cruise_m_s, yaw_deg=yaw_deg, climb_m_s=veh.climb_m_s, descend_m_s=veh.descent_m_s
    )
    t = 0.0
    while t < _LIMIT_S:
        p = body.est_pos_enu_m
        if (
            math.hypot(goal[0] - p[0], goal[1] - p[1]) <= veh.acceptance_m
            and abs(goal[2] - p[2]) <= _ALT_RAD_M
            and abs(wrap_180(yaw_deg - body.yaw_deg)) < veh.yaw_err_deg
        ):
            return t
        body.step(STEP_S, sp, True)
        t += STEP_S
    return _LIMIT_S


def arrival_waits_s(cfg: Config, acceptance_m: float, samples: int) -> NDArray[np.float64]:
    """(samples,) float: what PX4's wandering estimate added to a leg at ``acceptance_m``,
    one seeded arrival each (``tools/acceptance_wait.py`` makes :data:`ACCEPTANCE_WAIT_S`)."""
    veh = _vehicle(cfg, acceptance_m)
    leg = (max(_WAIT_LEG_M, 4.0 * acceptance_m), 0.0, 0.0)  # a leg that ends outside the radius
    calm = _fly_leg(veh, leg, 0.0)
    waits = [_fly_leg(veh, leg, 0.0, seed) - calm for seed in range(samples)]
    return np.array(waits, dtype=np.float64)


def motions(cfg: Config) -> Motions:
    """The motion tables of ``cfg``'s mission (cached per set of speeds and acceptances)."""
    params = dict(cfg.flight.vehicle_params)
    return _motions(_vehicle(cfg), float(params.get("MIS_YAW_TMT", _PX4_YAW_TMT_S)))


@functools.lru_cache(maxsize=16)
def _motions(veh: _Vehicle, yaw_timeout_s: float) -> Motions:
    size = np.concatenate([[0.0], np.geomspace(0.1, _TABLE_MAX_M, 32)])
    turn = np.linspace(0.0, 180.0, 37)
    # A longer motion is never taken as quicker (a vehicle that overshoots a nearer point
    # and swings back into the acceptance radius can beat one that crawls into it).
    return Motions(
        size_m=size,
        horizontal_s=np.maximum.accumulate([_fly_leg(veh, (d, 0.0, 0.0), 0.0) for d in size]),
        up_s=np.maximum.accumulate([_fly_leg(veh, (0.0, 0.0, d), 0.0) for d in size]),
        down_s=np.maximum.accumulate([_fly_leg(veh, (0.0, 0.0, -d), 0.0) for d in size]),
        turn_deg=turn,
        turn_s=np.maximum.accumulate([_fly_leg(veh, (0.0, 0.0, 0.0), float(y)) for y in turn]),
        acceptance_wait_s=float(np.interp(veh.acceptance_m, RADII_M, ACCEPTANCE_WAIT_S)),
        speeds_m_s=(veh.cruise_m_s, veh.climb_m_s, veh.descent_m_s),
        yaw_timeout_s=yaw_timeout_s,
    )


def horizontal_time_s(distance_m: ArrayLike, cfg: Config) -> NDArray[np.float64]:
    """Stop-to-stop time over horizontal distances, (n,) float seconds."""
    return motions(cfg).horizontal(distance_m)


def leg_times_s(
    path_enu_m: ArrayLike, cfg: Config, yaw_deg: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Time of each leg of a path.

    Parameters
    ----------
    path_enu_m : (n, 3) float, ENU metres
    yaw_deg : (n,) float, optional
        Heading PX4 must reach at each point, degrees clockwise from north; NaN where none
        is set (a transit or the take-off point: the vehicle faces along its track there).

    Returns
    -------
    (n - 1,) float, seconds
    """
    m = motions(cfg)
    p = np.asarray(path_enu_m, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return np.zeros(0)
    delta = np.diff(p, axis=0)
    d_h = np.hypot(delta[:, 0], delta[:, 1])
    move = np.maximum(m.horizontal(d_h), m.vertical(delta[:, 2]))
    moved = np.hypot(d_h, delta[:, 2]) > _SAME_PLACE_M  # not a settle point at the last one
    move = move + np.where(moved, m.acceptance_wait_s, 0.0)
    if yaw_deg is None:
        return move
    turn = m.turn(_turns_deg(np.asarray(yaw_deg, dtype=np.float64), delta))
    if m.yaw_timeout_s > 0:
        turn = np.minimum(turn, move + m.yaw_timeout_s)
    out: NDArray[np.float64] = np.maximum(move, turn)
    return out


def _turns_deg(yaw_deg: NDArray[np.float64], delta: NDArray[np.float64]) -> NDArray[np.float64]:
    """(n - 1,) heading change into each point that sets one; 0 into the others."""
    track = np.degrees(np.arctan2(delta[:, 0], delta[:, 1]))
    out = np.zeros(len(delta))
    heading = yaw_deg[0] if math.isfinite(yaw_deg[0]) else math.nan
    for i in range(len(delta)):
        target = yaw_deg[i + 1]
        moved = math.hypot(delta[i, 0], delta[i, 1]) > 1.0
        if math.isfinite(target):
            if math.isfinite(heading):
                out[i] = abs((target - heading + 180.0) % 360.0 - 180.0)
            heading = target
        elif moved:
            heading = float(track[i])  # PX4's MPC_YAW_MODE 0: face along the track
    return out


def flight_time_s(
    path_enu_m: ArrayLike,
    holds_s: ArrayLike,
    cfg: Config,
    home_enu_m: Sequence[float],
    yaw_deg: ArrayLike | None = None,
) -> float:
    """Estimated flight time of a mission in seconds, from take-off to landing.

    Parameters
    ----------
    path_enu_m : (n, 3) float, ENU metres
        The take-off point (above home), then every waypoint in order.
    holds_s : (n,) float
        Time spent at each path point, seconds: its hold and the delays after it (the
        capture delay after a photo, the delay before return to launch after the last).
    home_enu_m : (3,) float
        Home on the ground, where the take-off starts and return to launch lands.
    yaw_deg : (n,) float, optional
        Heading at each path point (NaN where none is set), for the turns.
    """
    _, _, up, down = _speeds(cfg)
    p = np.asarray(path_enu_m, dtype=np.float64).reshape(-1, 3)
    home = np.asarray(home_enu_m, dtype=np.float64)
    takeoff = max(0.0, p[0, 2] - home[2]) / up
    legs = float(leg_times_s(p, cfg, yaw_deg).sum())
    back_m = float(np.hypot(*(p[-1, :2] - home[:2])))
    back = float(horizontal_time_s(back_m, cfg)) if back_m > 0 else 0.0
    landing = max(0.0, p[-1, 2] - home[2]) / down
    return takeoff + legs + float(np.sum(holds_s)) + back + landing
