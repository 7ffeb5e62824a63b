"""A tiled site's visits reconstructed per tile on Dask, and merged into one site model in ENU.

``avr-mission reconstruct VISIT... --out RECON --tiles PLAN/plan.json``:

1. **Partition.** The tile layout comes from the tiled plan (``OUT/plan.json``, format
   ``avr-mission-tiled-plan``: each tile's ``core_enu_m``). A photo belongs to every partition
   whose square, its tile's core grown by ``tiles.recon_overlap_m`` (default the plan's
   ``overlap_m``), holds its logged camera position (east, north); a photo in no square goes
   to the partition of the nearest core, so none is lost. Neighbouring partitions share the
   photos over their seam.
2. **Reconstruct, on the worker.** Each partition is one Dask task (:mod:`avr_mission.cluster`:
   an embedded LocalCluster of ``tiles.jobs`` workers, or the running cluster at
   ``cluster.scheduler``). The task carries its photos (bytes), its visits' ``photos.json``
   (the partition's entries), the ``--area`` file and every tile's core; on the worker a
   fresh process (:mod:`avr_mission.recon.partition_task`) runs the ordinary pipeline
   (:func:`reconstruct.reconstruct`: pycolmap, every model aligned to ENU by its pose
   priors), **dense** unless ``--sparse`` (depth maps, fusion, mesh, frontier, the dense
   proxy; the Poisson mesh at the site's resolution, :func:`partition.partition_mesh_depth`),
   and cuts its outputs to what its tile owns: the points (sparse and fused) whose
   (east, north) is nearest its core, the faces (dense mesh, frontier, proxy) whose centre
   is. The task returns its ``sparse/0``, ``report.json`` and those owned parts; its
   database and depth maps stay on the worker.
3. **Merge, tile by tile.** The client takes the partitions as they finish (at most two per
   worker thread in flight), writes each one's files into ``RECON/tiles/NNN/``, appends its
   owned parts to the site's ``points.ply``, ``proxy.ply``, ``dense/points.ply``,
   ``dense/mesh.ply`` and ``dense/frontier.ply`` (:class:`merge.SiteMerge`,
   :class:`plyparts.PlyJoin`: no mesh of the whole site is made anywhere, the site's files are
   the tiles' owned parts joined), keeps per photo only the camera centre and attitude each
   partition gave it, and lets the partition go. So the client holds the partitions in
   flight and those per-photo records, never the site's points or models.
4. **Finish.** The shared photos' camera centres are compared per pair of partitions
   (against ``tiles.recon_centre_tolerance_m``); each photo's pose is that of the partition
   whose core is nearest its camera, of those that registered it (its *owner*).
   ``sparse/0`` is then written one partition at a time (:func:`merge.write_model`): every
   registered photo once, with its owner's pose and keypoints, and each partition's 3D
   points that the photos it owns observe, with the track in those photos. That is what
   ``evaluate`` reads of it (per photo its pose and the 3D points it observes: the sparse
   depth error and pixel completeness); ``next`` does not read it. A point two partitions
   observe from photos each owns is in ``sparse/0`` once per partition (``points.ply``, the
   owned points, has it once; ``report.json`` ``points`` counts those, ``tiles.sparse_model``
   what ``sparse/0`` holds). ``report.json`` is the ordinary report built from the per-photo
   records and the partitions' reports, plus ``tiles``: per partition its photos,
   registered photos, points (and those it owns), time and peak memory, per pair the
   distance between the shared camera centres.

There is no ``database.db`` (``--from`` it is refused) and no depth map in the merged folder:
``evaluate`` gives no dense pixel completeness or depth error for it (None), everything else
as for one reconstruction; ``next`` plans per tile (:mod:`avr_mission.nextvisit.tiles`).
The site's proxy has each tile's faces (the dense mesh simplified to ``recon.proxy_max_faces``
per partition, plus its frontier), not welded across the seams.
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

from avr_mission.config import Config, config_to_dict, replace
from avr_mission.errors import AvrMissionError, ClusterError, ReconstructionError
from avr_mission.fileio import StagedDir, atomic_write_text
from avr_mission.recon.merge import PartSummary, SiteMerge
from avr_mission.recon.partition import (
    Box,
    Partition,
    TileBox,
    nearest_core,
    partition_mesh_depth,
    partition_photos,
    read_layout,
    unshared_neighbours,
)
from avr_mission.recon.visits import Photo, Visit, read_visits

__all__ = [
    "PartSummary",
    "Partition",
    "PartitionError",
    "SiteMerge",
    "TileBox",
    "TiledRecon",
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
KEEP_DIR = "keep"
"""What the partition's process keeps of ``out`` for the task to return."""
PARTITION_FILE = "partition.json"
"""What the partition's process measured (time, peak memory), beside its outputs."""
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


