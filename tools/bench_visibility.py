"""Benchmark of the quality model: visibility throughput, time and peak memory.

For proxies of about 10k, 100k and 1M faces (a synthetic site of buildings with an overhang on
a ground plane, remeshed finer and finer) and 50 to 500 views placed at distance d in front of
area-weighted random faces, it measures the SceneIndex build, :func:`quality.visibility`
(face-view tests per second = every candidate pair the culling considers, and rays per second)
and :func:`quality.face_quality`. Each case runs in its own process so its peak memory
(ru_maxrss) is its own. Prints a table with the hardware it ran on.

    .venv/bin/python tools/bench_visibility.py            # every case
    .venv/bin/python tools/bench_visibility.py --quick    # 10k and 100k faces only
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import trimesh
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from avr_mission import quality  # noqa: E402
from avr_mission.config import CameraConfig  # noqa: E402
from avr_mission.mesh import prepare_proxy  # noqa: E402
from avr_mission.raycast import SceneIndex  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware  # noqa: E402

D = 8.0
EPS = (math.sqrt(2.0) - 1.0) / 2.0 * D
FACES = (10_000, 100_000, 1_000_000)
VIEWS = (50, 100, 200, 500)


def site() -> trimesh.Trimesh:
    """A 120 x 120 m site: ground, a grid of buildings, a canopy on posts (seeded sizes)."""
    rng = np.random.default_rng(0)
    parts = [trimesh.creation.box((120, 120, 0.5))]
    parts[0].apply_translation((0, 0, -0.25))
    for x in range(-45, 46, 30):
        for y in range(-45, 46, 30):
            w, l, h = rng.uniform(8, 16), rng.uniform(8, 16), rng.uniform(5, 18)
            b = trimesh.creation.box((w, l, h))
            b.apply_translation((x, y, h / 2))
            parts.append(b)
    canopy = trimesh.creation.box((14, 10, 0.4))
    canopy.apply_translation((0, -15, 5.0))
    parts.append(canopy)
    return trimesh.util.concatenate(parts)


def proxy(target_faces: int) -> trimesh.Trimesh:
    """The site remeshed so it has about ``target_faces`` faces."""
    base = site()
    edge = math.sqrt(4.0 * base.area / (math.sqrt(3.0) * target_faces)) * 1.3
    for _ in range(8):
        m = prepare_proxy(base, edge)
        ratio = len(m.faces) / target_faces
        if 0.8 <= ratio <= 1.25:
            return m
        edge *= math.sqrt(ratio)
    return m


def run_case(n_faces: int, n_views: int) -> dict[str, float]:
    """One case, in this process."""
    m = proxy(n_faces)
    t0 = time.perf_counter()
    index = SceneIndex(m)
    index.face_center_tree()
    t_index = time.perf_counter() - t0
    rng = np.random.default_rng(1)
    up = index.face_normals[:, 2] > -0.5
    cand = np.flatnonzero(up)
    f = rng.choice(cand, n_views, p=index.face_areas[cand] / index.face_areas[cand].sum())
    pos = index.face_centers[f] + D * index.face_normals[f]
    look = -index.face_normals[f]
    stats = quality.VisibilityStats()
    t0 = time.perf_counter()
    vis = quality.visibility(index, pos, look, CameraConfig(), D, EPS, stats=stats)
    t_vis = time.perf_counter() - t0
    t0 = time.perf_counter()
    quality.face_quality(vis, index, pos)
    t_fq = time.perf_counter() - t0
    peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    return {
        "faces": len(m.faces),
        "views": n_views,
        "index_s": t_index,
        "vis_s": t_vis,
        "tests": stats.pairs_tested,
        "rays": stats.rays_cast,
        "visible": stats.visible_pairs,
        "fq_s": t_fq,
        "peak_gib": peak_gib,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10k and 100k faces only")
    parser.add_argument("--case", nargs=2, type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case:
        print(json.dumps(run_case(*args.case)))
        return
    faces = FACES[:2] if args.quick else FACES
    console = Console(width=200)
    table = Table(title=f"visibility benchmark, d = {D} m, eps_d = {EPS:.2f} m; {hardware()}")
    for col in (
        "faces",
        "views",
        "index s",
        "visibility s",
        "tests",
        "M tests/s",
        "rays",
        "M rays/s",
        "visible",
        "face_quality s",
        "peak GiB",
    ):
        table.add_column(col, justify="right")
    for n_faces in faces:
        for n_views in VIEWS:
            out = subprocess.run(
                [sys.executable, __file__, "--case", str(n_faces), str(n_views)],
                check=True,
                capture_output=True,
                text=True,
            )
            r = json.loads(out.stdout.strip().splitlines()[-1])
            table.add_row(
                f"{r['faces']:,}",
                str(r["views"]),
                f"{r['index_s']:.2f}",
                f"{r['vis_s']:.2f}",
                f"{r['tests']:,}",
                f"{r['tests'] / r['vis_s'] / 1e6:.2f}",
                f"{r['rays']:,}",
                f"{r['rays'] / r['vis_s'] / 1e6:.2f}",
                f"{r['visible']:,}",
                f"{r['fq_s']:.2f}",
                f"{r['peak_gib']:.2f}",
            )
    console.print(table)


if __name__ == "__main__":
    main()
