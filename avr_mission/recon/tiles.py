"""A tiled site's visits reconstructed per tile on Dask, and merged into one site model in ENU.

``avr-mission reconstruct VISIT... --out RECON --tiles PLAN/plan.json``:

1. **Partition.** The tile layout comes from the tiled plan (``OUT/plan.json``, format
   ``avr-mission-tiled-plan``: each tile's ``core_enu_m``). A photo belongs to every partition
   whose square, its tile's core grown by ``tiles.recon_overlap_m`` (default the plan's
   ``overlap_m``), holds its logged camera position (east, north); a photo in no square goes
   to the partition of the nearest core, so none is lost. Neighbouring partitions share the
   photos over their seam.
2. **Reconstruct.** Each partition is one Dask task (:mod:`avr_mission.cluster`: an embedded
   LocalCluster of ``tiles.jobs`` workers, or the running cluster at ``cluster.scheduler``).
   The task carries its photos (bytes) and its visits' ``photos.json`` (the partition's
   entries); on the worker a fresh process (:mod:`avr_mission.recon.partition_task`) runs the
   ordinary pipeline (:func:`reconstruct.reconstruct`: pycolmap, every model aligned to ENU by
   its pose priors), sparse; the task returns the output files (no database).
3. **Merge.** One COLMAP model in ENU, ``sparse/0``: every photo once, its pose from the
   partition whose core is nearest its camera (of those that registered it), its keypoints
   from every partition that registered it; each 3D point from the partition whose core is
   nearest it (so the overlaps are not counted twice), with its track. ``points.ply`` is that
   model's points, ``proxy.ply`` is meshed again from them (:func:`proxy.build_proxy`), and
   ``report.json`` is the ordinary report plus ``tiles``: per partition its photos,
   registered photos and models, and per pair of partitions the distance between the camera
   centres of the photos they share (max, median), against ``tiles.recon_centre_tolerance_m``.
   Each partition's own outputs are kept under ``RECON/tiles/NNN/``.

``evaluate`` and ``next`` read the merged folder as any reconstruction (``docs/CONTRACTS.md``
section 2); it has no ``database.db``, so ``--from`` it is refused.
"""

from __future__ import annotations

import contextlib
import json
import logging
import re
import shutil
import socket
import tempfile
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pycolmap

from avr_mission.config import Config, config_to_dict
from avr_mission.errors import AvrMissionError, ClusterError, ReconstructionError
from avr_mission.fileio import StagedDir, atomic_write_text
from avr_mission.recon.merge import PartResult, centre_pairs, merge_models
from avr_mission.recon.partition import (
    Partition,
    TileBox,
    nearest_core,
    partition_photos,
    read_layout,
    unshared_neighbours,
)
from avr_mission.recon.visits import Photo, Visit, read_visits

__all__ = [
    "PartResult",
    "Partition",
    "PartitionError",
    "TileBox",
    "TiledRecon",
    "centre_pairs",
    "merge_models",
    "nearest_core",
    "partition_photos",
    "read_layout",
    "reconstruct_tiled",
    "run_partition",
    "task_inputs",
]

log = logging.getLogger(__name__)

TASK_FILE = "task.json"
VISITS_DIR = "visits"
OUT_DIR = "out"
PARTITION_FILE = "partition.json"
"""What the partition's process measured (time, peak memory), beside its outputs."""
KEPT = ("sparse/0/", "points.ply", "proxy.ply", "report.json", PARTITION_FILE)
"""The partition outputs a task returns (its database stays on the worker)."""
IN_FLIGHT = 2
"""Partitions submitted per worker thread at a time: the client holds only their photos."""


class PartitionError(ReconstructionError):
    """One partition of a tiled reconstruction failed; the message names its tile, one line."""


@dataclass
class TiledRecon:
    """What a tiled ``reconstruct`` wrote (as :class:`reconstruct.ReconResult`)."""

    out: Path
    report: dict[str, Any]
    dense_skipped: str | None = None
    files: list[Path] = field(default_factory=list)


