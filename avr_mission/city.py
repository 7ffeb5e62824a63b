"""Synthetic cities of any size, built in code: street blocks of box buildings on open ground.

For the tiled planner's tests and benchmarks (a real city tile is about 800 m x 700 m, a city
several kilometres). Like :mod:`avr_mission.scenes`, the mesh is in local ENU metres (z up),
the same ``(size, seed, ...)`` always gives the same mesh, and the origin is a clear take-off
spot (it lies on a street crossing). Unlike those scenes the faces are coarse (a building is
ten triangles, the ground one grid of ``cell_m`` cells), as a CAD city model would be; the
planner remeshes what it plans on.

Layout: a grid of square blocks of ``block_cells`` ground cells, separated by streets of
``street_cells`` cells. Each block is cut into 1-3 x 1-3 lots; each lot holds a building that
fills it except for one cell towards the next lot (a 1-cell passage), with a height of whole
3 m storeys. The ground under a building is left out, so no face is hidden inside a solid.
"""

from __future__ import annotations

import itertools
import logging
import math

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission.scenes import SceneError

log = logging.getLogger(__name__)

STOREY_M = 3.0
"""Storey height of the generated buildings, metres."""


def city(
    size_m: tuple[float, float],
    seed: int = 0,
    cell_m: float = 5.0,
    block_cells: int = 12,
    street_cells: int = 3,
    storeys: tuple[int, int] = (2, 12),
) -> trimesh.Trimesh:
    """A synthetic city of ``size_m`` (east, north) metres centred on the origin.

    Parameters
    ----------
    size_m : (2,) float
        Width (east) and depth (north) of the site in metres (each >= one block).
    seed : int
        Seed of the lot splits and building heights.
    cell_m : float
        Side of a ground cell in metres; lots, passages and streets are whole cells.
    block_cells, street_cells : int
        Side of a block and width of a street, in cells.
    storeys : (2,) int
        Range of storeys per building (each :data:`STOREY_M` high); one building in 20 is a
        tower of up to twice the top of that range.

    Returns
    -------
    trimesh.Trimesh
        Ground sheet at z = 0 (holes under the buildings) and closed-top box buildings.
    """
    sx, sy = (float(v) for v in size_m)
    pitch = block_cells + street_cells
    if not (cell_m > 0 and block_cells >= 3 and street_cells >= 1):
        raise SceneError(
            f"city: cell_m = {cell_m} must be > 0, block_cells = {block_cells} >= 3 and "
            f"street_cells = {street_cells} >= 1"
        )
    if not (min(sx, sy) >= pitch * cell_m and math.isfinite(sx * sy)):
        raise SceneError(f"city: size {size_m} m must be at least one block ({pitch * cell_m} m)")
    if not 1 <= storeys[0] <= storeys[1]:
        raise SceneError(f"city: storeys {storeys} must be 1 <= low <= high")
    rng = np.random.default_rng(seed)
    nx, ny = math.ceil(sx / cell_m), math.ceil(sy / cell_m)
    x0, y0 = -0.5 * nx * cell_m, -0.5 * ny * cell_m
    # street crossings at the origin: shift the block grid so a street centre is at 0
    ox = (round(-x0 / cell_m) - street_cells // 2) % pitch
    oy = (round(-y0 / cell_m) - street_cells // 2) % pitch
    occupied = np.zeros((nx, ny), dtype=bool)
    boxes: list[tuple[int, int, int, int, float]] = []  # i0, i1, j0, j1 (cells), height
    for bi in range(ox + street_cells - pitch, nx, pitch):
        for bj in range(oy + street_cells - pitch, ny, pitch):
            i_cuts = _cuts(rng, bi, block_cells)
            j_cuts = _cuts(rng, bj, block_cells)
            for a, b in itertools.pairwise(i_cuts):
                for c, e in itertools.pairwise(j_cuts):
                    i0, i1 = max(a, 0), min(b - (1 if b < bi + block_cells else 0), nx)
                    j0, j1 = max(c, 0), min(e - (1 if e < bj + block_cells else 0), ny)
                    if i1 - i0 < 1 or j1 - j0 < 1:
                        continue
                    n = int(rng.integers(storeys[0], storeys[1] + 1))
                    if rng.random() < 0.05:
                        n = int(rng.integers(storeys[1], 2 * storeys[1] + 1))
                    occupied[i0:i1, j0:j1] = True
                    boxes.append((i0, i1, j0, j1, n * STOREY_M))
    parts = [_ground(occupied, cell_m, x0, y0)]
    parts += [
        _roofed_box(x0 + i0 * cell_m, x0 + i1 * cell_m, y0 + j0 * cell_m, y0 + j1 * cell_m, h)
        for i0, i1, j0, j1, h in boxes
    ]
    out = trimesh.util.concatenate(parts)
    assert isinstance(out, trimesh.Trimesh)
    log.debug("city %s m seed %d: %d buildings, %d faces", size_m, seed, len(boxes), len(out.faces))
    return out


def _cuts(rng: np.random.Generator, start: int, n: int) -> list[int]:
    """Lot boundaries (cells) of a block side: 1-3 lots of at least 3 cells."""
    k = int(rng.integers(1, 4)) if n >= 9 else 1
    inner = sorted(int(v) for v in rng.choice(np.arange(3, n - 2), size=k - 1, replace=False))
    cuts = [0]
    for v in inner:
        if v - cuts[-1] >= 3 and n - v >= 3:
            cuts.append(v)
    return [start + c for c in [*cuts, n]]


def _ground(occupied: NDArray[np.bool_], cell_m: float, x0: float, y0: float) -> trimesh.Trimesh:
    """The ground grid at z = 0 without the cells under buildings, normals up."""
    nx, ny = occupied.shape
    gx, gy = np.meshgrid(
        x0 + cell_m * np.arange(nx + 1), y0 + cell_m * np.arange(ny + 1), indexing="ij"
    )
    verts = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
    idx = np.arange((nx + 1) * (ny + 1)).reshape(nx + 1, ny + 1)
    free = ~occupied
    a, b = idx[:-1, :-1][free], idx[1:, :-1][free]
    c, d = idx[1:, 1:][free], idx[:-1, 1:][free]
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    mesh = trimesh.Trimesh(verts, faces, process=False)
    mesh.remove_unreferenced_vertices()
    return mesh


def _roofed_box(xa: float, xb: float, ya: float, yb: float, h: float) -> trimesh.Trimesh:
    """An axis-aligned box on the ground from z = 0 to ``h`` without its bottom."""
    box = trimesh.creation.box(
        extents=(xb - xa, yb - ya, h),
        transform=trimesh.transformations.translation_matrix(((xa + xb) / 2, (ya + yb) / 2, h / 2)),
    )
    keep = np.asarray(box.face_normals)[:, 2] > -0.5
    return trimesh.Trimesh(box.vertices, box.faces[keep], process=False)


def roofed_site(
    size_m: tuple[float, float],
    roof_box_m: tuple[float, float, float, float],
    height_m: float = 9.0,
    cell_m: float = 5.0,
) -> trimesh.Trimesh:
    """Open ground of ``size_m`` (east, north) metres centred on the origin with one flat-roofed
    building over ``roof_box_m`` (x0, y0, x1, y1, metres, snapped outwards to whole cells):
    a tile whose core lies under that roof has no ground to take off from.

    The ground under the building is left out, as in :func:`city`."""
    sx, sy = (float(v) for v in size_m)
    if not (cell_m > 0 and height_m > 0 and min(sx, sy) >= cell_m):
        raise SceneError(f"roofed_site: size {size_m}, cell_m {cell_m}, height_m {height_m}")
    nx, ny = math.ceil(sx / cell_m), math.ceil(sy / cell_m)
    x0, y0 = -0.5 * nx * cell_m, -0.5 * ny * cell_m
    i0 = max(math.floor((roof_box_m[0] - x0) / cell_m), 0)
    i1 = min(math.ceil((roof_box_m[2] - x0) / cell_m), nx)
    j0 = max(math.floor((roof_box_m[1] - y0) / cell_m), 0)
    j1 = min(math.ceil((roof_box_m[3] - y0) / cell_m), ny)
    if i1 <= i0 or j1 <= j0:
        raise SceneError(f"roofed_site: roof box {roof_box_m} lies outside the site")
    occupied = np.zeros((nx, ny), dtype=bool)
    occupied[i0:i1, j0:j1] = True
    xa, xb = x0 + i0 * cell_m, x0 + i1 * cell_m
    ya, yb = y0 + j0 * cell_m, y0 + j1 * cell_m
    out = trimesh.util.concatenate(
        [_ground(occupied, cell_m, x0, y0), _roofed_box(xa, xb, ya, yb, height_m)]
    )
    assert isinstance(out, trimesh.Trimesh)
    return out
