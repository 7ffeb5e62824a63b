"""Deterministic synthetic sites, built in code, for tests, benchmarks and the bundled example.

Every scene is a :class:`trimesh.Trimesh` in local ENU metres (x east, y north, z up) with a
ground patch around the site, tessellated to an even edge length like a reconstructed proxy
(no edge longer than ``edge_m``). The same ``(name, seed, edge_m)`` always gives the same mesh.

The origin (0, 0) is always a clear take-off spot: no structure stands within
:data:`CLEAR_PAD_RADIUS_M` of it, and the ground there is at z = 0 (for "village" and "plant"
the whole ground is the plane z = 0; for "bridge" the valley floor is at z = 0 and the rims
rise to about 14 m).

Solids are built from evenly tessellated primitives (grid boxes, surfaces of revolution), fused
with manifold3d booleans so that no hidden faces stay inside, then cut against the ground: faces
of a solid below the ground and ground faces inside a solid are removed. The result is not
watertight (the ground is an open sheet), just like a real proxy.
"""

from __future__ import annotations

import itertools
import logging
import math
from collections.abc import Callable

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission.errors import AvrMissionError
from avr_mission.mesh import faces_subset

log = logging.getLogger(__name__)

SCENE_NAMES = ("village", "plant", "bridge")
CLEAR_PAD_RADIUS_M = 10.0
"""No structure stands within this horizontal distance of the origin (the take-off spot)."""

FloatArray = NDArray[np.float64]
HeightFn = Callable[[FloatArray, FloatArray], FloatArray]


class SceneError(AvrMissionError):
    """An unknown scene name or an impossible scene parameter."""


# --------------------------------------------------------------------------- primitives


def _plane_grid(
    origin: FloatArray, eu: FloatArray, ev: FloatArray, lu: float, lv: float, spacing: float
) -> trimesh.Trimesh:
    """A planar rectangle ``origin + [0, lu] eu + [0, lv] ev`` as a grid of near-square cells.

    Faces are wound so the normal is ``eu x ev``; cell diagonals are at most ``spacing * 1.42``.
    """
    nu = max(1, math.ceil(lu / spacing))
    nv = max(1, math.ceil(lv / spacing))
    su, sv = np.meshgrid(np.linspace(0.0, lu, nu + 1), np.linspace(0.0, lv, nv + 1), indexing="ij")
    verts = origin + su.reshape(-1, 1) * eu + sv.reshape(-1, 1) * ev
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return trimesh.Trimesh(verts, faces, process=False)


def grid_box(
    extents_m: tuple[float, float, float], spacing: float, transform: FloatArray | None = None
) -> trimesh.Trimesh:
    """A closed box centred on the origin, each side an even grid of cells ``spacing`` wide.

    Parameters
    ----------
    extents_m : (3,) float
        Side lengths along x, y, z in metres.
    spacing : float
        Grid cell size in metres.
    transform : (4, 4) float, optional
        Homogeneous transform applied to the box.
    """
    ex, ey, ez = extents_m
    lo = -0.5 * np.asarray(extents_m, dtype=float)
    x, y, z = np.eye(3)
    sides = [
        _plane_grid(lo, y, x, ey, ex, spacing),  # bottom, normal -z
        _plane_grid(lo + np.array([0, 0, ez]), x, y, ex, ey, spacing),  # top, +z
        _plane_grid(lo, x, z, ex, ez, spacing),  # south, -y
        _plane_grid(lo + np.array([0, ey, 0]), z, x, ez, ex, spacing),  # north, +y
        _plane_grid(lo, z, y, ez, ey, spacing),  # west, -x
        _plane_grid(lo + np.array([ex, 0, 0]), y, z, ey, ez, spacing),  # east, +x
    ]
    box = _concat(sides)
    box.merge_vertices()
    if transform is not None:
        box.apply_transform(transform)
    return box


def _resample_polyline(points: FloatArray, spacing: float) -> FloatArray:
    """Insert points so no segment of the (n, 2) polyline is longer than ``spacing``."""
    out = [points[:1]]
    for p, q in itertools.pairwise(points):
        n = max(1, math.ceil(float(np.linalg.norm(q - p)) / spacing))
        t = np.linspace(0.0, 1.0, n + 1)[1:, None]
        out.append(p + t * (q - p))
    return np.concatenate(out)


