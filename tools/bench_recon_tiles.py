"""Benchmark of tiled reconstruction (``reconstruct --tiles``) against one reconstruction.

A synthetic city (``avr_mission/city.py``, low buildings) of ``--size`` metres, its nadir
photos rendered from the true mesh on a grid (no flight), cut into tiles of ``--tile-m`` as
the planner cuts (:func:`avr_mission.plan.tiles.layout`, overlap ``--overlap``). The photos
are reconstructed once in one piece and once per tile on an embedded Dask cluster of
``--jobs`` workers, each in its own process, so each run's peak memory is its own (VmHWM).
Prints the hardware, per partition its photos, registered photos, time and peak memory, the
merged model against the single one (registered, points, completeness and precision at
``--tau``, wall, peak memory), and the 5 km city on paper (:func:`model_5km`).

    .venv/bin/python tools/bench_recon_tiles.py --size 120 --tile-m 40 --jobs 2
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(ROOT))
from hardware import hardware  # noqa: E402
from provenance import commit  # noqa: E402

CONFIG = """[camera]
image_width_px = {w}
image_height_px = {h}
hfov_deg = 84.0
[render]
width_px = {w}
height_px = {h}
detail_wavelength_m = 0.15
[recon]
dense = false
[tiles]
jobs = {jobs}
[evaluate]
tau_m = {tau}
"""
RUN = """
import json, sys, time
from pathlib import Path
from avr_mission.config import load_config
from avr_mission.plan import memory
cfg = load_config(sys.argv[1])
visit, out, plan = Path(sys.argv[2]), Path(sys.argv[3]), sys.argv[4]
t0 = time.perf_counter()
if plan == "-":
    from avr_mission.recon.reconstruct import reconstruct
    report = reconstruct([visit], out, cfg, dense=False).report
else:
    from avr_mission.recon.tiles import reconstruct_tiled
    report = reconstruct_tiled([visit], out, cfg, Path(plan)).report
peak = memory.peak_rss_bytes() / memory.GIB
print(json.dumps({"wall_s": time.perf_counter() - t0, "peak_gib": peak,
                  "registered": report["images_registered"], "total": report["images_total"],
                  "points": report["points"], "times_s": report["times_s"]}))
