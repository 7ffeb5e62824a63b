"""``avr-mission reconstruct VISIT... --out RECON``: the stage as a readable list of steps.

read visits -> database (copied from ``--from RECON`` when given) -> extract the new photos ->
spatial matching of the new pairs -> mapping, each model's Sim3 to ENU, joined -> sparse/0 and
points.ply -> (dense MVS where CUDA is present) -> proxy.ply -> report.json.

Everything is written under a hidden stage folder and moved into ``RECON`` at the end, so a
failure leaves no half-written reconstruction; the visits and ``--from`` are only read.
"""

from __future__ import annotations

import json
import logging
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap
import trimesh

from avr_mission.config import Config
from avr_mission.errors import ReconstructionError
from avr_mission.fileio import StagedDir, atomic_write_text
from avr_mission.recon import REPORT_FORMAT, sfm
from avr_mission.recon.points import points_of, write_points_ply
from avr_mission.recon.proxy import (
    build_proxy,
    crop_to_area,
    face_evidence,
    with_earlier_faces,
    write_proxy_ply,
)
from avr_mission.recon.visits import Visit, read_visits

log = logging.getLogger(__name__)

STEPS = ("extract", "match", "map", "align", "dense", "mesh")


@dataclass
class ReconResult:
    """What ``reconstruct`` wrote, for the CLI summary."""

    out: Path
    report: dict[str, Any]
    dense_skipped: str | None = None
    """Why ``--dense`` was not run (no CUDA build of pycolmap), None when it ran or was off."""
    files: list[Path] = field(default_factory=list)


def read_report(recon: Path) -> dict[str, Any]:
    """``RECON/report.json``, checked for its format.

    Raises
    ------
    ReconstructionError
        Missing folder, report or database, or not an avr-mission reconstruction.
    """
    path = Path(recon) / "report.json"
    if not Path(recon).is_dir() or not path.is_file():
        raise ReconstructionError(f"{path}: missing; give a folder `avr-mission reconstruct` wrote")
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise ReconstructionError(f"{path}: not readable JSON ({exc})") from None
    if not isinstance(report, dict) or report.get("format") != REPORT_FORMAT:
        raise ReconstructionError(f"{path}: not an avr-mission reconstruction report")
    return report


def _earlier_database(source: Path, visits: list[Visit], out: Path) -> Path:
    """Check ``--from`` against the visits given and return its database."""
    if source.resolve() == out.resolve():
        raise ReconstructionError(
            f"{source}: --from and --out are the same folder; write the new reconstruction "
            "to a new --out (the earlier one is an input and stays untouched)"
        )
    report = read_report(source)
    db = source / "database.db"
    if not db.is_file():
        raise ReconstructionError(f"{db}: missing; the earlier reconstruction has no database")
    given = {str(v.folder.resolve()) for v in visits}
    for earlier in report.get("visits", []):
        if str(Path(earlier).resolve()) not in given:
            raise ReconstructionError(
                f"{source / 'report.json'}: visit {earlier} is not among the visits given; "
                "pass every earlier visit again (reconstruct V1 V2 --from RECON1)"
            )
    return db


class _Steps:
    """Rich progress over the stage's steps, and the time each took."""

    def __init__(self, show: bool) -> None:
        self.times_s: dict[str, float] = {}
        self.bar: Any = None
        if show:
            from rich.console import Console
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

            self.bar = Progress(
                TextColumn("reconstruct: {task.description:<8}"),
                BarColumn(),
                TimeElapsedColumn(),
                console=Console(stderr=True),
            )
            self.task = self.bar.add_task("", total=len(STEPS))
            self.bar.start()

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        if self.bar is not None:
            self.bar.update(self.task, description=name)
        t0 = time.perf_counter()
        yield
        self.times_s[name] = self.times_s.get(name, 0.0) + time.perf_counter() - t0
        if self.bar is not None:
            self.bar.advance(self.task)

    def close(self, ok: bool) -> None:
        if self.bar is not None:
            if ok:
                self.bar.update(self.task, completed=len(STEPS), description="done")
            self.bar.stop()


