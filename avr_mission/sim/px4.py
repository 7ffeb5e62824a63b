"""Start a real PX4 SITL (SIH quadrotor) for ``fly --sitl px4``, through ``sitl/px4_sitl.sh``.

PX4 itself is not installable from the package registries: the user builds it
(``make px4_sitl`` in a PX4-Autopilot v1.15 checkout) and points ``PX4_DIR`` at it.
"""

from __future__ import annotations

import logging
import os
import subprocess
from pathlib import Path

from avr_mission.errors import VehicleError

log = logging.getLogger(__name__)

SCRIPT = Path(__file__).resolve().parents[2] / "sitl" / "px4_sitl.sh"
"""The launch script in the source tree."""


def start_px4_sitl(
    home: tuple[float, float, float],
    speed_factor: float,
    *,
    px4_dir: str | Path | None = None,
    log_path: str | Path | None = None,
) -> subprocess.Popen[bytes]:
    """Start PX4 SITL SIH (``sihsim_quadx``, headless) at ``home``; return the process.

    Parameters
    ----------
    home
        (latitude_deg, longitude_deg, alt_amsl_m) where the vehicle boots (SIH_LOC_*).
    speed_factor
        PX4_SIM_SPEED_FACTOR: simulated seconds per wall second.
    px4_dir
        PX4-Autopilot checkout with a ``make px4_sitl`` build; default ``$PX4_DIR``.
    log_path
        Where PX4's console output goes (default: discarded).

    Raises
    ------
    VehicleError
        When PX4_DIR is not set, has no SITL build, or the script is missing.
    """
    root = px4_dir if px4_dir is not None else os.environ.get("PX4_DIR")
    if not root:
        raise VehicleError(
            "--sitl px4 needs a PX4 SITL build: export PX4_DIR=/path/to/"
            "PX4-Autopilot (v1.15, built with 'make px4_sitl'), or use the "
            "builtin simulator"
        )
    binary = Path(root) / "build" / "px4_sitl_default" / "bin" / "px4"
    if not binary.is_file():
        raise VehicleError(
            f"PX4_DIR={root}: {binary} not found; build it with 'cd {root} && make px4_sitl'"
        )
    if not SCRIPT.is_file():
        raise VehicleError(
            f"{SCRIPT} not found: run from an avr-mission source checkout "
            "(sitl/ holds the PX4 launch script)"
        )
    if speed_factor <= 0:
        raise VehicleError(f"speed factor {speed_factor}: must be > 0")
    lat, lon, alt = home
    env = dict(os.environ, PX4_DIR=str(root))
    out = open(log_path, "ab") if log_path is not None else subprocess.DEVNULL  # noqa: SIM115
    cmd = ["bash", str(SCRIPT), f"{lat:.9f}", f"{lon:.9f}", f"{alt:.3f}", f"{speed_factor:g}"]
    log.info("starting PX4 SITL: %s", " ".join(cmd))
    try:
        return subprocess.Popen(
            cmd,
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
    finally:
        if log_path is not None and not isinstance(out, int):
            out.close()