def task_inputs(
    part: Partition,
    visits: list[Visit],
    cfg: Config,
    kind: str,
    dense: bool = False,
    cores: list[Box] | None = None,
    index: int = 0,
    area: Path | None = None,
) -> dict[str, bytes]:
    """A partition task's inputs: ``task.json`` (config, mesh kind, dense or not, every
    tile's core and this one's index: the ownership rule), the ``--area`` file, and per
    visit with photos in the partition its ``photos.json`` (the partition's entries only)
    and those photos' bytes."""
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
    area_rel = None
    if area is not None:
        area_rel = f"area/{Path(area).name}"
        files[area_rel] = Path(area).read_bytes()
    task = {
        "format": "avr-mission partition task",
        "tile": part.tile.name,
        "visits": names,
        "mesh": kind,
        "dense": dense,
        "cores": [list(c) for c in (cores if cores is not None else [part.tile.core])],
        "index": index,
        "area": area_rel,
        "config": config_to_dict(cfg),
    }
    files[TASK_FILE] = json.dumps(task, indent=1).encode()
    return files


def run_partition(inputs: dict[str, bytes]) -> dict[str, Any]:
    """The Dask task: one partition from its inputs' bytes to its kept outputs' bytes
    (``{"files": {relative path: bytes}, "host": ...}``: ``sparse/0``, ``report.json``,
    ``partition.json`` and the owned PLY parts, never the database or depth maps). Raises
    the partition's own :class:`AvrMissionError` when its input is bad, RuntimeError when
    its process crashed."""
    from avr_mission.cluster import run_child, worker_label

    with tempfile.TemporaryDirectory(prefix="avr-part-") as tmp:
        folder = Path(tmp)
        for rel, data in inputs.items():
            path = folder / rel
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
        run_child("avr_mission.recon.partition_task", folder, [], "partition")
        keep = folder / KEEP_DIR
        files = {
            p.relative_to(keep).as_posix(): p.read_bytes()
            for p in sorted(keep.rglob("*"))
            if p.is_file()
        }
    return {"files": files, "host": socket.gethostname(), "worker": worker_label()}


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
    dense: bool | None = None,
) -> TiledRecon:
    """Reconstruct the visits of a tiled site per tile partition on Dask (dense unless
    ``dense`` is False; None takes ``recon.dense``) and merge them into ``out`` (the layout of
    a single reconstruction, plus ``tiles/NNN/``; nothing is moved into ``out`` before the
    merge is done).

    ``progress(text, done, total)`` is called as partitions finish, ``notify(line)`` once with
    the cluster and its dashboard.

    Raises
    ------
    VisitError, ReconstructionError
        Bad visits or plan (before anything starts).
    PartitionError
        A partition failed for bad input (its tile named, one line).
    ClusterError
        No scheduler or worker, or a partition whose workers kept dying.
    """
    from avr_mission import cluster as dask_cluster
    from avr_mission.recon import dense as dense_step

    t0 = time.perf_counter()
    report_progress = progress or (lambda text, done, total: None)
    rc, tc = cfg.recon, cfg.tiles
    dense = rc.dense if dense is None else dense
    if dense:
        dense_step.check_config(rc)
    visits = read_visits([Path(v) for v in visit_dirs])
    photos = [p for v in visits for p in v.photos]
    tiles, plan_overlap, origin = read_layout(plan)
    _check_origin(Path(plan), origin, visits)
    overlap = tc.recon_overlap_m if tc.recon_overlap_m is not None else plan_overlap
    if area is not None:  # read before the long steps: a bad file fails at once
        from avr_mission.geo import LocalFrame
        from avr_mission.plan.survey import read_area_en

        read_area_en(area, LocalFrame(visits[0].origin))
    kind = mesh_kind or rc.mesh
    if kind == "auto":
        kind = "heightfield" if len(visits) == 1 else "poisson"
    parts = partition_photos(photos, tiles, overlap)
    cores = [t.core for t in tiles]
    squares = [p.square for p in parts]
    index = {t.name: k for k, t in enumerate(tiles)}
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
    stream_s = 0.0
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
                depth = partition_mesh_depth(rc.mesh_poisson_depth, squares, p.square)
                pcfg = replace(cfg, "recon", mesh_poisson_depth=depth)
                inputs = task_inputs(p, visits, pcfg, kind, dense, cores, index[p.tile.name], area)
                return client.submit(
                    run_partition, inputs, key=f"avr-partition-{p.tile.name}-{run}", pure=False
                )

            return submit

        tasks = [(p.tile.name, submitter(p)) for p in parts]
        report_progress(f"{len(parts)} partitions", 0, len(parts))
        stage = stack.enter_context(StagedDir(out, stale=re.compile(r"database\.db$")))
        site = SiteMerge(stage.path, cores)
        stack.callback(site.close)
        # two per worker thread: each has the next one's photos at hand when it finishes
        done = dask_cluster.as_finished_bounded(client, tasks, IN_FLIGHT * threads, _failure)
        tally = dask_cluster.WorkerTally()
        for k, (name, result) in enumerate(done, start=1):
            t_m = time.perf_counter()
            folder = stage.path / "tiles" / name
            for rel, data in result.pop("files").items():
                (folder / rel).parent.mkdir(parents=True, exist_ok=True)
                (folder / rel).write_bytes(data)
            del data
            site.add(by_name[name], index[name], folder, result["host"])
            stream_s += time.perf_counter() - t_m
            text = tally.add(result.get("worker"), f"partition {name} done")
            report_progress(text, k, len(parts))
        parts_s = time.perf_counter() - t_parts
        t_m = time.perf_counter()
        pairs = site.pairs(tc.recon_centre_tolerance_m)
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
        counts = site.finish()
        model_images, model_points = site.write_model(
            stage.path / "sparse" / "0", [p.name for p in photos]
        )
        final_s = time.perf_counter() - t_m
        report = _report(visits, photos, site, kind, counts, dense)
        report["warnings"] = [
            f"tile {s.part.tile.name}: {w}"
            for s in _in_order(site)
            for w in s.report.get("warnings", [])
        ] + warnings
        report["proxy_area"] = str(Path(area).resolve()) if area is not None else None
        steps: dict[str, float] = {}
        for s in site.parts:
            for key, v in s.report.get("times_s", {}).items():
                steps[key] = steps.get(key, 0.0) + float(v)
        steps |= {
            "partitions": parts_s,
            "merge": stream_s + final_s,
            "merge_stream": stream_s,
            "merge_final": final_s,
        }
        steps["total"] = time.perf_counter() - t0
        report["times_s"] = {k: round(v, 3) for k, v in steps.items()}
        report["tiles"] = {
            "plan": str(Path(plan).resolve()),
            "overlap_m": overlap,
            "centre_tolerance_m": tc.recon_centre_tolerance_m,
            "centres_agree": all(p["agree"] is not False for p in pairs),
            "cluster": cluster_info,
            "sparse_model": {"images": model_images, "points": model_points},
            "partitions": [_partition_row(s) for s in _in_order(site)],
            "pairs": pairs,
        }
        for s in site.parts:  # its own folder reads as a (clipped) reconstruction
            rep = json.loads((s.folder / "report.json").read_text(encoding="utf-8"))
            rep["visits"] = report["visits"]
            atomic_write_text(s.folder / "report.json", json.dumps(rep, indent=1) + "\n")
        atomic_write_text(stage.path / "report.json", json.dumps(report, indent=1) + "\n")
    if not dense and (Path(out) / dense_step.DENSE_DIR).exists():  # an earlier run's
        shutil.rmtree(Path(out) / dense_step.DENSE_DIR)
    files = [Path(out) / n for n in ("sparse/0", "points.ply", "proxy.ply", "report.json", "tiles")]
    files += [Path(out) / rel for rel in counts if rel.startswith("dense/")]
    skipped = None if report["model"] == "dense" or not dense else report.get("dense_skipped")
    return TiledRecon(out=Path(out), report=report, dense_skipped=skipped, files=files)


