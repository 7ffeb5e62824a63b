"""``SceneIndex``: Embree ray casts, occlusion and distance-to-surface queries on a proxy.

Built once per proxy and shared by the quality model and the safety checks. Rays go straight
to Embree (the embreex binding trimesh also uses) because we need what trimesh's wrapper does
not offer: a far limit per ray (occlusion up to a point, not beyond) and the hit distance. The
geometry is shifted to its bounding-box centre before the float32 conversion, so coordinates of
a site far from the origin keep their precision (about 1e-7 of the scene size).

Distances to the surface come from a k-d tree over surface samples dense enough that every
surface point lies within :attr:`SceneIndex.sample_error_m` of a sample of its own face. The
tree distance minus that error never over-estimates; near a caller's threshold the value is
refined with exact point-triangle distances, so comparisons against the threshold are exact.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import trimesh
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class RayTolerances:
    """Every tolerance of the ray and distance queries, in one place."""

    ray_batch: int = 1 << 20
    """Rays per Embree call (bounds temporary memory)."""
    segment_end_gap_m: float = 1e-4
    """A segment counts as blocked only by hits at least this far from both of its ends."""
    sample_error_fraction: float = 1.0 / math.sqrt(3.0)
    """Default distance-sample covering radius, as a fraction of the median edge length
    (with 1/sqrt(3), a face no longer than the median edge is covered by its three corners)."""
    max_distance_samples: int = 6_000_000
    """Cap on distance samples; a coarser covering radius is used above it."""
    refine_pairs_batch: int = 2_000_000
    """Point-triangle pairs per batch in the exact refinement."""
    refine_neighbours: int = 48
    """Samples fetched per point by one k-nearest query in the exact refinement (points with
    more candidates within reach fall back to a ball query)."""
    clearance_step_fraction: float = 0.25
    """Segment sample spacing for clearance checks, as a fraction of the clearance."""
    clearance_levels: int = 5
    """Sampling levels of the segment clearance check (each one 4 times finer)."""
    max_segment_points: int = 2_000_000
    """Segment samples per batch in :meth:`SceneIndex.segments_clearance_ok`."""


TOLERANCES = RayTolerances()


class SceneIndex:
    """Ray and distance queries on one proxy mesh (ENU metres).

    Attributes
    ----------
    mesh : trimesh.Trimesh
        The proxy.
    face_centers : (F, 3) float
        C(f), face centroids, ENU metres.
    face_normals : (F, 3) float
        N(f), unit normals from the face winding.
    face_areas : (F,) float
        Face areas in m^2.
    """

    def __init__(self, mesh: trimesh.Trimesh, tol: RayTolerances = TOLERANCES) -> None:
        self.mesh = mesh
        self.tol = tol
        vertices = np.asarray(mesh.vertices, dtype=np.float64)
        self._faces = np.asarray(mesh.faces, dtype=np.int64)
        self._triangles = vertices[self._faces]
        self.face_centers: FloatArray = self._triangles.mean(axis=1)
        cross = np.cross(
            self._triangles[:, 1] - self._triangles[:, 0],
            self._triangles[:, 2] - self._triangles[:, 0],
        )
        norm = np.linalg.norm(cross, axis=1)
        self.face_areas: FloatArray = norm / 2.0
        self.face_normals: FloatArray = cross / np.where(norm > 0, norm, 1.0)[:, None]
        lo, hi = vertices.min(axis=0), vertices.max(axis=0)
        self.bounds_m: FloatArray = np.array([lo, hi])
        self._shift = (lo + hi) / 2.0
        self._scene = rtcore_scene.EmbreeScene()
        TriangleMesh(
            scene=self._scene,
            vertices=(vertices - self._shift).astype(np.float32),
            indices=self._faces.astype(np.int32),
        )
        # Embree builds its BVH on the first query: do it now, so later queries are fast
        self._scene.run(np.zeros((1, 3), np.float32), np.array([[0, 0, 1]], np.float32))
        edges = np.linalg.norm(self._triangles - np.roll(self._triangles, -1, axis=1), axis=2)
        self.median_edge_m = float(np.median(edges))
        """Median edge length of the proxy in metres."""
        self._samples: _DistanceSamples | None = None
        self._center_tree: cKDTree | None = None
        self.sample_error_m = 0.0
        """Covering radius h of the distance samples in metres (set by the first distance
        query): every surface point is within h of a sample."""
        log.debug("SceneIndex over %d faces", len(self._faces))

    # ------------------------------------------------------------------ rays

    def first_hit(self, origins: ArrayLike, dirs: ArrayLike) -> tuple[IntArray, FloatArray]:
        """First surface hit of each ray.

        Parameters
        ----------
        origins
            (n, 3) float, ENU metres.
        dirs
            (n, 3) float, directions (need not be unit length; zero length never hits).

        Returns
        -------
        face : (n,) int
            Index of the face hit first, -1 for a miss.
        dist_m : (n,) float
            Distance along the ray to the hit in metres, inf for a miss.
        """
        o, u, ok = self._rays(origins, dirs)
        face = np.full(len(o), -1, dtype=np.int64)
        dist = np.full(len(o), np.inf)
        for s in _batches(len(o), self.tol.ray_batch):
            res = self._scene.run(o[s], u[s], output=1)
            prim = np.asarray(res["primID"], dtype=np.int64)
            hit = (prim >= 0) & ok[s]
            face[s] = np.where(hit, prim, -1)
            dist[s] = np.where(hit, np.asarray(res["tfar"], dtype=np.float64), np.inf)
        return face, dist

    def hits_from_point(
        self, origin: ArrayLike, unit_dirs: NDArray[np.float32]
    ) -> tuple[NDArray[np.int32], NDArray[np.float32], NDArray[np.float32], NDArray[np.float32]]:
        """First hits of many rays from one point, with Embree's barycentric coordinates.

        The fast path for rendering: no per-ray checks, directions already unit float32.

        Parameters
        ----------
        origin
            (3,) float, ENU metres.
        unit_dirs
            (n, 3) float32 unit directions, C-contiguous.

        Returns
        -------
        face : (n,) int32
            Face hit first, -1 for a miss.
        dist_m : (n,) float32
            Distance to the hit (undefined for a miss).
        u, v : (n,) float32
            Barycentric coordinates of the hit: p = (1 - u - v) A + u B + v C.
        """
        o = np.asarray(origin, dtype=np.float64).reshape(3) - self._shift
        n = len(unit_dirs)
        face = np.empty(n, np.int32)
        dist = np.empty(n, np.float32)
        u = np.empty(n, np.float32)
        v = np.empty(n, np.float32)
        origins = np.empty((min(n, self.tol.ray_batch), 3), np.float32)
        origins[:] = o.astype(np.float32)
        for s in _batches(n, self.tol.ray_batch):
            res = self._scene.run(
                origins[: s.stop - s.start], np.ascontiguousarray(unit_dirs[s]), output=1
            )
            face[s] = res["primID"]
            dist[s] = res["tfar"]
            u[s] = res["u"]
            v[s] = res["v"]
        return face, dist, u, v

    def blocked_toward(
        self, points: ArrayLike, unit_dir: ArrayLike, max_dist_m: float
    ) -> BoolArray:
        """Whether rays from many points along one unit direction hit the surface (shadows).

        Parameters
        ----------
        points
            (n, 3) float, ENU metres.
        unit_dir
            (3,) unit direction.
        max_dist_m
            Hits at or beyond this distance are ignored.

        Returns
        -------
        (n,) bool
        """
        p = (np.asarray(points, dtype=np.float64).reshape(-1, 3) - self._shift).astype(np.float32)
        n = len(p)
        blocked = np.zeros(n, dtype=bool)
        dirs = np.empty((min(n, self.tol.ray_batch), 3), np.float32)
        dirs[:] = np.asarray(unit_dir, dtype=np.float32).reshape(3)
        far = np.full(len(dirs), max_dist_m, np.float32)
        for s in _batches(n, self.tol.ray_batch):
            k = s.stop - s.start
            res = self._scene.run(p[s], dirs[:k], dists=far[:k], query="OCCLUDED")
            blocked[s] = np.asarray(res) != -1
        return blocked

    def rays_blocked(self, origins: ArrayLike, dirs: ArrayLike, max_dist_m: ArrayLike) -> BoolArray:
        """Whether each ray hits the surface before ``max_dist_m`` (Embree occlusion query).

        Parameters
        ----------
        origins
            (n, 3) float, ENU metres.
        dirs
            (n, 3) float directions; zero length counts as not blocked.
        max_dist_m
            (n,) or scalar float: hits at or beyond this distance are ignored.

        Returns
        -------
        (n,) bool
        """
        o, u, ok = self._rays(origins, dirs)
        far = np.broadcast_to(np.asarray(max_dist_m, dtype=np.float64), (len(o),))
        ok = ok & (far > 0)
        blocked = np.zeros(len(o), dtype=bool)
        far32 = np.where(ok, far, 0.0).astype(np.float32)
        for s in _batches(len(o), self.tol.ray_batch):
            res = self._scene.run(o[s], u[s], dists=far32[s], query="OCCLUDED")
            blocked[s] = (np.asarray(res) != -1) & ok[s]
        return blocked

    def segments_blocked(self, a: ArrayLike, b: ArrayLike) -> BoolArray:
        """Whether any surface lies strictly between a and b on each segment.

        Parameters
        ----------
        a, b
            (n, 3) float, segment ends in ENU metres.

        Returns
        -------
        (n,) bool
            True where the segment hits the surface more than
            ``tol.segment_end_gap_m`` away from both ends (touching an end is not blocking).
        """
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        v = b - a
        length = np.linalg.norm(v, axis=1)
        gap = self.tol.segment_end_gap_m
        unit = v / np.where(length > 0, length, 1.0)[:, None]
        start = a + unit * gap
        return self.rays_blocked(start, unit, length - 2.0 * gap)

    def _rays(
        self, origins: ArrayLike, dirs: ArrayLike
    ) -> tuple[NDArray[np.float32], NDArray[np.float32], BoolArray]:
        o = np.asarray(origins, dtype=np.float64).reshape(-1, 3)
        d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
        if o.shape != d.shape:
            raise ValueError(f"origins {o.shape} and dirs {d.shape} differ in shape")
        n = np.linalg.norm(d, axis=1)
        ok = (n > 0) & np.isfinite(n) & np.isfinite(o).all(axis=1)
        u = d / np.where(ok, n, 1.0)[:, None]
        u[~ok] = (0.0, 0.0, 1.0)
        o = np.where(ok[:, None], o - self._shift, 0.0)
        return o.astype(np.float32), u.astype(np.float32), ok

    # ------------------------------------------------------------------ distances

    def face_center_tree(self) -> cKDTree:
        """A k-d tree over :attr:`face_centers` (built on first use)."""
        if self._center_tree is None:
            self._center_tree = cKDTree(self.face_centers, balanced_tree=False, compact_nodes=False)
        return self._center_tree

    def distance_to_surface(
        self, points: ArrayLike, exact_below_m: float | None = None, exact_above_m: float = 0.0
    ) -> FloatArray:
        """Distance from each point to the proxy surface, never over-estimated.

        The k-d tree distance to the nearest surface sample, minus :attr:`sample_error_m`, is
        a lower bound that is at most ``sample_error_m`` below the true distance. Where that
        bound is below ``exact_below_m``, the exact distance (closest point over every face
        that can be nearest) replaces it. So for a threshold ``exact_above_m <= c <=
        exact_below_m``, ``result >= c`` holds exactly when the true distance is ``>= c``.
        Points whose nearest sample is closer than ``exact_above_m`` are surely closer than
        every such threshold (samples lie on the surface) and keep the bound: a caller that
        only compares with thresholds at or above it saves the exact queries.

        Parameters
        ----------
        points
            (n, 3) float, ENU metres.
        exact_below_m
            Refine to exact distances where the bound is below this (metres); None: never.
        exact_above_m
            ... but only where the nearest sample is at least this far (metres).

        Returns
        -------
        (n,) float, metres, >= 0.
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        ds = self._distance_samples()
        if len(p) == 0:
            return np.zeros(0)
        dk, _ = ds.tree.query(p, workers=-1)
        out = np.maximum(dk - ds.error_m, 0.0)
        if exact_below_m is not None:
            near = np.flatnonzero((out < exact_below_m) & (dk >= exact_above_m))
            if len(near):
                out[near] = self._exact_distance(p[near], dk[near] + ds.error_m)[0]
        return out

    def closest_faces(self, points: ArrayLike) -> tuple[FloatArray, IntArray]:
        """Exact distance to the surface and the nearest face of each point.

        Parameters
        ----------
        points
            (n, 3) float, ENU metres.

        Returns
        -------
        dist_m : (n,) float
        face : (n,) int
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        ds = self._distance_samples()
        dk, _ = ds.tree.query(p, workers=-1)
        return self._exact_distance(p, dk + ds.error_m)

    def segments_clearance_ok(self, a: ArrayLike, b: ArrayLike, clearance_m: float) -> BoolArray:
        """Whether each segment stays at least ``clearance_m`` from the surface everywhere.

        Each segment is sampled at spacing ``s`` (ends included). Distance is 1-Lipschitz, so
        when every sample is at least ``clearance_m + s / 2`` from the surface (exact near that
        threshold) so is every point of the segment, and one sample closer than
        ``clearance_m`` fails it. Segments in between are resampled 4 times finer, from
        ``s = tol.clearance_step_fraction * clearance_m`` over ``tol.clearance_levels``
        levels; one still undecided at the finest spacing fails, so the check is conservative
        by at most half the finest spacing (about ``clearance_m / 2048`` by default). A
        segment blocked by the surface (:meth:`segments_blocked`) fails too.

        Parameters
        ----------
        a, b
            (n, 3) float, segment ends in ENU metres.
        clearance_m
            Required clearance in metres (> 0).

        Returns
        -------
        (n,) bool
        """
        a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
        if clearance_m <= 0:
            raise ValueError(f"clearance_m must be > 0, got {clearance_m}")
        ok = ~self.segments_blocked(a, b)
        todo = np.flatnonzero(ok)
        step = self.tol.clearance_step_fraction * clearance_m
        levels = self.tol.clearance_levels
        for level in range(levels):
            if len(todo) == 0:
                break
            min_dist = self._sampled_min_distance(
                a[todo], b[todo], step, clearance_m + step / 2, clearance_m
            )
            ok[todo[min_dist < clearance_m]] = False
            undecided = (min_dist >= clearance_m) & (min_dist < clearance_m + step / 2)
            if level == levels - 1:
                ok[todo[undecided]] = False
            todo = todo[undecided]
            step /= 4.0
        return ok

    def _sampled_min_distance(
        self,
        a: FloatArray,
        b: FloatArray,
        step_max: float,
        exact_below_m: float,
        exact_above_m: float = 0.0,
    ) -> FloatArray:
        """Smallest sampled distance (exact below ``exact_below_m``) along each segment."""
        length = np.linalg.norm(b - a, axis=1)
        n_steps = np.maximum(np.ceil(length / step_max).astype(np.int64), 1)
        out = np.full(len(a), np.inf)
        start = 0
        while start < len(a):
            cum = np.cumsum(n_steps[start:] + 1)
            stop = start + max(1, int(np.searchsorted(cum, self.tol.max_segment_points)))
            seg = np.arange(start, stop)
            cnt = n_steps[seg] + 1
            owner = np.repeat(np.arange(len(seg)), cnt)
            k = np.arange(len(owner)) - (np.cumsum(cnt) - cnt)[owner]
            t = k / n_steps[seg][owner]
            pts = a[seg][owner] + (b[seg] - a[seg])[owner] * t[:, None]
            dist = self.distance_to_surface(
                pts, exact_below_m=exact_below_m, exact_above_m=exact_above_m
            )
            local = np.full(len(seg), np.inf)
            np.minimum.at(local, owner, dist)
            out[seg] = local
            start = stop
        return out

    def _distance_samples(self) -> _DistanceSamples:
        if self._samples is None:
            self._samples = _build_distance_samples(self, self.tol)
            self.sample_error_m = self._samples.error_m
        return self._samples

    def _exact_distance(self, p: FloatArray, radius: FloatArray) -> tuple[FloatArray, IntArray]:
        """Exact distance and nearest face over faces owning samples within ``radius``.

        The closest surface point q of p lies on some face f whose own samples cover it
        within h, so one of them is within dist(p) + h <= radius of p: f is a candidate.
        """
        ds = self._distance_samples()
        n_faces = len(self._faces)
        best = np.full(len(p), np.inf)
        best_face = np.full(len(p), -1, dtype=np.int64)
        k = min(self.tol.refine_neighbours, ds.tree.n)
        for s in _batches(len(p), max(1, self.tol.refine_pairs_batch // (8 * k))):
            ps, rs = p[s], radius[s] * (1.0 + 1e-9) + 1e-9
            dd, ii = ds.tree.query(ps, k=k, distance_upper_bound=float(rs.max()), workers=-1)
            dd, ii = dd.reshape(len(ps), k), ii.reshape(len(ps), k)
            within = dd <= rs[:, None]
            saturated = within[:, -1] & (k < ds.tree.n)
            within[saturated] = False
            rows, cols = np.nonzero(within)
            pt_parts, samp_parts = [rows], [ii[rows, cols]]
            for r in np.flatnonzero(saturated):
                found = ds.tree.query_ball_point(ps[r], rs[r])
                pt_parts.append(np.full(len(found), r, dtype=np.int64))
                samp_parts.append(np.asarray(found, dtype=np.int64))
            pt = np.concatenate(pt_parts)
            samp = np.concatenate(samp_parts)
            n_own = ds.owner_ptr[samp + 1] - ds.owner_ptr[samp]
            first = np.repeat(ds.owner_ptr[samp], n_own)
            offset = np.arange(len(first)) - np.repeat(np.cumsum(n_own) - n_own, n_own)
            face = ds.owner_faces[first + offset]
            key = np.unique(np.repeat(pt, n_own) * n_faces + face)
            pt, face = key // n_faces, key % n_faces
            d_loc = np.full(len(ps), np.inf)
            f_loc = np.full(len(ps), -1, dtype=np.int64)
            for q in _batches(len(pt), self.tol.refine_pairs_batch):
                pts = ps[pt[q]]
                cp = trimesh.triangles.closest_point(self._triangles[face[q]], pts)
                dist = np.linalg.norm(cp - pts, axis=1)
                np.minimum.at(d_loc, pt[q], dist)
                win = dist <= d_loc[pt[q]]
                f_loc[pt[q][win]] = face[q][win]
            best[s], best_face[s] = d_loc, f_loc
        return best, best_face


@dataclass(frozen=True)
class _DistanceSamples:
    """Surface samples for distance queries and, per sample, the faces it belongs to."""

    tree: cKDTree
    owner_ptr: IntArray
    """(S + 1,) int, CSR row pointers into ``owner_faces``."""
    owner_faces: IntArray
    error_m: float
    """Covering radius h: every surface point is within h of a sample of its own face."""


def _build_distance_samples(index: SceneIndex, tol: RayTolerances) -> _DistanceSamples:
    """Samples covering every face within the error h (see the module docstring).

    A face with longest edge e is cut into n^2 similar sub-triangles, n = ceil(e / (sqrt(3)
    h)); their corners are the samples. Every point of a triangle lies within
    (longest edge) / sqrt(3) of one of its corners (one of the three angles the corners
    subtend at the point is >= 120 degrees, and the law of cosines does the rest), so
    sub-triangles with edges <= sqrt(3) h are covered within h. Mesh vertices are samples
    shared by all their faces; the other grid points belong to one face each.
    """
    vertices = np.asarray(index.mesh.vertices, dtype=np.float64)
    faces, triangles = index._faces, index._triangles
    longest = np.linalg.norm(triangles - np.roll(triangles, -1, axis=1), axis=2).max(axis=1)

    def subdivisions(h: float) -> IntArray:
        return np.maximum(np.ceil(longest / (math.sqrt(3.0) * h)), 1).astype(np.int64)

    h = max(tol.sample_error_fraction * index.median_edge_m, 1e-6)
    n_sub = subdivisions(h)
    while int(_grid_points_without_corners(n_sub).sum()) + len(vertices) > tol.max_distance_samples:
        h *= 1.5
        n_sub = subdivisions(h)
    flat = faces.ravel()
    counts = np.bincount(flat, minlength=len(vertices))
    samples = [vertices]
    owner_faces = [np.argsort(flat, kind="stable") // 3]
    for n in np.unique(n_sub[n_sub >= 2]):
        sel = np.flatnonzero(n_sub == n)
        bary = _barycentric_grid_without_corners(int(n))
        samples.append(np.einsum("pk,fkj->fpj", bary, triangles[sel]).reshape(-1, 3))
        owner_faces.append(np.repeat(sel, len(bary)))
    n_extra = sum(len(x) for x in owner_faces[1:])
    owner_ptr = np.concatenate([[0], np.cumsum(counts)])
    owner_ptr = np.concatenate([owner_ptr, owner_ptr[-1] + np.arange(1, n_extra + 1)])
    pts = np.concatenate(samples)
    log.debug(
        "distance samples: %d (%d vertices), covering radius %.3g m", len(pts), len(vertices), h
    )
    return _DistanceSamples(
        tree=cKDTree(pts, balanced_tree=False, compact_nodes=False),
        owner_ptr=owner_ptr.astype(np.int64),
        owner_faces=np.concatenate(owner_faces).astype(np.int64),
        error_m=h,
    )


def _batches(n: int, size: int) -> list[slice]:
    return [slice(i, min(i + size, n)) for i in range(0, n, size)]


def _grid_points_without_corners(n: IntArray) -> IntArray:
    """Barycentric grid points of an n-subdivided triangle, corners excluded (0 for n = 1)."""
    return (n + 1) * (n + 2) // 2 - 3


def _barycentric_grid_without_corners(n: int) -> FloatArray:
    """(P, 3) barycentric weights of the grid points i/n, j/n (i + j <= n), corners excluded."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    keep = (i + j) <= n
    i, j = i[keep], j[keep]
    k = n - i - j
    w = np.column_stack([k, i, j]).astype(np.float64) / n
    corner = (w == 1.0).any(axis=1)
    return w[~corner]
