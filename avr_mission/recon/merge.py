"""The partitions of a tiled reconstruction merged into the site's files as they come, the
client holding one partition at a time (see :mod:`avr_mission.recon.tiles`).

:class:`SiteMerge` takes each finished partition's folder (``RECON/tiles/NNN/``, its outputs cut
to what its tile owns): it appends the owned ``points.ply``, ``proxy.ply`` and ``dense/*.ply``
to the site's (:class:`avr_mission.recon.plyparts.PlyJoin`), keeps per photo only the camera
centre and attitude each partition gave it (the shared-photo check, the report's ``images``),
and lets the partition's model go. At the end :meth:`SiteMerge.write_model` writes
``sparse/0`` in COLMAP's binary format one partition at a time (:func:`write_model`).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import numpy as np
import pycolmap
from numpy.typing import NDArray

from avr_mission.errors import ReconstructionError
from avr_mission.fileio import atomic_open
from avr_mission.recon.partition import Box, Partition, nearest_core
from avr_mission.recon.plyparts import PlyJoin

OWNED = ("points.ply", "proxy.ply", "dense/points.ply", "dense/mesh.ply", "dense/frontier.ply")
"""The site's files that are the tiles' owned parts joined (``partition_task.OWNED``)."""
INVALID_POINT = 2**64 - 1
"""COLMAP's id of no 3D point (``kInvalidPoint3DId``)."""


@dataclass
class PartSummary:
    """What the client keeps of a finished partition: its report less its ``images``."""

    part: Partition
    index: int
    """Its tile's index among the layout's cores (the ownership rule)."""
    folder: Path
    report: dict[str, Any]
    measured: dict[str, Any]
    registered: list[str] = field(default_factory=list)


@dataclass
class Pose:
    centre: NDArray[np.float64]
    R_enu_from_cam: NDArray[np.float64]


class SiteMerge:
    """The site's files joined from the partitions as they finish (see the module)."""

    def __init__(self, stage: Path, cores: list[Box]) -> None:
        self.stage = Path(stage)
        self.cores = cores
        self.joins = {rel: PlyJoin(self.stage / rel) for rel in OWNED}
        self.poses: dict[str, dict[int, Pose]] = {}
        self.parts: list[PartSummary] = []
        self.sparse_track_sum = 0.0
        self.sparse_error_sum = 0.0
        self.counts: dict[str, int] = {}

    def add(self, part: Partition, index: int, folder: Path, host: str) -> PartSummary:
        """Take the partition whose owned outputs are in ``folder``: its parts joined, its
        photos' poses kept."""
        measured = json.loads((folder / "partition.json").read_text(encoding="utf-8"))
        measured["host"] = host
        report = json.loads((folder / "report.json").read_text(encoding="utf-8"))
        report.pop("images", None)
        summary = PartSummary(part, index, folder, report, measured)
        rec = pycolmap.Reconstruction(folder / "sparse" / "0")
        for img in rec.images.values():
            if not img.has_pose:
                continue
            R = np.asarray(img.cam_from_world().rotation.matrix()).T
            pose = Pose(np.asarray(img.projection_center(), np.float64), R)
            self.poses.setdefault(img.name, {})[index] = pose
            summary.registered.append(img.name)
        del rec
        for rel, join in self.joins.items():
            if (folder / rel).is_file():
                ply = join.add(folder / rel)
                if rel == "points.ply":
                    v = ply.elements[0].data
                    self.sparse_track_sum += float(np.sum(v["track_length"]))
                    self.sparse_error_sum += float(np.sum(v["reproj_error_px"]))
        self.parts.append(summary)
        return summary

    def owner(self, name: str) -> int | None:
        """The partition whose pose of ``name`` the site keeps: of those that registered it,
        the one whose core is nearest its camera (as the first of them placed it)."""
        held = self.poses.get(name)
        if not held:
            return None
        ks = sorted(held)
        centre = held[ks[0]].centre[None, :2]
        return ks[int(nearest_core(centre, [self.cores[k] for k in ks])[0])]

    def pairs(self, tolerance_m: float) -> list[dict[str, Any]]:
        """Per pair of partitions that share photos: how many, how many both registered, and
        the distance between the two camera centres of those (max, median, m)."""
        parts = sorted(self.parts, key=lambda s: s.index)
        out = []
        for i, a in enumerate(parts):
            names_a = {p.name for p in a.part.photos}
            for b in parts[i + 1 :]:
                shared = names_a & {p.name for p in b.part.photos}
                if not shared:
                    continue
                both = sorted(
                    n
                    for n in shared
                    if a.index in self.poses.get(n, {}) and b.index in self.poses[n]
                )
                gaps = np.array(
                    [
                        np.linalg.norm(
                            self.poses[n][a.index].centre - self.poses[n][b.index].centre
                        )
                        for n in both
                    ]
                )
                out.append(
                    {
                        "tiles": [a.part.tile.name, b.part.tile.name],
                        "photos_shared": len(shared),
                        "registered_in_both": len(both),
                        "centre_gap_max_m": round(float(gaps.max()), 4) if len(gaps) else None,
                        "centre_gap_median_m": round(float(np.median(gaps)), 4)
                        if len(gaps)
                        else None,
                        "agree": bool(gaps.max() <= tolerance_m) if len(gaps) else None,
                    }
                )
        return out

    def finish(self) -> dict[str, int]:
        """Write the joined PLY files; per file (relative path) its vertices."""
        for rel, join in self.joins.items():
            n = join.finish()
            if n is not None:
                self.counts[rel] = n
        return self.counts

    def close(self) -> None:
        for join in self.joins.values():
            join.close()

    def write_model(self, dest: Path, names: list[str]) -> tuple[int, int]:
        """``sparse/0`` of the site into ``dest`` (:func:`write_model`); (images, points)."""
        owners: dict[int, set[str]] = {}
        for name in names:
            k = self.owner(name)
            if k is not None:
                owners.setdefault(k, set()).add(name)
        parts = sorted(self.parts, key=lambda s: s.index)
        return write_model(
            dest, [(s.folder / "sparse" / "0", owners.get(s.index, set())) for s in parts], names
        )


