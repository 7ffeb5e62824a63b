"""Re-routing transits that break the safety rules, and reachability of views.

:func:`check_views` keeps the views that break no safety rule and that a safe segment joins
to open air, and reports the others with their reasons.

A transit that would come too close to the proxy (or leave the altitude band or the geofence)
is re-routed, first over the obstacles (climb, cross, descend), else through a search over a
lattice of free-space points (which finds lateral detours and ways out from under overhangs).
Every new segment is verified with :func:`avr_mission.plan.safety.segments_ok`. The site-wide
lattice is built once per proxy index and reused by every call.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import cKDTree

from avr_mission.errors import PlanError
from avr_mission.model import View, Waypoint
from avr_mission.plan.safety import (
    TOLERANCES,
    BoolArray,
    FloatArray,
    RoutingTolerances,
    SafetyLimits,
    point_violations,
    segments_ok,
)
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)


def reachable(index: SceneIndex, points: FloatArray, limits: SafetyLimits) -> BoolArray:
    """(n,) bool: whether a safe straight segment joins each (safe) point to open air."""
    return _Router(index, points, limits, TOLERANCES).reachable(points)


def check_views(
    index: SceneIndex, views: list[View], limits: SafetyLimits
) -> tuple[list[View], list[dict[str, Any]]]:
    """Split views into safe ones and dropped ones with the reason.

    Returns
    -------
    kept : list[View]
        Views that keep the clearance, the altitude band and the geofence, and that a safe
        straight segment joins to open air (not enclosed by the proxy), in input order.
    dropped : list[dict]
        {"id", "position_enu_m", "reason"} for every other view; the reason names each rule
        broken, e.g. "clearance 1.20 m < 2.00 m; above max altitude z 120.0 m (z 131.0 m)".
    """
    if not views:
        return [], []
    pos = np.array([v.position_enu_m for v in views], dtype=np.float64)
    reasons = point_violations(index, pos, limits)
    safe = np.array([not r for r in reasons])
    if safe.any():
        reach = reachable(index, pos[safe], limits)
        for i in np.flatnonzero(safe)[~reach]:
            reasons[i].append(
                f"unreachable: enclosed by the proxy, no path to open air keeps "
                f"{limits.clearance_m:.2f} m clearance"
            )
    kept = [v for v, r in zip(views, reasons, strict=True) if not r]
    dropped = [
        {"id": v.id, "position_enu_m": [float(x) for x in v.position_enu_m], "reason": "; ".join(r)}
        for v, r in zip(views, reasons, strict=True)
        if r
    ]
    if dropped:
        log.info("dropped %d of %d views as unsafe", len(dropped), len(views))
    return kept, dropped


def route_tour(
    index: SceneIndex,
    stops: list[Waypoint],
    limits: SafetyLimits,
    tol: RoutingTolerances = TOLERANCES,
) -> list[Waypoint]:
    """The stops in order, with transit waypoints inserted wherever a straight leg is unsafe.

    A leg that breaks a rule is re-routed: first over the obstacles along it (climb at the
    start, cross at a safe altitude, descend at the end), else through a shortest path over a
    lattice of free-space points (lateral detours, ways out from under overhangs), shortened
    by dropping every point a straight segment can skip. Every new segment is verified.

    Parameters
    ----------
    stops
        Waypoints to visit in order (views and transits, e.g. home in the air first and last).

    Returns
    -------
    list[Waypoint]
        The stops in their order with their view ids, plus transit waypoints (view_id None).

    Raises
    ------
    PlanError
        When a stop itself is unsafe, or no safe route exists between two stops (naming them).
    """
    if not stops:
        return []
    p = np.array([w.position_enu_m for w in stops], dtype=np.float64)
    bad = [(i, r) for i, r in enumerate(point_violations(index, p, limits, tol)) if r]
    if bad:
        i, r = bad[0]
        raise PlanError(
            f"tour stop {i} ({_describe(stops[i])}) at {_fmt(p[i])} is unsafe: "
            f"{'; '.join(r)}; move it (home: site.home_enu_m, "
            "mission.takeoff_altitude_m) or relax planning.clearance_m"
        )
    if len(stops) == 1:
        return list(stops)
    leg_ok = segments_ok(index, p[:-1], p[1:], limits)
    out: list[Waypoint] = [stops[0]]
    router = _Router(index, p, limits, tol)
    n_rerouted = 0
    for i in range(len(stops) - 1):
        if not leg_ok[i]:
            via = router.reroute(p[i], p[i + 1])
            if via is None:
                raise PlanError(
                    f"no safe route between tour stop {i} ({_describe(stops[i])}) at "
                    f"{_fmt(p[i])} and stop {i + 1} ({_describe(stops[i + 1])}) at "
                    f"{_fmt(p[i + 1])} within the altitude band, geofence and "
                    f"{limits.clearance_m:.2f} m clearance; raise planning.max_altitude_m, "
                    "widen the geofence or lower planning.clearance_m"
                )
            out += [Waypoint(_t3(q)) for q in via]
            n_rerouted += 1
        out.append(stops[i + 1])
    if n_rerouted:
        log.info(
            "re-routed %d of %d legs, %d transit waypoints added",
            n_rerouted,
            len(stops) - 1,
            len(out) - len(stops),
        )
    return out


def _climb_route(
    index: SceneIndex, a: FloatArray, b: FloatArray, limits: SafetyLimits, tol: RoutingTolerances
) -> list[FloatArray] | None:
    """Climb above a, cross above the obstacles along the leg, descend onto b."""
    c = limits.clearance_m
    top = float(index.bounds_m[1, 2]) + 2.0 * c + 1.0
    z_obs = _highest_surface_along(index, a, b, c, top)
    z0 = max(a[2], b[2], z_obs + 1.5 * c)
    heights = [z0 + k * c for k in range(tol.climb_tries)]
    if limits.observed is not None:
        # over ground a reconstruction has no surface for, the crossing is above its photos
        heights.append(max(z0, limits.observed.top_z + c))
    for z in heights:
        if z > limits.max_alt_m - tol.band_margin_m:
            break
        pts = [a, np.array([a[0], a[1], z]), np.array([b[0], b[1], z]), b]
        pts = [q for j, q in enumerate(pts) if j == 0 or np.linalg.norm(q - pts[j - 1]) > 1e-9]
        arr = np.array(pts)
        if segments_ok(index, arr[:-1], arr[1:], limits).all():
            return [q for q in pts[1:-1]]
    return None


def _highest_surface_along(
    index: SceneIndex, a: FloatArray, b: FloatArray, c: float, top: float
) -> float:
    """Highest surface z under a corridor of half-width ``c`` around the leg's ground track."""
    horiz = b[:2] - a[:2]
    length = float(np.linalg.norm(horiz))
    n = max(2, math.ceil(length / (c / 2.0)) + 1)
    t = np.linspace(0.0, 1.0, n)
    track = a[:2][None, :] + t[:, None] * horiz[None, :]
    if length > 1e-9:
        side = np.array([-horiz[1], horiz[0]]) / length
        offsets = [-c * side, -0.5 * c * side, 0 * side, 0.5 * c * side, c * side]
    else:
        offsets = [np.array(o) * c for o in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1))]
    xy = np.concatenate([track + o for o in offsets])
    origins = np.column_stack([xy, np.full(len(xy), top)])
    _, dist = index.first_hit(origins, np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    hit = np.isfinite(dist)
    return float((top - dist[hit]).max()) if hit.any() else -math.inf


class _Lattice:
    """A lattice of safe free-space points in a box, with its 26-neighbour graph.

    Lattice points at spacing g are kept when their distance to the proxy is at least
    c + g sqrt(3) / 2 + c / 8, so each lattice edge (at most g sqrt(3) long) keeps the
    clearance with the margin the sampled segment check needs; near the geofence, points
    within g / sqrt(2) of the fence are dropped so each edge stays inside it.
    """

    def __init__(
        self, index: SceneIndex, lo: FloatArray, hi: FloatArray, g: float, limits: SafetyLimits
    ) -> None:
        c = limits.clearance_m
        self.g = g
        size = np.maximum(hi - lo, 1e-6)
        self.shape = np.maximum(np.floor(size / g).astype(np.int64) + 1, 1)
        axes = [lo[k] + g * np.arange(self.shape[k]) for k in range(3)]
        self.points = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        need = c + g * math.sqrt(3.0) / 2.0 + c / 8.0
        valid = (
            index.distance_to_surface(self.points, exact_below_m=need, exact_above_m=need) >= need
        )
        if limits.fence is not None:
            inner = limits.fence.buffer(-g / math.sqrt(2.0))
            valid &= (not inner.is_empty) & shapely.contains_xy(
                inner, self.points[:, 0], self.points[:, 1]
            )
        self.ids = np.flatnonzero(valid)
        rows: list[NDArray[np.int64]] = []
        cols: list[NDArray[np.int64]] = []
        wts: list[FloatArray] = []
        ijk = np.stack(np.unravel_index(self.ids, tuple(self.shape)), axis=1)
        for off in _half_neighbourhood():
            nb = ijk + off
            inside = np.all((nb >= 0) & (nb < self.shape), axis=1)
            lin = np.ravel_multi_index(tuple(nb[inside].T), tuple(self.shape))
            both = valid[lin]
            rows.append(self.ids[inside][both])
            cols.append(lin[both])
            wts.append(np.full(int(both.sum()), g * float(np.linalg.norm(off))))
        self.rows, self.cols, self.wts = (
            np.concatenate(rows),
            np.concatenate(cols),
            np.concatenate(wts),
        )
        log.debug(
            "lattice %s at %.2f m: %d of %d points free",
            self.shape.tolist(),
            g,
            len(self.ids),
            len(self.points),
        )

    def route(
        self,
        index: SceneIndex,
        a: FloatArray,
        b: FloatArray,
        limits: SafetyLimits,
        tol: RoutingTolerances,
    ) -> list[FloatArray] | None:
        """Shortest lattice path a -> b (ends joined by safe segments), then shortened."""
        if len(self.ids) == 0:
            return None
        n_nodes = len(self.points)
        src, dst = n_nodes, n_nodes + 1
        rows, cols, wts = [self.rows], [self.cols], [self.wts]
        for end, node in ((a, src), (b, dst)):
            near = _connect(index, end, self.points, self.ids, limits, tol)
            if len(near) == 0:
                return None
            rows.append(np.full(len(near), node))
            cols.append(near)
            wts.append(np.linalg.norm(self.points[near] - end, axis=1))
        r, cc, w = np.concatenate(rows), np.concatenate(cols), np.concatenate(wts)
        graph = coo_matrix((np.maximum(w, 1e-9), (r, cc)), shape=(n_nodes + 2, n_nodes + 2)).tocsr()
        dist, pred = dijkstra(graph, directed=False, indices=src, return_predecessors=True)
        if not np.isfinite(dist[dst]):
            return None
        chain = [dst]
        while chain[-1] != src:
            chain.append(int(pred[chain[-1]]))
        chain.reverse()
        pts = np.array([a] + [self.points[k] for k in chain[1:-1]] + [b])
        return _shorten(index, pts, limits)


def _lattice_box(
    index: SceneIndex,
    points: FloatArray,
    whole_site: bool,
    limits: SafetyLimits,
    tol: RoutingTolerances,
) -> tuple[FloatArray, FloatArray]:
    """Search box around ``points`` (and the whole proxy and fenced area if ``whole_site``),
    within the altitude band."""
    c = limits.clearance_m
    margin = tol.lattice_margin_m + 2.0 * c
    if whole_site:
        points = np.concatenate([points, index.bounds_m])
    lo, hi = points.min(axis=0) - margin, points.max(axis=0) + margin
    hi[2] = max(float(index.bounds_m[1, 2]) + 3.0 * c, hi[2])
    if whole_site and limits.fence is not None:
        # the whole fenced area: a detour may have to go around its shape
        fx0, fy0, fx1, fy1 = limits.fence.bounds
        lo[:2], hi[:2] = (fx0, fy0), (fx1, fy1)
    return _in_band_and_fence(lo, hi, limits, tol)


def _in_band_and_fence(
    lo: FloatArray, hi: FloatArray, limits: SafetyLimits, tol: RoutingTolerances
) -> tuple[FloatArray, FloatArray]:
    """The box ``lo``-``hi`` cut to the altitude band (``band_margin_m`` inside it) and to
    the fence's bounds."""
    lo[2] = max(limits.min_alt_m + tol.band_margin_m, lo[2])
    hi[2] = min(limits.max_alt_m - tol.band_margin_m, hi[2])
    if limits.fence is not None:
        fx0, fy0, fx1, fy1 = limits.fence.bounds
        lo[:2] = np.maximum(lo[:2], [fx0, fy0])
        hi[:2] = np.minimum(hi[:2], [fx1, fy1])
    return lo, hi


def _fine_spacing(
    lo: FloatArray, hi: FloatArray, limits: SafetyLimits, tol: RoutingTolerances
) -> float:
    """The finest lattice spacing over the box that keeps ``lattice_max_nodes``: half a
    clearance at the least."""
    volume = float(np.prod(np.maximum(hi - lo, 1e-6)))
    return max(limits.clearance_m / 2.0, (volume / tol.lattice_max_nodes) ** (1 / 3))


LEG_BOX_MARGIN_M = 3.0
"""A leg's own lattice (:meth:`_Router._local_route`) extends this far, plus two clearances
and the leg's length, beyond its two stops: the way round a pump or a pillar, not over the
site (the site lattice's box reaches the proxy's top and 20 m beyond the stops; around one
1.5 m leg by the gas station's pumps that was 150,000 lattice points, 12 s of distance
queries). Where no way is found in it, the fine lattice of the whole site is searched."""


def _leg_box(
    a: FloatArray, b: FloatArray, limits: SafetyLimits, tol: RoutingTolerances
) -> tuple[FloatArray, FloatArray]:
    """The box of a leg's own lattice: its stops grown by :data:`LEG_BOX_MARGIN_M`, two
    clearances and its length, within the altitude band and the fence's bounds."""
    margin = LEG_BOX_MARGIN_M + 2.0 * limits.clearance_m + float(np.linalg.norm(b - a))
    return _in_band_and_fence(np.minimum(a, b) - margin, np.maximum(a, b) + margin, limits, tol)


def _cached_site_lattice(
    index: SceneIndex,
    lo: FloatArray,
    hi: FloatArray,
    limits: SafetyLimits,
    tol: RoutingTolerances,
    spacing_m: float | None = None,
) -> _Lattice:
    """The site lattice for this box, reused across calls on the same index.

    Building it is the dominant cost of routing (distance queries at every lattice point); a
    plan checks views, routes its tour and splits missions with the same index and limits, so
    a lattice whose box holds the requested box is reused (the whole-site box usually does).
    """
    fence = None if limits.fence is None else limits.fence.wkb
    key = (limits.clearance_m, limits.min_alt_m, limits.max_alt_m, fence, tol, spacing_m)
    cache: list[tuple[Any, FloatArray, FloatArray, _Lattice]] = index.__dict__.setdefault(
        "_site_lattices", []
    )
    for k, c_lo, c_hi, lattice in cache:
        if k == key and bool(np.all(c_lo <= lo + 1e-9)) and bool(np.all(c_hi >= hi - 1e-9)):
            return lattice
    volume = float(np.prod(np.maximum(hi - lo, 1e-6)))
    g = spacing_m or max(limits.clearance_m, (volume / tol.lattice_max_nodes) ** (1 / 3))
    lattice = _Lattice(index, lo.copy(), hi.copy(), g, limits)
    cache.append((key, lo.copy(), hi.copy(), lattice))
    return lattice


LOCAL_LEGS_BEFORE_FINE_SITE = 3
"""Legs the site lattice cannot route that get a fine lattice of their own (around their two
stops) before the fine lattice of the whole site is built and shared by every later one."""


class _Router:
    """Re-routes unsafe legs; the site-wide lattice is built once, on first need."""

    def __init__(
        self, index: SceneIndex, stops: FloatArray, limits: SafetyLimits, tol: RoutingTolerances
    ) -> None:
        self.index, self.stops, self.limits, self.tol = index, stops, limits, tol
        self._site: _Lattice | None = None
        self._local_legs = 0
        """Legs routed on a lattice of their own so far (see :meth:`_local_route`)."""

    def _site_lattice(self) -> _Lattice:
        if self._site is None:
            # the proxy's own box unless a stop lies outside it, so calls with other stops on
            # the same site share one lattice
            site_lo, site_hi = _lattice_box(
                self.index, self.index.bounds_m, True, self.limits, self.tol
            )
            # (the box keeps band_margin_m inside the altitude band; stops may sit on its edge)
            slack = self.tol.band_margin_m + 1e-9
            inside = bool(
                np.all(self.stops >= site_lo - slack) and np.all(self.stops <= site_hi + slack)
            )
            box = (
                (site_lo, site_hi)
                if inside
                else _lattice_box(self.index, self.stops, True, self.limits, self.tol)
            )
            self._site = _cached_site_lattice(self.index, *box, self.limits, self.tol)
        return self._site

    def _local_route(self, a: FloatArray, b: FloatArray) -> list[FloatArray] | None:
        """A finer lattice around the two stops (narrow passages the site lattice misses)."""
        lo, hi = _lattice_box(self.index, np.array([a, b]), False, self.limits, self.tol)
        g = _fine_spacing(lo, hi, self.limits, self.tol)
        site = self._site_lattice()
        if g >= site.g:
            return None
        # a lattice this fine over the whole site box, when it fits, is built once and shared
        # by every leg (views under decks and canopies need many such detours); the stops
        # join it by safe segments like any other lattice
        s_lo, s_hi = site.points.min(axis=0), site.points.max(axis=0)
        g_fine = _fine_spacing(s_lo, s_hi, self.limits, self.tol)
        if g_fine <= 0.75 * site.g:
            # the first few such legs on a lattice around their own stops, as a lone leg among
            # bridging views needs no whole-site lattice (12.3 s on the 200k-face gas station
            # for one 1.5 m leg by the pumps); the shared one once more legs need it, or when
            # the small one finds no way
            if self._local_legs < LOCAL_LEGS_BEFORE_FINE_SITE:
                self._local_legs += 1
                o_lo, o_hi = _leg_box(a, b, self.limits, self.tol)
                o_g = _fine_spacing(o_lo, o_hi, self.limits, self.tol)
                own = _Lattice(self.index, o_lo, o_hi, o_g, self.limits)
                via = own.route(self.index, a, b, self.limits, self.tol)
                if via is not None:
                    return via
            fine = _cached_site_lattice(self.index, s_lo, s_hi, self.limits, self.tol, g_fine)
            return fine.route(self.index, a, b, self.limits, self.tol)
        return _Lattice(self.index, lo, hi, g, self.limits).route(
            self.index, a, b, self.limits, self.tol
        )

    def reachable(self, points: FloatArray) -> BoolArray:
        """Whether each (safe) point has a safe straight segment to open air.

        Open air is the largest connected part of the site lattice; a point counts as
        reachable when a segment to one of its nearest lattice points there keeps every rule.
        A view enclosed by the proxy (inside a truss, a courtyard closed above) is not.
        """
        lat = self._site_lattice()
        if len(lat.ids) == 0:
            log.warning("no open-air lattice in the altitude band; reachability not checked")
            return np.ones(len(points), dtype=bool)
        n = len(lat.points)
        graph = coo_matrix((np.ones(len(lat.rows)), (lat.rows, lat.cols)), shape=(n, n))
        _, labels = connected_components(graph, directed=False)
        main = lat.ids[labels[lat.ids] == np.bincount(labels[lat.ids]).argmax()]
        tree = cKDTree(lat.points[main])
        ok = np.zeros(len(points), dtype=bool)
        todo = np.arange(len(points))
        for k in self.tol.reach_neighbours:
            if len(todo) == 0:
                break
            k = min(k, len(main))
            _, nearest = tree.query(points[todo], k=k)
            nearest = np.asarray(nearest).reshape(len(todo), k)
            a = np.repeat(points[todo], k, axis=0)
            seg_ok = segments_ok(self.index, a, lat.points[main[nearest.ravel()]], self.limits)
            hit = seg_ok.reshape(len(todo), k).any(axis=1)
            ok[todo[hit]] = True
            todo = todo[~hit]
        return ok

    def reroute(self, a: FloatArray, b: FloatArray) -> list[FloatArray] | None:
        """Intermediate points of a safe route a -> b (the shortest found), or None."""
        index, limits, tol = self.index, self.limits, self.tol
        direct = float(np.linalg.norm(b - a))
        best: list[FloatArray] | None = None
        best_len = math.inf
        attempts = [
            lambda: _climb_route(index, a, b, limits, tol),
            lambda: self._site_lattice().route(index, a, b, limits, tol),
            lambda: self._local_route(a, b),
        ]
        for attempt in attempts:
            via = attempt()
            if via is None:
                continue
            route = np.array([a, *via, b])
            if not segments_ok(index, route[:-1], route[1:], limits).all():
                continue
            length = float(np.linalg.norm(np.diff(route, axis=0), axis=1).sum())
            if length < best_len:
                best, best_len = via, length
            if best_len <= tol.detour_accept_ratio * direct + 2.0 * limits.clearance_m:
                break
        return best


def _half_neighbourhood() -> list[NDArray[np.int64]]:
    """The 13 lattice offsets of a 26-neighbourhood, one of each +- pair."""
    out = []
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                off = (dx, dy, dz)
                if off > (0, 0, 0):
                    out.append(np.array(off, dtype=np.int64))
    return out


def _connect(
    index: SceneIndex,
    end: FloatArray,
    grid: FloatArray,
    ids: NDArray[np.int64],
    limits: SafetyLimits,
    tol: RoutingTolerances,
) -> NDArray[np.int64]:
    """Lattice points (of ``ids``) that a safe straight segment joins to ``end``.

    The nearest ``tol.connect_first`` points are tried first; the rest of the
    ``tol.connect_neighbours`` nearest only when none of those connects (each long segment
    near the surface costs many exact distance queries).
    """
    d = np.linalg.norm(grid[ids] - end, axis=1)
    near = ids[np.argsort(d)[: tol.connect_neighbours]]
    for part in (near[: tol.connect_first], near[tol.connect_first :]):
        if len(part) == 0:
            continue
        ok = segments_ok(index, np.repeat(end[None, :], len(part), axis=0), grid[part], limits)
        if ok.any():
            return part[ok]
    return near[:0]


def _shorten(index: SceneIndex, pts: FloatArray, limits: SafetyLimits) -> list[FloatArray]:
    """Drop every intermediate point a safe straight segment can skip (greedy, farthest first).

    Returns the intermediate points kept (without the two ends).
    """
    keep = [0]
    i = 0
    last = len(pts) - 1
    while i < last:
        js = np.arange(i + 1, last + 1)
        ok = segments_ok(index, np.repeat(pts[i][None, :], len(js), axis=0), pts[js], limits)
        i = int(js[ok].max()) if ok.any() else i + 1
        keep.append(i)
    return [pts[k] for k in keep[1:-1]]


def _describe(w: Waypoint) -> str:
    return f"view {w.view_id}" if w.view_id is not None else "transit"


def _fmt(p: FloatArray) -> str:
    return f"({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f})"


def _t3(p: FloatArray) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))