def revolved(
    profile_rz: FloatArray, spacing: float, transform: FloatArray | None = None
) -> trimesh.Trimesh:
    """A closed surface of revolution about z from a (radius, z) profile.

    The profile runs counter-clockwise from a point on the axis to a point on the axis, so the
    result is a watertight volume with outward normals; it is resampled to ``spacing``.
    """
    prof = _resample_polyline(np.asarray(profile_rz, dtype=float), spacing)
    r_max = float(prof[:, 0].max())
    sections = max(12, math.ceil(2.0 * math.pi * r_max / spacing))
    mesh = trimesh.creation.revolve(prof, sections=sections)
    if transform is not None:
        mesh.apply_transform(transform)
    return mesh


def _pose(
    xyz: tuple[float, float, float], yaw_rad: float = 0.0, axis_to_x: bool = False
) -> FloatArray:
    """(4, 4) transform: optionally turn local z onto x, then yaw about z, then translate."""
    m = np.eye(4)
    if axis_to_x:
        m = trimesh.transformations.rotation_matrix(math.pi / 2.0, [0.0, 1.0, 0.0])
    m = trimesh.transformations.rotation_matrix(yaw_rad, [0.0, 0.0, 1.0]) @ m
    m[:3, 3] = xyz
    return m


def heightfield(
    half_x_m: float, half_y_m: float, spacing: float, height: HeightFn
) -> trimesh.Trimesh:
    """An open terrain sheet over ``[-half_x, half_x] x [-half_y, half_y]``, normals up."""
    sheet = _plane_grid(
        np.array([-half_x_m, -half_y_m, 0.0]),
        np.array([1.0, 0.0, 0.0]),
        np.array([0.0, 1.0, 0.0]),
        2 * half_x_m,
        2 * half_y_m,
        spacing,
    )
    v = sheet.vertices.copy()
    v[:, 2] = height(v[:, 0], v[:, 1])
    return trimesh.Trimesh(v, sheet.faces, process=False)


