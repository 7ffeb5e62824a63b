"""Safety of views and of the flown path: clearance, altitude band, geofence.

Every view and every straight segment between consecutive waypoints must keep
``clearance_m`` from the proxy, stay inside the altitude band and the geofence
(:func:`safety_limits` reads them from the config), and the take-off column at home must be
clear (:func:`check_takeoff_column`). Re-routing the transits that break these rules, and
dropping the views that break them or that no path reaches
(:func:`avr_mission.plan.routing.check_views`), is :mod:`avr_mission.plan.routing`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from avr_mission.config import Config
from avr_mission.errors import ConfigError, PlanError
from avr_mission.geo import LocalFrame, geofence_enu
from avr_mission.model import Waypoint
from avr_mission.observed import ObservedSpace
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class RoutingTolerances:
    """Search limits of the re-router."""

    inside_rays: int = 14
    """Rays cast from a point to decide whether it is inside the proxy."""
    inside_back_hits: int = 8
    """A point is inside when at least this many of those rays hit a face from behind."""
    climb_tries: int = 4
    """Crossing altitudes tried above the obstacles (each one clearance higher)."""
    lattice_max_nodes: int = 150_000
    """Largest free-space lattice searched for a detour."""
    lattice_margin_m: float = 20.0
    """The local search box extends this far beyond the two stops (plus the clearance)."""
    band_margin_m: float = 0.1
    """Transit points the re-router adds stay this far inside the altitude band (metres), so
    rounding in later conversions (ENU -> WGS84 -> mission items) cannot push them out."""
    detour_accept_ratio: float = 1.5
    """A detour no longer than this times the straight leg (plus two clearances) is taken
    without searching for a shorter one."""
    connect_neighbours: int = 200
    """Lattice points tried when connecting a stop to the lattice."""
    connect_first: int = 24
    """... of which the nearest this many are tried first (the rest only if none connects)."""
    reach_neighbours: tuple[int, ...] = (1, 8, 64)
    """Open-air lattice points tried per view in the reachability check (in rounds)."""


TOLERANCES = RoutingTolerances()


@dataclass(frozen=True)
class SafetyLimits:
    """Where the vehicle may be, in the local ENU frame.

    Attributes
    ----------
    clearance_m
        Minimum distance from any view or flight segment to the proxy, metres.
    min_alt_m, max_alt_m
        Allowed ENU z band in metres (home z + planning.min/max_altitude_m).
    geofence_en
        (n, 2) float inclusion polygon (east, north) in metres, or None for no fence.
    """

    clearance_m: float
    min_alt_m: float
    max_alt_m: float
    geofence_en: FloatArray | None = field(default=None, compare=False)
    observed: ObservedSpace | None = field(default=None, compare=False)
    """On a reconstruction's proxy, the grid of what it reconstructed
    (:mod:`avr_mission.observed`): a point under its photos over ground with no reconstructed
    surface is unsafe."""
    _fence: Any = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (self.clearance_m > 0 and math.isfinite(self.clearance_m)):
            raise ConfigError(f"planning.clearance_m = {self.clearance_m} must be > 0")
        if not self.min_alt_m < self.max_alt_m:
            raise ConfigError(
                f"planning.min_altitude_m (z {self.min_alt_m} m) must be below "
                f"planning.max_altitude_m (z {self.max_alt_m} m)"
            )
        if self.geofence_en is not None:
            fence = np.asarray(self.geofence_en, dtype=np.float64).reshape(-1, 2)
            poly = shapely.Polygon(fence) if len(fence) >= 3 else None
            if poly is None or not poly.is_valid or poly.area <= 0:
                raise ConfigError(
                    "site geofence: the polygon must have at least 3 corners and "
                    "must not cross itself; fix site.geofence_enu_m or "
                    "site.geofence_latlon_deg"
                )
            object.__setattr__(self, "geofence_en", fence)
            object.__setattr__(self, "_fence", poly)

    @property
    def fence(self) -> shapely.Polygon | None:
        """The geofence as a shapely polygon (east, north), or None."""
        return self._fence


# --------------------------------------------------------------------------- points


def point_violations(
    index: SceneIndex, points: ArrayLike, limits: SafetyLimits, tol: RoutingTolerances = TOLERANCES
) -> list[list[str]]:
    """Every safety rule each point breaks, as readable reasons (empty list = safe).

    Parameters
    ----------
    points
        (n, 3) float, ENU metres.
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    reasons: list[list[str]] = [[] for _ in range(len(p))]
    c = limits.clearance_m
    for i in np.flatnonzero(p[:, 2] < limits.min_alt_m):
        reasons[i].append(f"below min altitude z {limits.min_alt_m:.1f} m (z {p[i, 2]:.1f} m)")
    for i in np.flatnonzero(p[:, 2] > limits.max_alt_m):
        reasons[i].append(f"above max altitude z {limits.max_alt_m:.1f} m (z {p[i, 2]:.1f} m)")
    if limits.fence is not None:
        inside = shapely.contains_xy(limits.fence, p[:, 0], p[:, 1])
        for i in np.flatnonzero(~inside):
            reasons[i].append("outside geofence")
    if limits.observed is not None:
        for i in np.flatnonzero(limits.observed.unseen(p)):
            reasons[i].append(UNSEEN)
    dist = index.distance_to_surface(p, exact_below_m=c)
    for i in np.flatnonzero(dist < c):
        reasons[i].append(f"clearance {dist[i]:.2f} m < {c:.2f} m")
    rest = np.flatnonzero(dist >= c)
    if len(rest):
        back = back_hits(index, p[rest], tol.inside_rays)
        for i, n in zip(rest, back, strict=True):
            if n >= tol.inside_back_hits:
                reasons[i].append(
                    f"inside the proxy ({n} of {tol.inside_rays} rays hit the surface from behind)"
                )
    return reasons


