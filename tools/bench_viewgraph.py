"""Benchmark of the view graph in ``plan``: each scene planned without and with bridging views.

Prints, per scene, the predicted view-graph figures (components, weakly linked views, predicted
registration share), the coverage of what is reachable ("done / reachable": open area with
|kappa| >= t and Q >= Q* over the open area some safe candidate sees) and the planning time,
with the hardware. Targets (issue 22): planning time no more than 1.3 x without the view graph
on the 200k-face gas-station proxy at B = 800; done / reachable not below it.

    PYTHONPATH=. .venv/bin/python tools/bench_viewgraph.py                 # every case
    PYTHONPATH=. .venv/bin/python tools/bench_viewgraph.py --cases village plant

The bundled cases plan on ``missions/demo.toml`` (B = 150, home 10 m off the model's SW
corner, as tools/benchmark.py puts it); the shared scenes (../shared/scenes) on
``missions/example.toml`` remeshed as tools/bench_plan.py's real cases (home (-30, -40, 0)).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware  # noqa: E402

SHARED = ROOT.parent / "shared" / "scenes"
CASES: dict[str, tuple[str, Path, float | None, int]] = {
    "village": ("demo", ROOT / "missions/scenes/village.ply", None, 150),
    "plant": ("demo", ROOT / "missions/scenes/plant.ply", None, 150),
    "gz_truss_bridge": ("example", SHARED / "gz_truss_bridge/scene.ply", 0.35, 800),
    "gz_gas_station": ("example", SHARED / "gz_gas_station/scene.ply", 0.3, 800),
}
"""name: (config, mesh, planning.remesh_edge_m or None, B)."""


def _home(mesh_path: Path) -> list[float]:
    import numpy as np
    import trimesh

    mesh = trimesh.load(mesh_path, force="mesh")
    lo = mesh.bounds[0]
    xy = lo[:2] - 10.0
    hits = mesh.ray.intersects_location(
        np.array([[xy[0], xy[1], mesh.bounds[1][2] + 10.0]]), np.array([[0.0, 0.0, -1.0]])
    )[0]
    z = float(hits[:, 2].max()) if len(hits) else float(lo[2])
    return [float(xy[0]), float(xy[1]), z]


def run_one(name: str, bridge: bool) -> dict[str, Any]:
    """Plan one case (in this process) and return its figures."""
    import tempfile

    from avr_mission.config import config_from_dict
    from avr_mission.plan.pipeline import plan_to_dir

    which, mesh, edge, budget = CASES[name]
    raw = tomllib.loads((ROOT / "missions" / f"{which}.toml").read_text())
    raw.setdefault("site", {})["home_enu_m"] = (
        [-30.0, -40.0, 0.0] if which == "example" else _home(mesh)
    )
    raw["planning"]["view_budget"] = budget
    if edge is not None:
        raw["planning"]["remesh_edge_m"] = edge
    raw.setdefault("matching", {})["bridge"] = bridge
    cfg = config_from_dict(raw, source=f"{which}.toml")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        result = plan_to_dir(mesh, cfg, Path(tmp) / "out", plot=False, write_missions=False)
        total = time.perf_counter() - t0
    q = result.plan.quality
    g, reach = q["view_graph"], q["reach"]
    st = result.plan.timings_s
    return {
        "faces": len(result.proxy.faces),
        "views": len(result.plan.views),
        "components": g["components"],
        "largest": g["predicted_registered"],
        "weak": g["weak_views"],
        "predicted": g["predicted_registered_share"],
        "bridges": (q.get("bridges") or {}).get("bridges", 0),
        "done_reachable": reach["share_open_done"] / max(reach["share_open_reachable"], 1e-9),
        "reconstructable": q["share_reconstructable"],
        "total_s": total,
        "graph_s": st.get("bridges", 0.0) + st.get("view graph", 0.0),
        "slowest": ", ".join(
            f"{k} {v:.1f}" for k, v in sorted(st.items(), key=lambda x: -x[1])[:4]
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--one", nargs=2, metavar=("CASE", "BRIDGE"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.one:
        print("RESULT " + json.dumps(run_one(args.one[0], args.one[1] == "1")))
        return
    print(f"Hardware: {hardware()}\n")
    head = (
        "| case | faces | bridges | views | components (largest) | weak views | predicted "
        "registration | done / reachable | reconstructable | plan s | view graph s | slowest s |"
    )
    print(head)
    print("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---|")
    for name in args.cases:
        if not CASES[name][1].exists():
            print(f"| {name} | skipped: {CASES[name][1]} not present |")
            continue
        for bridge in (False, True):
            proc = subprocess.run(
                [sys.executable, __file__, "--one", name, "1" if bridge else "0"],
                capture_output=True,
                text=True,
                cwd=ROOT,
                check=False,
            )
            line = [x for x in proc.stdout.splitlines() if x.startswith("RESULT ")]
            if proc.returncode != 0 or not line:
                err = (proc.stderr.strip().splitlines() or ["?"])[-1][:80]
                print(f"| {name} | failed: {err} |")
                continue
            r = json.loads(line[0][7:])
            print(
                f"| {name} | {r['faces']:,} | {'on' if bridge else 'off'} ({r['bridges']}) | "
                f"{r['views']} | {r['components']} ({r['largest']}) | {r['weak']} | "
                f"{100 * r['predicted']:.1f} % | {100 * r['done_reachable']:.1f} % | "
                f"{100 * r['reconstructable']:.1f} % | {r['total_s']:.1f} | {r['graph_s']:.2f} | "
                f"{r['slowest']} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
