"""The partitions of a tiled reconstruction merged into one COLMAP model in ENU, and the
camera centres of the photos two partitions share compared (see :mod:`avr_mission.recon.tiles`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pycolmap

from avr_mission.recon.partition import Partition, nearest_core


@dataclass
class PartResult:
    """One reconstructed partition, as its task returned it."""

    part: Partition
    rec: pycolmap.Reconstruction
    report: dict[str, Any]
    measured: dict[str, Any]


def _centres(rec: pycolmap.Reconstruction) -> dict[str, np.ndarray]:
    return {
        img.name: np.asarray(img.projection_center(), dtype=np.float64)
        for img in rec.images.values()
        if img.has_pose
    }


def merge_models(results: list[PartResult], names: list[str]) -> pycolmap.Reconstruction:
    """One COLMAP model of the partitions' models (all in ENU).

    Image ids follow ``names`` (the site's photos in flight order). A photo's pose is that of
    the partition whose core is nearest its camera, of those that registered it; its keypoints
    are those of every partition that registered it, one after the other, so every partition's
    tracks keep their observations. A 3D point comes from the partition whose core is nearest
    it and is kept with its whole track."""
    cores = [r.part.tile.core for r in results]
    first = next(iter(results[0].rec.cameras.values()))
    merged = pycolmap.Reconstruction()
    camera = pycolmap.Camera(
        model=first.model, width=first.width, height=first.height, params=first.params
    )
    camera.camera_id = 1
    merged.add_camera(camera)
    sensor = pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=1)
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(sensor)
    merged.add_rig(rig)
    ids = {n: k + 1 for k, n in enumerate(names)}
    images = [{img.name: img for img in r.rec.images.values() if img.has_pose} for r in results]
    offsets: list[dict[str, int]] = [{} for _ in results]
    for name in names:
        holders = [k for k, imgs in enumerate(images) if name in imgs]
        if not holders:
            continue
        centre = np.asarray(images[holders[0]][name].projection_center())[None, :2]
        owner = holders[int(nearest_core(centre, [cores[k] for k in holders])[0])]
        points2d: list[Any] = []
        for k in holders:
            offsets[k][name] = len(points2d)
            points2d += [pycolmap.Point2D(p.xy) for p in images[k][name].points2D]
        iid = ids[name]
        frame = pycolmap.Frame(
            frame_id=iid, rig_id=1, rig_from_world=images[owner][name].cam_from_world()
        )
        frame.add_data_id(pycolmap.data_t(sensor_id=sensor, id=iid))
        merged.add_frame(frame)
        image = pycolmap.Image(
            name=name, points2D=pycolmap.Point2DList(points2d), camera_id=1, image_id=iid
        )
        image.frame_id = iid
        merged.add_image(image)
        merged.register_frame(iid)
    for k, r in enumerate(results):
        pts = list(r.rec.points3D.values())
        if not pts:
            continue
        xyz = np.array([p.xyz for p in pts])
        mine = nearest_core(xyz[:, :2], cores) == k
        name_of = {iid: img.name for iid, img in r.rec.images.items()}
        for p, keep in zip(pts, mine, strict=True):
            if not keep:
                continue
            track = [
                pycolmap.TrackElement(
                    ids[name_of[e.image_id]], offsets[k][name_of[e.image_id]] + e.point2D_idx
                )
                for e in p.track.elements
                if name_of.get(e.image_id) in offsets[k]
            ]
            if len(track) >= 2:
                merged.add_point3D(p.xyz, pycolmap.Track(track), p.color)
    merged.update_point_3d_errors()
    return merged


def centre_pairs(results: list[PartResult], tolerance_m: float) -> list[dict[str, Any]]:
    """Per pair of partitions that share photos: how many, how many both registered, and the
    distance between the two camera centres of those (max, median, m) against the limit."""
    centres = [_centres(r.rec) for r in results]
    out = []
    for a in range(len(results)):
        for b in range(a + 1, len(results)):
            shared = {p.name for p in results[a].part.photos} & {
                p.name for p in results[b].part.photos
            }
            if not shared:
                continue
            both = sorted(n for n in shared if n in centres[a] and n in centres[b])
            gaps = np.array([np.linalg.norm(centres[a][n] - centres[b][n]) for n in both])
            out.append(
                {
                    "tiles": [results[a].part.tile.name, results[b].part.tile.name],
                    "photos_shared": len(shared),
                    "registered_in_both": len(both),
                    "centre_gap_max_m": round(float(gaps.max()), 4) if len(gaps) else None,
                    "centre_gap_median_m": round(float(np.median(gaps)), 4) if len(gaps) else None,
                    "agree": bool(gaps.max() <= tolerance_m) if len(gaps) else None,
                }
            )
    return out
