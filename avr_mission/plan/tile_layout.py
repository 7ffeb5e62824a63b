"""Where the tiles of a large site lie, what each tile's proxy holds, and where it takes off.

See :mod:`avr_mission.plan.tiles` for the whole tiled plan. A tile's *core* (the cores
partition the site's ground plan), its *planned* box (the core grown by the overlap) and its
*fence* (the planned box grown by d + eps_d, the tile's geofence) are rectangles in the ground
plan, east and north metres.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import shapely
import trimesh

from avr_mission.config import Config
from avr_mission.errors import PlanError
from avr_mission.geo import LocalFrame, Origin, geofence_enu


@dataclass(frozen=True)
class Tile:
    """One tile's rectangles in the ground plan (east, north metres)."""

    id: int
    ij: tuple[int, int]
    core: tuple[float, float, float, float]
    """x0, y0, x1, y1 of the core (the tiles' cores partition the site)."""
    planned: tuple[float, float, float, float]
    """The core grown by the overlap."""
    fence: tuple[float, float, float, float]
    """The planned box grown by d + eps_d: the tile's geofence."""

    @property
    def name(self) -> str:
        """Folder name under OUT/tiles/."""
        return f"{self.id:03d}"


def layout(bounds_xy: np.ndarray, tile_m: float, overlap_m: float, fence_m: float) -> list[Tile]:
    """Tiles over the (2, 2) ground-plan bounds [[x0, y0], [x1, y1]], in serpentine order.

    The site is cut into ceil(width / tile_m) x ceil(depth / tile_m) equal cores; the order
    runs along rows, alternating direction, so consecutive tiles are neighbours.
    """
    lo, hi = np.asarray(bounds_xy[0], float), np.asarray(bounds_xy[1], float)
    n = np.maximum(np.ceil((hi - lo) / tile_m - 1e-9).astype(int), 1)
    step = (hi - lo) / n
    tiles: list[Tile] = []
    for j in range(int(n[1])):
        cols = range(int(n[0])) if j % 2 == 0 else range(int(n[0]) - 1, -1, -1)
        for i in cols:
            x0, y0 = lo[0] + i * step[0], lo[1] + j * step[1]
            x1 = hi[0] if i == n[0] - 1 else x0 + step[0]
            y1 = hi[1] if j == n[1] - 1 else y0 + step[1]
            core = (float(x0), float(y0), float(x1), float(y1))
            tiles.append(
                Tile(
                    id=len(tiles),
                    ij=(i, j),
                    core=core,
                    planned=grow(core, overlap_m),
                    fence=grow(core, overlap_m + fence_m),
                )
            )
    return tiles


def grow(box: tuple[float, float, float, float], m: float) -> tuple[float, float, float, float]:
    """The (x0, y0, x1, y1) box grown by ``m`` metres on every side."""
    return (box[0] - m, box[1] - m, box[2] + m, box[3] + m)


def clip_mesh(
    mesh: trimesh.Trimesh, box: tuple[float, float, float, float]
) -> trimesh.Trimesh | None:
    """The part of ``mesh`` inside the vertical prism over ``box`` (faces cut at its sides)."""
    tri = np.asarray(mesh.triangles)
    lo, hi = tri[:, :, :2].min(axis=1), tri[:, :, :2].max(axis=1)
    x0, y0, x1, y1 = box
    touch = (hi[:, 0] >= x0) & (lo[:, 0] <= x1) & (hi[:, 1] >= y0) & (lo[:, 1] <= y1)
    if not touch.any():
        return None
    part = mesh.submesh([np.flatnonzero(touch)], append=True, repair=False)
    assert isinstance(part, trimesh.Trimesh)  # append=True gives one mesh
    inside = (lo[touch, 0] >= x0) & (hi[touch, 0] <= x1) & (lo[touch, 1] >= y0)
    inside &= hi[touch, 1] <= y1
    if not inside.all():
        for origin, normal in (
            ((x0, 0, 0), (1, 0, 0)),
            ((x1, 0, 0), (-1, 0, 0)),
            ((0, y0, 0), (0, 1, 0)),
            ((0, y1, 0), (0, -1, 0)),
        ):
            part = trimesh.intersections.slice_mesh_plane(part, normal, origin, cap=False)
            if part is None or len(part.faces) == 0:
                return None
    keep = np.asarray(part.area_faces) > 1e-10
    if not keep.any():
        return None
    part.update_faces(keep)
    part.remove_unreferenced_vertices()
    return part


