"""Where no photo has looked yet: the frontier of the observed space (``dense/frontier.ply``).

A dense mesh holds only what the depth maps saw. A proxy made from it alone has no surface
under a canopy that a nadir survey flew over, or behind a wall that no photo faced, so the
quality model finds nothing wrong there and ``next`` plans nothing for it (the demo's visit 2
was judged "good" on 95 % of its proxy while 74 % of the true surface under the canopy was
missing). This module gives that unknown space a surface the planner can aim at.

Space carving by the depth maps, in the site's box of voxels (occupancy mapping's three
states, as in OctoMap):

- *occupied*: at least ``recon.frontier_min_points`` fused points lie in the voxel;
- *free*: at least ``recon.frontier_min_free_views`` photos saw past it (its centre projects
  into the photo's geometric depth map on a pixel whose depth lies more than a voxel beyond
  it); one is not enough: a wrong depth of one map would carve the ground away;
- *unknown*: neither.

The faces between free and unknown voxels are the frontier (Yamauchi's frontier-based
exploration): surface that may be there and that no photo has seen, each facing the free side,
from where a camera can look into the unknown. Only unknown voxels within
``recon.frontier_max_gap_m`` of an occupied one and under an occupied one count (a gap in the
site under a canopy, an overhang or a roof, not the sky or the space beyond the photos), and
unknown pockets smaller than ``recon.frontier_min_voxels`` are taken as free (holes of the
depth maps, not of the site).

The proxy carries these faces with no point support and ``unobserved = 1``
(:mod:`avr_mission.recon.proxy`), so ``next`` plans views of them; once photos have seen into
that space, the next reconstruction's frontier has moved and the old faces are not carried
again.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pycolmap
import trimesh
from numpy.typing import NDArray
from scipy import ndimage

from avr_mission.config import ReconConfig
from avr_mission.observed import FREE, OCCUPIED, UNKNOWN, ObservedSpace
from avr_mission.recon import depthmaps as dm
from avr_mission.recon.dense import map_path

log = logging.getLogger(__name__)

FRONTIER = "dense/frontier.ply"


MAX_VOXELS = 8_000_000
"""The grid grows its voxel (by powers of 2) until it has at most this many voxels."""

FloatArray = NDArray[np.float64]


def _grid(
    xyz: FloatArray, voxel_m: float, pad_m: float
) -> tuple[FloatArray, tuple[int, ...], float]:
    """(origin (3,), shape (nx, ny, nz), voxel) of a box around ``xyz`` padded by ``pad_m``."""
    lo = xyz.min(axis=0) - pad_m
    hi = xyz.max(axis=0) + pad_m
    while True:
        shape = tuple(int(s) for s in np.ceil((hi - lo) / voxel_m).astype(np.int64))
        if int(np.prod(shape)) <= MAX_VOXELS:
            return lo, shape, voxel_m
        voxel_m *= 2.0


def depth_views(ws: Path, rec: pycolmap.Reconstruction) -> Iterator[tuple[dm.View, dm.Depth]]:
    """Every registered photo of the dense workspace ``ws`` (its model ``rec``) that has a
    geometric depth map, as a :class:`~avr_mission.recon.depthmaps.View` at the map's size,
    with the map."""
    for view in dm.views_of(rec, 1 << 30).values():
        path = map_path(ws, "depth", view.name)
        if not path.is_file():
            continue
        depth = dm.read_colmap_array(path)
        h, w = depth.shape
        K = view.K.copy()
        K[0] *= w / view.size_px[0]
        K[1] *= h / view.size_px[1]
        yield replace(view, K=K, size_px=(w, h)), depth


def carve(
    views: Iterable[tuple[dm.View, dm.Depth]],
    xyz: FloatArray,
    rc: ReconConfig,
    top_z: float | None = None,
) -> tuple[NDArray[np.uint8], FloatArray, float]:
    """The voxel states around the fused points ``xyz`` ((n, 3) float, ENU metres) seen by
    ``views`` (each photo with its (h, w) depth map, 0 where none): (states (nx, ny, nz)
    uint8 of UNKNOWN / FREE / OCCUPIED, origin (3,) ENU metres, voxel edge metres). With
    ``top_z`` (the highest photo), the box reaches up to it: all the space under the photos,
    where a surface no photo matched may stand (:mod:`avr_mission.observed`)."""
    lo, hi = np.percentile(xyz, [0.1, 99.9], axis=0)  # a stray depth must not size the box
    xyz = xyz[np.all((xyz >= lo) & (xyz <= hi), axis=1)]
    origin, shape, voxel = _grid(xyz, rc.frontier_voxel_m, rc.frontier_max_gap_m)
    # the top of the points' box: free space must reach it (below); the layers above it, up
    # to the photos, are carved as the rest
    top_k = shape[2]
    points_top = origin[2] + shape[2] * voxel
    if top_z is not None and top_z > points_top:
        grown = np.vstack([xyz, [[xyz[0, 0], xyz[0, 1], top_z]]])
        origin, shape, voxel = _grid(grown, voxel, rc.frontier_max_gap_m)
        top_k = max(1, min(shape[2], int(np.ceil((points_top - origin[2]) / voxel))))
    states = np.zeros(shape, np.uint8)
    axes = [np.arange(s) for s in shape]
    centres = (
        (origin + (np.stack(np.meshgrid(*axes, indexing="ij"), -1) + 0.5) * voxel)
        .reshape(-1, 3)
        .astype(np.float32)
    )
    need = rc.frontier_min_free_views
    seen_past = np.zeros(len(centres), np.uint8)
    for view, depth in views:
        h, w = depth.shape
        P = (view.K @ np.hstack([view.R, view.t[:, None]])).astype(np.float32)
        todo = np.flatnonzero(seen_past < need)
        for s in range(0, len(todo), 1 << 20):
            idx = todo[s : s + (1 << 20)]
            uvz = centres[idx] @ P[:, :3].T + P[:, 3]
            z = uvz[:, 2]
            ahead = z > voxel
            with np.errstate(all="ignore"):
                col = np.floor(uvz[:, 0] / z)
                row = np.floor(uvz[:, 1] / z)
            inside = ahead & (col >= 0) & (col < w) & (row >= 0) & (row < h)
            k = np.flatnonzero(inside)
            d = depth[row[k].astype(np.int64), col[k].astype(np.int64)]
            seen_past[idx[k[(d > 0) & (z[k] < d - voxel)]]] += 1
    states.reshape(-1)[seen_past >= need] = FREE
    ijk = np.floor((xyz - origin) / voxel).astype(np.int64)
    flat = np.ravel_multi_index(ijk.T, shape)
    points_in = np.bincount(flat, minlength=states.size)
    states.reshape(-1)[points_in >= rc.frontier_min_points] = OCCUPIED
    # unknown pockets too small to be a gap of the site: holes of the depth maps
    labels, n = ndimage.label(states == UNKNOWN)
    if n:
        sizes = np.bincount(labels.ravel(), minlength=n + 1)
        small = sizes < rc.frontier_min_voxels
        small[0] = False
        states[small[labels]] = FREE
    # free space no photo could have flown in (a pocket below the ground that wrong depths
    # of a few maps carved) is not where a camera can look from: only the free space open to
    # the top of the box, where the photos were taken, stays free
    labels, n = ndimage.label(states == FREE)
    if n:
        open_top = np.zeros(n + 1, bool)
        open_top[np.unique(labels[:, :, top_k - 1 :])] = True
        open_top[0] = False
        states[(labels > 0) & ~open_top[labels]] = UNKNOWN
    return states, origin, voxel


def frontier_faces(
    states: NDArray[np.uint8], origin: FloatArray, voxel: float, rc: ReconConfig
) -> trimesh.Trimesh:
    """The faces between FREE and UNKNOWN voxels (two triangles per voxel face, facing the
    free voxel), where the unknown voxel lies within ``rc.frontier_max_gap_m`` of an occupied
    one and under one, no higher than the highest occupied voxel, in a column some photo saw
    into."""
    gap = ndimage.distance_transform_edt(states != OCCUPIED) * voxel
    occupied_z = np.flatnonzero(np.any(states == OCCUPIED, axis=(0, 1)))
    top = int(occupied_z.max()) if len(occupied_z) else -1
    near = (states == UNKNOWN) & (gap <= rc.frontier_max_gap_m)
    near[:, :, top + 1 :] = False
    free = states == FREE
    # a column no photo saw into at any height lies beyond the photos, not in a gap of the site
    near &= free.any(axis=2)[:, :, None]
    # and the unknown that counts lies under something reconstructed (a canopy, an overhang,
    # a roof over walls no photo faced): beside the edge of the photos' reach there is nothing
    # above it, and a hole in the ground is thin support, not unseen space
    occupied = states == OCCUPIED
    above = np.zeros_like(occupied)
    above[:, :, :-1] = np.flip(np.cumsum(np.flip(occupied[:, :, 1:], axis=2), axis=2), axis=2) > 0
    near &= above
    quads = []
    for axis in range(3):
        a = [slice(None)] * 3
        b = [slice(None)] * 3
        a[axis], b[axis] = slice(0, -1), slice(1, None)
        # unknown at the lower index, free above it: the face looks toward +axis; and back
        for unknown_side, free_side, sign in ((a, b, 1.0), (b, a, -1.0)):
            hit = np.argwhere(near[tuple(unknown_side)] & free[tuple(free_side)])
            if len(hit) == 0:
                continue
            cell = hit.astype(np.float64)  # the lower voxel of each pair: the face is above it
            quads.append(_quads(origin + cell * voxel, voxel, axis, sign))
    if not quads:
        return trimesh.Trimesh()
    verts = np.concatenate([q[0] for q in quads])
    offsets = np.cumsum([0, *(len(q[0]) for q in quads[:-1])])
    faces = np.concatenate([q[1] + off for q, off in zip(quads, offsets, strict=True)])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    mesh.merge_vertices()
    return mesh


def _quads(
    corner: FloatArray, voxel: float, axis: int, sign: float
) -> tuple[FloatArray, NDArray[np.int64]]:
    """The voxel faces at the far ``axis`` side of the voxels whose lowest corner is
    ``corner`` (n, 3), as (4n, 3) vertices and (2n, 3) triangles with normals ``sign`` along
    ``axis``."""
    u, v = [k for k in range(3) if k != axis]
    base = corner.copy()
    base[:, axis] += voxel
    du = np.zeros(3)
    dv = np.zeros(3)
    du[u] = voxel
    dv[v] = voxel
    n = len(base)
    verts = np.stack([base, base + du, base + du + dv, base + dv], axis=1).reshape(-1, 3)
    i = np.arange(n)[:, None] * 4
    tri = np.stack([i + np.array([0, 1, 2]), i + np.array([0, 2, 3])], axis=1).reshape(-1, 3)
    # (u, v, axis) is right-handed for axis 0 (y, z), 1 (x, z is left-handed), 2 (x, y)
    right_handed = axis != 1
    if (sign > 0) != right_handed:
        tri = tri[:, [0, 2, 1]]
    return verts, tri


def frontier_surface(
    ws: Path, xyz: FloatArray, rc: ReconConfig
) -> tuple[trimesh.Trimesh, ObservedSpace | None]:
    """The frontier of the dense workspace ``ws`` (see the module), and the carved grid it
    came from (:mod:`avr_mission.observed`); an empty mesh and None when
    ``recon.frontier_voxel_m`` is 0 or there are no points."""
    if rc.frontier_voxel_m <= 0 or len(xyz) == 0:
        return trimesh.Trimesh(), None
    rec = pycolmap.Reconstruction(ws / "sparse")
    top_z = max(
        (float(img.projection_center()[2]) for img in rec.images.values() if img.has_pose),
        default=None,
    )
    states, origin, voxel = carve(depth_views(ws, rec), xyz, rc, top_z)
    mesh = frontier_faces(states, origin, voxel, rc)
    counts = np.bincount(states.ravel(), minlength=3)
    log.info(
        "frontier: %d voxels of %.2f m (%d free, %d occupied, %d unknown), %d frontier faces",
        states.size,
        voxel,
        counts[FREE],
        counts[OCCUPIED],
        counts[UNKNOWN],
        len(mesh.faces),
    )
    return mesh, ObservedSpace(states, np.asarray(origin, dtype=np.float64), float(voxel))
