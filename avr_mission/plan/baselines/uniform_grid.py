"""Uniform-Grid: views on a uniform 3D grid in the free space around the scene (the paper's
baseline, 1 m resolution), each looking at the nearest surface, subsampled to the count.

The grid spans the proxy's bounding box grown by d + eps_d, inside the altitude band. A grid
point is a candidate when it keeps the clearance and lies no farther than d + eps_d from the
proxy (the viewing space: a view farther than that sees no face in the quality model) and
breaks no safety rule. The camera looks at the centre of the nearest face. Without a target
count every candidate is kept up to ``planning.view_budget``; with one, a seeded uniform
random subsample of that size. Where the box holds more than :data:`MAX_GRID_POINTS` points
at 1 m, the spacing grows so it holds that many (recorded in plan.json).
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np

from avr_mission.config import Config
from avr_mission.errors import PlanError
from avr_mission.model import View
from avr_mission.plan import safety
from avr_mission.plan.method_base import Candidate, Site, StageTimer
from avr_mission.plan.params import resolved_params

log = logging.getLogger(__name__)

RESOLUTION_M = 1.0
"""The paper's grid resolution, metres."""
MAX_GRID_POINTS = 400_000
"""Most grid points tested; the spacing grows beyond RESOLUTION_M to stay below it."""


def uniform_grid(site: Site, cfg: Config, target: int | None, timer: StageTimer) -> Candidate:
    """Views on the uniform grid, subsampled to ``target`` (see the module docstring)."""
    p = resolved_params(cfg)
    reach = p["d_m"] + p["eps_d_m"]
    lo = np.asarray(site.proxy.bounds[0], dtype=np.float64) - reach
    hi = np.asarray(site.proxy.bounds[1], dtype=np.float64) + reach
    lo[2] = max(lo[2], site.limits.min_alt_m)
    hi[2] = min(hi[2], site.limits.max_alt_m)
    if hi[2] < lo[2]:
        raise PlanError("--method uniform-grid: the altitude band leaves no room around the proxy")
    volume = float(np.prod(np.maximum(hi - lo, RESOLUTION_M)))
    step = max(RESOLUTION_M, (volume / MAX_GRID_POINTS) ** (1.0 / 3.0))
    with timer.stage("uniform grid"):
        axes = [
            np.arange(a + 0.5 * step, b, step) if b - a > step else np.array([0.5 * (a + b)])
            for a, b in zip(lo, hi, strict=True)
        ]
        pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        dist = site.index.distance_to_surface(pts, exact_below_m=site.limits.clearance_m)
        pts = pts[(dist >= site.limits.clearance_m) & (dist <= reach)]
        rng = np.random.default_rng(cfg.planning.seed)
        pts = pts[rng.permutation(len(pts))]
        want = target if target is not None else min(len(pts), cfg.planning.view_budget)
        chosen: list[np.ndarray] = []
        start = 0
        # take the permutation in chunks, keeping the points that break no safety rule
        while sum(len(c) for c in chosen) < want and start < len(pts):
            chunk = pts[start : start + max(2 * (want - sum(len(c) for c in chosen)), 64)]
            start += len(chunk)
            ok = [not r for r in safety.point_violations(site.index, chunk, site.limits)]
            chosen.append(chunk[np.asarray(ok, dtype=bool)])
        sel = np.vstack(chosen)[:want] if chosen else np.zeros((0, 3))
    if len(sel) == 0:
        raise PlanError(
            "--method uniform-grid: no grid point within d + eps_d of the proxy keeps the "
            "clearance, the altitude band and the geofence"
        )
    _, face = site.index.closest_faces(sel)
    look = site.index.face_centers[face] - sel
    look /= np.linalg.norm(look, axis=1, keepdims=True)
    views = [
        View(
            k, -1, (float(a[0]), float(a[1]), float(a[2])), (float(b[0]), float(b[1]), float(b[2]))
        )
        for k, (a, b) in enumerate(zip(sel, look, strict=True))
    ]
    info: dict[str, Any] = {
        "grid_spacing_m": step,
        "grid_points": int(math.prod(len(a) for a in axes)),
        "candidates_in_viewing_space": len(pts),
        "subsample_seed": cfg.planning.seed,
    }
    why_not = ""
    if target is not None and len(views) < target:
        why_not = (
            f"only {len(views)} safe grid points lie within d + eps_d = {reach:.1f} m of the "
            f"proxy at {step:.2f} m spacing; fewer than {target}"
        )
    log.info("uniform-grid: %d of %d candidates at %.2f m spacing", len(views), len(pts), step)
    return Candidate("uniform-grid", views, "points", info, why_not=why_not)
