"""Benchmark of tiled reconstruction (``reconstruct --tiles``) against one reconstruction.

A synthetic city (``avr_mission/city.py``, low buildings) of ``--size`` metres, its nadir
photos rendered from the true mesh on a grid (no flight), cut into tiles of ``--tile-m`` as
the planner cuts (:func:`avr_mission.plan.tiles.layout`, overlap ``--overlap``). The photos
are reconstructed once in one piece and once per tile on an embedded Dask cluster of
``--jobs`` workers, each in its own process, so each run's peak memory is its own (VmHWM).
Prints the hardware, per partition its photos, registered photos, time and peak memory, the
merged model against the single one (registered, points, completeness and precision at
``--tau``, the dense model's at each ``evaluate.dense_taus_m``, wall, peak memory), the
client's merge time (as the partitions came, and the final pass), and the 5 km city on
paper (:func:`model_5km`). Both runs are dense (the default) unless ``--sparse``.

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
dense = {dense}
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
    report = reconstruct([visit], out, cfg).report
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


def record_bytes_per_photo(n: int = 20_000) -> float:
    """The client's per-photo records of a tiled merge (a photo's pose from each of ~1.5
    partitions, its report entry), measured with tracemalloc over ``n`` synthetic photos."""
    import tracemalloc

    from avr_mission.recon.merge import Pose

    rng = np.random.default_rng(0)
    tracemalloc.start()
    base = tracemalloc.get_traced_memory()[0]
    poses: dict[str, dict[int, Pose]] = {}
    images = []
    for k in range(n):
        name = f"visit_{k // 1000:03d}/IMG_{k:06d}.jpg"
        held = {j: Pose(rng.normal(size=3), np.eye(3)) for j in range(1 + (k % 2))}
        poses[name] = held
        pose = held[0]
        images.append(
            {
                "name": name,
                "visit": 0,
                "registered": True,
                "prior_position_enu_m": [float(v) for v in pose.centre],
                "position_enu_m": [float(v) for v in pose.centre],
                "R_enu_from_cam": np.round(pose.R_enu_from_cam, 9).tolist(),
            }
        )
    used = tracemalloc.get_traced_memory()[0] - base
    tracemalloc.stop()
    return used / n


def model_5km(
    parts: list[dict[str, Any]],
    single: dict[str, Any],
    tiled: dict[str, Any],
    stream_s: float,
    final_s: float,
    photo_bytes: float,
    out_bytes: float,
    workers: tuple[int, ...] = (1, 4, 16, 64),
) -> list[str]:
    """Time and memory of reconstructing the 5 km city (the planning model's 361 tiles of
    270 m, 600 views per tile, overlap 30 m) per tile on W one-thread workers, on paper.

    Model: a partition of n photos takes t(n) = a n^k, k the exponent fitted (least squares
    on logs) to this run's partitions and its single reconstruction but at least 1 (the
    mapper does not get cheaper per photo with more photos), a through the partitions' mean;
    it peaks at m(n) = m0 + b n (fitted, linear). A partition holds 600 x ((270 + 2 x 30) /
    270)^2 photos. The client takes each partition as it finishes (this run's time per
    partition photo, ``stream_s``), one at a time, while the others run: the partitions and
    that stream take max(N t / W, t, N x stream); then the client's final pass (sparse/0,
    the joined files, the report: this run's ``final_s`` per site photo) follows. The client
    holds its base (this run's client peak), the per-photo records
    (:func:`record_bytes_per_photo`, times the site's photos), the photos of the 2 W
    partitions in flight (this run's bytes per photo) and one partition's returned files
    (this run's bytes per partition photo)."""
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
    part_photos = float(sum(p["photos"] for p in parts))
    stream_part = stream_s / part_photos * n_part
    final_total = final_s / single["total"] * site_photos
    records = record_bytes_per_photo()
    gib = float(2**30)
    client_base = tiled["peak_gib"] + records * site_photos / gib
    out_part = out_bytes / part_photos * n_part / gib
    lines = [
        f"5 km x 5 km city, model: {tiles} partitions of ~{n_part:.0f} photos, "
        f"{site_photos:,} photos; t(n) = {a:.3g} n^{k:.2f} s (fitted k = {k_fit:.2f} on "
        f"{len(n)} runs of {n.min():.0f}-{n.max():.0f} photos) -> {t_part:.0f} s per "
        f"partition; m(n) = {m0:.3f} + {b * 1000:.3f}e-3 n GiB -> {m_part:.2f} GiB; "
        f"client: {stream_s / part_photos * 1000:.1f} ms per partition photo as each comes "
        f"-> {stream_part:.1f} s per partition, final pass {final_s / single['total'] * 1000:.2f}"
        f" ms per site photo -> {final_total:.0f} s; records {records:.0f} B per photo; base "
        f"{tiled['peak_gib']:.2f} GiB + records {records * site_photos / gib:.2f} GiB + one "
        f"partition's files {out_part:.2f} GiB + photos in flight "
        f"{photo_bytes / 1024:.0f} KiB per photo",
        f"{'workers':>8} {'partitions s':>13} {'client stream s':>16} {'final s':>8} "
        f"{'total h':>8} {'per worker GiB':>15} {'cluster GiB':>12} {'client GiB':>11}",
    ]
    for w in workers:
        parts_s = max(tiles * t_part / w, t_part)
        stream_total = tiles * stream_part
        total = max(parts_s, stream_total) + stream_part + final_total
        in_flight = 2 * w * n_part * photo_bytes / gib
        lines.append(
            f"{w:>8} {parts_s:>13.0f} {stream_total:>16.0f} {final_total:>8.0f} "
            f"{total / 3600:>8.2f} {m_part:>15.2f} {w * m_part:>12.1f} "
            f"{client_base + out_part + in_flight:>11.2f}"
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
    ap.add_argument("--sparse", action="store_true", help="both runs sparse (recon.dense false)")
    args = ap.parse_args()
    print(hardware())
    print(f"commit {commit()}; load average at the start: {os.getloadavg()[0]:.1f}")
    from avr_mission.config import load_config
    from avr_mission.recon.evaluate import evaluate

    with tempfile.TemporaryDirectory(prefix="bench_recon_tiles_") as tmp_s:
        tmp = Path(tmp_s)
        cfg_path = tmp / "c.toml"
        w = args.width
        dense = "false" if args.sparse else "true"
        cfg_path.write_text(
            CONFIG.format(w=w, h=w * 3 // 4, jobs=args.jobs, tau=args.tau, dense=dense)
        )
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
        photo_bytes = float(np.mean([p.stat().st_size for p in (visit / "photos").iterdir()]))
        out_bytes = float(
            sum(f.stat().st_size for f in (tmp / "tiled" / "tiles").rglob("*") if f.is_file())
        )
    t = rep["tiles"]
    print(
        f"\n{len(t['partitions'])} partitions of tiles of {args.tile_m:g} m (overlap "
        f"{t['overlap_m']:g} m), {args.jobs} workers; photos {w} px, grid {args.step:g} m at "
        f"{args.altitude:g} m"
    )
    print("| partition | photos | registered | points | dense points (owned) | time s | peak GiB |")
    print("|---|---|---|---|---|---|---|")
    for p in t["partitions"]:
        print(
            f"| {p['tile']} | {p['photos']} | {p['registered']} | {p['points']} | "
            f"{p.get('dense_points')} ({p.get('dense_points_owned')}) | "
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
    for name, m in (("single", m1), ("tiled, merged", m2)):
        for d in (m.get("dense") or {}).get("at_tau", []):
            print(
                f"{name} dense at {d['tau_m'] * 1000:.0f} mm: completeness "
                f"{100 * d['completeness']:.1f} %, precision {100 * d['precision']:.1f} %"
            )
    ts = rep["times_s"]
    print(f"\nsingle times s: {json.dumps(single['times_s'])}")
    print(f"tiled times s: {json.dumps(ts)}")
    busy = sum(p["time_s"] for p in t["partitions"])
    print(
        f"partitions: {busy:.0f} s in their processes, {ts['partitions']:.0f} s of wall on "
        f"{args.jobs} workers (cluster start, process start, transfers included)"
    )
    print(
        f"client merge: {ts['merge_stream']:.2f} s as the partitions came, "
        f"{ts['merge_final']:.2f} s final pass; {1000 * ts['merge'] / single['total']:.1f} ms "
        f"per site photo; photos {photo_bytes / 1024:.0f} KiB each, the tiles' returned files "
        f"{out_bytes / 2**20:.1f} MiB"
    )
    lines = model_5km(
        t["partitions"],
        single,
        tiled,
        ts["merge_stream"],
        ts["merge_final"],
        photo_bytes,
        out_bytes,
    )
    print("\n" + "\n".join(lines))


if __name__ == "__main__":
    main()
