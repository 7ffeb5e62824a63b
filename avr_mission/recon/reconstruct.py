"""``avr-mission reconstruct VISIT... --out RECON``: the stage as a readable list of steps.

read visits -> database (copied from ``--from RECON`` when given) -> extract the new photos ->
spatial matching of the new pairs -> mapping, each model's Sim3 to ENU, joined -> sparse/0 and
points.ply -> proxy.ply -> report.json, all written under a hidden stage folder and moved into
``RECON`` together, so a failure leaves no half-written sparse model; then (unless
``--sparse``) the dense model into ``RECON/dense`` (:mod:`avr_mission.recon.dense`: depth maps,
fusion, mesh), its finished depth maps kept when interrupted (``--resume`` goes on from them),
and report.json rewritten with it. The visits and ``--from`` are only read.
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
from numpy.typing import NDArray

from avr_mission import observed
from avr_mission.config import Config, ReconConfig
from avr_mission.errors import ReconstructionError
from avr_mission.fileio import StagedDir, atomic_write_bytes, atomic_write_text
from avr_mission.mesh import faces_subset
from avr_mission.recon import REPORT_FORMAT, frontier, sfm
from avr_mission.recon import dense as dense_step
from avr_mission.recon.points import Points, points_of, read_points_ply, write_points_ply
from avr_mission.recon.proxy import (
    build_proxy,
    dense_evidence,
    dense_surface,
    face_evidence,
    inside_area,
    with_earlier_faces,
    with_frontier,
    write_proxy_ply,
)
from avr_mission.recon.visits import Visit, read_visits

log = logging.getLogger(__name__)

STEPS = ("extract", "match", "map", "align", "mesh", "dense")


@dataclass
class ReconResult:
    """What ``reconstruct`` wrote, for the CLI summary."""

    out: Path
    report: dict[str, Any]
    dense_skipped: str | None = None
    """Why there is no dense model though one was asked for; None when it was made or off."""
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
    dense: bool | None = None,
    mesh_kind: str | None = None,
    progress: bool = False,
    on_step: Callable[[str], None] | None = None,
    area: Path | None = None,
    resume: bool = False,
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
        Make the dense model (:mod:`avr_mission.recon.dense`: depth maps by SGBM on the CPU,
        PatchMatch with a CUDA build of pycolmap; fusion; mesh); None takes ``cfg.recon.dense``.
    resume
        ``out`` holds this reconstruction already (an interrupted or earlier run of the same
        visits): its sparse model and finished depth maps are reused and only the rest of the
        dense step runs.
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
    dense = rc.dense if dense is None else dense
    if dense:
        dense_step.check_config(rc)
    visits = read_visits([Path(v) for v in visit_dirs])
    photos = [p for v in visits for p in v.photos]
    area_en = None
    if area is not None:  # read before the long steps: a bad file fails at once
        from avr_mission.geo import LocalFrame, Origin
        from avr_mission.plan.survey import read_area_en

        area_en = read_area_en(area, LocalFrame(Origin.from_json(visits[0].manifest["origin"])))
    if resume:
        site = _Site(from_recon, area, area_en, 0)
        return _resume(visits, Path(out), cfg, dense, progress, site)
    earlier_db = _earlier_database(Path(from_recon), visits, out) if from_recon else None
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
            site = _Site(from_recon, area, area_en, rec.num_reg_images())
            with steps.step("mesh"):
                proxy, carried, outside, _ = site.fit(build_proxy(points, kind, rc), kind, rc)
                evidence = face_evidence(proxy, points, rc.support_radius_m)
                write_proxy_ply(proxy, evidence, stage.path / "proxy.ply")
            report = _report(visits, rec, points, model, steps.times_s, extracted, pairs, kind)
            report["proxy_faces"] = len(proxy.faces)
            report["proxy_faces_carried"] = carried
            report["proxy_area"] = str(Path(area).resolve()) if area is not None else None
            report["proxy_faces_outside_area"] = outside
            if dense:
                report["dense_state"] = (
                    "running: an interrupted dense step is finished by "
                    "`reconstruct ... --out THIS --resume`"
                )
            atomic_write_text(stage.path / "report.json", json.dumps(report, indent=1) + "\n")
        # the new sparse model is in place: an earlier run's dense maps (and the space they
        # carved) belong to another one
        if (Path(out) / dense_step.DENSE_DIR).exists():
            shutil.rmtree(Path(out) / dense_step.DENSE_DIR)
        (Path(out) / observed.FILE).unlink(missing_ok=True)
        files = [out / n for n in SPARSE_FILES]
        result = ReconResult(out=out, report=report, files=files)
        if dense:
            with steps.step("dense"):
                _dense(result, Path(out) / "sparse" / "0", visits, rc, site, points)
        ok = True
    finally:
        steps.close(ok)
    return result


SPARSE_FILES = ("database.db", "sparse/0", "points.ply", "proxy.ply", "report.json")


@dataclass
class _Site:
    """What the proxy is fitted to: the earlier proxy (``--from``) and the site's area."""

    from_recon: Path | None
    area: Path | None
    area_en: Any
    registered: int

    def fit(
        self,
        proxy: trimesh.Trimesh,
        kind: str,
        rc: ReconConfig,
        unobserved: NDArray[np.bool_] | None = None,
    ) -> tuple[trimesh.Trimesh, int, int, NDArray[np.bool_]]:
        """``proxy`` with the earlier proxy's faces it lacks, cropped to the area; (proxy,
        faces carried, faces dropped outside the area, (F,) bool: which faces are the
        frontier, from ``unobserved`` of the faces given)."""
        flag = np.zeros(len(proxy.faces), bool) if unobserved is None else unobserved
        carried = 0
        if self.from_recon is not None and (Path(self.from_recon) / "proxy.ply").is_file():
            earlier = trimesh.load_mesh(
                str(Path(self.from_recon) / "proxy.ply"), file_type="ply", process=False
            )
            proxy, carried = with_earlier_faces(proxy, earlier, rc.carry_distance_m)
            flag = np.concatenate([flag, np.zeros(carried, bool)])
        outside = 0
        if self.area_en is not None:
            area_en = self.area_en
            (x0, y0), (x1, y1) = proxy.bounds[0, :2], proxy.bounds[1, :2]
            inside = inside_area(proxy, area_en)
            proxy, outside, flag = faces_subset(proxy, inside), int((~inside).sum()), flag[inside]
            if len(proxy.faces) == 0:
                (a0, b0), (a1, b1) = area_en.min(axis=0), area_en.max(axis=0)
                raise ReconstructionError(
                    f"{self.area}: no face of the {kind} proxy (east {x0:.0f}..{x1:.0f}, "
                    f"north {y0:.0f}..{y1:.0f} m) lies over this area (east "
                    f"{a0:.0f}..{a1:.0f}, north {b0:.0f}..{b1:.0f} m); is it the site's "
                    "polygon (WGS84 longitude, latitude)? If it is, the model is not "
                    f"aligned to the site ({self.registered} photos registered): "
                    "fly with more overlap"
                )
        return proxy, carried, outside, flag