def tile_config(cfg: Config, tile: Tile, home_enu_m: tuple[float, float, float] | None) -> Config:
    """The tile's config: geofence = the tile's fence (inside the site's), its home, the
    proxy already in metres, no further tiling, one job."""
    frame = LocalFrame(Origin.from_site(cfg.site))
    x0, y0, x1, y1 = tile.fence
    fence = shapely.box(x0, y0, x1, y1)
    site_fence = geofence_enu(cfg.site, frame)
    if site_fence is not None:
        inter = fence.intersection(shapely.Polygon(site_fence))
        if isinstance(inter, shapely.MultiPolygon):
            inter = max(inter.geoms, key=lambda g: g.area)
        if not isinstance(inter, shapely.Polygon) or inter.is_empty:
            raise PlanError(f"tile {tile.name}: outside the site geofence")
        fence = inter
    coords = tuple((float(x), float(y)) for x, y in list(fence.exterior.coords)[:-1])
    site = dataclasses.replace(
        cfg.site,
        geofence_enu_m=coords,
        geofence_latlon_deg=(),
        home_enu_m=home_enu_m or cfg.site.home_enu_m,
    )
    return dataclasses.replace(
        cfg,
        site=site,
        mesh=dataclasses.replace(cfg.mesh, unit="m", scale=None),
        tiles=dataclasses.replace(cfg.tiles, size_m=None, auto_above_m=1e12, jobs=1),
    )


def find_home(
    proxy: trimesh.Trimesh, cfg: Config, core: tuple[float, float, float, float]
) -> tuple[float, float, float]:
    """A clear take-off spot on the ground of the tile's core, nearest its centre.

    Candidates on a grid over the proxy (the tile's proxy reaches past its core, into its
    neighbours' streets) are dropped onto it from above; the ground is the 5th percentile of
    all landing heights, so a core that is all roofs has no candidate. Those in the core that
    land within 1 m of the ground are tried nearest-first with the planner's own take-off
    column check. Raises :class:`PlanError` when none is clear.
    """
    from avr_mission.plan.safety import check_takeoff_column, safety_limits
    from avr_mission.raycast import SceneIndex

    index = SceneIndex(proxy)
    x0, y0, x1, y1 = core
    step = max(cfg.planning.clearance_m, min(x1 - x0, y1 - y0) / 24.0)
    (bx0, by0, _), (bx1, by1, _) = index.bounds_m
    gx, gy = np.meshgrid(np.arange(bx0 + step / 2, bx1, step), np.arange(by0 + step / 2, by1, step))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    top = float(index.bounds_m[1, 2]) + 10.0
    face, dist = index.first_hit(
        np.column_stack([xy, np.full(len(xy), top)]), np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    )
    hit = face >= 0
    in_core = (xy[:, 0] >= x0) & (xy[:, 0] < x1) & (xy[:, 1] >= y0) & (xy[:, 1] < y1)
    if not (hit & in_core).any():
        raise PlanError(f"tile core {_round(core)}: no ground under the tile to take off from")
    z = top - dist
    ground = float(np.percentile(z[hit], 5))
    ok = hit & in_core & (z <= ground + 1.0)
    centre = np.array([(x0 + x1) / 2, (y0 + y1) / 2])
    order = np.flatnonzero(ok)[np.argsort(np.linalg.norm(xy[ok] - centre, axis=1))]
    for k in order[:200]:
        home = np.array([xy[k, 0], xy[k, 1], z[k]])
        c = dataclasses.replace(cfg, site=dataclasses.replace(cfg.site, home_enu_m=_t3(home)))
        limits = safety_limits(c, LocalFrame(Origin.from_site(c.site)))
        air = home + np.array([0.0, 0.0, c.mission.takeoff_altitude_m])
        if limits.fence is not None and not limits.fence.contains(shapely.Point(home[:2])):
            continue
        try:
            check_takeoff_column(index, home, air, limits, c)
        except PlanError:
            continue
        clear = index.distance_to_surface(air[None, :])[0] >= 1.5 * limits.clearance_m
        if clear:
            return _t3(home)
    raise PlanError(f"tile core {_round(core)}: no clear take-off spot on the ground")