def reconstruct(
    visit_dirs: list[Path],
    out: Path,
    cfg: Config,
    from_recon: Path | None = None,
    dense: bool = False,
    mesh_kind: str | None = None,
    progress: bool = False,
    on_step: Callable[[str], None] | None = None,
    area: Path | None = None,
) -> ReconResult:
    """Reconstruct one or more visits into ``out`` (``docs/CONTRACTS.md`` section 2).

    Parameters
    ----------
    visit_dirs
        Visit folders (photos.json + photos/), in flight order; with ``from_recon`` they must
        include every visit of that reconstruction.
    from_recon
        An earlier reconstruction whose database (features, matches) is reused: only new
        photos are extracted and only new pairs matched.
    dense
        Run dense MVS (``patch_match_stereo``) when pycolmap is a CUDA build; otherwise the
        model stays sparse and the result says so.
    mesh_kind
        "heightfield" or "poisson"; None takes ``cfg.recon.mesh`` ("auto": heightfield for one
        visit, poisson for several).
    area
        The site's polygon (GeoJSON or KML, as ``survey`` reads it): the proxy keeps only the
        faces over it, so the next plans look at the site, not at everything the photos saw.

    Raises
    ------
    VisitError, ReconstructionError
        Bad visits, a bad ``--from``, or a reconstruction that registers too few photos.
    """
    rc = cfg.recon
    visits = read_visits([Path(v) for v in visit_dirs])
    photos = [p for v in visits for p in v.photos]
    earlier_db = _earlier_database(Path(from_recon), visits, out) if from_recon else None
    area_en = None
    if area is not None:  # read before the long steps: a bad file fails at once
        from avr_mission.geo import LocalFrame, Origin
        from avr_mission.plan.survey import read_area_en

        area_en = read_area_en(area, LocalFrame(Origin.from_json(visits[0].manifest["origin"])))
    kind = mesh_kind or rc.mesh
    if kind == "auto":
        kind = "heightfield" if len(visits) == 1 else "poisson"
    steps = _Steps(progress)
    ok = False
    try:
        with StagedDir(out) as stage, tempfile.TemporaryDirectory(prefix="avr-recon-") as tmp:
            db = stage.path / "database.db"
            if earlier_db is not None:
                shutil.copyfile(earlier_db, db)
            image_root = sfm.link_image_root(visits, Path(tmp) / "images")
            with steps.step("extract"):
                extracted = sfm.extract(db, image_root, photos, visits[0].camera, rc)
            with steps.step("match"):
                pairs = sfm.match(db, rc)
            with steps.step("map"):
                earlier_model = Path(from_recon) / "sparse" / "0" if from_recon else None
                if earlier_model is not None and not (earlier_model / "images.bin").is_file():
                    earlier_model = None
                model = sfm.map_and_align(
                    db, image_root, photos, Path(tmp) / "mapping", rc, earlier_model
                )
            steps.times_s["align"] = model.times_s["align"]
            steps.times_s["map"] -= model.times_s["align"]
            rec = model.reconstruction
            sparse = stage.path / "sparse" / "0"
            sparse.mkdir(parents=True)
            rec.write(sparse)
            points = points_of(rec)
            write_points_ply(points, stage.path / "points.ply")
            dense_skipped, dense_file = None, None
            with steps.step("dense"):
                if dense and pycolmap.has_cuda:
                    dense_file = _dense(stage.path, sparse, image_root, rc.num_threads)
                elif dense:
                    dense_skipped = (
                        "pycolmap here is a CPU build (pycolmap.has_cuda is False): dense MVS "
                        "(patch_match_stereo) needs CUDA (pip install pycolmap-cuda12); the "
                        "model is SPARSE"
                    )
                    log.warning(dense_skipped)
            with steps.step("mesh"):
                proxy = build_proxy(points, kind, rc)
                carried = 0
                if from_recon is not None and (Path(from_recon) / "proxy.ply").is_file():
                    earlier = trimesh.load_mesh(
                        str(Path(from_recon) / "proxy.ply"), file_type="ply", process=False
                    )
                    proxy, carried = with_earlier_faces(proxy, earlier, rc.carry_distance_m)
                outside = 0
                if area_en is not None:
                    (x0, y0), (x1, y1) = proxy.bounds[0, :2], proxy.bounds[1, :2]
                    proxy, outside = crop_to_area(proxy, area_en)
                    if len(proxy.faces) == 0:
                        (a0, b0), (a1, b1) = area_en.min(axis=0), area_en.max(axis=0)
                        raise ReconstructionError(
                            f"{area}: no face of the {kind} proxy (east {x0:.0f}..{x1:.0f}, "
                            f"north {y0:.0f}..{y1:.0f} m) lies over this area (east "
                            f"{a0:.0f}..{a1:.0f}, north {b0:.0f}..{b1:.0f} m); is it the site's "
                            "polygon (WGS84 longitude, latitude)? If it is, the model is not "
                            f"aligned to the site ({rec.num_reg_images()} photos registered): "
                            "fly with more overlap"
                        )
                evidence = face_evidence(proxy, points, rc.support_radius_m)
                write_proxy_ply(proxy, evidence, stage.path / "proxy.ply")
            report = _report(
                visits, rec, points, model, steps.times_s, extracted, pairs, kind, dense_file
            )
            report["proxy_faces"] = len(proxy.faces)
            report["proxy_faces_carried"] = carried
            report["proxy_area"] = str(Path(area).resolve()) if area is not None else None
            report["proxy_faces_outside_area"] = outside
            if dense_skipped:
                report["dense_skipped"] = dense_skipped
            atomic_write_text(stage.path / "report.json", json.dumps(report, indent=1) + "\n")
        ok = True
    finally:
        steps.close(ok)
    files = [out / n for n in ("database.db", "sparse/0", "points.ply", "proxy.ply", "report.json")]
    return ReconResult(out=out, report=report, dense_skipped=dense_skipped, files=files)


