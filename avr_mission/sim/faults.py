"""Fault injection for the simulated vehicle: link outage, packet loss, lost triggers, battery.

All times are simulated seconds since the vehicle started (``time_boot_ms / 1000``).
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from avr_mission.errors import ConfigError


@dataclass(frozen=True)
class Faults:
    """Faults the simulated vehicle injects; the default injects none."""

    link_outage: tuple[float, float] | None = None
    """(start_s, duration_s) in sim time: nothing is sent or received in that window, while the
    vehicle keeps flying its mission as PX4 does."""
    packet_loss: float = 0.0
    """Fraction (0..1) of datagrams dropped at random in each direction (seeded)."""
    drop_triggers: tuple[int, ...] = ()
    """Photo indices (counting from 0 since boot, as ``image_index``) whose capture is silently
    lost: no CAMERA_TRIGGER, no CAMERA_IMAGE_CAPTURED, as PX4 can lose a trigger."""
    low_battery_at_s: float | None = None
    """At this sim time the battery drops to ``low_battery_percent``."""
    low_battery_percent: float = 10.0
    """Remaining charge in percent after the ``low_battery_at_s`` drop (PX4 warns below 15 %)."""
    stale_mission_current: bool = False
    """2 s after a mission replaces another, a MISSION_CURRENT at the new mission's item before
    its return to launch arrives: the late report of the mission before, paused at its end, as
    a datagram held up on a loaded link would come (the executor took a retake as done). The
    vehicle's own MISSION_CURRENT reports are held for :data:`LATE_HOLD_S` after it, as those
    behind it on that link: the executor sees the late report whatever the load on its host
    (with the next report 0.2 s of wall clock behind it, a loaded CI run once never did)."""
    seed: int = 0
    """Seed of the packet-loss draws."""

    def __post_init__(self) -> None:
        if self.link_outage is not None:
            start_s, duration_s = self.link_outage
            if start_s < 0 or duration_s <= 0:
                raise ConfigError(
                    f"fault link_outage = {self.link_outage}: needs start_s >= 0 and duration_s > 0"
                )
        if not 0.0 <= self.packet_loss < 1.0:
            raise ConfigError(f"fault packet_loss = {self.packet_loss}: must be in [0, 1)")
        if any(i < 0 for i in self.drop_triggers):
            raise ConfigError(
                f"fault drop_triggers = {self.drop_triggers}: photo indices count from 0"
            )
        if self.low_battery_at_s is not None and self.low_battery_at_s < 0:
            raise ConfigError(f"fault low_battery_at_s = {self.low_battery_at_s}: must be >= 0")
        if not 0.0 <= self.low_battery_percent <= 100.0:
            raise ConfigError(
                f"fault low_battery_percent = {self.low_battery_percent}: must be in [0, 100]"
            )

    def in_outage(self, t_s: float) -> bool:
        """True while the link is down at sim time ``t_s``."""
        if self.link_outage is None:
            return False
        start_s, duration_s = self.link_outage
        return start_s <= t_s < start_s + duration_s


class LinkGate:
    """Decides, datagram by datagram, whether the link carries it (outage and seeded loss)."""

    def __init__(self, faults: Faults) -> None:
        self.faults = faults
        self._rng = random.Random(faults.seed)
        self.dropped = 0
        """Datagrams dropped so far (both directions)."""

    def passes(self, t_s: float) -> bool:
        """Whether one datagram at sim time ``t_s`` gets through."""
        if self.faults.in_outage(t_s) or (
            self.faults.packet_loss > 0.0 and self._rng.random() < self.faults.packet_loss
        ):
            self.dropped += 1
            return False
        return True


LATE_HOLD_S = 5.0
"""Sim seconds the vehicle's MISSION_CURRENT reports are held after the late one."""


class LateReports:
    """The ``stale_mission_current`` fault: the MISSION_CURRENT to send late, and when."""

    def __init__(self, faults: Faults) -> None:
        self.enabled = faults.stale_mission_current
        self._pending: tuple[float, mavlink.MAVLink_message] | None = None
        self._hold_until_s = -math.inf

    def new_mission(self, commands: list[int], replaces_one: bool, t_s: float) -> None:
        """A mission of these item commands replaced another (``replaces_one``) at ``t_s``."""
        rtl = next((i for i, c in enumerate(commands) if c == 20), None)
        if self.enabled and replaces_one and rtl:
            late = mavlink.MAVLink_mission_current_message(rtl - 1, len(commands), 0, 0)
            self._pending = (t_s + 2.0, late)

    def due(self, t_s: float) -> mavlink.MAVLink_message | None:
        """The late report once its time has come (once), else None."""
        if self._pending is None or t_s < self._pending[0]:
            return None
        msg, self._pending = self._pending[1], None
        self._hold_until_s = t_s + LATE_HOLD_S
        return msg

    def holds(self, msg: mavlink.MAVLink_message, t_s: float) -> bool:
        """Whether the vehicle's own ``msg`` waits behind the late report (not sent)."""
        return t_s < self._hold_until_s and msg.get_type() == "MISSION_CURRENT"


FAULT_HELP = (
    "outage=START_S:DURATION_S, loss=FRACTION, drop=I[,J...], "
    "low-battery=AT_S[:PERCENT], seed=N (sim seconds)"
)


def parse_faults(specs: list[str] | tuple[str, ...]) -> Faults:
    """Build :class:`Faults` from CLI specs such as ``["outage=60:20", "drop=3,7"]``.

    Raises
    ------
    ConfigError
        On an unknown fault name or a value that does not parse.
    """
    kwargs: dict[str, object] = {}
    for spec in specs:
        name, sep, value = spec.partition("=")
        name = name.strip().lower()
        try:
            if not sep:
                raise ValueError("missing '='")
            if name == "outage":
                start, duration = value.split(":")
                kwargs["link_outage"] = (float(start), float(duration))
            elif name == "loss":
                kwargs["packet_loss"] = float(value)
            elif name == "drop":
                kwargs["drop_triggers"] = tuple(int(v) for v in value.split(",") if v.strip())
            elif name == "low-battery":
                at, _, percent = value.partition(":")
                kwargs["low_battery_at_s"] = float(at)
                if percent:
                    kwargs["low_battery_percent"] = float(percent)
            elif name == "seed":
                kwargs["seed"] = int(value)
            else:
                raise ConfigError(f"--fault {spec!r}: unknown fault {name!r}; use {FAULT_HELP}")
        except ValueError as exc:
            raise ConfigError(f"--fault {spec!r}: cannot parse ({exc}); use {FAULT_HELP}") from None
    return Faults(**kwargs)  # type: ignore[arg-type]
