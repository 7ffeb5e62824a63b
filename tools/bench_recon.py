"""Benchmark ``reconstruct`` on 150 rendered photos of 1024x768: sparse + dense (target
<= 5 minutes and <= 4 GiB peak memory on 2 cores), and both SfM mappers.

The photos are a nadir survey of the bundled village scene at 25 m (a 15 x 10 grid, 80 %
front / 70 % side overlap), rendered from a flight log written in code (the executor's
capture messages, as ``tests/test_render_log.py`` writes them) by ``render``. Then the
reconstruction runs with the default ``[recon]`` settings (2 threads; dense on, depth maps at
``recon.dense_max_image_size_px``; ``recon.mapper``, or ``--mapper``) and the table gives the
time per step, the CPU time, photos registered, points, peak memory, and the accuracy and
completeness against the true mesh (sparse and dense). Last, the mapper that did not run
(incremental or global) maps the same database again and is aligned the same way, timed, with
the photos it registers and its points' accuracy, beside the one that ran.

    .venv/bin/python tools/bench_recon.py [--photos 150] [--keep DIR] [--sparse]
        [--mapper auto|incremental|global] [--no-other-mapper]

The photos are rendered once into ``--keep`` (reused when it already holds them; a folder
holds one photo count).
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


def _accuracy_mm(rec: object, truth: object) -> tuple[float, float]:
    """Median and p90 (mm) of the distance of a model's points to the true mesh, the points
    inside the truth's bounding box grown by 5 cm (``evaluate``'s crop at tau 5 cm)."""
    import numpy as np

    from avr_mission.raycast import SceneIndex
    from avr_mission.recon.points import points_of

    xyz = points_of(rec).xyz_enu_m  # type: ignore[arg-type]
    lo, hi = truth.bounds  # type: ignore[attr-defined]
    crop = np.all((xyz >= lo - 0.05) & (xyz <= hi + 0.05), axis=1)
    d, _ = SceneIndex(truth).closest_faces(xyz[crop])  # type: ignore[arg-type]
    return float(np.median(d) * 1000), float(np.percentile(d, 90) * 1000)


def _other_mapper(recon: Path, visit: Path, cfg: object, report: dict) -> list[tuple[str, str]]:
    """The mapper that did not run, on a copy of the reconstruction's database, aligned as
    ``reconstruct`` aligns it; time, photos registered, camera centres against the logged
    positions and point accuracy, beside the one that ran."""
    import dataclasses

    import pycolmap

    from avr_mission.mesh import load_mesh
    from avr_mission.recon.sfm import link_image_root, map_and_align
    from avr_mission.recon.visits import read_visits

    ran = report["mapper"]["mapper"]
    other = "incremental" if ran == "global" else "global"
    rc = dataclasses.replace(cfg.recon, mapper=other)  # type: ignore[attr-defined]
    truth = load_mesh(SCENE)
    visits = read_visits([visit])
    photos = [p for v in visits for p in v.photos]
    with tempfile.TemporaryDirectory(prefix="bench-mapper-") as tmp:
        db = Path(tmp) / "database.db"
        shutil.copyfile(recon / "database.db", db)
        images = link_image_root(visits, Path(tmp) / "images")
        t0 = time.perf_counter()
        model = map_and_align(db, images, photos, Path(tmp) / "mapping", rc)
        t = time.perf_counter() - t0
    rows = []
    for name, secs, rec, rms in (
        (
            ran,
            report["times_s"]["map"] + report["times_s"]["align"],
            pycolmap.Reconstruction(recon / "sparse" / "0"),
            report["align_rms_m"],
        ),
        (other, t, model.reconstruction, model.align_residual_m),
    ):
        med, p90 = _accuracy_mm(rec, truth)
        rows.append(
            (
                f"{name} mapper{' (ran)' if name == ran else ''}: map+align s / registered / "
                "centres RMS m / accuracy median, p90 mm",
                f"{secs:.1f} / {rec.num_reg_images()} / {rms:.3f} / {med:.1f}, {p90:.1f}",
            )
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--photos", type=int, default=150)
    ap.add_argument("--keep", type=Path, default=None, help="folder for the rendered visit")
    ap.add_argument("--sparse", action="store_true", help="no dense step")
    ap.add_argument(
        "--mapper",
        choices=("auto", "incremental", "global"),
        default=None,
        help="recon.mapper (default: the config's)",
    )
    ap.add_argument(
        "--no-other-mapper",
        action="store_true",
        help="skip mapping again with the mapper that did not run",
    )
    args = ap.parse_args()
    cfg = config_from_dict(
        {
            "camera": {"image_width_px": 1024, "image_height_px": 768, "hfov_deg": 84.0},
            "render": {"width_px": 1024, "height_px": 768},
            "recon": {"mapper": args.mapper} if args.mapper else {},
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
    load0 = os.getloadavg()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    result = reconstruct([visit], work / "recon", cfg, dense=not args.sparse, progress=True)
    t_recon = time.perf_counter() - t0
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    cpu_recon = cpu1.ru_utime - cpu0.ru_utime + cpu1.ru_stime - cpu0.ru_stime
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
    mapper_rows = []
    if not args.no_other_mapper:
        mapper_rows = _other_mapper(result.out, visit, cfg, r)
    rows = [
        ("photos", f"{r['images_total']} x 1024x768"),
        ("registered", f"{r['images_registered']}"),
        ("mapper (recon.mapper)", f"{r['mapper']['mapper']} ({r['mapper']['setting']})"),
        ("points", f"{r['points']}"),
        ("render (not part of the target) s", f"{t_render:.0f}"),
        *[(f"  {k} s", f"{v:.1f}") for k, v in r["times_s"].items()],
        ("reconstruct total s (target <= 300)", f"{t_recon:.0f}"),
        ("reconstruct CPU time s (both cores)", f"{cpu_recon:.0f}"),
        (
            "accuracy median / p90 mm",
            f"{m['accuracy_mm']['median']:.1f} / {m['accuracy_mm']['p90']:.1f}",
        ),
        ("sparse completeness at 50 mm", f"{m['completeness'] * 100:.1f} %"),
        ("camera centres vs logged RMS m", f"{r['align_rms_m']:.3f}"),
        ("peak memory GiB (target <= 4)", f"{peak_gib:.2f}"),
        *dense_rows,
        *mapper_rows,
    ]
    width = max(len(a) for a, _ in rows)
    print(f"bench_recon on {hardware()}")
    print(
        f"load average (1 / 5 / 15 min) before reconstruct: {load0[0]:.1f} / {load0[1]:.1f} / "
        f"{load0[2]:.1f}, after: {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} "
        "(the machine is shared: wall times are upper bounds)"
    )
    for a, b in rows:
        print(f"| {a:<{width}} | {b:>20} |")
    print(f"files in {work}")


if __name__ == "__main__":
    main()
