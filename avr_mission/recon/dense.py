"""The dense model of a reconstruction: ``RECON/dense/`` (``docs/CONTRACTS.md`` section 2).

workspace (``pycolmap.undistort_images``: the photos and the model, COLMAP's dense layout) ->
depth and normal maps (CPU: :mod:`avr_mission.recon.depthmaps`, SGBM; CUDA build of pycolmap:
``patch_match_stereo``; both write ``stereo/depth_maps/NAME.geometric.bin`` and
``stereo/normal_maps/NAME.geometric.bin``) -> ``pycolmap.stereo_fusion`` (COLMAP's CPU fusion)
into ``dense/points.ply`` (coloured points with normals; ``points.ply.vis`` lists the photos
of each point) -> ``pycolmap.poisson_meshing`` (screened Poisson, density trim) into
``dense/mesh.ply``, faces farther than ``recon.support_radius_m`` from every fused point
trimmed.

Resumable: the workspace is moved into place whole, and every depth map is written atomically
as it is finished, so an interrupted run leaves the sparse model and the finished maps; a
rerun with ``reconstruct --resume`` computes only the maps that are missing.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pycolmap
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from avr_mission.config import ReconConfig
from avr_mission.errors import ConfigError, ReconstructionError
from avr_mission.fileio import atomic_write_bytes, atomic_write_text
from avr_mission.mesh import faces_subset
from avr_mission.recon import depthmaps as dm
from avr_mission.recon.sfm import quiet_glog

log = logging.getLogger(__name__)

DENSE_DIR = "dense"
POINTS = "dense/points.ply"
MESH = "dense/mesh.ply"


@dataclass
class DenseResult:
    """What the dense step made, for ``report.json``'s ``dense`` object."""

    method: str
    """"cpu-sgbm" or "cuda-patch-match"."""
    images: int
    """Registered photos."""
    depth_maps: int
    """Photos with a (geometric) depth map."""
    without_partner: list[str] = field(default_factory=list)
    """Photos no partner qualified for: no depth map."""
    without_depth: list[str] = field(default_factory=list)
    """Photos with partners whose depth map kept no pixel."""
    reused: int = 0
    """Depth maps an earlier, interrupted run had finished (``--resume``)."""
    size_px: tuple[int, int] = (0, 0)
    """Depth maps' size (width, height) of the first photo."""
    points: int = 0
    mesh_faces: int = 0
    mesh_faces_trimmed: int = 0
    times_s: dict[str, float] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "images": self.images,
            "depth_maps": self.depth_maps,
            "images_without_partner": len(self.without_partner),
            "images_without_partner_names": self.without_partner,
            "images_without_depth": len(self.without_depth),
            "depth_maps_reused": self.reused,
            "depth_map_size_px": list(self.size_px),
            "points": self.points,
            "points_file": POINTS,
            "mesh_file": MESH,
            "mesh_faces": self.mesh_faces,
            "mesh_faces_trimmed": self.mesh_faces_trimmed,
            "times_s": {k: round(v, 3) for k, v in self.times_s.items()},
        }


def check_config(rc: ReconConfig, src: str = "recon") -> None:
    """The dense settings' ranges.

    Raises
    ------
    ConfigError
        A dense setting out of range (which key, and what it must be).
    """
    if not 1 <= rc.dense_partners <= 6:
        raise ConfigError(f"{src}.dense_partners must be 1..6")
    if rc.dense_max_image_size_px < 64:
        raise ConfigError(f"{src}.dense_max_image_size_px must be >= 64")
    lo, hi = rc.dense_baseline_ratio
    if not 0.0 < lo < hi:
        raise ConfigError(f"{src}.dense_baseline_ratio must be [low, high] with 0 < low < high")
    if rc.dense_max_disparities < 16 or rc.dense_max_disparities % 16:
        raise ConfigError(f"{src}.dense_max_disparities must be a multiple of 16, >= 16")
    if rc.sgbm_block_size_px < 1 or rc.sgbm_block_size_px % 2 == 0:
        raise ConfigError(f"{src}.sgbm_block_size_px must be odd and >= 1")
    if not 0.0 < rc.dense_max_depth_error < 1.0 or rc.dense_max_reproj_px <= 0:
        raise ConfigError(f"{src}.dense_max_depth_error must be in (0, 1), dense_max_reproj_px > 0")
    if rc.dense_min_agreeing_views < 0 or rc.fusion_min_pixels < 1:
        raise ConfigError(f"{src}.dense_min_agreeing_views must be >= 0, fusion_min_pixels >= 1")
    if not 0 <= rc.dense_consistency_views <= 32:
        raise ConfigError(f"{src}.dense_consistency_views must be 0..32")
    if not 5 <= rc.mesh_poisson_depth <= 14:
        raise ConfigError(f"{src}.mesh_poisson_depth must be 5..14")
    if rc.proxy_max_faces < 100:
        raise ConfigError(f"{src}.proxy_max_faces must be >= 100")