def _in_order(site: SiteMerge) -> list[PartSummary]:
    return sorted(site.parts, key=lambda s: s.index)


def _partition_row(s: PartSummary) -> dict[str, Any]:
    rep = s.report
    owned = s.measured.get("owned", {})
    return {
        "tile": s.part.tile.name,
        "folder": f"tiles/{s.part.tile.name}",
        "core_enu_m": list(s.part.tile.core),
        "square_enu_m": list(s.part.square),
        "photos": len(s.part.photos),
        "registered": rep["images_registered"],
        "points": rep["points"],
        "points_owned": owned.get("points.ply", [0, 0])[0],
        "model": rep.get("model", "sparse"),
        "dense_points": (rep.get("dense") or {}).get("points"),
        "dense_points_owned": owned.get("dense/points.ply", [0, 0])[0],
        "dense_mesh_faces_owned": owned.get("dense/mesh.ply", [0, 0])[1],
        "mesh_poisson_depth": s.measured.get("mesh_poisson_depth"),
        "proxy_faces_owned": owned.get("proxy.ply", [0, 0])[1],
        "models": rep.get("models", []),
        "align_rms_m": rep.get("align_rms_m"),
        "time_s": s.measured.get("time_s"),
        "memory_peak_gib": s.measured.get("memory_peak_gib"),
        "host": s.measured.get("host"),
    }


