"""What real PX4 v1.15.4 did in the recorded flight of our own mission, as simulation inputs.

Source: ``../shared/px4-reference/project-mission-flight/`` (a 254-photo mission written by
``avr-mission plan``, flown by PX4 v1.15.4 SIH SITL at speed factor 4). Each figure names the
ULog topic it was measured from. The kinematic side (acceptance, MPC_* limits, yaw response)
lives in :mod:`avr_mission.sim.dynamics` and :mod:`avr_mission.sim.mission_runner`.
"""

from __future__ import annotations

import random

TRIGGER_LATENCY_DECILES_S = (
    0.004,
    0.012,
    0.016,
    0.021,
    0.028,
    0.032,
    0.036,
    0.040,
    0.048,
    0.052,
    0.364,
)
"""Seconds from the mission's trigger command (``vehicle_command`` 203, issued when the photo
item runs) to the ``camera_trigger`` it causes: the 0th, 10th, ..., 100th percentile of 346."""

DOUBLE_TRIGGER_PROBABILITY = 1.0 / 345.0
"""``camera_trigger`` fired 346 times for 345 photo items: one item gave two triggers."""
DOUBLE_TRIGGER_GAP_S = 0.048
"""Seconds between the two triggers of that item."""

HOME_ALT_NOISE_M = 0.50
"""Standard deviation of PX4's home altitude while disarmed (``home_position`` before arming:
486.8..489.3 m around 488.0, nearly uncorrelated from one 0.1 s update to the next)."""
HOME_HORIZONTAL_NOISE_M = 0.20
"""Standard deviation of the home's latitude/longitude while disarmed, metres."""
HOME_UPDATE_S = 0.1
"""How often PX4 re-sets its home while disarmed (``home_position`` rate before arming)."""


def trigger_delays_s(rng: random.Random) -> list[float]:
    """Delays of the trigger(s) one photo item causes: one, rarely two (seeded ``rng``)."""
    u = rng.random() * (len(TRIGGER_LATENCY_DECILES_S) - 1)
    i = min(int(u), len(TRIGGER_LATENCY_DECILES_S) - 2)
    lo, hi = TRIGGER_LATENCY_DECILES_S[i], TRIGGER_LATENCY_DECILES_S[i + 1]
    first = lo + (hi - lo) * (u - i)
    if rng.random() < DOUBLE_TRIGGER_PROBABILITY:
        return [first, first + DOUBLE_TRIGGER_GAP_S]
    return [first]
