"""Scaling the grid-like baselines to a photo count: the overlaps that give it
(:func:`match_overlaps`) and the count of safe points they aim at (:func:`count_safe`)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from avr_mission.plan.method_base import Site, within


def count_safe(site: Site, points: np.ndarray) -> int:
    """How many points keep the altitude band, the geofence and the clearance: the count a
    search for overlaps aims at (the full checks, reachability included, follow in
    :func:`finish_plan`)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return 0
    lim = site.limits
    ok = (p[:, 2] >= lim.min_alt_m) & (p[:, 2] <= lim.max_alt_m)
    if lim.fence is not None:
        import shapely

        ok &= shapely.contains_xy(lim.fence, p[:, 0], p[:, 1])
    c = lim.clearance_m
    ok &= site.index.distance_to_surface(p, exact_below_m=c) >= c
    return int(ok.sum())


CountFn = Callable[[float, float], int]


def match_overlaps(
    count: CountFn, target: int, front0: float, side0: float, overlap_max: float = 0.95
) -> tuple[float, float, int, bool]:
    """Front and side overlaps whose photo count meets ``target`` within the tolerance.

    A grid is scaled as a pilot scales it: both gaps between photos (``1 - overlap``) grow or
    shrink by one factor, so the config's ratio of photo spacing to line spacing stays
    (``front0`` / ``side0``). The factor is found by bisection, as the count falls with it.
    Each overlap stops at 0 or ``overlap_max``; past that only the other one moves. Where the
    count jumps over the tolerance between two factors (a line more or less), the front
    overlap alone is bisected, at side overlaps nearest the bracket's. The first pair within
    :data:`COUNT_TOLERANCE` is returned, else the closest count found.

    Returns
    -------
    front, side : the overlaps, in [0, overlap_max]
    n : the photo count they give
    ok : whether ``n`` is within the tolerance of ``target``
    """
    gap_f, gap_s = max(1.0 - front0, 1e-3), max(1.0 - side0, 1e-3)
    cache: dict[tuple[float, float], int] = {}
    best: list[tuple[float, float, int]] = []

    def tried(front: float, side: float) -> int:
        if (front, side) not in cache:
            cache[(front, side)] = count(front, side)
            n = cache[(front, side)]
            if not best or abs(n - target) < abs(best[0][2] - target):
                best[:] = [(front, side, n)]
        return cache[(front, side)]

    def scaled(k: float) -> tuple[float, float]:
        def one(gap: float) -> float:
            return float(np.clip(1.0 - gap * k, 0.0, overlap_max))

        return one(gap_f), one(gap_s)

    # from both overlaps at overlap_max (most photos) to both at 0 (fewest)
    k_lo = (1.0 - overlap_max) / max(gap_f, gap_s)
    k_hi = 1.0 / min(gap_f, gap_s)
    for k in (k_lo, k_hi):
        if within(target, tried(*scaled(k))):
            return (*best[0], True)
    if tried(*scaled(k_lo)) < target or tried(*scaled(k_hi)) > target:
        return (*best[0], False)
    for _ in range(40):
        mid = 0.5 * (k_lo + k_hi)
        n = tried(*scaled(mid))
        if within(target, n):
            return (*best[0], True)
        k_lo, k_hi = (mid, k_hi) if n > target else (k_lo, mid)
        if k_hi - k_lo < 1e-6 * k_hi:
            break
    # a line more or less jumps past the tolerance: the front overlap alone, at side
    # overlaps nearest the bracket's (steps of 0.01)
    side_k = scaled(k_lo)[1]
    sides = np.round(np.arange(0.0, overlap_max + 1e-9, 0.01), 2)
    for side in sides[np.argsort(np.abs(sides - side_k), kind="stable")].tolist():
        lo, hi = 0.0, overlap_max
        if tried(lo, side) > target or tried(hi, side) < target:
            continue
        for _ in range(30):
            mid = 0.5 * (lo + hi)
            n = tried(mid, side)
            if within(target, n):
                return (*best[0], True)
            lo, hi = (mid, hi) if n < target else (lo, mid)
            if hi - lo < 1e-6:
                break
    return (*best[0], within(target, best[0][2]))
