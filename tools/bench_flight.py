"""Benchmark the executor against the simulated vehicle (real MAVSDK over UDP on 127.0.0.1).

Measures: the upload of a 2,000-item mission (target <= 10 s), the simulated flight of a
300-view plan of the bundled village scene (>= 250 photos in one mission) on the vehicle
calibrated to PX4 v1.15 (wall time, photos confirmed: >= 99 % after at most one retake round),
the pose log rate and its largest gap (>= 10 Hz, no gaps), the telemetry callbacks MAVSDK
dropped (target 0), and the vehicle parameters the executor set. Prints a table with the
hardware it ran on.

    .venv/bin/python tools/bench_flight.py [--views 300] [--items 2000] [--speed-factor 10]
"""

from __future__ import annotations

import argparse
import asyncio
import os
import platform
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

import mavsdk

from avr_mission.config import Config, config_from_dict
from avr_mission.flight import fly, load_timeline, summarize
from avr_mission.flight.link import Link
from avr_mission.flight.mavitems import to_mavsdk
from avr_mission.flight.synthetic import grid_mission_items
from avr_mission.sim.vehicle import SimVehicle

HOME = (47.3977419, 8.5455938, 488.0)
SCENE = Path(__file__).resolve().parents[1] / "missions" / "scenes" / "village.ply"


def _cfg(speed_factor: float) -> Config:
    return config_from_dict(
        {
            "site": {
                "origin_latitude_deg": HOME[0],
                "origin_longitude_deg": HOME[1],
                "origin_height_m": HOME[2],
                "home_enu_m": [-30.0, -30.0, 0.0],
            },
            # PX4's pace (5-6 s a photo) makes a 300-photo mission ~30 min: a 60 min battery
            "sim": {"speed_factor": speed_factor, "battery_capacity_s": 3600.0},
            "mission": {"flight_time_budget_s": 7200.0},
            "planning": {"distance_m": 8.0},
            "flight": {
                "connect_timeout_s": 20.0,
                "health_timeout_s": 60.0,
                "upload_timeout_s": 120.0,
            },
        }
    )


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


async def _upload(url: str, n_items: int) -> tuple[int, float]:
    n_views = max(1, (n_items - 6) // 3)
    items = grid_mission_items(*HOME, n_views=n_views, spacing_m=5.0)
    link = await Link.connect(url, 20.0)
    try:
        mav = to_mavsdk(items)
        t0 = time.perf_counter()
        await link.mission_raw.upload_mission(mav)
        return len(mav), time.perf_counter() - t0
    finally:
        link.close()


def bench_upload(n_items: int, speed_factor: float) -> tuple[int, float]:
    cfg = _cfg(speed_factor)
    port = _port()
    with SimVehicle(cfg.sim, *HOME, target_port=port):
        return asyncio.run(_upload(f"udpin://127.0.0.1:{port}", n_items))


def bench_flight(n_views: int, speed_factor: float, work: Path) -> dict[str, Any]:
    """Plan the bundled village scene with B = ``n_views`` and fly the mission with
    ``fly --sitl builtin`` (the simulator in its own process, as users run it)."""
    from avr_mission.config import replace
    from avr_mission.plan.pipeline import plan_to_dir

    cfg = replace(_cfg(speed_factor), "planning", view_budget=n_views)
    planned = plan_to_dir(SCENE, cfg, work / "plan", plot=False)
    missions = [f for f in planned.files if f.suffix == ".plan"]
    if len(missions) != 1:
        raise SystemExit(f"expected one mission for the benchmark, the plan wrote {missions}")
    plan = missions[0]
    log = work / "bench.mcap"
    t0 = time.perf_counter()
    result = fly(plan, cfg, log, sitl="builtin")
    wall = time.perf_counter() - t0
    tl = load_timeline(log)
    s = summarize(tl)
    first_pass = {
        c["planned_photo"] for c in tl.captures if c["leg"] == "mission" and c["status"] == "ok"
    }
    return {
        "wall_s": wall,
        "planned": s.photos_planned,
        "confirmed": result.photos_confirmed,
        "lost_first_pass": s.photos_planned - len(first_pass),
        "retake_rounds": result.retake_rounds,
        "pose_hz": s.pose_rate_hz,
        "max_gap_s": s.max_pose_gap_s,
        "max_err_m": s.max_position_error_m or 0.0,
        "max_gimbal_deg": s.max_gimbal_error_deg or 0.0,
        "upload_s": result.upload_s[0] if result.upload_s else float("nan"),
        "drops": result.callback_drops,
        "params": ", ".join(f"{k} {a:g}->{b:g}" for k, (a, b) in result.parameters_set.items()),
        "log_mib": log.stat().st_size / 2**20,
        "duration_s": s.duration_s,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=300)
    ap.add_argument("--items", type=int, default=2000)
    ap.add_argument("--speed-factor", type=float, default=10.0)
    args = ap.parse_args()
    print(
        f"hardware: {_cpu()}, {os.cpu_count()} cores; Python {platform.python_version()}; "
        f"mavsdk {mavsdk.__version__}; speed factor {args.speed_factor:g}"
    )
    n, up_s = bench_upload(args.items, args.speed_factor)
    with tempfile.TemporaryDirectory() as d:
        f = bench_flight(args.views, args.speed_factor, Path(d))
    rows = [
        ("upload of a mission", f"{n} items", f"{up_s:.2f} s", "<= 10 s", up_s <= 10.0),
        (
            f"flight of a {args.views}-view plan",
            f"{f['duration_s']:.0f} s logged",
            f"{f['wall_s']:.1f} s wall",
            "",
            True,
        ),
        ("pose log rate", "", f"{f['pose_hz']:.1f} Hz", ">= 10 Hz", f["pose_hz"] >= 10.0),
        (
            "largest pose gap (link up)",
            "",
            f"{f['max_gap_s']:.3f} s",
            "< 0.2 s",
            f["max_gap_s"] < 0.2,
        ),
        (
            "captures lost (first pass)",
            f"of {f['planned']}",
            f"{f['lost_first_pass']:.0f}",
            "0",
            f["lost_first_pass"] == 0,
        ),
        (
            "photos confirmed (after retakes)",
            f"{f['retake_rounds']:.0f} retake round(s)",
            f"{f['confirmed']:.0f}/{f['planned']:.0f}",
            ">= 99 %, <= 1 round",
            f["confirmed"] >= 0.99 * f["planned"] and f["retake_rounds"] <= 1,
        ),
        ("MAVSDK callbacks dropped", "", f"{f['drops']:.0f}", "0", f["drops"] == 0),
        ("vehicle parameters set (restored)", "", str(f["params"]) or "-", "", True),
        (
            "max photo position error",
            "",
            f"{f['max_err_m']:.3f} m",
            "<= 1 m",
            f["max_err_m"] <= 1.0,
        ),
        (
            "max gimbal error",
            "",
            f"{f['max_gimbal_deg']:.3f} deg",
            "<= 2 deg",
            f["max_gimbal_deg"] <= 2.0,
        ),
        ("flight log size", "", f"{f['log_mib']:.1f} MiB", "", True),
    ]
    w = [max(len(str(r[i])) for r in rows) for i in range(4)]
    print(f"{'measure':<{w[0]}}  {'size':<{w[1]}}  {'result':<{w[2]}}  {'target':<{w[3]}}  ok")
    for r in rows:
        print(
            f"{r[0]:<{w[0]}}  {r[1]:<{w[1]}}  {r[2]:<{w[2]}}  {r[3]:<{w[3]}}  "
            f"{'yes' if r[4] else 'NO'}"
        )


if __name__ == "__main__":
    main()