def task_inputs(part: Partition, visits: list[Visit], cfg: Config, kind: str) -> dict[str, bytes]:
    """A partition task's inputs: ``task.json``, and per visit with photos in the partition
    its ``photos.json`` (the partition's entries only) and those photos' bytes."""
    files: dict[str, bytes] = {}
    names: list[str] = []
    for v in visits:
        mine = [p for p in part.photos if p.visit == visits.index(v)]
        if not mine:
            continue
        names.append(v.name)
        manifest = dict(v.manifest)
        manifest["photos"] = [p.entry for p in mine]
        files[f"{VISITS_DIR}/{v.name}/photos.json"] = json.dumps(manifest, indent=1).encode()
        for p in mine:
            files[f"{VISITS_DIR}/{v.name}/photos/{p.file.name}"] = p.file.read_bytes()
    task = {
        "format": "avr-mission partition task",
        "tile": part.tile.name,
        "visits": names,
        "mesh": kind,
        "config": config_to_dict(cfg),
    }
    files[TASK_FILE] = json.dumps(task, indent=1).encode()
    return files


def run_partition(inputs: dict[str, bytes]) -> dict[str, Any]:
    """The Dask task: one partition from its inputs' bytes to its outputs' bytes
    (``{"files": {relative path: bytes}, "host": ...}``). Raises the partition's own
    :class:`AvrMissionError` when its input is bad, RuntimeError when its process crashed."""
    from avr_mission.cluster import run_child

    with tempfile.TemporaryDirectory(prefix="avr-part-") as tmp:
        folder = Path(tmp)
        for rel, data in inputs.items():
            path = folder / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        run_child("avr_mission.recon.partition_task", folder, [], "partition")
        out = folder / OUT_DIR
        files = {
            p.relative_to(out).as_posix(): p.read_bytes()
            for p in sorted(out.rglob("*"))
            if p.is_file() and p.relative_to(out).as_posix().startswith(KEPT)
        }
    return {"files": files, "host": socket.gethostname()}


def _failure(name: str, exc: BaseException | None) -> BaseException:
    from avr_mission.cluster import killed_worker

    if isinstance(exc, AvrMissionError):
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return PartitionError(f"tile {name}: {first}; nothing was written")
    if killed_worker(exc):
        return ClusterError(
            f"tile {name}: every worker that took its partition died ({exc}); look for "
            "workers killed for memory, or raise distributed.scheduler.allowed-failures"
        )
    return exc if exc is not None else RuntimeError(f"tile {name}: cancelled")


# ------------------------------------------------------------------------------ the run


def _check_origin(plan: Path, origin: dict[str, Any], visits: list[Visit]) -> None:
    from avr_mission.geo import LocalFrame, Origin
    from avr_mission.recon.visits import ORIGIN_TOLERANCE_M

    try:
        o = Origin.from_json(origin)
    except (KeyError, TypeError, ValueError):
        raise ReconstructionError(f"{plan}: 'origin' is not a plan origin; plan again") from None
    off = LocalFrame(visits[0].origin).latlon_amsl_to_enu(
        np.array([[o.latitude_deg, o.longitude_deg, o.height_amsl_m]])
    )
    dist = float(np.linalg.norm(off))
    if dist > ORIGIN_TOLERANCE_M:
        raise ReconstructionError(
            f"{plan}: its origin is {dist:.2f} m from {visits[0].folder / 'photos.json'}'s; "
            "the tile layout is in another ENU frame, give the plan these visits were flown from"
        )