def _dense(stage: Path, sparse: Path, image_root: Path, num_threads: int) -> str:
    """Undistort, patch-match stereo (CUDA) and fuse into ``dense/fused.ply``."""
    ws = stage / "dense"
    pycolmap.undistort_images(ws, sparse, image_root, num_threads=num_threads)
    pycolmap.patch_match_stereo(ws)
    pycolmap.stereo_fusion(ws / "fused.ply", ws, output_type="PLY")
    return "dense/fused.ply"


def _report(
    visits: list[Visit],
    rec: pycolmap.Reconstruction,
    points: Any,
    model: sfm.MappedModel,
    times_s: dict[str, float],
    extracted: int,
    pairs: int,
    kind: str,
    dense_file: str | None,
) -> dict[str, Any]:
    images = []
    for v in visits:
        for p in v.photos:
            img = rec.find_image_with_name(p.name)
            entry: dict[str, Any] = {
                "name": p.name,
                "visit": p.visit,
                "registered": bool(img is not None and img.has_pose),
                "prior_position_enu_m": list(p.prior_position_enu_m),
                "position_enu_m": None,
                "R_enu_from_cam": None,
            }
            if entry["registered"]:
                entry["position_enu_m"] = [float(c) for c in img.projection_center()]
                R = img.cam_from_world().rotation.matrix().T
                entry["R_enu_from_cam"] = np.round(R, 9).tolist()
            images.append(entry)
    n_reg = sum(e["registered"] for e in images)
    return {
        "format": REPORT_FORMAT,
        "model": "dense" if dense_file else "sparse",
        "origin": visits[0].manifest["origin"],
        "camera": visits[0].camera.to_json(),
        "visits": [str(v.folder.resolve()) for v in visits],
        "images_total": len(images),
        "images_registered": n_reg,
        "images_extracted": extracted,
        "image_pairs_matched": pairs,
        "points": len(points),
        "track_length_mean": float(np.mean(points.track_length)) if len(points) else 0.0,
        "reprojection_error_px_mean": float(np.mean(points.reproj_error_px))
        if len(points)
        else 0.0,
        "align_rms_m": model.align_residual_m,
        "models": [part.to_json() for part in model.parts],
        "warnings": list(model.warnings),
        "proxy": kind,
        "dense_points": dense_file,
        "times_s": {k: round(float(v), 3) for k, v in times_s.items()},
        "images": images,
    }