def workspace(out: Path, sparse: Path, image_root: Path, rc: ReconConfig) -> Path:
    """``out/dense``, COLMAP's dense workspace of the sparse model; an existing one (an
    interrupted run's) is kept."""
    ws = out / DENSE_DIR
    if (ws / "sparse" / "images.bin").is_file() and (ws / "stereo").is_dir():
        return ws
    tmp = Path(tempfile.mkdtemp(prefix=".dense-", dir=out))
    try:
        quiet_glog()
        pycolmap.undistort_images(tmp, sparse, image_root, num_threads=rc.num_threads)
        _centre_pixels(tmp / "sparse", rc.dense_max_image_size_px)
        for sub in ("depth_maps", "normal_maps"):
            (tmp / "stereo" / sub).mkdir(parents=True, exist_ok=True)
        if ws.exists():
            shutil.rmtree(ws)
        os.replace(tmp, ws)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return ws


def _centre_pixels(model: Path, max_size_px: int) -> None:
    """Shift the workspace cameras' principal points so that COLMAP's depth-map convention
    (the ray of pixel (col, row) is K' (col, row, 1), K' scaled to the map's size) meets the
    photos' (pixel centres at col + 0.5, row + 0.5): cx -= 0.5 / sx, cy -= 0.5 / sy, with
    (sx, sy) the map's size over the photo's. Unshifted, every depth map is off by half a pixel
    (at 12 m with f = 177 px, 3.4 cm across the view)."""
    rec = pycolmap.Reconstruction(model)
    for cam in rec.cameras.values():
        if cam.model != pycolmap.CameraModelId.PINHOLE:
            raise ReconstructionError(f"{model}: undistorted camera {cam.model} is not PINHOLE")
        scale = min(1.0, max_size_px / max(cam.width, cam.height))
        sx = round(cam.width * scale) / cam.width
        sy = round(cam.height * scale) / cam.height
        fx, fy, cx, cy = cam.params
        cam.params = [fx, fy, cx - 0.5 / sx, cy - 0.5 / sy]
    rec.write(model)


def map_path(ws: Path, kind: str, name: str, which: str = "geometric") -> Path:
    """``ws/stereo/{depth,normal}_maps/NAME.{photometric,geometric}.bin``."""
    return ws / "stereo" / f"{kind}_maps" / f"{name}.{which}.bin"