def reconstruct_tiled(
    visit_dirs: list[Path],
    out: Path,
    cfg: Config,
    plan: Path,
    mesh_kind: str | None = None,
    area: Path | None = None,
    progress: Callable[[str, int, int], None] | None = None,
    notify: Callable[[str], None] | None = None,
) -> TiledRecon:
    """Reconstruct the visits of a tiled site per tile partition on Dask and merge them into
    ``out`` (the layout of a single reconstruction, plus ``tiles/NNN/``; nothing is written
    into ``out`` before the merge is done).

    ``progress(text, done, total)`` is called as partitions finish, ``notify(line)`` once with
    the cluster and its dashboard.

    Raises
    ------
    VisitError, ReconstructionError
        Bad visits or plan (before anything starts), or a merged model too small to mesh.
    PartitionError
        A partition failed for bad input (its tile named, one line).
    ClusterError
        No scheduler or worker, or a partition whose workers kept dying.
    """
    from avr_mission import cluster as dask_cluster
    from avr_mission.recon.points import points_of, write_points_ply
    from avr_mission.recon.proxy import build_proxy, face_evidence, write_proxy_ply
    from avr_mission.recon.reconstruct import _Site

    t0 = time.perf_counter()
    report_progress = progress or (lambda text, done, total: None)
    rc, tc = cfg.recon, cfg.tiles
    visits = read_visits([Path(v) for v in visit_dirs])
    photos = [p for v in visits for p in v.photos]
    tiles, plan_overlap, origin = read_layout(plan)
    _check_origin(Path(plan), origin, visits)
    overlap = tc.recon_overlap_m if tc.recon_overlap_m is not None else plan_overlap
    area_en = None
    if area is not None:
        from avr_mission.geo import LocalFrame
        from avr_mission.plan.survey import read_area_en

        area_en = read_area_en(area, LocalFrame(visits[0].origin))
    kind = mesh_kind or rc.mesh
    if kind == "auto":
        kind = "heightfield" if len(visits) == 1 else "poisson"
    parts = partition_photos(photos, tiles, overlap)
    warnings: list[str] = []
    for a, b in unshared_neighbours(parts):
        warnings.append(
            f"partitions {a} and {b} are neighbours but share no photo: their seam is not "
            f"checked; raise tiles.recon_overlap_m (now {overlap:g} m)"
        )
        log.warning(warnings[-1])
    cluster_info: dict[str, Any] = {"scheduler": cfg.cluster.scheduler or "embedded"}
    jobs = max(1, min(tc.jobs, len(parts)))
    t_parts = time.perf_counter()
    results: list[PartResult] = []
    with contextlib.ExitStack() as stack:
        client = stack.enter_context(dask_cluster.client_for(cfg, jobs, 0.0))
        threads = dask_cluster.worker_threads(client)
        cluster_info |= {"workers": threads, "dashboard": dask_cluster.dashboard(client)}
        if notify is not None:
            notify(
                f"Dask cluster {cluster_info['scheduler']}: {threads} worker thread"
                f"{'s' if threads != 1 else ''}, dashboard {cluster_info['dashboard']}"
            )
        run = uuid.uuid4().hex[:8]
        by_name = {p.tile.name: p for p in parts}

        def submitter(p: Partition) -> Callable[[], Any]:
            def submit() -> Any:  # its photos are read (and held) only now
                return client.submit(
                    run_partition,
                    task_inputs(p, visits, cfg, kind),
                    key=f"avr-partition-{p.tile.name}-{run}",
                    pure=False,
                )

            return submit

        tasks = [(p.tile.name, submitter(p)) for p in parts]
        report_progress(f"{len(parts)} partitions", 0, len(parts))
        work = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="avr-merge-")))
        # two per worker thread: each has the next one's photos at hand when it finishes
        done = dask_cluster.as_finished_bounded(client, tasks, IN_FLIGHT * threads, _failure)
        for k, (name, result) in enumerate(done, start=1):
            folder = work / name
            for rel, data in result["files"].items():
                (folder / rel).parent.mkdir(parents=True, exist_ok=True)
                (folder / rel).write_bytes(data)
            measured = json.loads((folder / PARTITION_FILE).read_text(encoding="utf-8"))
            measured["host"] = result["host"]
            rep = json.loads((folder / "report.json").read_text(encoding="utf-8"))
            rec = pycolmap.Reconstruction(folder / "sparse" / "0")
            results.append(PartResult(by_name[name], rec, rep, measured))
            report_progress(f"partition {name} done", k, len(parts))
        parts_s = time.perf_counter() - t_parts
        results.sort(key=lambda r: [p.tile.name for p in parts].index(r.part.tile.name))
        t_merge = time.perf_counter()
        merged = merge_models(results, [p.name for p in photos])
        pairs = centre_pairs(results, tc.recon_centre_tolerance_m)
        for pair in pairs:
            if pair["agree"] is False:
                warnings.append(
                    f"partitions {pair['tiles'][0]} and {pair['tiles'][1]} place their "
                    f"{pair['registered_in_both']} shared photos up to "
                    f"{pair['centre_gap_max_m']:.2f} m apart (median "
                    f"{pair['centre_gap_median_m']:.2f} m), above "
                    f"tiles.recon_centre_tolerance_m = {tc.recon_centre_tolerance_m} m: the "
                    "seam between them is doubtful; fly the seam again or raise the overlap"
                )
                log.warning(warnings[-1])
        points = points_of(merged)
        merge_s = time.perf_counter() - t_merge
        t_mesh = time.perf_counter()
        site = _Site(None, area, area_en, merged.num_reg_images())
        proxy, _, outside, _ = site.fit(build_proxy(points, kind, rc), kind, rc)
        evidence = face_evidence(proxy, points, rc.support_radius_m)
        mesh_s = time.perf_counter() - t_mesh
        report = _report(visits, photos, merged, points, results, kind)
        report["warnings"] = [
            f"tile {r.part.tile.name}: {w}" for r in results for w in r.report.get("warnings", [])
        ] + warnings
        report["proxy_faces"] = len(proxy.faces)
        report["proxy_faces_carried"] = 0
        report["proxy_area"] = str(Path(area).resolve()) if area is not None else None
        report["proxy_faces_outside_area"] = outside
        steps: dict[str, float] = {}
        for r in results:
            for key, v in r.report.get("times_s", {}).items():
                if key != "mesh":
                    steps[key] = steps.get(key, 0.0) + float(v)
        steps |= {"partitions": parts_s, "merge": merge_s, "mesh": mesh_s}
        steps["total"] = time.perf_counter() - t0
        report["times_s"] = {k: round(v, 3) for k, v in steps.items()}
        report["tiles"] = {
            "plan": str(Path(plan).resolve()),
            "overlap_m": overlap,
            "centre_tolerance_m": tc.recon_centre_tolerance_m,
            "centres_agree": all(p["agree"] is not False for p in pairs),
            "cluster": cluster_info,
            "partitions": [_partition_row(r) for r in results],
            "pairs": pairs,
        }
        with StagedDir(out, stale=re.compile(r"database\.db$")) as stage:
            sparse = stage.path / "sparse" / "0"
            sparse.mkdir(parents=True)
            merged.write(sparse)
            write_points_ply(points, stage.path / "points.ply")
            write_proxy_ply(proxy, evidence, stage.path / "proxy.ply")
            for r in results:
                keep = stage.path / "tiles" / r.part.tile.name
                shutil.copytree(work / r.part.tile.name, keep)
                rep = dict(r.report, visits=report["visits"])  # its own folder reads as a recon
                atomic_write_text(keep / "report.json", json.dumps(rep, indent=1) + "\n")
            atomic_write_text(stage.path / "report.json", json.dumps(report, indent=1) + "\n")
    from avr_mission.recon import dense as dense_step

    if (Path(out) / dense_step.DENSE_DIR).exists():  # an earlier run's, of another model
        shutil.rmtree(Path(out) / dense_step.DENSE_DIR)
    files = [Path(out) / n for n in ("sparse/0", "points.ply", "proxy.ply", "report.json", "tiles")]
    return TiledRecon(out=Path(out), report=report, files=files)


