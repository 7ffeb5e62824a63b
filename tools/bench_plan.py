"""Benchmark of ``avr-mission plan``: time and peak memory against faces and views.

Each case runs in its own process so its peak memory (ru_maxrss) is its own. Prints a table with
the hardware it ran on. Targets (issue 2, on a 2-core machine): a 200k-face proxy end to end in
<= 20 s, a 1M-face proxy in <= 90 s with < 4 GiB peak, visibility >= 2 M face-view tests/s.

    .venv/bin/python tools/bench_plan.py            # the standard cases
    .venv/bin/python tools/bench_plan.py --quick    # small cases only
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]


def hardware() -> str:
    cpu = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gib = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return (
        f"{cpu}, {os.cpu_count()} cores, {mem_gib:.0f} GiB RAM, Python "
        f"{platform.python_version()}, {platform.system()} {platform.release()}"
    )


def proxy_with_faces(n_faces: int, seed: int = 0) -> trimesh.Trimesh:
    """The 'village' scene subdivided until it has about ``n_faces`` faces."""
    from avr_mission import scenes

    mesh = scenes.build_scene("village", seed=seed, edge_m=2.0)
    while len(mesh.faces) * 4 <= n_faces * 1.3:
        v, f = trimesh.remesh.subdivide(mesh.vertices, mesh.faces)
        mesh = trimesh.Trimesh(v, f, process=False)
    if len(mesh.faces) < n_faces:  # top up by splitting the largest faces once more
        order = np.argsort(mesh.area_faces)[::-1][: (n_faces - len(mesh.faces)) // 3]
        v, f = trimesh.remesh.subdivide(mesh.vertices, mesh.faces, face_index=order)
        mesh = trimesh.Trimesh(v, f, process=False)
    return mesh


def run_case(n_faces: int, budget: int, distance_m: float) -> dict[str, float]:
    from avr_mission.config import config_from_dict
    from avr_mission.planner import _Timer, plan_views

    cfg = config_from_dict(
        {
            "planning": {"distance_m": distance_m, "view_budget": budget, "remesh_edge_m": 1000.0},
            "site": {"home_enu_m": [-60.0, -60.0, 0.0]},
        }
    )
    proxy = proxy_with_faces(n_faces)
    timer = _Timer()
    t0 = time.perf_counter()
    result = plan_views(proxy, cfg, {}, timer)
    total = time.perf_counter() - t0
    q = result.plan.quality
    peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    n_views = len(result.plan.views)
    tests = len(result.proxy.faces) * n_views
    return {
        "faces": len(result.proxy.faces),
        "views": n_views,
        "grid_views": q["grid_views"],
        "total_s": total,
        "quality_s": timer.stages.get("quality", 0.0),
        "tour_s": timer.stages.get("tour", 0.0),
        "budget_s": timer.stages.get("budget", 0.0),
        "face_view_tests_per_s": tests / max(timer.stages.get("quality", 1e-9), 1e-9),
        "peak_gib": peak_gib,
        "share_q": q["share_q_ge_qstar"],
        "ratio": result.plan.tour.ratio,
        "stages": timer.stages,  # type: ignore[dict-item]
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small cases only")
    ap.add_argument("--one", nargs=3, metavar=("FACES", "BUDGET", "D"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        out = run_case(int(args.one[0]), int(args.one[1]), float(args.one[2]))
        print("RESULT " + json.dumps(out))
        return
    cases = [(20_000, 300, 8.0), (50_000, 300, 8.0), (200_000, 300, 8.0)]
    if not args.quick:
        cases += [
            (1_000_000, 300, 8.0),
            (200_000, 100, 8.0),
            (200_000, 1000, 8.0),
            (200_000, 3000, 4.0),
        ]
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"avr-mission plan benchmark\n{hardware()}")
    for col in (
        "faces",
        "B",
        "d m",
        "views",
        "total s",
        "quality s",
        "tour s",
        "budget s",
        "M face-view tests/s",
        "peak GiB",
        "Q>=Q* share",
        "l_f/LB",
    ):
        table.add_column(col, justify="right")
    for n_faces, budget, d in cases:
        proc = subprocess.run(
            [sys.executable, __file__, "--one", str(n_faces), str(budget), str(d)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            check=False,
        )
        line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
        if proc.returncode != 0 or not line:
            table.add_row(
                f"{n_faces:,}",
                str(budget),
                f"{d:g}",
                "failed: " + (proc.stderr.strip().splitlines() or ["?"])[-1][:60],
            )
            continue
        r = json.loads(line[0][7:])
        table.add_row(
            f"{r['faces']:,}",
            str(budget),
            f"{d:g}",
            f"{r['views']}",
            f"{r['total_s']:.1f}",
            f"{r['quality_s']:.1f}",
            f"{r['tour_s']:.2f}",
            f"{r['budget_s']:.1f}",
            f"{r['face_view_tests_per_s'] / 1e6:.1f}",
            f"{r['peak_gib']:.2f}",
            f"{r['share_q']:.2f}",
            f"{r['ratio']:.2f}",
        )
        print(json.dumps({"case": [n_faces, budget, d], **r}), file=sys.stderr)
    Console().print(table)


if __name__ == "__main__":
    main()
