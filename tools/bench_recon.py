"""Benchmark ``reconstruct`` on 150 rendered photos of 1024x768: sparse + dense (target
<= 5 minutes and <= 4 GiB peak memory on 2 cores), and GLOMAP beside the incremental mapper.

The photos are a nadir survey of the bundled village scene at 25 m (a 15 x 10 grid, 80 %
front / 70 % side overlap), rendered from a flight log written in code (the executor's
capture messages, as ``tests/test_render_log.py`` writes them) by ``render``. Then the
reconstruction runs with the default ``[recon]`` settings (2 threads; dense on, depth maps at
``recon.dense_max_image_size_px``) and the table gives the time per step, photos registered,
points, peak memory, and the accuracy and completeness against the true mesh (sparse and
dense). Last, ``pycolmap.global_mapping`` (GLOMAP) maps the same database again, timed, with
the photos it registers, beside the incremental mapper's ``map`` step.

    .venv/bin/python tools/bench_recon.py [--photos 150] [--keep DIR] [--sparse] [--no-glomap]

The photos are rendered once into ``--keep`` (reused when it already holds them).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from avr_mission.config import config_from_dict  # noqa: E402
from avr_mission.recon.evaluate import evaluate  # noqa: E402
from avr_mission.recon.reconstruct import reconstruct  # noqa: E402
from avr_mission.render.visit import render_visit  # noqa: E402
from tests.test_render_log import write_log  # noqa: E402
from tools.hardware import hardware  # noqa: E402

SCENE = ROOT / "missions" / "scenes" / "village.ply"


def _views(n: int) -> list:
    cols = 15
    rows = -(-n // cols)
    views = []
    for j in range(rows):
        for i in range(cols):
            if len(views) == n:
                break
            x = -42.0 + 6.0 * i
            views.append(((x if j % 2 == 0 else -x, -40.5 + 9.0 * j, 25.0), 0.0, -90.0))
    return views


def _glomap(recon: Path, visit: Path, threads: int, report: dict) -> list[tuple[str, str]]:
    """GLOMAP on a copy of the reconstruction's database: time and photos registered."""
    import pycolmap

    from avr_mission.recon.sfm import link_image_root, quiet_glog
    from avr_mission.recon.visits import read_visits

    with tempfile.TemporaryDirectory(prefix="bench-glomap-") as tmp:
        db = Path(tmp) / "database.db"
        shutil.copyfile(recon / "database.db", db)
        images = link_image_root(read_visits([visit]), Path(tmp) / "images")
        options = pycolmap.GlobalPipelineOptions(num_threads=threads, random_seed=0)
        quiet_glog()
        t0 = time.perf_counter()
        models = pycolmap.global_mapping(db, images, Path(tmp) / "out", options=options)
        t = time.perf_counter() - t0
    registered = max((rec.num_reg_images() for rec in models.values()), default=0)
    return [
        (
            "incremental mapper: map s / registered",
            f"{report['times_s']['map']:.1f} / {report['images_registered']}",
        ),
        ("GLOMAP global_mapping: s / registered (largest model)", f"{t:.1f} / {registered}"),
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=int, default=150)
    ap.add_argument("--keep", type=Path, default=None, help="folder for the rendered visit")
    ap.add_argument("--sparse", action="store_true", help="no dense step")
    ap.add_argument("--no-glomap", action="store_true", help="skip the GLOMAP measurement")
    args = ap.parse_args()
    cfg = config_from_dict(
        {
            "camera": {"image_width_px": 1024, "image_height_px": 768, "hfov_deg": 84.0},
            "render": {"width_px": 1024, "height_px": 768},
        },
        source="<bench>",
    )
    work = args.keep or Path(tempfile.mkdtemp(prefix="bench-recon-"))
    visit = work / "visit1"
    t0 = time.perf_counter()
    if not (visit / "photos.json").is_file():
        log = write_log(work / "log" / "flight.mcap", _views(args.photos))
        render_visit(log, SCENE, visit, cfg, progress=True)
    t_render = time.perf_counter() - t0
    t0 = time.perf_counter()
    result = reconstruct([visit], work / "recon", cfg, dense=not args.sparse, progress=True)
    t_recon = time.perf_counter() - t0
    peak_gib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux
    m = evaluate(result.out, SCENE, work / "eval", cfg, plot=False)
    r = result.report
    load = os.getloadavg()
    dense_rows = []
    if "dense" in m:
        d, rd = m["dense"], r["dense"]
        dense_rows = [
            ("dense depth maps / size px", f"{rd['depth_maps']} / {rd['depth_map_size_px']}"),
            ("dense points / mesh faces", f"{rd['points']} / {rd['mesh_faces']}"),
            (
                "dense accuracy median / p90 mm",
                f"{d['accuracy_mm']['median']:.1f} / {d['accuracy_mm']['p90']:.1f}",
            ),
            *[
                (
                    f"dense completeness at {t['tau_m'] * 1000:.0f} mm",
                    f"{t['completeness'] * 100:.1f} %",
                )
                for t in d["at_tau"]
            ],
            ("dense pixel completeness", f"{d['pixel_completeness'] * 100:.1f} %"),
            (
                "dense depth error mean / std mm",
                f"{d['depth_error_mm']['mean']:.1f} / {d['depth_error_mm']['std']:.1f}",
            ),
        ]
    glomap_rows = []
    if not args.no_glomap:
        glomap_rows = _glomap(result.out, visit, cfg.recon.num_threads, r)
    rows = [
        ("photos", f"{r['images_total']} x 1024x768"),
        ("registered", f"{r['images_registered']}"),
        ("points", f"{r['points']}"),
        ("render (not part of the target) s", f"{t_render:.0f}"),
        *[(f"  {k} s", f"{v:.1f}") for k, v in r["times_s"].items()],
        ("reconstruct total s (target <= 300)", f"{t_recon:.0f}"),
        (
            "accuracy median / p90 mm",
            f"{m['accuracy_mm']['median']:.1f} / {m['accuracy_mm']['p90']:.1f}",
        ),
        ("sparse completeness at 50 mm", f"{m['completeness'] * 100:.1f} %"),
        ("camera centres vs logged RMS m", f"{r['align_rms_m']:.3f}"),
        ("peak memory GiB (target <= 4)", f"{peak_gib:.2f}"),
        *dense_rows,
        *glomap_rows,
    ]
    width = max(len(a) for a, _ in rows)
    print(f"bench_recon on {hardware()}")
    print(
        f"load average during the run: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
        "(the machine is shared: figures are upper bounds)"
    )
    for a, b in rows:
        print(f"| {a:<{width}} | {b:>20} |")
    print(f"files in {work}")


if __name__ == "__main__":
    main()
