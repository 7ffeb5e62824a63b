"""Search until closure: views for the faces short of t views or of Q*, and what can be reached.

The viewing grids cover each cluster from one plane; faces near cluster borders, next to
walls, under decks and canopies or behind occluders end up with |kappa(f)| < t or Q(f) < Q*.
:func:`repair_views` finds views for them from the whole free space in front of each
deficient patch (:mod:`avr_mission.plan.candidates`: the hemisphere in front of it, the
distance band d +- eps_d, the gimbal's whole pitch range), scores every safe candidate with
the quality model (:func:`avr_mission.quality.visibility`: distance band, frustum, facing and
occlusion), and chooses by lazy-greedy maximum coverage of the deficient area. A candidate's
gain on a face counts one more view up to t, reaching Q >= Q* with one of the face's views,
and (a tie-breaker) a pair inside the useful triangulation range. Rounds of new candidates for
the faces still short follow until every face some safe candidate sees has t views and
Q >= Q*, or ``max_new`` views are spent.

The same search reports what can be reached at all: the faces that some safe candidate (or an
existing view) sees, and for the others the main reason (too close to the ground, inside the
clearance, occluded, ...). The greedy runs on past ``max_new`` over the same candidates to
tell how many views closure needs when the budget binds.

It is the one entry point for both the ``plan`` stage and the next visit (which passes the
views actually captured and the deficient faces of its reconstruction).
"""

from __future__ import annotations

import dataclasses
import heapq
import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from avr_mission import quality
from avr_mission.config import CameraConfig
from avr_mission.model import Rectangle, View
from avr_mission.plan import candidates as cands
from avr_mission.plan import routing, safety
from avr_mission.plan.avr import plane_basis
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class RepairSettings:
    """Sizes and weights of the search."""

    sample_faces: int = 8_000
    """Most deficient faces scored; above it a uniform random sample stands for them (each
    sampled face weighted by the area it represents)."""
    rounds: int = 3
    """Rounds of candidate generation (each for the faces still short, on a finer patch
    grid with new directions)."""
    rays_kept: int = 6
    """View rays kept per face to evaluate new pairs (Q and the triangulation range)."""
    pair_weight: float = 0.25
    """Gain of a pair inside the triangulation range, relative to one view of t."""
    closure_cap_factor: float = 4.0
    """The greedy counts views for closure up to this many times ``max_new`` (at least
    :attr:`closure_cap_min`)."""
    closure_cap_min: int = 2_000
    min_gain_d2: float = 0.002
    """A candidate must gain at least this times d^2 to be chosen (the gain is in m^2: one
    view more of t counts 1 / t of a face's area, reaching Q* and a pair in range add)."""
    verify_tries: int = 4
    """Times a round's choice is re-made when check_views rejects some of its picks."""


SETTINGS = RepairSettings()


@dataclass
class RepairResult:
    """What :func:`repair_views` found."""

    views: list[View]
    """New views, ids from ``first_id`` on, each on one of :attr:`rects`."""
    rects: list[Rectangle]
    """One small viewing rectangle per patch used (ids from ``first_rect_id`` on)."""
    reachable: BoolArray
    """(F,) bool: open faces that some safe candidate or one of the given views sees (faces
    outside the face sample take the value of the nearest sampled one)."""
    deficient_mask: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    """(F,) bool: the open faces that were deficient when the search started."""
    unreachable_m2: dict[str, float] = field(default_factory=dict)
    """Area of the open faces nobody can see, by main reason (:data:`candidates.REASONS`)."""
    closure_new_views: int | None = None
    """New views the greedy needed until every face some safe candidate sees has t views and
    Q >= Q*; None when that needs more than the cap (see :class:`RepairSettings`)."""
    done_m2_at_closure: float = 0.0
    """Estimated area with |kappa| >= t and Q >= Q* after those views (of the deficient faces
    given; add the faces that were not deficient)."""
    candidates_tried: int = 0
    candidates_safe: int = 0
    faces_scored: int = 0
    deficient_faces: int = 0
    rounds: int = 0

    def report(self) -> dict[str, Any]:
        """JSON-able summary of the search (without the per-face mask)."""
        return {
            "unreachable_m2": {k: float(v) for k, v in self.unreachable_m2.items()},
            "closure_new_views": self.closure_new_views,
            "candidates_tried": int(self.candidates_tried),
            "candidates_safe": int(self.candidates_safe),
            "faces_scored": int(self.faces_scored),
            "deficient_faces": int(self.deficient_faces),
            "rounds": int(self.rounds),
        }


