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
from typing import Any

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


POINT2D = np.dtype([("x", "<f8"), ("y", "<f8"), ("id", "<u8")])
"""A keypoint's record in COLMAP's ``images.bin``."""
_IMAGE_HEAD = struct.Struct("<I7dI")
_POINT_HEAD = struct.Struct("<Q3d3BdQ")


def _images_bin(path: Path) -> list[tuple[int, bytes, str, NDArray[np.void]]]:
    """``images.bin`` of a pycolmap 4 model: per image (id, pose bytes (qw qx qy qz tx ty
    tz), name, keypoints)."""
    buf = path.read_bytes()
    (n,) = struct.unpack_from("<Q", buf, 0)
    pos, out = 8, []
    for _ in range(n):
        iid = struct.unpack_from("<I", buf, pos)[0]
        pose = buf[pos + 4 : pos + 60]
        pos += _IMAGE_HEAD.size
        end = buf.index(b"\0", pos)
        name = buf[pos:end].decode()
        (count,) = struct.unpack_from("<Q", buf, end + 1)
        pos = end + 9
        out.append((iid, pose, name, np.frombuffer(buf, POINT2D, count, pos).copy()))
        pos += count * POINT2D.itemsize
    return out


def write_model(
    dest: Path, parts: list[tuple[Path, set[str]]], names: list[str]
) -> tuple[int, int]:
    """One COLMAP binary model (pycolmap 4: ``cameras``, ``rigs``, ``frames``, ``images``,
    ``points3D``) from the partitions' models, read one at a time from their binary files:
    each photo once, with the pose and keypoints of the partition that owns it (``parts``: a
    model's folder and the registered photos it owns); the 3D points of a partition that
    its owned photos observe, each with the track in those photos. Image ids follow
    ``names``; point ids are a partition's own plus the largest id of the partitions before
    it. A point two partitions observe from photos each owns is in the model twice, once per
    partition (``points.ply`` has it once). Returns (images, points) written."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    ids = {n: k + 1 for k, n in enumerate(names)}
    camera: tuple[bytes, int] | None = None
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
            cams = (folder / "cameras.bin").read_bytes()
            if struct.unpack_from("<Q", cams, 0)[0] != 1:
                raise ReconstructionError(f"{folder / 'cameras.bin'}: not one camera")
            if camera is None:
                camera = (cams, struct.unpack_from("<I", cams, 8)[0])
            camera_id = camera[1]
            mine = [r for r in _images_bin(folder / "images.bin") if r[2] in owned]
            top = max([r[0] for r in mine], default=0) + 1
            to_global = np.zeros(top, np.uint32)  # local image id -> site id, 0: not owned
            for iid, _, name, _ in mine:
                to_global[iid] = ids[name]
            for _iid, pose, name, kps in sorted(mine, key=lambda r: ids[r[2]]):
                gid = ids[name]
                valid = kps["id"] != INVALID_POINT
                kps["id"][valid] += np.uint64(offset)
                images.write(struct.pack("<I", gid) + pose + struct.pack("<I", camera_id))
                images.write(name.encode() + b"\0" + struct.pack("<Q", len(kps)) + kps.tobytes())
                frames.write(struct.pack("<II", gid, 1) + pose)
                frames.write(struct.pack("<IIIQ", 1, 0, camera_id, gid))
                n_images += 1
            buf = (folder / "points3D.bin").read_bytes()
            (count,) = struct.unpack_from("<Q", buf, 0)
            pos, top_point = 8, 0
            for _ in range(count):
                head = _POINT_HEAD.unpack_from(buf, pos)
                pos += _POINT_HEAD.size
                track = np.frombuffer(buf, "<u4", 2 * head[-1], pos).reshape(-1, 2)
                pos += track.nbytes
                top_point = max(top_point, head[0])
                img = track[:, 0]
                seen = to_global[np.minimum(img, top - 1)] * (img < top)
                if not seen.any():
                    continue
                kept = np.column_stack([seen[seen > 0], track[seen > 0, 1]]).astype("<u4")
                points.write(_POINT_HEAD.pack(head[0] + offset, *head[1:-1], len(kept)))
                points.write(kept.tobytes())
                n_points += 1
            offset += top_point
        for fh, n in ((images, n_images), (points, n_points), (frames, n_images)):
            fh.seek(0)
            fh.write(struct.pack("<Q", n))
    if camera is None:
        raise ReconstructionError(f"{dest}: no partition model to write")
    with atomic_open(dest / "cameras.bin", "wb", encoding=None) as fh:
        fh.write(camera[0])
    with atomic_open(dest / "rigs.bin", "wb", encoding=None) as fh:
        fh.write(struct.pack("<QIIiI", 1, 1, 1, 0, camera[1]))
    return n_images, n_points
