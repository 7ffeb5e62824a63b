"""The reconstruction's 3D points as arrays, and ``points.ply``.

Every point carries what the proxy faces and ``next`` need: its track length, mean
reprojection error, triangulation angle and the cameras that saw it (to orient normals).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray
from plyfile import PlyData, PlyElement

from avr_mission.fileio import atomic_open

if TYPE_CHECKING:
    import pycolmap

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Points:
    """The points of a reconstruction, ENU metres.

    Attributes
    ----------
    xyz_enu_m : (n, 3) float
    rgb : (n, 3) uint8
    track_length : (n,) int
        Number of photos that observe the point.
    reproj_error_px : (n,) float
        Mean reprojection error over the track, pixels.
    tri_angle_deg : (n,) float
        Largest angle between two viewing rays of the track (the triangulation angle), degrees.
    view_dir : (n, 3) float
        Unit mean of the directions from the point to the cameras that saw it.
    """

    xyz_enu_m: FloatArray
    rgb: NDArray[np.uint8]
    track_length: NDArray[np.int64]
    reproj_error_px: FloatArray
    tri_angle_deg: FloatArray
    view_dir: FloatArray

    def __len__(self) -> int:
        return len(self.xyz_enu_m)


def points_of(rec: pycolmap.Reconstruction) -> Points:
    """Arrays of every 3D point of ``rec`` (assumed aligned to ENU)."""
    centres = {iid: img.projection_center() for iid, img in rec.images.items() if img.has_pose}
    pts = list(rec.points3D.values())
    n = len(pts)
    xyz = np.zeros((n, 3))
    rgb = np.zeros((n, 3), dtype=np.uint8)
    err = np.zeros(n)
    tlen = np.zeros(n, dtype=np.int64)
    tri = np.zeros(n)
    vdir = np.zeros((n, 3))
    for i, p in enumerate(pts):
        xyz[i] = p.xyz
        rgb[i] = p.color
        err[i] = p.error
        c = np.array([centres[e.image_id] for e in p.track.elements if e.image_id in centres])
        tlen[i] = len(c)
        if len(c) == 0:
            continue
        rays = c - xyz[i]
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        vdir[i] = rays.mean(axis=0)
        if len(c) > 1:
            cos = np.clip(rays @ rays.T, -1.0, 1.0)
            tri[i] = np.degrees(np.arccos(cos.min()))
    norm = np.linalg.norm(vdir, axis=1, keepdims=True)
    vdir = np.divide(vdir, norm, out=np.zeros_like(vdir), where=norm > 0)
    return Points(xyz, rgb, tlen, err, tri, vdir)


def write_points_ply(points: Points, path: Path) -> Path:
    """``points.ply``: binary PLY, vertex x y z (double, ENU m), red green blue (uchar),
    track_length (int), reproj_error_px, tri_angle_deg (float)."""
    v = np.empty(
        len(points),
        dtype=[
            ("x", "f8"),
            ("y", "f8"),
            ("z", "f8"),
            ("red", "u1"),
            ("green", "u1"),
            ("blue", "u1"),
            ("track_length", "i4"),
            ("reproj_error_px", "f4"),
            ("tri_angle_deg", "f4"),
        ],
    )
    v["x"], v["y"], v["z"] = points.xyz_enu_m.T
    v["red"], v["green"], v["blue"] = points.rgb.T
    v["track_length"] = points.track_length
    v["reproj_error_px"] = points.reproj_error_px
    v["tri_angle_deg"] = points.tri_angle_deg
    ply = PlyData([PlyElement.describe(v, "vertex")], text=False, comments=["ENU metres, z up"])
    with atomic_open(path, "wb", encoding=None) as fh:
        ply.write(fh)
    return path


def read_points_ply(path: Path) -> FloatArray:
    """(n, 3) float, the ENU positions of a ``points.ply``."""
    v = PlyData.read(str(path))["vertex"]
    return np.column_stack([v["x"], v["y"], v["z"]]).astype(np.float64)


def stats_mm(d_m: NDArray[np.float64]) -> dict[str, float | None]:
    """Mean, median, p90 and standard deviation in mm of distances ``d_m`` (metres); None
    for each where there are none (``evaluate``'s accuracy and depth error)."""
    if len(d_m) == 0:
        return {"mean": None, "median": None, "p90": None, "std": None}
    mm = np.asarray(d_m) * 1000.0
    return {
        "mean": float(np.mean(mm)),
        "median": float(np.median(mm)),
        "p90": float(np.percentile(mm, 90)),
        "std": float(np.std(mm)),
    }
