"""Benchmark of ``avr-mission demo``: the time of every stage of the loop, with the hardware.

Runs the demo with its defaults (missions/demo.toml) and prints one row per stage, the total,
the load average of the machine at the start and the end (other work on a shared machine
slows every stage), and the completeness per visit.

    .venv/bin/python tools/bench_demo.py [--out out/bench-demo]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware

from avr_mission.demo.pipeline import run_demo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/bench-demo"))
    args = parser.parse_args()
    load0 = os.getloadavg()[0]
    run = run_demo(args.out)
    load1 = os.getloadavg()[0]
    print(f"\n{hardware()}; load average {load0:.1f} at the start, {load1:.1f} at the end\n")
    print("| stage | s |")
    print("|---|---|")
    for st in run.stages:
        print(f"| {st['name']} | {st['seconds']:.1f} |")
    total = sum(st["seconds"] for st in run.stages)
    print(f"| all | {total:.1f} ({total / 60:.1f} min) |")
    comp = " -> ".join(f"{100 * v['metrics']['completeness']:.1f} %" for v in run.visits)
    print(f"\ncompleteness per visit: {comp}")


if __name__ == "__main__":
    main()