def open_faces(index: SceneIndex, n_dirs: int = 48, seed: int = 0) -> NDArray[np.bool_]:
    """(F,) bool: faces from whose centre some direction in front of the face leaves the scene.

    A face that no ray can leave (inside a closed building, between touching parts) cannot be
    photographed from any position; the area of the open faces bounds what any plan can see.
    ``n_dirs`` random directions are tried (seeded), each cast from every face facing it.
    """
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(n_dirs, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    c, n = index.face_centers, index.face_normals
    out = np.zeros(len(c), dtype=bool)
    for direction in dirs:
        front = np.flatnonzero((n @ direction > 0.05) & ~out)
        if front.size == 0:
            continue
        origins = c[front] + 1e-3 * n[front]
        hit, _ = index.first_hit(origins, np.broadcast_to(direction, origins.shape))
        out[front[hit < 0]] = True
    return out


def deficient_faces(fq: quality.FaceQuality, t: int, q_star: float) -> NDArray[np.bool_]:
    """(F,) bool: faces with |kappa| < t or Q < Q*."""
    return (np.asarray(fq.kappa) < t) | (np.asarray(fq.quality) < q_star)


class _Coverage:
    """Per-face state of the greedy on the scored faces: view count, kept rays, Q, range."""

    def __init__(
        self,
        centers: FloatArray,
        weight: FloatArray,
        vis: sp.csr_matrix,
        positions: FloatArray,
        t: int,
        q_star: float,
        theta_range_deg: tuple[float, float],
        settings: RepairSettings,
    ) -> None:
        self.centers, self.weight, self.t, self.q_star = centers, weight, t, q_star
        self.cos_lo = math.cos(math.radians(theta_range_deg[0]))
        self.cos_hi = math.cos(math.radians(theta_range_deg[1]))
        self.pair_weight = settings.pair_weight
        n, k = len(centers), settings.rays_kept
        vis = vis.tocsr()
        vis.sort_indices()
        fq = quality.quality_of_faces(vis, centers, positions, theta_range_deg=theta_range_deg)
        self.count = fq.kappa.astype(np.int64)
        self.q = fq.quality.copy()
        self.in_range = fq.pair_in_range.copy()
        self.ray_u = np.zeros((n, k, 3))
        self.ray_d = np.ones((n, k))
        self.n_rays = np.minimum(self.count, k)
        for slot in range(k):
            rows = np.flatnonzero(self.count > slot)
            if len(rows) == 0:
                break
            views = vis.indices[vis.indptr[rows] + slot]
            ray = centers[rows] - positions[views]
            length = np.linalg.norm(ray, axis=1)
            self.ray_u[rows, slot] = ray / length[:, None]
            self.ray_d[rows, slot] = length

        self.done = (self.count >= self.t) & (self.q >= self.q_star)
        """(n,) bool: faces with t views and Q >= Q*."""

    def snapshot(self) -> tuple[NDArray[Any], ...]:
        """Copies of the state, for :meth:`restore`."""
        return tuple(
            x.copy()
            for x in (
                self.count,
                self.q,
                self.in_range,
                self.ray_u,
                self.ray_d,
                self.n_rays,
                self.done,
            )
        )

    def restore(self, state: tuple[NDArray[Any], ...]) -> None:
        """Go back to a :meth:`snapshot`."""
        (self.count, self.q, self.in_range, self.ray_u, self.ray_d, self.n_rays, self.done) = (
            x.copy() for x in state
        )

    def bound_weights(self) -> FloatArray:
        """Per-face upper bound of what any one view can still gain there."""
        short = (self.count < self.t) / self.t + (self.q < self.q_star)
        return self.weight * ~self.done * (short + self.pair_weight * ~self.in_range)

    def _terms(
        self, faces: IntArray, position: FloatArray
    ) -> tuple[FloatArray, BoolArray, BoolArray, FloatArray, FloatArray]:
        ray = self.centers[faces] - position
        length = np.linalg.norm(ray, axis=1)
        unit = ray / length[:, None]
        cos = np.einsum("kd,kjd->kj", unit, self.ray_u[faces])
        valid = np.arange(self.ray_u.shape[1])[None, :] < self.n_rays[faces][:, None]
        sin = np.sqrt(np.maximum(0.0, 1.0 - cos * cos))
        q_new = np.where(valid, sin / (length[:, None] * self.ray_d[faces]), 0.0).max(axis=1)
        pair = (valid & (cos <= self.cos_lo) & (cos >= self.cos_hi)).any(axis=1)
        return q_new, pair, valid, unit, length

    def gain(self, faces: IntArray, position: FloatArray) -> float:
        """What one more view at ``position`` that sees ``faces`` gains (area-weighted)."""
        faces = faces[~self.done[faces]]
        if len(faces) == 0:
            return 0.0
        g = (self.count[faces] < self.t) / self.t
        short_q = self.q[faces] < self.q_star
        need = short_q | ~self.in_range[faces]
        if need.any():
            sub = faces[need]
            q_new, pair, _, _, _ = self._terms(sub, position)
            g[need] += (short_q[need] & (q_new >= self.q_star)) + self.pair_weight * (
                ~self.in_range[sub] & pair
            )
        return float(self.weight[faces] @ g)

    def add(self, faces: IntArray, position: FloatArray) -> None:
        """Take the view: update counts, Q, the range flag and the kept rays."""
        if len(faces) == 0:
            return
        q_new, pair, _, unit, length = self._terms(faces, position)
        self.q[faces] = np.maximum(self.q[faces], q_new)
        self.in_range[faces] |= pair
        room = faces[self.n_rays[faces] < self.ray_u.shape[1]]
        sel = self.n_rays[faces] < self.ray_u.shape[1]
        slot = self.n_rays[room]
        self.ray_u[room, slot] = unit[sel]
        self.ray_d[room, slot] = length[sel]
        self.n_rays[room] += 1
        self.count[faces] += 1
        self.done[faces] = (self.count[faces] >= self.t) & (self.q[faces] >= self.q_star)


def _lazy_greedy(
    cov: _Coverage,
    vis: sp.csc_matrix,
    positions: FloatArray,
    limit: int,
    min_gain: float,
    taken: BoolArray,
) -> list[int]:
    """Columns of ``vis`` chosen by lazy greedy (at most ``limit``), updating ``cov``."""
    bound = np.asarray(vis.T @ cov.bound_weights()).ravel()
    heap = [(-float(b), int(j)) for j, b in enumerate(bound) if b > min_gain and not taken[j]]
    heapq.heapify(heap)
    chosen: list[int] = []
    while heap and len(chosen) < limit:
        _, j = heapq.heappop(heap)
        faces = vis.indices[vis.indptr[j] : vis.indptr[j + 1]]
        g = cov.gain(faces, positions[j])
        if g <= min_gain:
            continue
        if heap and g < -heap[0][0]:
            heapq.heappush(heap, (-g, j))
            continue
        cov.add(faces, positions[j])
        taken[j] = True
        chosen.append(j)
    return chosen


def _choose_verified(
    cov: _Coverage,
    vis: sp.csc_matrix,
    pool: list[View],
    limit: int,
    min_gain: float,
    taken: BoolArray,
    index: SceneIndex,
    limits: safety.SafetyLimits,
    verified: BoolArray,
    tries: int,
) -> list[int]:
    """Lazy greedy over ``pool``, every pick then checked by :func:`routing.check_views`.

    When some picks are rejected they are excluded and the choice is made again from the same
    state (at most ``tries`` times; after that the rejected picks are just left out).
    """
    pos = np.array([v.position_enu_m for v in pool], dtype=np.float64)
    state = cov.snapshot()
    picked: list[int] = []
    for attempt in range(tries):
        work = taken.copy()
        picked = _lazy_greedy(cov, vis, pos, limit, min_gain, work)
        new = [j for j in picked if not verified[j]]
        _, dropped = routing.check_views(index, [pool[j] for j in new], limits)
        bad = {int(dv["id"]) for dv in dropped}
        verified[[j for j in new if j not in bad]] = True
        if not bad or attempt == tries - 1:
            picked = [j for j in picked if j not in bad]
            work[list(bad)] = True
            taken[:] = work
            return picked
        taken[list(bad)] = True
        cov.restore(state)
    return picked


def repair_views(
    index: SceneIndex,
    views: list[View],
    fq: quality.FaceQuality,
    camera: CameraConfig,
    d: float,
    eps_d: float,
    t: int,
    q_star: float,
    limits: safety.SafetyLimits,
    open_mask: NDArray[np.bool_],
    max_new: int,
    first_id: int,
    first_rect_id: int,
    seed: int = 0,
    *,
    pitch_range_deg: tuple[float, float] = (-90.0, 30.0),
    theta_range_deg: tuple[float, float] = (5.0, 20.0),
    deficient: NDArray[np.bool_] | None = None,
    settings: RepairSettings = SETTINGS,
) -> RepairResult:
    """Search until closure: new views for the faces short of t views or of Q*.

    Parameters
    ----------
    index
        The proxy's :class:`SceneIndex`.
    views
        The views already planned or captured (their ids are not reused); columns of the
        visibility behind ``fq`` in this order.
    fq
        Quality of every face under ``views`` (:func:`avr_mission.quality.face_quality`).
    camera, d, eps_d
        Camera and distance band of the visibility model.
    t, q_star
        Views per face and quality threshold Q*.
    limits
        Clearance, altitude band and geofence every new view keeps
        (:func:`avr_mission.plan.routing.check_views` has the last word).
    open_mask
        (F,) bool, the faces that can be seen at all (:func:`open_faces`).
    max_new
        Most views to add (what is left of the budget B); 0 still searches, to report what
        can be reached and what closure would need.
    first_id, first_rect_id
        Ids given to the first new view and rectangle.
    seed
        Seed of the sampled directions and faces.
    pitch_range_deg
        (gimbal.pitch_min_deg, gimbal.pitch_max_deg): candidates look at their patch with
        the pitch clamped to it (positive = up, under decks and canopies).
    theta_range_deg
        (theta_min, theta_max), the useful triangulation range.
    deficient
        (F,) bool, the faces to repair; default :func:`deficient_faces` of ``fq`` (the next
        visit passes its low-quality faces). Only open faces are repaired.

    Returns
    -------
    RepairResult
        The new views and rectangles, the reachable faces, the unreachable area by reason,
        and how many views closure needs.
    """
    rng = np.random.default_rng(seed)
    open_mask = np.asarray(open_mask, dtype=bool)
    base = deficient_faces(fq, t, q_star) if deficient is None else np.asarray(deficient, bool)
    mask = base & open_mask
    reachable = open_mask & ~mask
    all_def = np.flatnonzero(mask)
    result = RepairResult([], [], reachable, mask, deficient_faces=len(all_def))
    if len(all_def) == 0:
        result.closure_new_views = 0
        return result
    areas = index.face_areas
    if len(all_def) > settings.sample_faces:
        scored = np.sort(rng.choice(all_def, size=settings.sample_faces, replace=False))
        weight = areas[scored] * (len(all_def) / len(scored))
    else:
        scored, weight = all_def, areas[all_def]
    result.faces_scored = len(scored)
    centers = index.face_centers[scored]
    pos_e = np.array([v.position_enu_m for v in views], dtype=np.float64).reshape(-1, 3)
    look_e = np.array([v.look_enu for v in views], dtype=np.float64).reshape(-1, 3)
    vis_e = quality.visibility(index, pos_e, look_e, camera, d, eps_d, faces=scored)
    cov = _Coverage(centers, weight, vis_e, pos_e, t, q_star, theta_range_deg, settings)
    seen = np.asarray(vis_e.getnnz(axis=1)).ravel() > 0

    pool_views: list[View] = []
    pool_vis: list[sp.csc_matrix] = []
    pool_patch: list[cands.Patch] = []
    chosen: list[int] = []
    taken = np.zeros(0, dtype=bool)
    verified = np.zeros(0, dtype=bool)
    min_gain = settings.min_gain_d2 * d * d
    first_round: cands.Candidates | None = None
    size = cands.SETTINGS.patch_size_factor
    budget_left = max(int(max_new), 0)
    for round_ in range(settings.rounds):
        todo = np.flatnonzero(~cov.done) if round_ else np.arange(len(scored))
        if len(todo) == 0:
            break
        plist = cands.patches(
            centers[todo], index.face_normals[scored[todo]], weight[todo], d, size
        )
        for p in plist:
            p.faces = todo[p.faces]
        found = cands.generate(
            index, plist, d, eps_d, limits, pitch_range_deg, seed + 7919 * round_
        )
        result.candidates_tried += found.tried
        first_round = first_round or found
        size /= 1.5
        result.rounds = round_ + 1
        if not found.views:
            continue
        pos_c = np.array([v.position_enu_m for v in found.views])
        look_c = np.array([v.look_enu for v in found.views])
        vis_c = quality.visibility(index, pos_c, look_c, camera, d, eps_d, faces=scored).tocsc()
        seen |= np.asarray(vis_c.getnnz(axis=1)).ravel() > 0
        offset = len(pool_views)
        for v in found.views:
            pool_views.append(dataclasses.replace(v, id=len(pool_views)))
            pool_patch.append(plist[v.rect_id])
        pool_vis.append(vis_c)
        taken = np.concatenate([taken, np.zeros(len(found.views), dtype=bool)])
        verified = np.concatenate([verified, np.zeros(len(found.views), dtype=bool)])
        picked = _choose_verified(
            cov,
            sp.hstack(pool_vis, format="csc"),
            pool_views,
            budget_left - len(chosen),
            min_gain,
            taken,
            index,
            limits,
            verified,
            settings.verify_tries,
        )
        chosen += picked
        log.info(
            "repair round %d: %d patches, %d candidates (pool %d), %d chosen",
            round_,
            len(plist),
            len(found.views),
            offset + len(found.views),
            len(picked),
        )
        if len(chosen) >= budget_left or bool(cov.done[seen].all()):
            break
    result.candidates_safe = len(pool_views)
    _reach_report(result, index, scored, weight, seen, all_def, first_round)
    # the budget binds: how many more views closure needs, over the same candidates
    if pool_vis and len(chosen) >= budget_left and not bool(cov.done[seen].all()):
        cap = max(settings.closure_cap_min, int(settings.closure_cap_factor * max(max_new, 1)))
        vis_all = sp.hstack(pool_vis, format="csc")
        pos_all = np.array([v.position_enu_m for v in pool_views])
        extra = _lazy_greedy(cov, vis_all, pos_all, cap, min_gain, taken.copy())
        result.closure_new_views = len(chosen) + len(extra) if len(extra) < cap else None
    else:
        result.closure_new_views = len(chosen)
    result.done_m2_at_closure = float(weight[cov.done].sum())
    picked_views = [pool_views[j] for j in sorted(chosen)]
    result.views, result.rects = _as_rect_views(
        picked_views,
        [id(pool_patch[j]) for j in sorted(chosen)],
        {id(p): p for p in pool_patch},
        d,
        first_id,
        first_rect_id,
    )
    return result


def _reach_report(
    result: RepairResult,
    index: SceneIndex,
    scored: IntArray,
    weight: FloatArray,
    seen: BoolArray,
    all_def: IntArray,
    first: cands.Candidates | None,
) -> None:
    """Fill ``result.reachable`` and ``result.unreachable_m2`` from the scored faces."""
    reach = result.reachable
    if len(scored) == len(all_def):
        reach[scored] = seen
    else:
        tree = cKDTree(index.face_centers[scored])
        _, near = tree.query(index.face_centers[all_def], workers=-1)
        reach[all_def] = seen[near]
    why = np.full(len(scored), cands.OCCLUDED, dtype=np.int64)
    if first is not None:
        for p, code in zip(first.patches, first.codes, strict=True):
            free = code[code != cands.OCCLUDED]
            if len(free) and not (code == cands.SAFE).any():
                why[p.faces] = int(np.bincount(free).argmax())
    out: dict[str, float] = {}
    for c in np.unique(why[~seen]):
        out[cands.REASONS[int(c)]] = float(weight[~seen & (why == c)].sum())
    result.unreachable_m2 = dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _as_rect_views(
    chosen: list[View],
    patch_keys: list[int],
    patch_by_key: dict[int, cands.Patch],
    d: float,
    first_id: int,
    first_rect_id: int,
) -> tuple[list[View], list[Rectangle]]:
    """Group chosen views by patch; each patch used becomes a rectangle facing it.

    The rectangle lies at distance d in front of the patch, spans the positions of its chosen
    views, and carries them as its grid (the tour sweeps it like any other).
    """
    rects: list[Rectangle] = []
    out: list[View] = []
    rect_of: dict[int, int] = {}
    members: dict[int, list[tuple[float, float, float]]] = {}
    for v, key in zip(chosen, patch_keys, strict=True):
        members.setdefault(key, []).append(v.position_enu_m)
    for v, key in zip(chosen, patch_keys, strict=True):
        if key not in rect_of:
            p = patch_by_key[key]
            mine = np.array(members[key])
            a, b = plane_basis(p.normal)
            rel = mine - (p.target + d * p.normal)
            rect_of[key] = first_rect_id + len(rects)
            rects.append(
                Rectangle(
                    id=rect_of[key],
                    center_enu_m=_t3(p.target + d * p.normal),
                    axis_u=_t3(a),
                    axis_v=_t3(b),
                    normal=_t3(p.normal),
                    size_m=(float(np.ptp(rel @ a)) or 1e-3, float(np.ptp(rel @ b)) or 1e-3),
                )
            )
        out.append(
            View(
                id=first_id + len(out),
                rect_id=rect_of[key],
                position_enu_m=v.position_enu_m,
                look_enu=v.look_enu,
            )
        )
    return out, rects


def _t3(p: FloatArray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))