def _dense_summary(site: SiteMerge, counts: dict[str, int]) -> dict[str, Any] | None:
    """The partitions' ``dense`` objects summed (photos two partitions share counted in
    each); ``points`` and ``mesh_faces`` those of the site's files (the owned parts)."""
    dense = [s.report["dense"] for s in _in_order(site) if s.report.get("dense")]
    if not dense:
        return None
    out: dict[str, Any] = {"method": dense[0]["method"], "per_tile": True}
    for key in ("images", "depth_maps", "images_without_partner", "images_without_depth"):
        out[key] = sum(int(d.get(key, 0)) for d in dense)
    out["images_without_partner_names"] = sorted(
        {n for d in dense for n in d.get("images_without_partner_names", [])}
    )
    out["depth_maps_reused"] = 0
    out["depth_map_size_px"] = dense[0].get("depth_map_size_px")
    out["points"] = counts.get("dense/points.ply", 0)
    out["points_file"] = dense[0].get("points_file")
    out["mesh_file"] = dense[0].get("mesh_file")
    out["mesh_faces"] = sum(
        int(s.measured.get("owned", {}).get("dense/mesh.ply", [0, 0])[1]) for s in site.parts
    )
    out["mesh_faces_trimmed"] = sum(int(d.get("mesh_faces_trimmed", 0)) for d in dense)
    times: dict[str, float] = {}
    for d in dense:
        for k, v in d.get("times_s", {}).items():
            times[k] = round(times.get(k, 0.0) + float(v), 3)
    out["times_s"] = times
    return out