def back_hits(index: SceneIndex, points: FloatArray, n_rays: int = 14) -> NDArray[np.int64]:
    """How many of ``n_rays`` rays from each point hit a face from behind.

    Directions are the 6 axis directions and the 8 cube diagonals (the first ``n_rays``).
    A point enclosed by the (consistently wound) proxy hits back faces in every direction.
    """
    dirs = np.concatenate(
        [
            np.eye(3),
            -np.eye(3),
            np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
            / math.sqrt(3.0),
        ]
    )[:n_rays]
    o = np.repeat(points, len(dirs), axis=0)
    u = np.tile(dirs, (len(points), 1))
    face, _ = index.first_hit(o, u)
    hit = face >= 0
    back = np.zeros(len(o), dtype=bool)
    back[hit] = np.einsum("ij,ij->i", index.face_normals[face[hit]], u[hit]) > 0
    return back.reshape(len(points), len(dirs)).sum(axis=1)


def safety_limits(
    cfg: Config, frame: LocalFrame, observed: ObservedSpace | None = None
) -> SafetyLimits:
    """Clearance, altitude band and geofence from the config, in the local frame; with
    ``observed``, the grid of what a reconstruction reconstructed."""
    home_z = cfg.site.home_enu_m[2]
    if observed is not None:
        home = cfg.site.home_enu_m
        observed = observed.with_ground_at(home[0], home[1], cfg.planning.clearance_m)
    return SafetyLimits(
        clearance_m=cfg.planning.clearance_m,
        min_alt_m=home_z + cfg.planning.min_altitude_m,
        max_alt_m=home_z + cfg.planning.max_altitude_m,
        geofence_en=geofence_enu(cfg.site, frame),
        observed=observed,
    )


UNSEEN = "under the photos, over ground the reconstruction has no surface for"


