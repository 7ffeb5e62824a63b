"""Benchmark of ``avr-mission plan``: time and peak memory against faces and views.

Each case runs in its own process so its peak memory (ru_maxrss) is its own. Prints a table with
the hardware it ran on. Targets (issue 2, on a 2-core machine): a 200k-face proxy end to end in
<= 20 s, a 1M-face proxy in <= 90 s with < 4 GiB peak. "face x view pairs/s" is faces times
views over the quality stage's time (every pair is decided, most by culling); the rate of
pairs actually tested is in tools/bench_visibility.py.

    .venv/bin/python tools/bench_plan.py            # the standard cases
    .venv/bin/python tools/bench_plan.py --quick    # small cases only
    .venv/bin/python tools/bench_plan.py --real     # only the real shared scenes, remeshed

Real-model cases (issue 9): the shared scenes (../shared/scenes, made by other people) at the
example config with home outside the footprint, remeshed finer (planning.remesh_edge_m) to
about 200k faces; target <= 30 s at B = 800 on 2 cores. "cpu s" is the process's CPU time
(user + system: on a machine shared with other work, wall time says little). "done /
reachable" is the open area with |kappa| >= t and Q >= Q* over the open area some safe
candidate sees.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware  # noqa: E402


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


def run_case(n_faces: int, budget: int, distance_m: float) -> dict[str, object]:
    """Plan one proxy end to end (load, plan, quality report, plan.json, quality.ply, mission
    files; no plot) in a temporary folder."""
    import tempfile

    from avr_mission.config import config_from_dict
    from avr_mission.plan.pipeline import plan_to_dir

    cfg = config_from_dict(
        {
            "planning": {"distance_m": distance_m, "view_budget": budget},
            "site": {"home_enu_m": [-60.0, -60.0, 0.0]},
            "mission": {"flight_time_budget_s": 7200.0},
        }
    )
    with tempfile.TemporaryDirectory() as tmp:
        mesh_path = Path(tmp) / "proxy.ply"
        proxy_with_faces(n_faces).export(mesh_path)
        t0 = time.perf_counter()
        result = plan_to_dir(mesh_path, cfg, Path(tmp) / "out", plot=False)
        total = time.perf_counter() - t0
    plan = result.plan
    q = plan.quality
    stages = plan.timings_s
    peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    n_views = len(plan.views)
    top = sorted(stages.items(), key=lambda kv: -kv[1])[:3]
    return {
        "faces": len(result.proxy.faces),
        "views": n_views,
        "total_s": total,
        "quality_s": stages.get("quality", 0.0),
        "pairs_per_s": len(result.proxy.faces) * n_views / max(stages.get("quality", 0.0), 1e-9),
        "peak_gib": peak_gib,
        "share_rec": q["share_reconstructable"],
        "ratio": plan.tour.ratio,
        "top": ", ".join(f"{k} {v:.1f}" for k, v in top),
        "stages": stages,
    }


SHARED_SCENES = ROOT.parent / "shared" / "scenes"
REAL_CASES = [
    ("gz_truss_bridge", 2.0, 800),
    ("gz_truss_bridge", 0.35, 800),
    ("gz_gas_station", 0.3, 800),
]
"""(scene, remesh edge in metres, B): the default d / 4 edge, then about 200k faces."""


def run_real_case(scene: Path, edge_m: float, budget: int) -> dict[str, object]:
    """Plan one shared scene end to end (as :func:`run_case`) at the example config."""
    import tempfile
    import tomllib

    from avr_mission.config import config_from_dict
    from avr_mission.plan.pipeline import plan_to_dir

    raw = tomllib.loads((ROOT / "missions" / "example.toml").read_text())
    raw["site"]["home_enu_m"] = [-30.0, -40.0, 0.0]
    raw["planning"]["remesh_edge_m"] = edge_m
    raw["planning"]["view_budget"] = budget
    cfg = config_from_dict(raw)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = plan_to_dir(
            SHARED_SCENES / scene / "scene.ply", cfg, Path(tmp) / "out", plot=False
        )
        total = time.perf_counter() - t0
    plan = result.plan
    stages = plan.timings_s
    reach = plan.quality["reach"]
    top = sorted(stages.items(), key=lambda kv: -kv[1])[:3]
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return {
        "faces": len(result.proxy.faces),
        "views": len(plan.views),
        "total_s": total,
        "cpu_s": usage.ru_utime + usage.ru_stime,
        "peak_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "reachable": reach["share_open_reachable"],
        "done": reach["share_open_done"],
        "top": ", ".join(f"{k} {v:.1f}" for k, v in top),
        "stages": stages,
    }


def _real_table(scenes: Path) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(
        title=f"avr-mission plan on real shared scenes (end to end, no plot)\n{hardware()}"
    )
    for col in (
        "scene",
        "edge m",
        "faces",
        "B",
        "views",
        "total s",
        "cpu s",
        "slowest stages s",
        "peak GiB",
        "reachable",
        "done",
        "done / reachable",
    ):
        table.add_column(col, justify="right")
    for scene, edge, budget in REAL_CASES:
        if not (scenes / scene / "scene.ply").exists():
            table.add_row(scene, f"{edge:g}", f"skipped: {scenes / scene} not present")
            continue
        proc = subprocess.run(
            [sys.executable, __file__, "--one-real", str(scenes / scene), str(edge), str(budget)],
            capture_output=True,
            text=True,
            cwd=ROOT,
            check=False,
        )
        line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
        if proc.returncode != 0 or not line:
            err = (proc.stderr.strip().splitlines() or ["?"])[-1][:60]
            table.add_row(scene, f"{edge:g}", "failed: " + err)
            continue
        r = json.loads(line[0][7:])
        table.add_row(
            scene,
            f"{edge:g}",
            f"{r['faces']:,}",
            str(budget),
            str(r["views"]),
            f"{r['total_s']:.1f}",
            f"{r['cpu_s']:.1f}",
            r["top"],
            f"{r['peak_gib']:.2f}",
            f"{r['reachable']:.3f}",
            f"{r['done']:.3f}",
            f"{r['done'] / max(r['reachable'], 1e-9):.3f}",
        )
        print(json.dumps({"case": [scene, edge, budget], **r}), file=sys.stderr)
    Console(width=200).print(table)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="small cases only")
    ap.add_argument("--real", action="store_true", help="only the real shared scenes")
    ap.add_argument(
        "--scenes", type=Path, default=SHARED_SCENES, help="folder of the shared scenes"
    )
    ap.add_argument("--one", nargs=3, metavar=("FACES", "BUDGET", "D"), help=argparse.SUPPRESS)
    ap.add_argument("--one-real", nargs=3, metavar=("SCENE", "EDGE", "B"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one_real:
        out = run_real_case(Path(args.one_real[0]), float(args.one_real[1]), int(args.one_real[2]))
        print("RESULT " + json.dumps(out))
        return
    if args.real:
        _real_table(args.scenes)
        return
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

    table = Table(title=f"avr-mission plan benchmark (end to end, no plot)\n{hardware()}")
    for col in (
        "faces",
        "B",
        "d m",
        "views",
        "total s",
        "slowest stages s",
        "quality s",
        "M face x view pairs/s",
        "peak GiB",
        "reconstructable share",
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
            r["top"],
            f"{r['quality_s']:.2f}",
            f"{r['pairs_per_s'] / 1e6:.0f}",
            f"{r['peak_gib']:.2f}",
            f"{r['share_rec']:.2f}",
            f"{r['ratio']:.2f}",
        )
        print(json.dumps({"case": [n_faces, budget, d], **r}), file=sys.stderr)
    Console(width=200).print(table)
    _real_table(args.scenes)


if __name__ == "__main__":
    main()