def cpu_depth_maps(
    ws: Path, rc: ReconConfig, on_photo: Callable[[int, int], None] | None = None
) -> DenseResult:
    """Depth and normal maps of every registered photo by SGBM (:mod:`depthmaps`), the
    finished ones of an earlier run reused."""
    rec = pycolmap.Reconstruction(ws / "sparse")
    views = dm.views_of(rec, rc.dense_max_image_size_px)
    shared = dm.shared_points(rec, views)
    partners = dm.choose_partners(rec, views, rc, shared)
    seen = dm.sparse_points_seen(rec)
    result = DenseResult("cpu-sgbm", len(views), 0)
    result.without_partner = sorted(views[i].name for i, p in partners.items() if not p)
    if views:
        result.size_px = next(iter(views.values())).size_px
    gray: dict[int, NDArray[np.uint8]] = {}

    def image(i: int) -> NDArray[np.uint8]:
        if i not in gray:
            v = views[i]
            img = cv2.imread(str(ws / "images" / v.name), cv2.IMREAD_GRAYSCALE)
            if img is None:
                raise ReconstructionError(f"{ws / 'images' / v.name}: not a readable image")
            gray[i] = np.asarray(
                cv2.resize(img, v.size_px, interpolation=cv2.INTER_AREA), dtype=np.uint8
            )
        return gray[i]

    photometric: dict[int, dm.Depth] = {}
    todo = [i for i, p in partners.items() if p]
    done = 0

    def one(i: int) -> tuple[int, dm.Depth | None, bool]:
        path = map_path(ws, "depth", views[i].name, "photometric")
        if path.is_file():
            return i, dm.read_colmap_array(path), True
        depths = []
        normal = dm.photo_plane(views[i], seen[i]) if rc.sgbm_plane_prior else None
        for j in partners[i]:
            d = dm.pair_depth(views[i], views[j], image(i), image(j), seen[i], rc, normal)
            if d is not None:
                depths.append(d)
        if not depths:
            return i, None, False
        joined = dm.join_partners(depths)
        dm.write_colmap_array(path, joined)
        return i, joined, False

    t0 = time.perf_counter()
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)  # one SGBM per thread, as many as recon.num_threads
    neighbours = dm.consistency_views(shared, partners, rc)

    def geometric(i: int) -> bool:
        depth_file = map_path(ws, "depth", views[i].name)
        normal_file = map_path(ws, "normal", views[i].name)
        if depth_file.is_file() and normal_file.is_file():
            return True
        others = [(views[j], photometric[j]) for j in sorted(neighbours[i]) if j in photometric]
        geo, _ = dm.consistent_depth(views[i], photometric[i], others, rc)
        if not (geo > 0).any():
            return False
        dm.write_colmap_array(normal_file, dm.depth_normals(views[i], geo))
        dm.write_colmap_array(depth_file, geo)  # last: its presence marks the photo done
        return True

    pool = ThreadPoolExecutor(max_workers=rc.num_threads)
    try:
        # every photo decoded once, on the threads, before they share the cache
        list(pool.map(image, sorted(set(todo) | {j for i in todo for j in partners[i]})))
        for i, depth, reused in pool.map(one, todo):
            done += 1
            if depth is not None:
                photometric[i] = depth
                result.reused += int(reused)
            else:
                result.without_depth.append(views[i].name)
            if on_photo is not None:
                on_photo(done, len(todo))
        result.times_s["stereo"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        have = sorted(photometric)
        for i, ok in zip(have, pool.map(geometric, have), strict=True):
            if ok:
                result.depth_maps += 1
            else:
                result.without_depth.append(views[i].name)
        result.times_s["consistency"] = time.perf_counter() - t0
    finally:
        # Ctrl-C: the maps being computed are finished and written, the queued ones dropped
        pool.shutdown(wait=True, cancel_futures=True)
        cv2.setNumThreads(threads)
    result.without_depth.sort()
    return result


def cuda_depth_maps(ws: Path, rc: ReconConfig) -> DenseResult:
    """PatchMatch stereo on the GPU (a CUDA build of pycolmap), geometric consistency on.

    UNTESTED: no CUDA build of pycolmap was available where this was written."""
    rec = pycolmap.Reconstruction(ws / "sparse")
    options = pycolmap.PatchMatchOptions(
        max_image_size=rc.dense_max_image_size_px, geom_consistency=True
    )
    t0 = time.perf_counter()
    quiet_glog()
    pycolmap.patch_match_stereo(ws, options=options)
    names = sorted(img.name for img in rec.images.values() if img.has_pose)
    done = [n for n in names if map_path(ws, "depth", n).is_file()]
    result = DenseResult("cuda-patch-match", len(names), len(done))
    result.without_depth = sorted(set(names) - set(done))
    result.times_s["stereo"] = time.perf_counter() - t0
    if done:
        result.size_px = dm.read_colmap_array(map_path(ws, "depth", done[0])).shape[1::-1]
    return result


def fuse(ws: Path, rc: ReconConfig) -> int:
    """``pycolmap.stereo_fusion`` of the geometric maps into ``dense/points.ply`` (+ ``.vis``);
    returns the number of fused points."""
    names = [
        img.name
        for img in pycolmap.Reconstruction(ws / "sparse").images.values()
        if map_path(ws, "depth", img.name).is_file() and map_path(ws, "normal", img.name).is_file()
    ]
    atomic_write_text(ws / "stereo" / "fusion.cfg", "".join(n + "\n" for n in names))
    options = pycolmap.StereoFusionOptions(
        num_threads=rc.num_threads,
        min_num_pixels=rc.fusion_min_pixels,
        max_normal_error=rc.fusion_max_normal_error_deg,
        max_depth_error=rc.dense_max_depth_error,
        max_reproj_error=2.0 * rc.dense_max_reproj_px,
    )
    tmp = ws / ".points-fusing.ply"
    quiet_glog()
    fused = pycolmap.stereo_fusion(
        tmp, ws, input_type="geometric", output_type="PLY", options=options
    )
    if not tmp.is_file():
        raise ReconstructionError(f"{ws}: stereo fusion wrote no points")
    os.replace(Path(str(tmp) + ".vis"), ws / "points.ply.vis")
    os.replace(tmp, ws / "points.ply")
    return int(fused.num_points3D()) if fused is not None else 0


def read_visibility(path: Path) -> NDArray[np.int64]:
    """(n,) photos that each fused point came from, from COLMAP's ``points.ply.vis``
    (uint64 count, then per point: uint32 n, n uint32 image indices)."""
    raw = np.fromfile(path, dtype=np.uint32)
    n = int(raw[0]) | (int(raw[1]) << 32)
    counts = np.empty(n, np.int64)
    pos = 2
    for k in range(n):
        c = int(raw[pos])
        counts[k] = c
        pos += c + 1
    return counts


def mesh(ws: Path, rc: ReconConfig) -> tuple[int, int]:
    """Screened Poisson over ``dense/points.ply`` into ``dense/mesh.ply``, faces farther than
    ``recon.support_radius_m`` from every fused point trimmed; (faces kept, faces trimmed)."""
    from plyfile import PlyData

    ply = PlyData.read(str(ws / "points.ply"))["vertex"].data
    xyz = np.stack([ply["x"], ply["y"], ply["z"]], axis=1).astype(np.float64)
    with tempfile.TemporaryDirectory(prefix="avr-dense-mesh-") as tmp:
        raw = Path(tmp) / "poisson.ply"
        options = pycolmap.PoissonMeshingOptions(
            depth=rc.mesh_poisson_depth, trim=rc.mesh_trim, num_threads=rc.num_threads
        )
        quiet_glog()
        pycolmap.poisson_meshing(ws / "points.ply", raw, options)
        surface = trimesh.load(str(raw), file_type="ply", process=False) if raw.is_file() else None
    if not isinstance(surface, trimesh.Trimesh) or len(surface.faces) == 0:
        raise ReconstructionError(
            f"{ws / 'points.ply'}: screened Poisson made no surface from its {len(xyz)} points; "
            "lower recon.mesh_trim or fly with more overlap"
        )
    dist, _ = cKDTree(xyz).query(surface.triangles_center, workers=-1)
    keep = dist <= rc.support_radius_m
    kept = faces_subset(surface, keep)
    data = kept.export(file_type="ply", encoding="binary")
    if not isinstance(data, bytes):
        raise ReconstructionError(f"{ws / 'mesh.ply'}: trimesh did not export binary PLY")
    atomic_write_bytes(ws / "mesh.ply", data)
    return len(kept.faces), int((~keep).sum())


def densify(
    out: Path,
    sparse: Path,
    image_root: Path,
    rc: ReconConfig,
    on_photo: Callable[[int, int], None] | None = None,
) -> DenseResult:
    """The dense model of ``out``'s sparse model into ``out/dense`` (see the module)."""
    t0 = time.perf_counter()
    ws = workspace(out, sparse, image_root, rc)
    t_ws = time.perf_counter() - t0
    result = cuda_depth_maps(ws, rc) if pycolmap.has_cuda else cpu_depth_maps(ws, rc, on_photo)
    result.times_s = {"workspace": t_ws, **result.times_s}
    if result.depth_maps == 0:
        return result
    t0 = time.perf_counter()
    result.points = fuse(ws, rc)
    result.times_s["fusion"] = time.perf_counter() - t0
    if result.points == 0:
        return result
    t0 = time.perf_counter()
    result.mesh_faces, result.mesh_faces_trimmed = mesh(ws, rc)
    result.times_s["mesh"] = time.perf_counter() - t0
    log.info(
        "dense: %d depth maps of %d photos, %d fused points, %d mesh faces",
        result.depth_maps,
        result.images,
        result.points,
        result.mesh_faces,
    )
    return result
