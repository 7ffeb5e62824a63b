"""Candidate views for deficient faces, from the whole free space in front of each patch.

Deficient faces are grouped into patches (a voxel of edge ``patch_size_factor * d`` and one of
14 normal directions). For every patch, candidate positions lie on the hemisphere in front of
its mean normal (equal-area directions up to ``max_tilt_deg`` from the normal, rotated at
random per patch) at the distances d, d - 0.6 eps_d and d + 0.6 eps_d, each one looking at the
patch centre with the gimbal pitch clamped to its range (so upward views under decks and
canopies are candidates too). Positions below or above the altitude band, outside the
geofence, without line of sight to the patch centre or inside the clearance are rejected with
cheap vectorised tests (their reasons feed the reachability report), and so are positions
enclosed by the proxy (rays from them hit the surface from behind); along each direction the
first distance that passes is kept. :func:`avr_mission.plan.routing.check_views`, the one
authority on what is safe, then checks every candidate that the search chooses (the
reachability from open air, which is costly, only there).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

from avr_mission.model import View
from avr_mission.plan import safety
from avr_mission.plan.avr import plane_basis
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]

SAFE, OCCLUDED, BELOW_MIN_ALT, ABOVE_MAX_ALT, OUTSIDE_FENCE, CLEARANCE, ENCLOSED = range(7)
REASONS = {
    OCCLUDED: "occluded (no line of sight from any free position in the distance band)",
    BELOW_MIN_ALT: "too close to the ground (below planning.min_altitude_m)",
    ABOVE_MAX_ALT: "above planning.max_altitude_m",
    OUTSIDE_FENCE: "outside the geofence",
    CLEARANCE: "inside the clearance (planning.clearance_m)",
    ENCLOSED: "enclosed by the proxy (no safe path to open air)",
}
"""Why a candidate was rejected, as reported for the faces nobody can see."""


@dataclass(frozen=True)
class CandidateSettings:
    """How patches and candidate positions are sampled."""

    patch_size_factor: float = 0.5
    """Patch voxel edge, as a fraction of d."""
    max_patches: int = 700
    """Most patches per round (the voxel grows by 1.5 until there are no more)."""
    hemisphere_dirs: int = 48
    """Directions per patch over the hemisphere in front of it (about 19 degrees apart)."""
    max_tilt_deg: float = 80.0
    """Largest angle between a candidate direction and the patch normal."""
    distance_steps: tuple[float, ...] = (0.0, -0.6, 0.6)
    """Candidate distances d + step * eps_d, tried in this order along each direction."""


SETTINGS = CandidateSettings()

_NORMAL_BINS = np.concatenate(
    [
        np.eye(3),
        -np.eye(3),
        np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) / math.sqrt(3.0),
    ]
)


@dataclass
class Patch:
    """Deficient faces grouped for candidate generation."""

    target: FloatArray
    """(3,) area-weighted centre, ENU metres."""
    normal: FloatArray
    """(3,) unit area-weighted normal."""
    faces: IntArray
    """Indices (into the face set given to :func:`patches`) of its faces."""
    positions: FloatArray
    """(m, 3) candidate positions generated for it (every direction and distance)."""


@dataclass
class Candidates:
    """Safe candidate views and what happened to every position tried."""

    views: list[View]
    """Candidates that keep the clearance, the altitude band and the geofence and are not
    enclosed; ``View.id`` is the index in this list, ``rect_id`` the patch."""
    patches: list[Patch]
    codes: list[IntArray]
    """Per patch, (m,) int code of each position (SAFE or a rejection, see :data:`REASONS`)."""
    tried: int = 0


def patches(
    centers: FloatArray,
    normals: FloatArray,
    areas: FloatArray,
    d: float,
    size_factor: float,
    settings: CandidateSettings = SETTINGS,
) -> list[Patch]:
    """Group faces into patches: one voxel of edge ``size_factor * d`` and one normal bin each.

    Parameters
    ----------
    centers, normals : (n, 3) float
    areas : (n,) float
    """
    if len(centers) == 0:
        return []
    size = size_factor * d
    nbin = np.argmax(normals @ _NORMAL_BINS.T, axis=1)
    while True:
        cell = np.floor(centers / size).astype(np.int64)
        key = np.column_stack([cell, nbin])
        _, label = np.unique(key, axis=0, return_inverse=True)
        label = label.reshape(-1)
        if label.max() + 1 <= settings.max_patches:
            break
        size *= 1.5
    order = np.argsort(label, kind="stable")
    bounds = np.flatnonzero(np.diff(label[order])) + 1
    out = []
    for members in np.split(order, bounds):
        w = areas[members]
        if w.sum() <= 0:
            continue
        n = (normals[members] * w[:, None]).sum(axis=0)
        norm = float(np.linalg.norm(n))
        if norm < 1e-9:
            n, norm = _NORMAL_BINS[nbin[members[0]]].copy(), 1.0
        target = (centers[members] * w[:, None]).sum(axis=0) / w.sum()
        out.append(Patch(target, n / norm, members, np.zeros((0, 3))))
    return out


def hemisphere(n_dirs: int, max_tilt_deg: float) -> FloatArray:
    """(n_dirs, 3) unit directions about +z, equal-area (Fibonacci) up to ``max_tilt_deg``."""
    k = np.arange(n_dirs) + 0.5
    z = 1.0 - (1.0 - math.cos(math.radians(max_tilt_deg))) * k / n_dirs
    phi = k * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def look_at(
    positions: FloatArray, targets: FloatArray, pitch_range_deg: tuple[float, float]
) -> FloatArray:
    """(m, 3) unit looks from ``positions`` at ``targets``, pitch clamped to the gimbal range.

    The yaw is kept when the pitch is clamped (the vehicle turns, the gimbal tilts).
    """
    look = targets - positions
    horiz = np.hypot(look[:, 0], look[:, 1])
    pitch = np.arctan2(look[:, 2], horiz)
    lo, hi = (math.radians(x) for x in pitch_range_deg)
    clamped = np.clip(pitch, lo, hi)
    yaw = np.arctan2(look[:, 0], look[:, 1])
    out = np.column_stack(
        [np.cos(clamped) * np.sin(yaw), np.cos(clamped) * np.cos(yaw), np.sin(clamped)]
    )
    keep = np.abs(clamped - pitch) < 1e-12
    out[keep] = look[keep] / np.linalg.norm(look[keep], axis=1, keepdims=True)
    return out


def generate(
    index: SceneIndex,
    patch_list: list[Patch],
    d: float,
    eps_d: float,
    limits: safety.SafetyLimits,
    pitch_range_deg: tuple[float, float],
    seed: int,
    settings: CandidateSettings = SETTINGS,
) -> Candidates:
    """Safe candidate views for every patch (see the module docstring)."""
    rng = np.random.default_rng(seed)
    base = hemisphere(settings.hemisphere_dirs, settings.max_tilt_deg)
    steps = np.asarray(settings.distance_steps, dtype=np.float64)
    n_dir, n_dist = len(base), len(steps)
    pos_all, tgt_all = [], []
    for p in patch_list:
        a, b = plane_basis(p.normal)
        spin = rng.uniform(0.0, 2.0 * math.pi)
        ca, sa = math.cos(spin), math.sin(spin)
        u, v = ca * a + sa * b, -sa * a + ca * b
        dirs = base[:, :1] * u + base[:, 1:2] * v + base[:, 2:] * p.normal  # (n_dir, 3)
        dist = d + steps * eps_d  # (n_dist,)
        p.positions = (p.target + dirs[:, None, :] * dist[None, :, None]).reshape(-1, 3)
        pos_all.append(p.positions)
        tgt_all.append(np.broadcast_to(p.target, p.positions.shape))
    if not pos_all:
        return Candidates([], [], [], 0)
    pos = np.concatenate(pos_all)
    tgt = np.concatenate(tgt_all)
    # along each direction the first distance that passes the cheap tests (later distances
    # are tested only for the directions still without one)
    code = np.full(len(pos), SAFE, dtype=np.int64)
    by_dir = code.reshape(-1, n_dist)
    first = np.zeros(len(by_dir), dtype=np.int64)
    has = np.zeros(len(by_dir), dtype=bool)
    for k in range(n_dist):
        rows = np.flatnonzero(~has)
        if len(rows) == 0:
            break
        lin = rows * n_dist + k
        c_k = _cheap_codes(index, pos[lin], tgt[lin], limits)
        by_dir[rows, k] = c_k
        ok = c_k == SAFE
        first[rows[ok]] = k
        has[rows[ok]] = True
    # distances never tested along a direction with a pick share its fate (set below)
    pick = np.flatnonzero(has) * n_dist + first[has]
    looks = look_at(pos[pick], tgt[pick], pitch_range_deg)
    per_patch = n_dir * n_dist
    tried = [
        View(id=int(k), rect_id=int(k // per_patch), position_enu_m=_t3(pos[k]), look_enu=_t3(lk))
        for k, lk in zip(pick, looks, strict=True)
    ]
    inside = safety.back_hits(index, pos[pick]) >= safety.TOLERANCES.inside_back_hits
    code[pick[inside]] = ENCLOSED
    kept = [v for v, bad in zip(tried, inside, strict=True) if not bad]
    # the other distances along a direction that passed the cheap tests share its pick's fate
    rows = np.flatnonzero(has)
    fate = code[pick]
    for k in range(n_dist):
        sel = by_dir[rows, k] == SAFE
        by_dir[rows[sel], k] = fate[sel]
    views = [
        View(id=i, rect_id=v.rect_id, position_enu_m=v.position_enu_m, look_enu=v.look_enu)
        for i, v in enumerate(kept)
    ]
    codes = [code[i * per_patch : (i + 1) * per_patch] for i in range(len(patch_list))]
    log.info(
        "%d patches: %d positions tried, %d pass the cheap tests, %d not enclosed",
        len(patch_list),
        len(pos),
        len(tried),
        len(views),
    )
    return Candidates(views, patch_list, codes, len(pos))


def _cheap_codes(
    index: SceneIndex, pos: FloatArray, tgt: FloatArray, limits: safety.SafetyLimits
) -> IntArray:
    """(m,) int code of each position: the first of altitude band, geofence, line of sight to
    the target and clearance that it breaks, or SAFE."""
    code = np.full(len(pos), SAFE, dtype=np.int64)
    code[pos[:, 2] > limits.max_alt_m] = ABOVE_MAX_ALT
    code[pos[:, 2] < limits.min_alt_m] = BELOW_MIN_ALT
    if limits.fence is not None:
        out = ~shapely.contains_xy(limits.fence, pos[:, 0], pos[:, 1])
        code[out & (code == SAFE)] = OUTSIDE_FENCE
    todo = np.flatnonzero(code == SAFE)
    if len(todo):
        ray = pos[todo] - tgt[todo]
        length = np.linalg.norm(ray, axis=1)
        unit = ray / length[:, None]
        start = tgt[todo] + 1e-3 * unit
        blocked = index.rays_blocked(start, unit, length - 1e-3)
        code[todo[blocked]] = OCCLUDED
    todo = np.flatnonzero(code == SAFE)
    if len(todo):
        c = limits.clearance_m
        dist = index.distance_to_surface(pos[todo], exact_below_m=c)
        code[todo[dist < c]] = CLEARANCE
    return code


def _t3(p: FloatArray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))
