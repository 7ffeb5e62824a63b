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

    Candidates on a grid over the core are dropped onto the proxy from above; those that land
    on the lowest ground (within 1 m of the 5th percentile of landing heights, so not on a
    roof) are tried nearest-first with the planner's own take-off column check.
    """
    from avr_mission.plan.pipeline import check_takeoff_column, safety_limits
    from avr_mission.raycast import SceneIndex

    index = SceneIndex(proxy)
    x0, y0, x1, y1 = core
    step = max(cfg.planning.clearance_m, min(x1 - x0, y1 - y0) / 24.0)
    gx, gy = np.meshgrid(np.arange(x0 + step / 2, x1, step), np.arange(y0 + step / 2, y1, step))
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    top = float(index.bounds_m[1, 2]) + 10.0
    face, dist = index.first_hit(
        np.column_stack([xy, np.full(len(xy), top)]), np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    )
    hit = face >= 0
    if not hit.any():
        raise PlanError(f"tile core {core}: no ground under the tile to take off from")
    z = top - dist
    ground = float(np.percentile(z[hit], 5))
    ok = hit & (z <= ground + 1.0)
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
    raise PlanError(
        f"tile core {tuple(round(v) for v in core)}: no clear take-off spot on the ground; "
        'use tiles.home = "site" or a larger tile (--tile-m)'
    )


def _t3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
