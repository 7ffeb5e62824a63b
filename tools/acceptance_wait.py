"""Measure how long PX4's wandering estimate adds before a stop's acceptance radius is reached.

The simulated vehicle (SimConfig's defaults, calibrated against the recorded PX4 v1.15 flight)
flies a stop-to-stop leg (2 m, or 4 radii when longer) from a random steady state of its
estimator errors, many seeds, and again without them; the mean difference per acceptance
radius is the table ``avr_mission.export.timing.ACCEPTANCE_WAIT_S``. Prints a table and the
machine it ran on.

    .venv/bin/python tools/acceptance_wait.py [--samples 3000]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from avr_mission.config import Config
from avr_mission.export.timing import RADII_M, arrival_waits_s

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=3000, help="seeded arrivals per radius")
    args = ap.parse_args(argv)
    print(f"Hardware: {hardware()}; {args.samples} arrivals per radius")
    print("| acceptance radius m | mean wait s | median s | p90 s | std error s | time s |")
    print("|---:|---:|---:|---:|---:|---:|")
    for r in RADII_M:
        t0 = time.perf_counter()
        w = arrival_waits_s(Config(), r, args.samples)
        se = float(np.std(w) / np.sqrt(len(w)))
        print(
            f"| {r:g} | {np.mean(w):.2f} | {np.median(w):.2f} | {np.percentile(w, 90):.2f} "
            f"| {se:.2f} | {time.perf_counter() - t0:.1f} |"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
