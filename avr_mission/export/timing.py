"""Flight-time estimate of a mission, the one formula used by splitting and validation.

Every waypoint is flown as a stop: a horizontal leg of length ``d`` at cruise speed ``v`` with
acceleration ``a`` takes ``d / v + v / a`` (``2 sqrt(d / a)`` when it is too short to reach
``v``); a vertical change takes ``dz / climb`` or ``|dz| / descent``; a leg takes the longer of
the two. Add the take-off climb, the holds, the delay before return to launch, the flight home
and the landing. Yaw turns and wind are not modelled: the battery reserve covers them.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from avr_mission.config import Config
from avr_mission.errors import ConfigError


def _speeds(cfg: Config) -> tuple[float, float, float, float]:
    m = cfg.mission
    for key in ("climb_speed_m_s", "descent_speed_m_s", "accel_m_s2"):
        if getattr(m, key) <= 0:
            raise ConfigError(f"{cfg.source}: mission.{key} = {getattr(m, key)}: must be > 0")
    return cfg.planning.cruise_speed_m_s, m.accel_m_s2, m.climb_speed_m_s, m.descent_speed_m_s


def horizontal_time_s(
    distance_m: ArrayLike, speed_m_s: float, accel_m_s2: float
) -> NDArray[np.float64]:
    """Stop-to-stop time over horizontal distances, (n,) float seconds."""
    d = np.asarray(distance_m, dtype=np.float64)
    full = d / speed_m_s + speed_m_s / accel_m_s2
    short = 2.0 * np.sqrt(d / accel_m_s2)
    return np.where(d >= speed_m_s**2 / accel_m_s2, full, short)


def leg_times_s(path_enu_m: ArrayLike, cfg: Config) -> NDArray[np.float64]:
    """Time of each leg of a path.

    Parameters
    ----------
    path_enu_m : (n, 3) float, ENU metres

    Returns
    -------
    (n - 1,) float, seconds
    """
    v, a, up, down = _speeds(cfg)
    p = np.asarray(path_enu_m, dtype=np.float64).reshape(-1, 3)
    if len(p) < 2:
        return np.zeros(0)
    delta = np.diff(p, axis=0)
    t_h = horizontal_time_s(np.hypot(delta[:, 0], delta[:, 1]), v, a)
    dz = delta[:, 2]
    t_v = np.where(dz >= 0.0, dz / up, -dz / down)
    t: NDArray[np.float64] = np.where(
        np.hypot(delta[:, 0], delta[:, 1]) > 0.0, np.maximum(t_h, t_v), t_v
    )
    return t


def flight_time_s(
    path_enu_m: ArrayLike, holds_s: ArrayLike, cfg: Config, home_enu_m: Sequence[float]
) -> float:
    """Estimated flight time of a mission in seconds, from take-off to landing.

    Parameters
    ----------
    path_enu_m : (n, 3) float, ENU metres
        The take-off point (above home), then every waypoint in order.
    holds_s : (n,) float
        Hold time at each path point, seconds.
    home_enu_m : (3,) float
        Home on the ground, where the take-off starts and return to launch lands.
    """
    v, a, up, down = _speeds(cfg)
    p = np.asarray(path_enu_m, dtype=np.float64).reshape(-1, 3)
    home = np.asarray(home_enu_m, dtype=np.float64)
    takeoff = max(0.0, p[0, 2] - home[2]) / up
    legs = float(leg_times_s(p, cfg).sum())
    back_m = float(np.hypot(*(p[-1, :2] - home[:2])))
    back = float(horizontal_time_s(back_m, v, a)) if back_m > 0 else 0.0
    landing = max(0.0, p[-1, 2] - home[2]) / down
    return takeoff + legs + float(np.sum(holds_s)) + cfg.mission.rtl_delay_s + back + landing