def _partition_row(r: PartResult) -> dict[str, Any]:
    rep = r.report
    return {
        "tile": r.part.tile.name,
        "folder": f"tiles/{r.part.tile.name}",
        "core_enu_m": list(r.part.tile.core),
        "square_enu_m": list(r.part.square),
        "photos": len(r.part.photos),
        "registered": rep["images_registered"],
        "points": rep["points"],
        "models": rep.get("models", []),
        "align_rms_m": rep.get("align_rms_m"),
        "time_s": r.measured.get("time_s"),
        "memory_peak_gib": r.measured.get("memory_peak_gib"),
        "host": r.measured.get("host"),
    }


def _report(
    visits: list[Visit],
    photos: list[Photo],
    merged: pycolmap.Reconstruction,
    points: Any,
    results: list[PartResult],
    kind: str,
) -> dict[str, Any]:
    """The merged report, as a single reconstruction's (``reconstruct._report``): its
    ``models`` every partition's, ``align_rms_m`` the merged model's."""
    from avr_mission.recon import sfm
    from avr_mission.recon.reconstruct import _report as single_report

    priors = {p.name: p.prior_position_enu_m for p in photos}
    names = [img.name for img in merged.images.values() if img.has_pose and img.name in priors]
    centres = np.array([merged.find_image_with_name(n).projection_center() for n in names])
    locations = np.array([priors[n] for n in names], dtype=np.float64)
    rms = float(np.sqrt(np.mean(np.sum((centres - locations) ** 2, axis=1)))) if names else 0.0
    model = sfm.MappedModel(merged, rms, {}, [], [])
    extracted = sum(int(r.report["images_extracted"]) for r in results)
    pairs = sum(int(r.report["image_pairs_matched"]) for r in results)
    report = single_report(visits, merged, points, model, {}, extracted, pairs, kind)
    report["models"] = [
        {"tile": r.part.tile.name, **m} for r in results for m in r.report.get("models", [])
    ]
    return report
