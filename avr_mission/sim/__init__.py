"""Simulated PX4 vehicle and MAVLink camera (pymavlink, UDP on 127.0.0.1).

``SimVehicle`` is the entry point; ``Faults`` configures fault injection. Names are loaded
on first use so that importing the CLI stays fast.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "SimVehicle": "avr_mission.sim.vehicle",
    "Faults": "avr_mission.sim.faults",
    "parse_faults": "avr_mission.sim.faults",
    "Capture": "avr_mission.sim.camera",
    "CaptureSink": "avr_mission.sim.camera",
    "Pose": "avr_mission.sim.camera",
    "SimCamera": "avr_mission.sim.camera",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'avr_mission.sim' has no attribute {name!r}")
    return getattr(importlib.import_module(module), name)
