"""Benchmark of tiled planning on synthetic cities: time, peak memory, views per hectare.

Case "city" plans an 800 m x 700 m synthetic city (the size of a real city tile) in tiles with
``avr-mission plan --tile-m`` and reports the wall time, the peak resident memory of the
largest process (ru_maxrss of the children), views per hectare and the site coverage.

Case "5km" builds a 5 km x 5 km synthetic city and checks that planning it stays bounded:
the whole site is loaded and cut into tile tasks in one process (its peak against the
cut's estimate), every tile's memory estimate is computed, and ``--plan-tiles K`` of the
tasks (the largest estimates) are planned, each in its own process, to compare the estimate
with the measured peak; the report says how many were planned. Case "5km-all" plans every
tile of that city through the CLI (``--tile-m 500``), as case "city" does.

    .venv/bin/python tools/bench_tiles.py --case city --jobs 2
    .venv/bin/python tools/bench_tiles.py --case 5km --plan-tiles 3
    .venv/bin/python tools/bench_tiles.py --case 5km-all --jobs 2

Case "dask" plans the 800 m city on the embedded Dask cluster and, with ``--base DIR`` (a
checkout of the commit before Dask, 1d0e9d0, whose tiles ran in a multiprocessing pool), with
that code too, in alternation, and prints the table of both; then the model of the 5 km city
on 1, 4, 16 and 64 workers from the measured per-tile costs (see :func:`model_5km`).

    git archive 1d0e9d0 | tar -x -C /tmp/base
    .venv/bin/python tools/bench_tiles.py --case dask --base /tmp/base --jobs 2
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware  # noqa: E402

CONFIG = """[planning]
distance_m = {d}
view_budget = {budget}
improve_tour = false
[mission]
flight_time_budget_s = 1500.0
"""


def bench_city(
    tmp: Path,
    d: float,
    budget: int,
    tile_m: float,
    jobs: int,
    size_m: tuple[float, float] = (800.0, 700.0),
    seed: int = 11,
    cell_m: float = 5.0,
    code: Path = ROOT,
) -> dict[str, Any]:
    """Plan a synthetic city (default the 800 m x 700 m one) in tiles through the CLI, in a
    child process running the source tree ``code``."""
    from avr_mission.city import city

    mesh_path = tmp / f"city_{size_m[0]:.0f}x{size_m[1]:.0f}.ply"
    if not mesh_path.exists():
        city(size_m, seed=seed, cell_m=cell_m).export(mesh_path)
    cfg = tmp / "city.toml"
    cfg.write_text(CONFIG.format(d=d, budget=budget))
    out = tmp / "city_plan"
    if out.exists():
        shutil.rmtree(out)
    cmd = [sys.executable, "-m", "avr_mission.cli", "plan", str(mesh_path), "-c", str(cfg)]
    cmd += ["--out", str(out), "--tile-m", str(tile_m), "--jobs", str(jobs), "--no-plot"]
    env = dict(os.environ, PYTHONPATH=str(code))
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, cwd=code, env=env, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    site = json.loads((out / "plan.json").read_text())
    hectares = site["area_m2"] / 1e4
    footprint_ha = size_m[0] * size_m[1] / 1e4
    return {
        "case": f"city {size_m[0]:.0f} m x {size_m[1]:.0f} m",
        "d_m": d,
        "tiles": len(site["tiles"]),
        "jobs": site["jobs"],
        "views": site["views"],
        "views_per_ha": site["views"] / footprint_ha,
        "surface_ha": hectares,
        "flights": len(site["flights"]),
        "seen": site["coverage"]["share_seen"],
        "open_seen": site["coverage"]["share_open_seen"],
        "reconstructable": site["coverage"]["share_reconstructable"],
        "wall_s": wall,
        # the largest process of this run, as its plan.json measured it (ru_maxrss of the
        # children would keep the largest of every run this benchmark made)
        "peak_gib": max(site["memory"]["tile_peak_max_gib"], site["memory"]["site_peak_gib"]),
        "estimate_gib": max(t["memory_estimate_gib"] for t in site["tiles"]),
        "memory": site["memory"],
        "tile_memory": [
            (t["memory_estimate_gib"], t["memory_peak_gib"], t["faces"]) for t in site["tiles"]
        ],
        "tile_s": [float(t["time_s"]) for t in site["tiles"]],
        "timings_s": site["timings_s"],
        "faces_in": int(site["mesh"].get("faces", 0) or 0),
        "tile_m": site["tile_m"],
        "overlap_m": site["overlap_m"],
    }


CUT = """
import json, resource, sys
from pathlib import Path
from avr_mission.config import load_config
from avr_mission.plan import memory, tiles
cfg = load_config(sys.argv[2])
proxy, info = memory.load_proxy(sys.argv[1], cfg)
cut_need = tiles.cut_need_bytes(proxy, cfg, float(sys.argv[4]))
tl, parts, overlap = tiles.cut_site(proxy, cfg, float(sys.argv[4]))
order = sorted(range(len(parts)), key=lambda k: -parts[k].estimate.peak_bytes)
pick = [parts[k] for k in order[: int(sys.argv[5])]]
folders = tiles.write_tasks(pick, Path(sys.argv[3]), memory.memory_limit_bytes(cfg))
print(json.dumps({
    "faces_in": len(proxy.faces), "tiles": len(tl), "tiles_with_surface": len(parts),
    "estimates_gib": {f.name: p.estimate.peak_gib for f, p in zip(folders, pick)},
    "max_estimate_gib": max(p.estimate.peak_gib for p in parts),
    "cut_peak_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
    "cut_estimate_gib": cut_need / memory.GIB,
}))
"""

TILE = """
import json, resource, sys
from avr_mission.plan import tiles
s = tiles.plan_tile(sys.argv[1], plot=False)
s["peak_gib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
print(json.dumps(s))
"""


def bench_5km(tmp: Path, d: float, budget: int, tile_m: float, plan_tiles: int) -> list[dict]:
    """Cut the 5 km city into tile tasks (one process), then plan the K largest tasks."""
    from avr_mission.city import city

    mesh_path = tmp / "city_5km.ply"
    t0 = time.perf_counter()
    city((5000.0, 5000.0), seed=12, cell_m=10.0).export(mesh_path)
    build_s = time.perf_counter() - t0
    cfg = tmp / "5km.toml"
    cfg.write_text(CONFIG.format(d=d, budget=budget))
    t0 = time.perf_counter()
    res = subprocess.run(
        [
            sys.executable,
            "-c",
            CUT,
            str(mesh_path),
            str(cfg),
            str(tmp / "5km"),
            str(tile_m),
            str(plan_tiles),
        ],
        check=True,
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    cut = json.loads(res.stdout.strip().splitlines()[-1])
    rows = [
        {
            "case": f"5 km: build {build_s:.0f} s, load + cut {time.perf_counter() - t0:.0f} s "
            f"into {cut['tiles']} tiles ({cut['tiles_with_surface']} with surface), "
            f"{cut['faces_in']:,} input faces",
            "estimate_gib": cut["cut_estimate_gib"],
            "peak_gib": cut["cut_peak_gib"],
        }
    ]
    for name, est in cut["estimates_gib"].items():
        t0 = time.perf_counter()
        res = subprocess.run(
            [sys.executable, "-c", TILE, str(tmp / "5km" / "tiles" / name)],
            check=True,
            cwd=ROOT,
            capture_output=True,
            text=True,
        )
        s = json.loads(res.stdout.strip().splitlines()[-1])
        rows.append(
            {
                "case": f"5 km tile {name}: {s['faces']:,} faces, {s['views']} views, "
                f"seen {100 * s['coverage']['share_seen']:.1f} %",
                "estimate_gib": est,
                "peak_gib": s["peak_gib"],
                "wall_s": time.perf_counter() - t0,
            }
        )
    return rows


def bench_engines(
    tmp: Path, d: float, budget: int, tile_m: float, jobs: int, base: Path | None, repeat: int
) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The 800 m city on the embedded Dask cluster (this tree) and, with ``base``, on the
    multiprocessing pool of that tree, alternating; rows for the table and the last Dask run."""
    rows: list[dict[str, Any]] = []
    last: dict[str, Any] = {}
    for k in range(repeat):
        for engine, code in (("pool (1d0e9d0)", base), ("Dask LocalCluster", ROOT)):
            if code is None:
                continue
            r = bench_city(tmp, d, budget, tile_m, jobs, code=code)
            rows.append({"engine": engine, "run": k + 1, "load": os.getloadavg()[0], **r})
            if code == ROOT:
                last = r
    return rows, last


def model_5km(run: dict[str, Any], workers: tuple[int, ...] = (1, 4, 16, 64)) -> list[str]:
    """Time and memory of planning the 5 km x 5 km city (the same generator and settings as
    the 800 m one, so the same per-tile costs) on W one-thread workers, on paper.

    Model: N tiles of tile_m; the client loads and cuts the site serially (the measured cut
    time per tile of the 800 m run, times N: it decides each tile's take-off there); the
    workers then plan N tiles of the measured mean time t, the longest t_max, so the tile
    phase takes max(N t / W, t_max) (greedy list scheduling is within t_max of it). Faces scale
    with the area (a uniform city). Memory: the client holds the site (its estimate) and, at
    the cut, every clipped tile; each worker holds one tile (the largest estimate)."""
    from avr_mission.plan import memory

    side = 5000.0
    n_side = math.ceil(side / run["tile_m"])
    n = n_side**2
    faces = run["faces_in"] * (side * side) / (800.0 * 700.0)
    grown = run["tile_m"] + 2 * (run["overlap_m"] + 2 * run["d_m"])
    share = (grown / run["tile_m"]) ** 2
    cut_per_tile = run["timings_s"]["load_and_cut"] / run["tiles"]
    t_mean = statistics.fmean(run["tile_s"])
    t_max = max(run["tile_s"])
    est_tile = max(e for e, _, _ in run["tile_memory"])
    client_gib = memory.site_holder_bytes(int(faces)) / memory.GIB
    cut_gib = memory.cut_bytes(int(faces), share) / memory.GIB
    lines = [
        f"5 km x 5 km city, model: {n} tiles of {run['tile_m']:.0f} m, ~{faces / 1e6:.1f} M "
        f"input faces; per tile (measured, 800 m city): cut {cut_per_tile:.1f} s in the client, "
        f"plan mean {t_mean:.0f} s, max {t_max:.0f} s, memory estimate {est_tile:.2f} GiB",
        f"{'workers':>8} {'cut s':>8} {'tiles s':>9} {'total h':>8} {'per worker GiB':>15} "
        f"{'cluster GiB':>12} {'client GiB (cut peak)':>22}",
    ]
    cut_s = cut_per_tile * n
    for w in workers:
        tiles_s = max(n * t_mean / w, t_max)
        lines.append(
            f"{w:>8} {cut_s:>8.0f} {tiles_s:>9.0f} {(cut_s + tiles_s) / 3600:>8.2f} "
            f"{est_tile:>15.2f} {w * est_tile:>12.1f} {client_gib:>10.2f} ({cut_gib:.2f})"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=["city", "5km", "5km-all", "dask", "all"], default="all")
    ap.add_argument("--base", type=Path, help="source tree of the pool's commit (case dask)")
    ap.add_argument("--repeat", type=int, default=1, help="alternations (case dask)")
    ap.add_argument("--distance", type=float, default=30.0, help="d in metres")
    ap.add_argument("--budget", type=int, default=600, help="views per tile")
    ap.add_argument("--tile-m", type=float, default=270.0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--plan-tiles", type=int, default=2, help="5 km tiles actually planned")
    args = ap.parse_args()
    print(hardware())
    print(f"load average at the start: {os.getloadavg()[0]:.1f} (other work inflates the times)")
    with tempfile.TemporaryDirectory(prefix="bench_tiles_") as tmp_s:
        tmp = Path(tmp_s)
        if args.case in ("city", "5km-all", "all"):
            if args.case == "5km-all":  # every tile of the 5 km city, through the CLI
                r = bench_city(tmp, args.distance, args.budget, 500.0, args.jobs,
                               size_m=(5000.0, 5000.0), seed=12, cell_m=10.0)  # fmt: skip
            else:
                r = bench_city(tmp, args.distance, args.budget, args.tile_m, args.jobs)
            print(
                f"{r['case']}: d = {r['d_m']} m, {r['tiles']} tiles, "
                f"{r['jobs']} jobs: {r['wall_s']:.0f} s, peak {r['peak_gib']:.2f} GiB per process "
                f"(tile estimate {r['estimate_gib']:.2f} GiB), {r['views']} views = "
                f"{r['views_per_ha']:.1f} views/ha of site, {r['flights']} flights, seen "
                f"{100 * r['seen']:.1f} %, open area seen {100 * r['open_seen']:.1f} %, "
                f"reconstructable {100 * r['reconstructable']:.1f} %; load average at the "
                f"end {os.getloadavg()[0]:.1f}"
            )
            m = r["memory"]
            print(
                f"memory: site process (load + cut) estimate {m['site_estimate_gib']:.2f} GiB "
                f"while the tiles run, peak {m['site_peak_gib']:.2f} GiB; tiles: estimate max "
                f"{m['tile_estimate_max_gib']:.2f} GiB, measured peak max "
                f"{m['tile_peak_max_gib']:.2f} GiB, {m['tiles_over_estimate']} of {r['tiles']} "
                f"tiles over their estimate; machine estimate {m['machine_estimate_gib']:.2f} "
                f"GiB for {r['jobs']} jobs, limit {m['limit_gib']:.1f} GiB"
            )
            ratios = sorted(peak / est for est, peak, _ in r["tile_memory"])
            print(
                f"tile peak / estimate: min {ratios[0]:.2f}, median "
                f"{ratios[len(ratios) // 2]:.2f}, max {ratios[-1]:.2f}"
            )
        if args.case == "dask":
            rows, last = bench_engines(
                tmp, args.distance, args.budget, args.tile_m, args.jobs, args.base, args.repeat
            )
            print(f"{'engine':<20} {'run':>3} {'tiles':>5} {'jobs':>4} {'wall s':>7} "
                  f"{'peak GiB':>8} {'views':>6} {'seen %':>6} {'load':>5}")  # fmt: skip
            for r in rows:
                print(
                    f"{r['engine']:<20} {r['run']:>3} {r['tiles']:>5} {r['jobs']:>4} "
                    f"{r['wall_s']:>7.0f} {r['peak_gib']:>8.2f} {r['views']:>6} "
                    f"{100 * r['seen']:>6.1f} {r['load']:>5.1f}"
                )
            pool = [r["wall_s"] for r in rows if r["engine"].startswith("pool")]
            dask = [r["wall_s"] for r in rows if r["engine"].startswith("Dask")]
            if pool and dask:
                ratio = statistics.median(dask) / statistics.median(pool)
                print(f"Dask / pool wall time (medians): {ratio:.2f}")
            for line in model_5km(last):
                print(line)
        if args.case in ("5km", "all"):
            print(f"{'5 km x 5 km city':<80} {'estimate GiB':>12} {'peak GiB':>9} {'wall s':>7}")
            for r in bench_5km(tmp, args.distance, args.budget, 500.0, args.plan_tiles):
                wall = f"{r['wall_s']:.0f}" if "wall_s" in r else ""
                print(f"{r['case']:<80} {r['estimate_gib']:>12.2f} {r['peak_gib']:>9.2f} {wall:>7}")


if __name__ == "__main__":
    main()