def _concat(parts: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Concatenate meshes into one :class:`trimesh.Trimesh`."""
    joined = trimesh.util.concatenate(parts)
    if not isinstance(joined, trimesh.Trimesh):  # only for an empty list, which we never pass
        raise TypeError("nothing to concatenate")
    return joined


def _flat(x: FloatArray, y: FloatArray) -> FloatArray:
    return np.zeros_like(x)


# --------------------------------------------------------------------------- assembly


def _fuse(solids: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Join watertight solids and drop every face that lies inside another solid.

    Faces are already ``edge_m`` small, so culling whole faces by their centre (moved 1 cm
    off the surface) leaves seams jagged by at most one edge, as a reconstructed proxy is.
    A boolean union would be exact but re-triangulates flat sides into long slivers.
    """
    keep = []
    for i, solid in enumerate(solids):
        probe = solid.triangles_center + 0.01 * solid.face_normals
        hidden = np.zeros(len(probe), dtype=bool)
        for j, other in enumerate(solids):
            if j == i:
                continue
            lo, hi = other.bounds
            near = np.flatnonzero(np.all((probe >= lo) & (probe <= hi), axis=1) & ~hidden)
            if len(near):
                hidden[near] = other.contains(probe[near])
        keep.append(faces_subset(solid, ~hidden))
    return _concat(keep)


def _set_on_ground(
    solids: list[trimesh.Trimesh], ground: trimesh.Trimesh, height: HeightFn, edge_m: float
) -> trimesh.Trimesh:
    """Fuse the solids, merge them with the ground sheet and remesh to ``edge_m``.

    Removes faces hidden inside another solid, the solids' faces at or below the ground and
    the ground faces inside a solid.
    """
    solid = _fuse(solids)
    gc = ground.triangles_center + np.array([0.0, 0.0, 0.02])
    inside = np.zeros(len(gc), dtype=bool)
    for part in solids:
        lo, hi = part.bounds
        near = np.flatnonzero(np.all((gc >= lo) & (gc <= hi), axis=1) & ~inside)
        if len(near):
            inside[near] = part.contains(gc[near])
    keep_ground = faces_subset(ground, ~inside)
    c = solid.triangles_center
    below = c[:, 2] < height(c[:, 0], c[:, 1]) + 1e-3
    keep_solid = faces_subset(solid, ~below)
    v = keep_solid.vertices.copy()  # buried footings end on the ground surface
    v[:, 2] = np.maximum(v[:, 2], height(v[:, 0], v[:, 1]))
    keep_solid = trimesh.Trimesh(v, keep_solid.faces, process=False)
    mesh = _remesh(_concat([keep_ground, keep_solid]), edge_m)
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    return mesh


def _remesh(mesh: trimesh.Trimesh, edge_m: float) -> trimesh.Trimesh:
    """Split edges until none is longer than ``edge_m``; conforming, so watertight stays so."""
    v, f = split_long_edges(mesh.vertices, mesh.faces, edge_m)
    return trimesh.Trimesh(v, f, process=True)


def split_long_edges(
    vertices: FloatArray, faces: NDArray[np.int64], max_edge_m: float, max_iter: int = 40
) -> tuple[FloatArray, NDArray[np.int64]]:
    """Split every edge longer than ``max_edge_m`` at its midpoint, repeatedly.

    A split decision belongs to the edge, so both faces beside an edge split it the same way
    and no T-junction appears. A face with one long edge is bisected (long skinny triangles
    from booleans become well shaped), two long edges give three triangles (the quad split on
    its shorter diagonal), three give the usual four.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    max_edge_m : float

    Returns
    -------
    vertices : (n', 3) float
    faces : (m', 3) int, same winding as the input
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    for _ in range(max_iter):
        pairs = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        uniq, inverse = np.unique(pairs, axis=0, return_inverse=True)
        length = np.linalg.norm(v[uniq[:, 0]] - v[uniq[:, 1]], axis=1)
        long_edge = length > max_edge_m
        if not long_edge.any():
            break
        mid_of = np.full(len(uniq), -1, dtype=np.int64)
        mid_of[long_edge] = len(v) + np.arange(int(long_edge.sum()))
        v = np.concatenate([v, 0.5 * (v[uniq[long_edge, 0]] + v[uniq[long_edge, 1]])])
        mid = mid_of[inverse.reshape(-1, 3)]  # (m, 3): midpoint of edge k = (f[k], f[k+1])
        split = mid >= 0
        count = split.sum(axis=1)
        rows = np.arange(len(f))
        out = [f[count == 0]]
        # one long edge: rotate it to (a, b)
        i1 = np.flatnonzero(count == 1)
        k = np.argmax(split[i1], axis=1)
        a, b, c = (f[i1, (k + j) % 3] for j in range(3))
        m = mid[i1, k]
        out += [np.stack([a, m, c], 1), np.stack([m, b, c], 1)]
        # two long edges: rotate the short one to (c, a)
        i2 = np.flatnonzero(count == 2)
        k = np.argmin(split[i2], axis=1)
        c, a, b = (f[i2, (k + j) % 3] for j in range(3))
        mab, mbc = mid[i2, (k + 1) % 3], mid[i2, (k + 2) % 3]
        diag_a = np.linalg.norm(v[a] - v[mbc], axis=1) <= np.linalg.norm(v[mab] - v[c], axis=1)
        out.append(np.stack([mab, b, mbc], 1))
        out.append(np.where(diag_a[:, None], np.stack([a, mab, mbc], 1), np.stack([a, mab, c], 1)))
        out.append(np.where(diag_a[:, None], np.stack([a, mbc, c], 1), np.stack([mab, mbc, c], 1)))
        # three long edges: four similar triangles
        i3 = rows[count == 3]
        a, b, c = f[i3, 0], f[i3, 1], f[i3, 2]
        mab, mbc, mca = mid[i3, 0], mid[i3, 1], mid[i3, 2]
        out += [
            np.stack(t, 1) for t in ((a, mab, mca), (mab, b, mbc), (mca, mbc, c), (mab, mbc, mca))
        ]
        f = np.concatenate(out)
    return v, f


def _clear_of_pad(xy: FloatArray, radius_m: float) -> bool:
    return bool(np.linalg.norm(xy) > CLEAR_PAD_RADIUS_M + radius_m)


# --------------------------------------------------------------------------- village


def _building(
    rng: np.random.Generator,
    center_xy: FloatArray,
    yaw: float,
    size: tuple[float, float, float],
    s: float,
) -> list[trimesh.Trimesh]:
    """A block with an overhanging roof slab and, on one long side, an arcade."""
    w, l, h = size
    o = float(rng.uniform(0.8, 2.0))  # roof overhang
    parts = [grid_box((w, l, h + 0.5), s, _pose((0.0, 0.0, (h + 0.5) / 2 - 0.5)))]
    parts.append(grid_box((w + 2 * o, l + 2 * o, 0.4), s, _pose((0.0, 0.0, h + 0.2))))
    if rng.random() < 0.75:
        depth = float(rng.uniform(2.5, 4.0))
        z_top = min(3.4, 0.6 * h)
        side = 1.0 if rng.random() < 0.5 else -1.0
        y0 = side * (l / 2 + depth / 2)
        parts.append(grid_box((w, depth + 0.3, 0.35), s, _pose((0.0, y0, z_top))))
        n_col = max(2, round(w / 3.0) + 1)
        for x in np.linspace(-w / 2 + 0.4, w / 2 - 0.4, n_col):
            yc = side * (l / 2 + depth - 0.3)
            col = revolved(
                np.array([[0, -0.5], [0.25, -0.5], [0.25, z_top], [0, z_top]]),
                s,
                _pose((float(x), yc, 0.0)),
            )
            parts.append(col)
    pose = _pose((float(center_xy[0]), float(center_xy[1]), 0.0), yaw)
    return [p.apply_transform(pose) for p in parts]


def _village(rng: np.random.Generator, s: float, edge_m: float) -> trimesh.Trimesh:
    n_buildings = int(rng.integers(5, 8))
    placed: list[tuple[FloatArray, float]] = []
    solids: list[trimesh.Trimesh] = []
    for _ in range(400):
        if len(placed) == n_buildings:
            break
        w, l = (float(v) for v in rng.uniform(7.0, 14.0, 2))
        h = float(rng.uniform(4.0, 12.0))
        xy = rng.uniform(-36.0, 36.0, 2)
        radius = 0.5 * math.hypot(w + 4.0, l + 4.0) + 2.0  # with overhang and arcade
        if not _clear_of_pad(xy, radius):
            continue
        if any(np.linalg.norm(xy - q) < radius + r + 2.0 for q, r in placed):
            continue
        placed.append((xy, radius))
        yaw = float(rng.uniform(0.0, math.pi / 2))
        solids.extend(_building(rng, xy, yaw, (w, l, h), s))
    ground = heightfield(45.0, 45.0, s, _flat)
    return _set_on_ground(solids, ground, _flat, edge_m)


# --------------------------------------------------------------------------- plant


def _tank(radius: float, height: float, dome_m: float, s: float, xy: FloatArray) -> trimesh.Trimesh:
    t = np.linspace(0.0, math.pi / 2, max(4, math.ceil(radius * math.pi / 2 / s)))
    arc = np.stack([radius * np.cos(t), height + dome_m * np.sin(t)], 1)
    prof = np.concatenate([[[0.0, -0.5], [radius, -0.5]], arc[:-1], [[0.0, height + dome_m]]])
    return revolved(prof, s, _pose((float(xy[0]), float(xy[1]), 0.0)))


def _column(s: float, xy: FloatArray, rng: np.random.Generator) -> trimesh.Trimesh:
    """A process column with ring platforms (one surface of revolution)."""
    rc, rp, top = 1.3, 2.8, float(rng.uniform(20.0, 26.0))
    prof = [[0.0, -0.5], [rc, -0.5]]
    for z in np.arange(6.0, top - 2.0, 6.0):
        prof += [[rc, z], [rp, z], [rp, z + 0.3], [rc, z + 0.3]]
    prof += [[rc, top], [0.0, top + 0.8]]
    return revolved(np.array(prof), s, _pose((float(xy[0]), float(xy[1]), 0.0)))


def _pipe_rack(s: float, x0: float, y0: float, length: float) -> list[trimesh.Trimesh]:
    """Portal frames every 6 m carrying three pipes along x at about 6 m height."""
    parts = []
    beam_z = 5.6
    for x in np.arange(x0, x0 + length + 1e-6, 6.0):
        for dy in (-2.6, 2.6):
            parts.append(
                grid_box(
                    (0.4, 0.4, beam_z + 0.5),
                    s,
                    _pose((float(x), y0 + dy, (beam_z + 0.5) / 2 - 0.5)),
                )
            )
        parts.append(grid_box((0.4, 5.6, 0.4), s, _pose((float(x), y0, beam_z + 0.2))))
    for dy, r in ((-1.6, 0.35), (0.0, 0.5), (1.6, 0.3)):
        pipe = revolved(
            np.array([[0.0, 0.0], [r, 0.0], [r, length + 1.0], [0.0, length + 1.0]]),
            s,
            _pose((x0 - 0.5, y0 + dy, beam_z + 0.4 + r - 0.05), axis_to_x=True),
        )
        parts.append(pipe)
    return parts


def _plant(rng: np.random.Generator, s: float, edge_m: float) -> trimesh.Trimesh:
    solids: list[trimesh.Trimesh] = []
    n_tanks = int(rng.integers(3, 5))
    x = -30.0
    for _ in range(n_tanks):
        r = float(rng.uniform(3.5, 6.5))
        x += r
        solids.append(
            _tank(
                r,
                float(rng.uniform(6.0, 12.0)),
                0.35 * r,
                s,
                np.array([x, 22.0 + rng.uniform(-2.0, 2.0)]),
            )
        )
        x += r + float(rng.uniform(2.5, 5.0))
    solids.append(_column(s, np.array([24.0, -4.0 + rng.uniform(-2, 2)]), rng))
    solids.extend(_pipe_rack(s, -24.0, -18.0, 42.0))
    ground = heightfield(45.0, 40.0, s, _flat)
    return _set_on_ground(solids, ground, _flat, edge_m)


# --------------------------------------------------------------------------- bridge


def _valley(rng: np.random.Generator, depth_m: float, half_width_m: float) -> HeightFn:
    """Terrain height: floor z = 0 near x = 0, rims at about ``depth_m`` (seeded undulation)."""
    phases = rng.uniform(0.0, 2.0 * math.pi, 3)

    def height(x: FloatArray, y: FloatArray) -> FloatArray:
        base = depth_m * (1.0 - 1.0 / (1.0 + (x / half_width_m) ** 4))
        wobble = 0.6 * (
            np.sin(x / 9.0 + phases[0]) * np.sin(y / 11.0 + phases[1])
            + 0.5 * np.sin((x + y) / 17.0 + phases[2])
        )
        return np.asarray(base + wobble * base / depth_m)

    return height


def _bridge(rng: np.random.Generator, s: float, edge_m: float) -> trimesh.Trimesh:
    depth = 14.0
    height = _valley(rng, depth, 18.0)
    y_deck, deck_w = 16.0 + float(rng.uniform(-2.0, 2.0)), 6.0
    deck_top = depth + 1.5
    half_len = 50.0
    solids = [grid_box((2 * half_len, deck_w, 1.2), s, _pose((0.0, y_deck, deck_top - 0.6)))]
    for side in (-1.0, 1.0):  # parapets
        solids.append(
            grid_box(
                (2 * half_len, 0.3, 1.0),
                s,
                _pose((0.0, y_deck + side * (deck_w / 2 - 0.15), deck_top + 0.5)),
            )
        )
    # arch: a circular arc of short boxes springing from the valley sides
    span = float(rng.uniform(28.0, 34.0))
    spring_z = float(height(np.array([span / 2]), np.array([y_deck]))[0]) - 0.5
    rise = deck_top - 1.8 - spring_z
    radius = (span**2 / 4 + rise**2) / (2 * rise)
    zc = spring_z + rise - radius
    half_angle = math.asin(span / 2 / radius)
    n_seg = 24
    angles = np.linspace(-half_angle, half_angle, n_seg + 1)
    seg_len = 2 * radius * math.sin(half_angle / n_seg) + 0.4
    for a in 0.5 * (angles[1:] + angles[:-1]):
        cx, cz = radius * math.sin(a), zc + radius * math.cos(a)
        m = _pose((cx, y_deck, cz))
        m[:3, :3] = trimesh.transformations.rotation_matrix(a, [0, 1, 0])[:3, :3]
        solids.append(grid_box((seg_len, 4.0, 1.0), s, m))
    # spandrel posts from the arch to the deck, and piers on the valley sides
    for x in np.arange(-span / 2 + 4.0, span / 2 - 3.0, 4.0):
        z_arch = zc + math.sqrt(max(radius**2 - x**2, 0.0))
        h = deck_top - 1.2 - z_arch + 0.6
        if h > 0.8:
            solids.append(
                grid_box((0.6, 3.0, h), s, _pose((float(x), y_deck, z_arch - 0.3 + h / 2)))
            )
    for x in (-span / 2 - 9.0, span / 2 + 9.0):
        z0 = float(height(np.array([x]), np.array([y_deck]))[0]) - 1.0
        h = deck_top - 1.2 - z0 + 0.1
        solids.append(grid_box((2.0, 4.5, h), s, _pose((x, y_deck, z0 + h / 2))))
    ground = heightfield(55.0, 40.0, s, height)
    return _set_on_ground(solids, ground, height, edge_m)


# --------------------------------------------------------------------------- public


def build_scene(name: str, seed: int = 0, edge_m: float = 1.0) -> trimesh.Trimesh:
    """Build one of the synthetic sites in :data:`SCENE_NAMES`.

    Parameters
    ----------
    name : str
        "village" (several buildings with overhanging roofs and arcades), "plant" (domed
        tanks, a column with ring platforms, an elevated pipe rack on portal frames) or
        "bridge" (a deck on an arch and piers over a valley in terrain).
    seed : int
        Seed for sizes and placement; the same seed gives the same mesh.
    edge_m : float
        Target edge length in metres; no edge is longer.

    Returns
    -------
    trimesh.Trimesh
        Local ENU metres, z up, ground around the site, origin a clear take-off spot.
    """
    if name not in SCENE_NAMES:
        raise SceneError(f"unknown scene {name!r}; choose one of {', '.join(SCENE_NAMES)}")
    if not (math.isfinite(edge_m) and 0.1 <= edge_m <= 10.0):
        raise SceneError(f"scene edge_m = {edge_m}: must be in [0.1, 10] metres")
    rng = np.random.default_rng(seed)
    s = edge_m / math.sqrt(2.0)  # grid spacing whose cell diagonal is edge_m
    builders = {"village": _village, "plant": _plant, "bridge": _bridge}
    mesh = builders[name](rng, s, edge_m)
    log.debug("scene %s seed %d: %d faces, %.0f m^2", name, seed, len(mesh.faces), mesh.area)
    return mesh


def random_scene(
    seed: int, n_objects: int = 6, extent_m: float = 40.0, edge_m: float | None = None
) -> trimesh.Trimesh:
    """A random cluttered site for property tests: boxes, cylinders and overhangs on ground.

    Objects may interpenetrate (no booleans, so it builds fast); the ground is a flat sheet of
    side ``extent_m`` centred on the origin. Every random choice comes from ``seed``.

    Parameters
    ----------
    seed : int
        Seed of every random choice.
    n_objects : int
        Number of objects (>= 1).
    extent_m : float
        Side of the square site in metres.
    edge_m : float, optional
        Largest edge length; default ``extent_m / 20``.
    """
    if n_objects < 1 or not extent_m > 0:
        raise SceneError(
            f"random_scene: n_objects = {n_objects} must be >= 1 and extent_m = {extent_m} > 0"
        )
    rng = np.random.default_rng(seed)
    edge = extent_m / 20.0 if edge_m is None else edge_m
    s = edge / math.sqrt(2.0)
    half = extent_m / 2.0
    parts = [heightfield(half, half, s, _flat)]
    for _ in range(n_objects):
        kind = int(rng.integers(0, 3))
        xy = rng.uniform(-0.4 * extent_m, 0.4 * extent_m, 2)
        size = rng.uniform(0.06, 0.2, 3) * extent_m
        yaw = float(rng.uniform(0.0, math.pi))
        if kind == 0:
            parts.append(
                grid_box((size[0], size[1], size[2]), s, _pose((xy[0], xy[1], size[2] / 2), yaw))
            )
        elif kind == 1:
            r, h = size[0] / 2, size[2]
            parts.append(
                revolved(np.array([[0, 0], [r, 0], [r, h], [0, h]]), s, _pose((xy[0], xy[1], 0.0)))
            )
        else:  # overhang: a slab on two posts
            h = size[2]
            parts.append(
                grid_box(
                    (size[0] * 1.5, size[1] * 1.5, 0.05 * extent_m),
                    s,
                    _pose((xy[0], xy[1], h), yaw),
                )
            )
            for dx in (-0.5, 0.5):
                post = _pose((0.0, 0.0, 0.0), yaw)[:3, :3] @ np.array([dx * size[0], 0, 0])
                parts.append(
                    grid_box(
                        (0.3, 0.3, h), s, _pose((xy[0] + post[0], xy[1] + post[1], h / 2), yaw)
                    )
                )
    return _remesh(_concat(parts), edge)