@dataclass(frozen=True)
class Takeoff:
    """Where one tile's missions take off, decided when the site is cut."""

    spot_enu_m: tuple[float, float, float]
    """The take-off spot (home of the tile's missions), ENU metres."""
    source: str
    """"own" (a clear spot in the tile's core), "neighbour" (the nearest clear spot of a
    neighbouring tile) or "site" (site.home_enu_m)."""
    from_tile: int | None
    """The tile whose core holds the spot; None for the site home."""
    transit_s: float
    """2 x the distance from the spot to the core's farthest corner at the cruise speed, s."""

    def to_json(self) -> dict[str, Any]:
        return {
            "spot_enu_m": list(self.spot_enu_m),
            "source": self.source,
            "from_tile": self.from_tile,
            "transit_s": round(self.transit_s, 1),
        }


def transit_s(
    core: tuple[float, float, float, float], spot: tuple[float, ...], cfg: Config
) -> float:
    """The way from ``spot`` to the core's farthest corner and back at the cruise speed, s."""
    corners = np.array(
        [[core[0], core[1]], [core[2], core[1]], [core[0], core[3]], [core[2], core[3]]]
    )
    far = float(np.linalg.norm(corners - np.asarray(spot[:2]), axis=1).max())
    return 2.0 * far / cfg.planning.cruise_speed_m_s


def assign_takeoffs(
    tiles: list[Tile], own_spots: dict[int, tuple[float, float, float] | None], cfg: Config
) -> dict[int, Takeoff]:
    """Every tile's take-off, before any tile is planned.

    With tiles.home = "site", the site home for all. Else a tile's own clear spot
    (``own_spots``, None where its core has none); failing that the nearest (to the core's
    centre) own spot of the 8 neighbouring tiles whose :func:`transit_s` fits
    tiles.max_transit_share of a flight's usable time; failing that the site home if it fits;
    else :class:`PlanError` at once, naming the tile and the distances."""
    site = _t3(cfg.site.home_enu_m)
    usable = cfg.mission.flight_time_budget_s * (1.0 - cfg.mission.battery_reserve_fraction)
    allowed = cfg.tiles.max_transit_share * usable
    by_ij = {t.ij: t for t in tiles}
    out: dict[int, Takeoff] = {}
    for t in tiles:
        if t.id not in own_spots:
            continue
        if cfg.tiles.home == "site":
            out[t.id] = Takeoff(site, "site", None, transit_s(t.core, site, cfg))
            continue
        spot = own_spots[t.id]
        if spot is not None:
            out[t.id] = Takeoff(spot, "own", t.id, transit_s(t.core, spot, cfg))
            continue
        centre = np.array([(t.core[0] + t.core[2]) / 2, (t.core[1] + t.core[3]) / 2])
        options: list[tuple[float, Takeoff]] = []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                n = by_ij.get((t.ij[0] + di, t.ij[1] + dj))
                nspot = own_spots.get(n.id) if n is not None and n.id != t.id else None
                if n is not None and nspot is not None:
                    dist = float(np.linalg.norm(np.asarray(nspot[:2]) - centre))
                    options.append(
                        (dist, Takeoff(nspot, "neighbour", n.id, transit_s(t.core, nspot, cfg)))
                    )
        options.sort(key=lambda o: o[0])
        fit = [o for o in options if o[1].transit_s <= allowed]
        if fit:
            out[t.id] = fit[0][1]
            continue
        home = Takeoff(site, "site", None, transit_s(t.core, site, cfg))
        if home.transit_s <= allowed:
            out[t.id] = home
            continue
        near = (
            f"the nearest neighbour's spot needs {options[0][1].transit_s:.0f} s"
            if options
            else "no neighbour has one"
        )
        raise PlanError(
            f"tile {t.name} core {_round(t.core)}: no clear take-off spot on the ground, {near} "
            f"and the site home {home.transit_s:.0f} s there and back, above "
            f"{allowed:.0f} s (tiles.max_transit_share {cfg.tiles.max_transit_share} of the "
            f"usable flight time); set site.home_enu_m nearer, raise mission.flight_time_budget_s "
            "or use a larger tile (--tile-m)"
        )
    return out


def _round(box: tuple[float, ...]) -> tuple[int, ...]:
    return tuple(round(v) for v in box)


def _t3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