def _dense(
    result: ReconResult,
    sparse: Path,
    visits: list[Visit],
    rc: ReconConfig,
    site: _Site,
    points: Points,
) -> None:
    """The dense step over the committed sparse model of ``result.out``, then ``proxy.ply``
    from the dense mesh; the report is rewritten with its figures (or why there is no dense
    model)."""
    out = result.out
    report = result.report
    with tempfile.TemporaryDirectory(prefix="avr-dense-") as tmp:
        image_root = sfm.link_image_root(visits, Path(tmp) / "images")
        dense = dense_step.densify(out, sparse, image_root, rc)
    report.pop("dense_state", None)
    report["dense"] = dense.to_json()
    for k, v in dense.times_s.items():
        report["times_s"][f"dense_{k}"] = round(v, 3)
    if dense.depth_maps == 0 or dense.points == 0:
        why = (
            f"none of the {dense.images} registered photos had a stereo partner that gave a "
            "consistent depth map (recon.dense_baseline_ratio, dense_max_view_angle_deg, "
            "dense_min_shared_points); the model is SPARSE"
            if dense.depth_maps == 0
            else "stereo fusion kept no point of the depth maps; the model is SPARSE"
        )
        report.update(model="sparse", dense_points=None, dense_mesh=None, dense_skipped=why)
        result.dense_skipped = why
        log.warning(why)
    else:
        report.pop("dense_skipped", None)
        t0 = time.perf_counter()
        fused = read_points_ply(out / dense_step.POINTS)
        front, space = frontier.frontier_surface(out / dense_step.DENSE_DIR, fused, rc)
        report["times_s"]["dense_frontier"] = round(time.perf_counter() - t0, 3)
        if space is not None:
            result.files.append(space.save(out / observed.FILE))
        t0 = time.perf_counter()
        if len(front.faces):
            data = front.export(file_type="ply", encoding="binary")
            if not isinstance(data, bytes):
                raise ReconstructionError(f"{out / frontier.FRONTIER}: trimesh wrote no PLY")
            atomic_write_bytes(out / frontier.FRONTIER, data)
            result.files.append(out / frontier.FRONTIER)
        surface = dense_surface(out / dense_step.MESH, rc.proxy_max_faces)
        surface, unobserved = with_frontier(surface, front, rc.proxy_max_faces // 4)
        proxy, carried, outside, unobserved = site.fit(surface, "dense-mesh", rc, unobserved)
        views = dense_step.read_visibility(out / dense_step.DENSE_DIR / "points.ply.vis")
        evidence = dense_evidence(proxy, points, fused, views, rc.support_radius_m)
        evidence["unobserved"] = unobserved.astype(np.float64)
        write_proxy_ply(proxy, evidence, out / "proxy.ply")
        report["times_s"]["dense_proxy"] = round(time.perf_counter() - t0, 3)
        report["frontier"] = {
            "voxel_m": rc.frontier_voxel_m,
            "faces": len(front.faces),
            "area_m2": round(float(front.area), 1) if len(front.faces) else 0.0,
            "proxy_faces_unobserved": int(unobserved.sum()),
            "proxy_area_unobserved_m2": round(float(proxy.area_faces[unobserved].sum()), 1),
        }
        report.update(
            model="dense",
            dense_points=dense_step.POINTS,
            dense_mesh=dense_step.MESH,
            proxy="dense-mesh",
            proxy_faces=len(proxy.faces),
            proxy_faces_carried=carried,
            proxy_faces_outside_area=outside,
        )
        result.files += [out / dense_step.POINTS, out / dense_step.MESH]
    atomic_write_text(out / "report.json", json.dumps(report, indent=1) + "\n")


def _resume(
    visits: list[Visit],
    out: Path,
    cfg: Config,
    dense: bool,
    progress: bool,
    site: _Site,
) -> ReconResult:
    """``reconstruct --resume``: the dense step over ``out``'s sparse model of these visits
    (its ``--from`` and ``--area``, given again, fit the dense proxy as they fitted the
    sparse one)."""
    report = read_report(out)
    given = [str(v.folder.resolve()) for v in visits]
    if report.get("visits") != given:
        raise ReconstructionError(
            f"{out / 'report.json'}: reconstructs {report.get('visits')}, not the visits given; "
            "--resume finishes a reconstruction of the same visits (drop --resume to start anew)"
        )
    sparse = out / "sparse" / "0"
    if not (sparse / "images.bin").is_file():
        raise ReconstructionError(f"{sparse}: no sparse model to resume from; drop --resume")
    result = ReconResult(out=out, report=report, files=[out / n for n in SPARSE_FILES])
    if not dense:
        return result
    steps = _Steps(progress)
    ok = False
    try:
        with steps.step("dense"):
            rec = pycolmap.Reconstruction(sparse)
            site.registered = rec.num_reg_images()
            _dense(result, sparse, visits, cfg.recon, site, points_of(rec))
        ok = True
    finally:
        steps.close(ok)
    return result


def _report(
    visits: list[Visit],
    rec: pycolmap.Reconstruction,
    points: Any,
    model: sfm.MappedModel,
    times_s: dict[str, float],
    extracted: int,
    pairs: int,
    kind: str,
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
        "model": "sparse",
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
        "mapper": model.mapper,
        "models": [part.to_json() for part in model.parts],
        "warnings": list(model.warnings),
        "proxy": kind,
        "dense_points": None,
        "times_s": {k: round(float(v), 3) for k, v in times_s.items()},
        "images": images,
    }