def _pose_bytes(pose: Any) -> bytes:
    x, y, z, w = (float(v) for v in pose.rotation.quat)
    return struct.pack("<7d", w, x, y, z, *(float(v) for v in pose.translation))


def write_model(
    dest: Path, parts: list[tuple[Path, set[str]]], names: list[str]
) -> tuple[int, int]:
    """One COLMAP binary model (pycolmap 4: ``cameras``, ``rigs``, ``frames``, ``images``,
    ``points3D``) from the partitions' models, read one at a time: each photo once, with the
    pose and keypoints of the partition that owns it (``parts``: a model's folder and the
    photos it owns); the 3D points of a partition that its owned photos observe, each with
    the track in those photos. Image ids follow ``names``; point ids are a partition's own
    plus the largest id of the partitions before it. A point two partitions observe from
    photos each owns is in the model twice, once per partition (``points.ply`` has it once).
    Returns (images, points) written."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    ids = {n: k + 1 for k, n in enumerate(names)}
    camera_bytes: bytes | None = None
    n_images = n_points = 0
    offset = 0
    with (
        atomic_open(dest / "images.bin", "wb", encoding=None) as images,
        atomic_open(dest / "points3D.bin", "wb", encoding=None) as points,
        atomic_open(dest / "frames.bin", "wb", encoding=None) as frames,
    ):
        for fh in (images, points, frames):
            fh.write(struct.pack("<Q", 0))  # the count, written at the end
        for folder, owned in parts:
            rec = pycolmap.Reconstruction(folder)
            if len(rec.cameras) != 1:
                raise ReconstructionError(f"{folder}: {len(rec.cameras)} cameras, not one")
            if camera_bytes is None:
                camera_bytes = (folder / "cameras.bin").read_bytes()
                camera_id = next(iter(rec.cameras))
            local = {
                iid: ids[img.name]
                for iid, img in rec.images.items()
                if img.has_pose and img.name in owned
            }
            kept: dict[int, list[tuple[int, int]]] = {}
            for pid, p in rec.points3D.items():
                track = [
                    (local[e.image_id], e.point2D_idx)
                    for e in p.track.elements
                    if e.image_id in local
                ]
                if track:
                    kept[pid] = track
            for iid, gid in sorted(local.items(), key=lambda kv: kv[1]):
                img = rec.images[iid]
                pose = _pose_bytes(img.cam_from_world())
                pts = img.points2D
                rows = np.zeros(len(pts), dtype=[("x", "<f8"), ("y", "<f8"), ("id", "<u8")])
                for j, p2 in enumerate(pts):
                    rows["x"][j], rows["y"][j] = p2.xy
                    pid = int(p2.point3D_id) if p2.has_point3D() else -1
                    rows["id"][j] = pid + offset if pid in kept else INVALID_POINT
                name = img.name.encode() + b"\0"
                images.write(struct.pack("<I", gid) + pose + struct.pack("<I", camera_id))
                images.write(name + struct.pack("<Q", len(rows)) + rows.tobytes())
                frames.write(struct.pack("<II", gid, 1) + pose)
                frames.write(struct.pack("<IIIQ", 1, 0, camera_id, gid))
                n_images += 1
            for pid, track in kept.items():
                p = rec.points3D[pid]
                _write_point(points, pid + offset, p, track)
                n_points += 1
            offset += max(rec.points3D, default=0)
            del rec
        for fh, n in ((images, n_images), (points, n_points), (frames, n_images)):
            fh.seek(0)
            fh.write(struct.pack("<Q", n))
    if camera_bytes is None:
        raise ReconstructionError(f"{dest}: no partition model to write")
    with atomic_open(dest / "cameras.bin", "wb", encoding=None) as fh:
        fh.write(camera_bytes)
    with atomic_open(dest / "rigs.bin", "wb", encoding=None) as fh:
        fh.write(struct.pack("<QIIiI", 1, 1, 1, 0, camera_id))
    return n_images, n_points


def _write_point(fh: IO[bytes], pid: int, p: Any, track: list[tuple[int, int]]) -> None:
    xyz = (float(v) for v in p.xyz)
    rgb = (int(v) for v in p.color)
    fh.write(struct.pack("<Q3d3BdQ", pid, *xyz, *rgb, float(p.error), len(track)))
    fh.write(np.array(track, dtype="<u4").tobytes())