def _report(
    visits: list[Visit],
    photos: list[Photo],
    site: SiteMerge,
    kind: str,
    counts: dict[str, int],
    dense: bool,
) -> dict[str, Any]:
    """The merged report, as a single reconstruction's (``reconstruct._report``) from the
    per-photo records: each photo's pose the owning partition's; ``models`` every
    partition's, ``align_rms_m`` that of the kept poses."""
    from avr_mission.recon import REPORT_FORMAT

    images = []
    gaps = []
    for p in photos:
        k = site.owner(p.name)
        pose = site.poses[p.name][k] if k is not None else None
        images.append(
            {
                "name": p.name,
                "visit": p.visit,
                "registered": pose is not None,
                "prior_position_enu_m": list(p.prior_position_enu_m),
                "position_enu_m": [float(c) for c in pose.centre] if pose else None,
                "R_enu_from_cam": np.round(pose.R_enu_from_cam, 9).tolist() if pose else None,
            }
        )
        if pose is not None:
            gaps.append(float(np.sum((pose.centre - np.asarray(p.prior_position_enu_m)) ** 2)))
    ordered = _in_order(site)
    n_points = counts.get("points.ply", 0)
    frontier = [s.report["frontier"] for s in ordered if s.report.get("frontier")]
    dense_obj = _dense_summary(site, counts)
    is_dense = "dense/points.ply" in counts and "dense/mesh.ply" in counts
    report: dict[str, Any] = {
        "format": REPORT_FORMAT,
        "model": "dense" if is_dense else "sparse",
        "origin": visits[0].manifest["origin"],
        "camera": visits[0].camera.to_json(),
        "visits": [str(v.folder.resolve()) for v in visits],
        "images_total": len(images),
        "images_registered": sum(e["registered"] for e in images),
        "images_extracted": sum(int(s.report["images_extracted"]) for s in ordered),
        "image_pairs_matched": sum(int(s.report["image_pairs_matched"]) for s in ordered),
        "points": n_points,
        "track_length_mean": site.sparse_track_sum / n_points if n_points else 0.0,
        "reprojection_error_px_mean": site.sparse_error_sum / n_points if n_points else 0.0,
        "align_rms_m": float(np.sqrt(np.mean(gaps))) if gaps else 0.0,
        "mapper": ordered[0].report.get("mapper", {}),
        "models": [
            {"tile": s.part.tile.name, **m} for s in ordered for m in s.report.get("models", [])
        ],
        "warnings": [],
        "proxy": "dense-mesh" if is_dense else kind,
        "dense_points": dense_step_points() if is_dense else None,
        "dense_mesh": dense_step_mesh() if is_dense else None,
        "images": images,
        "proxy_faces": sum(
            int(s.measured.get("owned", {}).get("proxy.ply", [0, 0])[1]) for s in ordered
        ),
        "proxy_faces_carried": 0,
        "proxy_faces_outside_area": sum(
            int(s.report.get("proxy_faces_outside_area", 0)) for s in ordered
        ),
    }
    if dense_obj is not None:
        report["dense"] = dense_obj
    if frontier:
        report["frontier"] = {
            "voxel_m": frontier[0]["voxel_m"],
            "faces": sum(
                int(s.measured.get("owned", {}).get("dense/frontier.ply", [0, 0])[1])
                for s in ordered
            ),
            "proxy_faces_unobserved": sum(int(f["proxy_faces_unobserved"]) for f in frontier),
            "per_tile": True,
        }
    if dense and not is_dense:
        why = [
            f"tile {s.part.tile.name}: {s.report['dense_skipped']}"
            for s in ordered
            if s.report.get("dense_skipped")
        ]
        report["dense_skipped"] = (
            "no partition made a dense model (" + "; ".join(why) + "); the model is SPARSE"
        )
    return report


def dense_step_points() -> str:
    from avr_mission.recon import dense as dense_step

    return dense_step.POINTS


def dense_step_mesh() -> str:
    from avr_mission.recon import dense as dense_step

    return dense_step.MESH