def segments_seen(observed: ObservedSpace, a: FloatArray, b: FloatArray) -> BoolArray:
    """Whether each segment a -> b ((n, 3) ENU metres) keeps out of the grid's unsafe space
    (:meth:`ObservedSpace.unseen`), sampled every half voxel."""
    step = observed.voxel_m / 2.0
    n = np.maximum(np.ceil(np.linalg.norm(b - a, axis=1) / step).astype(np.int64), 1) + 1
    ok = np.ones(len(a), dtype=bool)
    for start in range(0, len(a), 4096):  # a few million samples at most at a time
        counts = n[start : start + 4096]
        seg = np.repeat(np.arange(start, start + len(counts)), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        f = ((np.arange(len(seg)) - first) / np.repeat(counts - 1, counts))[:, None]
        pts = a[seg] + f * (b[seg] - a[seg])
        ok[np.unique(seg[observed.unseen(pts)])] = False
    return ok
    # about a million samples at a time
    ends = np.cumsum(n)
    cuts = np.unique(
        np.searchsorted(ends, np.arange(1 << 20, int(ends[-1]), 1 << 20) if len(n) else [])
    )
    for start, stop in zip(np.r_[0, cuts], np.r_[cuts, len(a)], strict=True):
        if stop <= start:
            continue
        counts = n[start:stop]
        seg = np.repeat(np.arange(start, stop), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        f = ((np.arange(len(seg)) - first) / np.repeat(counts - 1, counts))[:, None]
        pts = a[seg] + f * (b[seg] - a[seg])
        ok[np.unique(seg[observed.unseen(pts)])] = False
    return ok


def check_takeoff_column(
    index: SceneIndex,
    home: NDArray[np.float64],
    home_air: NDArray[np.float64],
    limits: SafetyLimits,
    cfg: Config,
) -> None:
    """Raise :class:`PlanError` when the vertical take-off (and RTL landing) column at home
    comes closer than the clearance to the proxy: home under a roof, a canopy or a tree.

    The column is checked from a quarter clearance above the height where both the altitude
    band and the clearance from the ground under home apply (below that the vehicle is still
    leaving the ground) up to the take-off altitude.
    """
    lo = home.copy()
    lo[2] = max(limits.min_alt_m, home[2] + limits.clearance_m) + 0.25 * limits.clearance_m
    if lo[2] >= home_air[2]:
        return
    ok = segments_ok(index, lo[None, :], home_air[None, :], limits)
    if not bool(ok[0]):
        face, dist = index.first_hit(lo[None, :], np.array([[0.0, 0.0, 1.0]]))
        over = (
            f"; the proxy is {lo[2] - home[2] + dist[0]:.1f} m above home"
            if face[0] >= 0 and lo[2] + dist[0] <= home_air[2] + limits.clearance_m
            else ""
        )
        raise PlanError(
            f"{cfg.source}: site.home_enu_m = {list(cfg.site.home_enu_m)}: the vertical take-off "
            f"to mission.takeoff_altitude_m = {cfg.mission.takeoff_altitude_m} m comes closer "
            f"than planning.clearance_m = {cfg.planning.clearance_m} m to the proxy{over}; move "
            "home to open ground"
        )


# --------------------------------------------------------------------------- segments


def segments_ok(index: SceneIndex, a: ArrayLike, b: ArrayLike, limits: SafetyLimits) -> BoolArray:
    """Whether each straight segment a -> b keeps every rule (clearance, band, geofence).

    The altitude band is checked at the ends (z is linear along a segment).

    Parameters
    ----------
    a, b
        (n, 3) float, ENU metres.
    """
    a = np.asarray(a, dtype=np.float64).reshape(-1, 3)
    b = np.asarray(b, dtype=np.float64).reshape(-1, 3)
    ok = (np.minimum(a[:, 2], b[:, 2]) >= limits.min_alt_m) & (
        np.maximum(a[:, 2], b[:, 2]) <= limits.max_alt_m
    )
    if limits.fence is not None and len(a):
        ok &= _segments_in_fence(limits.fence, a, b)
    if limits.observed is not None and ok.any():
        idx = np.flatnonzero(ok)
        ok[idx] = segments_seen(limits.observed, a[idx], b[idx])
    idx = np.flatnonzero(ok)
    if len(idx):
        ok[idx] = index.segments_clearance_ok(a[idx], b[idx], limits.clearance_m)
    return ok


def _segments_in_fence(fence: shapely.Polygon, a: FloatArray, b: FloatArray) -> BoolArray:
    same = np.all(np.abs(a[:, :2] - b[:, :2]) < 1e-9, axis=1)
    ok = shapely.contains_xy(fence, a[:, 0], a[:, 1]) & shapely.contains_xy(fence, b[:, 0], b[:, 1])
    moving = np.flatnonzero(ok & ~same)
    if len(moving):
        lines = shapely.linestrings(np.stack([a[moving, :2], b[moving, :2]], axis=1))
        ok[moving] = shapely.contains(fence, lines)
    return ok


def check_path(
    index: SceneIndex, waypoints: list[Waypoint], limits: SafetyLimits
) -> list[tuple[int, str]]:
    """Every rule the flown path breaks, as (waypoint index, rule); empty when safe.

    Checks every waypoint (clearance, inside the proxy, altitude band, geofence) and every
    straight segment between consecutive waypoints (reported at its first waypoint).
    """
    if not waypoints:
        return []
    p = np.array([w.position_enu_m for w in waypoints], dtype=np.float64)
    out: list[tuple[int, str]] = []
    for i, reasons in enumerate(point_violations(index, p, limits)):
        out += [(i, f"waypoint {i}: {r}") for r in reasons]
    if len(p) >= 2:
        a, b = p[:-1], p[1:]
        band = (np.minimum(a[:, 2], b[:, 2]) >= limits.min_alt_m) & (
            np.maximum(a[:, 2], b[:, 2]) <= limits.max_alt_m
        )
        fence = (
            _segments_in_fence(limits.fence, a, b)
            if limits.fence is not None
            else np.ones(len(a), dtype=bool)
        )
        clear = index.segments_clearance_ok(a, b, limits.clearance_m)
        seen = (
            segments_seen(limits.observed, a, b)
            if limits.observed is not None
            else np.ones(len(a), dtype=bool)
        )
        for i in range(len(a)):
            if not seen[i]:
                out.append((i, f"segment {i}->{i + 1}: passes {UNSEEN}"))
            if not band[i]:
                out.append((i, f"segment {i}->{i + 1}: leaves the altitude band"))
            if not fence[i]:
                out.append((i, f"segment {i}->{i + 1}: leaves the geofence"))
            if not clear[i]:
                out.append(
                    (
                        i,
                        f"segment {i}->{i + 1}: comes closer than "
                        f"{limits.clearance_m:.2f} m to the proxy",
                    )
                )
    out.sort(key=lambda x: x[0])
    return out
