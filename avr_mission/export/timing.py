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
of :class:`~avr_mission.config.SimConfig`'s defaults (0.7 s at 0.5 m).

Add the take-off climb, the holds and delays, the flight home and the landing. Wind is not
modelled: the battery reserve covers it.

On the recorded flight's 251 photo-to-photo legs this predicts 1345 s where PX4 took 1399 s.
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
_WAIT_SAMPLES = 48
"""Seeded arrivals whose mean gives the acceptance wait (its standard error is ~0.2 s)."""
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


def motions(cfg: Config) -> Motions:
    """The motion tables of ``cfg``'s mission (cached per set of speeds and acceptances)."""
    v, a, up, down = _speeds(cfg)
    params = dict(cfg.flight.vehicle_params)
    return _motions(
        v,
        a,
        up,
        down,
        cfg.mission.acceptance_radius_m,
        float(params.get("MIS_YAW_ERR", _PX4_YAW_ERR_DEG)),
        float(params.get("MIS_YAW_TMT", _PX4_YAW_TMT_S)),
    )


@functools.lru_cache(maxsize=16)
def _motions(
    cruise_m_s: float,
    accel_m_s2: float,
    climb_m_s: float,
    descent_m_s: float,
    acceptance_m: float,
    yaw_err_deg: float,
    yaw_timeout_s: float,
) -> Motions:
    from avr_mission.sim.dynamics import Multicopter, Setpoint, wrap_180
    from avr_mission.sim.params import Params

    calm = dataclasses.replace(
        SimConfig(),
        gps_noise_m=0.0,
        velocity_bias_m_s=0.0,
        wind_m_s=(0.0, 0.0),
        max_speed_m_s=max(cruise_m_s, SimConfig().max_speed_m_s),
        max_climb_m_s=max(climb_m_s, descent_m_s),
        max_accel_m_s2=max(accel_m_s2, SimConfig().max_accel_m_s2),
    )
    params = Params({"MPC_ACC_HOR": accel_m_s2})

    def fly(target: tuple[float, float, float], yaw_deg: float, sim: SimConfig = calm) -> float:
        body = Multicopter(sim, params)
        body.pos_enu_m = [0.0, 0.0, 100.0]
        body.on_ground = False
        body.draw_estimator_errors()
        sp = Setpoint(
            (target[0], target[1], 100.0 + target[2]),
            cruise_m_s,
            yaw_deg=yaw_deg,
            climb_m_s=climb_m_s,
            descend_m_s=descent_m_s,
        )
        t = 0.0
        while t < _LIMIT_S:
            p = body.est_pos_enu_m
            if (
                math.hypot(sp.pos_enu_m[0] - p[0], sp.pos_enu_m[1] - p[1]) <= acceptance_m
                and abs(sp.pos_enu_m[2] - p[2]) <= _ALT_RAD_M
                and abs(wrap_180(yaw_deg - body.yaw_deg)) < yaw_err_deg
            ):
                return t
            body.step(STEP_S, sp, True)
            t += STEP_S
        return _LIMIT_S

    size = np.concatenate([[0.0], np.geomspace(0.1, _TABLE_MAX_M, 32)])
    turn = np.linspace(0.0, 180.0, 37)
    # PX4's estimate wanders (SimConfig's defaults, calibrated against the recording), so the
    # acceptance radius takes longer to reach than the calm vehicle's: the mean over seeded
    # arrivals, added to every leg.
    legs = [
        fly((_WAIT_LEG_M, 0.0, 0.0), 0.0, _px4_noise(calm, seed)) for seed in range(_WAIT_SAMPLES)
    ]
    wait = max(0.0, float(np.mean(legs)) - fly((_WAIT_LEG_M, 0.0, 0.0), 0.0))
    # A longer motion is never taken as quicker (a vehicle that overshoots a nearer point
    # and swings back into the acceptance radius can beat one that crawls into it).
    return Motions(
        size_m=size,
        horizontal_s=np.maximum.accumulate([fly((d, 0.0, 0.0), 0.0) for d in size]),
        up_s=np.maximum.accumulate([fly((0.0, 0.0, d), 0.0) for d in size]),
        down_s=np.maximum.accumulate([fly((0.0, 0.0, -d), 0.0) for d in size]),
        turn_deg=turn,
        turn_s=np.maximum.accumulate([fly((0.0, 0.0, 0.0), float(y)) for y in turn]),
        acceptance_wait_s=wait,
        speeds_m_s=(cruise_m_s, climb_m_s, descent_m_s),
        yaw_timeout_s=yaw_timeout_s,
    )


def _px4_noise(calm: SimConfig, seed: int) -> SimConfig:
    """``calm`` with the estimator errors of PX4 as recorded (SimConfig's defaults)."""
    px4 = SimConfig()
    return dataclasses.replace(
        calm,
        gps_noise_m=px4.gps_noise_m,
        velocity_bias_m_s=px4.velocity_bias_m_s,
        velocity_bias_tau_s=px4.velocity_bias_tau_s,
        seed=seed,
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