"""


def _py(code: str, *args: str) -> dict[str, Any]:
    env = dict(os.environ, PYTHONPATH=str(ROOT), MPLBACKEND="Agg")
    out = subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env
    )
    if out.returncode != 0:
        raise SystemExit(out.stderr[-3000:])
    return dict(json.loads(out.stdout.strip().splitlines()[-1]))


def site(tmp: Path, size: float, step: float, alt: float, cfg_path: Path) -> tuple[Path, Path]:
    """The true city and its nadir visit, rendered."""
    from avr_mission.city import city
    from avr_mission.config import load_config
    from avr_mission.render.visit import render_visit
    from tests.test_render_log import write_log

    truth = tmp / "city.ply"
    city((size + 20.0, size + 20.0), seed=3, cell_m=5.0, block_cells=4, storeys=(1, 3)).export(
        truth
    )
    grid = np.arange(-size / 2, size / 2 + 1e-6, step)
    views = [
        ((float(x), float(y), alt), 0.0, -90.0)
        for j, y in enumerate(grid)
        for x in (grid if j % 2 == 0 else grid[::-1])
    ]
    log = write_log(tmp / "logs" / "v1" / "flight.mcap", views)
    render_visit(log, truth, tmp / "v1", load_config(cfg_path))
    return truth, tmp / "v1"


def tiled_plan(tmp: Path, size: float, tile_m: float, overlap: float) -> Path:
    """The keys of a tiled plan.json that ``reconstruct --tiles`` reads, for the planner's
    layout over the photographed square."""
    from avr_mission.plan.tiles import layout
    from tests.test_render_log import HOME

    half = size / 2
    tiles = layout(np.array([[-half, -half], [half, half]]), tile_m, overlap, 10.0)
    rows = [
        {"id": t.id, "ij": list(t.ij), "folder": f"tiles/{t.name}", "core_enu_m": list(t.core)}
        for t in tiles
    ]
    lat, lon, amsl = HOME
    plan = {
        "format": "avr-mission-tiled-plan",
        "overlap_m": overlap,
        "origin": {"latitude_deg": lat, "longitude_deg": lon, "height_m": amsl},
        "tiles": rows,
    }
    path = tmp / "plan.json"
    path.write_text(json.dumps(plan))
    return path


def model_5km(
    parts: list[dict[str, Any]],
    single: dict[str, Any],
    tiled: dict[str, Any],
    merge_s: float,
    workers: tuple[int, ...] = (1, 4, 16, 64),
) -> list[str]:
    """Time and memory of reconstructing the 5 km city (the planning model's 361 tiles of
    270 m, 600 views per tile, overlap 30 m) per tile on W one-thread workers, on paper.

    Model: a partition of n photos takes t(n) = a n^k, k the exponent fitted (least squares
    on logs) to this run's partitions and its single reconstruction but at least 1 (the
    mapper does not get cheaper per photo with more photos), a through the partitions' mean;
    it peaks at m(n) = m0 + b n (fitted, linear). A partition holds 600 x ((270 + 2 x 30) /
    270)^2 photos; the partitions run in max(N t / W, t) on W workers; then the client merges
    and meshes (this run's time per photo, times the site's photos) and holds every partition's
    model and the merged one (this run's client peak above m0, per photo, times the site's)."""
    n = np.array([p["photos"] for p in parts] + [single["total"]], dtype=float)
    t = np.array([p["time_s"] for p in parts] + [single["wall_s"]], dtype=float)
    m = np.array([p["memory_peak_gib"] for p in parts] + [single["peak_gib"]], dtype=float)
    k_fit = float(np.polyfit(np.log(n), np.log(t), 1)[0])
    k = max(k_fit, 1.0)
    n_p = np.array([p["photos"] for p in parts], dtype=float)
    t_p = np.array([p["time_s"] for p in parts], dtype=float)
    a = float(np.mean(t_p / n_p**k))
    b, m0 = np.polyfit(n, m, 1)
    tiles, per_tile = 361, 600
    n_part = per_tile * ((270.0 + 60.0) / 270.0) ** 2
    site_photos = tiles * per_tile
    t_part = a * n_part**k
    m_part = m0 + b * n_part
    merge_total = merge_s / single["total"] * site_photos
    client_gib = m0 + max(tiled["peak_gib"] - m0, 0.0) / single["total"] * site_photos
    lines = [
        f"5 km x 5 km city, model: {tiles} partitions of ~{n_part:.0f} photos, "
        f"{site_photos:,} photos; t(n) = {a:.3g} n^{k:.2f} s (fitted k = {k_fit:.2f} on "
        f"{len(n)} runs of {n.min():.0f}-{n.max():.0f} photos) -> {t_part:.0f} s per "
        f"partition; m(n) = {m0:.3f} + {b * 1000:.3f}e-3 n GiB -> {m_part:.2f} GiB; "
        f"merge + mesh {merge_s / single['total'] * 1000:.1f} ms per photo -> "
        f"{merge_total:.0f} s; client {client_gib:.1f} GiB",
        f"{'workers':>8} {'partitions s':>13} {'merge s':>8} {'total h':>8} "
        f"{'per worker GiB':>15} {'cluster GiB':>12} {'client GiB':>11}",
    ]
    for w in workers:
        parts_s = max(tiles * t_part / w, t_part)
        lines.append(
            f"{w:>8} {parts_s:>13.0f} {merge_total:>8.0f} {(parts_s + merge_total) / 3600:>8.2f} "
            f"{m_part:>15.2f} {w * m_part:>12.1f} {client_gib:>11.1f}"
        )
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=float, default=120.0, help="photographed square, m")
    ap.add_argument("--tile-m", type=float, default=40.0)
    ap.add_argument("--overlap", type=float, default=10.0, help="tile overlap, m")
    ap.add_argument("--step", type=float, default=10.0, help="photo grid spacing, m")
    ap.add_argument("--altitude", type=float, default=28.0, help="photo height, m")
    ap.add_argument("--width", type=int, default=480, help="photo width, px")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--tau", type=float, default=0.5, help="evaluate.tau_m, m")
    args = ap.parse_args()
    print(hardware())
    print(f"commit {commit()}; load average at the start: {os.getloadavg()[0]:.1f}")
    from avr_mission.config import load_config
    from avr_mission.recon.evaluate import evaluate

    with tempfile.TemporaryDirectory(prefix="bench_recon_tiles_") as tmp_s:
        tmp = Path(tmp_s)
        cfg_path = tmp / "c.toml"
        w = args.width
        cfg_path.write_text(CONFIG.format(w=w, h=w * 3 // 4, jobs=args.jobs, tau=args.tau))
        t0 = time.perf_counter()
        truth, visit = site(tmp, args.size, args.step, args.altitude, cfg_path)
        print(f"rendered in {time.perf_counter() - t0:.0f} s")
        plan = tiled_plan(tmp, args.size, args.tile_m, args.overlap)
        single = _py(RUN, str(cfg_path), str(visit), str(tmp / "single"), "-")
        tiled = _py(RUN, str(cfg_path), str(visit), str(tmp / "tiled"), str(plan))
        cfg = load_config(cfg_path)
        m1 = evaluate(tmp / "single", truth, tmp / "e1", cfg, plot=False)
        m2 = evaluate(tmp / "tiled", truth, tmp / "e2", cfg, plot=False)
        rep = json.loads((tmp / "tiled" / "report.json").read_text())
    t = rep["tiles"]
    print(
        f"\n{len(t['partitions'])} partitions of tiles of {args.tile_m:g} m (overlap "
        f"{t['overlap_m']:g} m), {args.jobs} workers; photos {w} px, grid {args.step:g} m at "
        f"{args.altitude:g} m"
    )
    print("| partition | photos | registered | points | time s | peak GiB |")
    print("|---|---|---|---|---|---|")
    for p in t["partitions"]:
        print(
            f"| {p['tile']} | {p['photos']} | {p['registered']} | {p['points']} | "
            f"{p['time_s']:.1f} | {p['memory_peak_gib']:.2f} |"
        )
    gaps = [q["centre_gap_max_m"] for q in t["pairs"] if q["centre_gap_max_m"] is not None]
    print(
        f"\nshared photos: {len(t['pairs'])} pairs, largest centre gap "
        f"{max(gaps) if gaps else float('nan'):.3f} m (limit {t['centre_tolerance_m']} m)"
    )
    print("\n| run | registered | points | completeness | precision | wall s | peak GiB (client) |")
    print("|---|---|---|---|---|---|---|")
    for name, r, m in (("single", single, m1), ("tiled, merged", tiled, m2)):
        print(
            f"| {name} | {r['registered']} / {r['total']} | {r['points']} | "
            f"{100 * m['completeness']:.1f} % | {100 * m['precision']:.1f} % | "
            f"{r['wall_s']:.0f} | {r['peak_gib']:.2f} |"
        )
    ts = rep["times_s"]
    print(f"\nsingle times s: {json.dumps(single['times_s'])}")
    print(f"tiled times s: {json.dumps(ts)}")
    busy = sum(p["time_s"] for p in t["partitions"])
    print(
        f"partitions: {busy:.0f} s in their processes, {ts['partitions']:.0f} s of wall on "
        f"{args.jobs} workers (cluster start, process start, transfers included)"
    )
    merge_s = ts["merge"] + ts["mesh"]
    print("\n" + "\n".join(model_5km(t["partitions"], single, tiled, merge_s)))


if __name__ == "__main__":
    main()
