"""QGroundControl's Structure Scan, as QGC defines it (``StructureScanComplexItem``).

QGC takes the structure's footprint polygon, offsets it outward by the scan distance (the
flight polygon), and flies it in layers from the scan bottom up to the structure height:

- layer height = the photo's vertical footprint at the scan distance x (1 - front overlap);
  layers = max(ceil((structure height - scan bottom) / layer height), 1), the first at the
  scan bottom plus half a layer height, then one layer height apart;
- trigger distance = the horizontal footprint x (1 - side overlap); int(perimeter / trigger
  distance) photos per layer;
- the camera faces the structure: yaw 90 degrees off the direction of travel, gimbal pitch 0.

Here the structure is every face of the proxy higher than ``planning.min_altitude_m`` above
the ground (the area-weighted 2nd percentile of face heights); its footprint is the convex
hull of those faces (the polygon an operator would draw around it), offset by the viewing
distance d (mitred corners, as QGC offsets). The scan bottom is the lowest allowed flight
height; photos are taken at waypoints every trigger distance along each layer (QGC triggers
by distance). With a target count the overlaps are searched like the grid baselines'.
"""

from __future__ import annotations

import logging
import math
from typing import Any

import numpy as np
import shapely

from avr_mission.config import Config
from avr_mission.errors import PlanError
from avr_mission.model import View, Waypoint
from avr_mission.plan.baselines.overlaps import count_safe, match_overlaps
from avr_mission.plan.method_base import Candidate, Site, StageTimer
from avr_mission.plan.params import resolved_params

log = logging.getLogger(__name__)

GROUND_PERCENTILE = 2.0
"""Area-weighted percentile of face heights taken as the ground, percent."""
GIMBAL_PITCH_DEG = 0.0
"""QGC's default gimbal pitch for a structure scan (camera level)."""


def structure_polygon(site: Site, cfg: Config) -> tuple[shapely.Polygon, float, float]:
    """The structure's footprint (convex hull), the ground height and the structure top, m."""
    idx = site.index
    z = idx.face_centers[:, 2]
    order = np.argsort(z, kind="stable")
    cum = np.cumsum(idx.face_areas[order])
    k = int(np.searchsorted(cum, cum[-1] * GROUND_PERCENTILE / 100.0))
    ground = float(z[order][min(k, len(z) - 1)])
    tall = z > ground + cfg.planning.min_altitude_m
    if not tall.any():
        raise PlanError(
            "--method structure-scan: no part of the proxy stands higher than "
            f"planning.min_altitude_m = {cfg.planning.min_altitude_m} m above the ground; "
            "there is no structure to orbit"
        )
    verts = np.asarray(site.proxy.vertices)[np.unique(site.proxy.faces[tall])]
    hull = shapely.MultiPoint(verts[:, :2]).convex_hull
    if hull.geom_type != "Polygon":
        hull = hull.buffer(0.5)
    return shapely.Polygon(hull), ground, float(verts[:, 2].max())


def layout(
    ring: shapely.LinearRing,
    bottom_z: float,
    top_z: float,
    d: float,
    cfg: Config,
    front: float,
    side: float,
) -> tuple[list[float], float, int]:
    """(layer altitudes, trigger distance, photos per layer) for the overlaps."""
    vfov = math.radians(cfg.camera.vfov_deg)
    hfov = math.radians(cfg.camera.hfov_deg)
    layer_h = 2.0 * d * math.tan(vfov / 2.0) * (1.0 - front)
    trigger = 2.0 * d * math.tan(hfov / 2.0) * (1.0 - side)
    n_layers = max(math.ceil(max(top_z - bottom_z, 0.0) / layer_h), 1)
    alts = [bottom_z + layer_h * (0.5 + k) for k in range(n_layers)]
    return alts, trigger, max(int(ring.length / trigger), 1)


def structure_scan(site: Site, cfg: Config, target: int | None, timer: StageTimer) -> Candidate:
    """Orbits in layers around the structure, camera facing inward (module docstring)."""
    d = resolved_params(cfg)["d_m"]
    poly, ground, top = structure_polygon(site, cfg)
    flight = shapely.geometry.polygon.orient(poly.buffer(d, join_style="mitre"), 1.0)
    ring = shapely.LinearRing(flight.exterior.coords)
    bottom = max(site.limits.min_alt_m, ground + cfg.planning.clearance_m)

    def positions(front: float, side: float) -> tuple[np.ndarray, np.ndarray, list[float]]:
        alts, trigger, n = layout(ring, bottom, top, d, cfg, front, side)
        s = np.arange(n) * trigger
        xy = np.array([ring.interpolate(float(v)).coords[0] for v in s])
        ahead = np.array([ring.interpolate(float(v) + 0.1).coords[0] for v in s]) - xy
        ahead /= np.maximum(np.linalg.norm(ahead, axis=1, keepdims=True), 1e-12)
        inward = np.column_stack([-ahead[:, 1], ahead[:, 0]])  # left of travel, CCW ring
        pts = np.vstack([np.column_stack([xy, np.full(n, z)]) for z in alts])
        return pts, np.tile(inward, (len(alts), 1)), alts

    def count(front: float, side: float) -> int:
        pts, _, _ = positions(front, side)
        return count_safe(site, pts)

    front, side = cfg.survey.front_overlap, cfg.survey.side_overlap
    why_not = ""
    with timer.stage("structure-scan overlaps"):
        if target is not None:
            front, side, n, ok = match_overlaps(count, target, front, side)
            if not ok:
                why_not = (
                    f"the closest a structure scan at {d:.1f} m comes to {target} photos is "
                    f"{n} (overlaps {front:.2f} / {side:.2f} between 0 and 0.95)"
                )
    pts, inward, alts = positions(front, side)
    pitch = math.radians(GIMBAL_PITCH_DEG)
    views = []
    for k, (p, w) in enumerate(zip(pts, inward, strict=True)):
        look = (w[0] * math.cos(pitch), w[1] * math.cos(pitch), math.sin(pitch))
        views.append(View(k, -1, (float(p[0]), float(p[1]), float(p[2])), look))
    home = (
        float(site.home_air_enu_m[0]),
        float(site.home_air_enu_m[1]),
        float(site.home_air_enu_m[2]),
    )
    stops = [Waypoint(home)] + [Waypoint(v.position_enu_m, v.id) for v in views] + [Waypoint(home)]
    _, trigger, per_layer = layout(ring, bottom, top, d, cfg, front, side)
    info: dict[str, Any] = {
        "scan_distance_m": d,
        "structure_footprint_area_m2": float(poly.area),
        "flight_polygon_perimeter_m": float(ring.length),
        "ground_z_m": ground,
        "structure_top_z_m": top,
        "scan_bottom_z_m": bottom,
        "layers": len(alts),
        "layer_altitudes_z_m": alts,
        "trigger_distance_m": trigger,
        "photos_per_layer": per_layer,
        "front_overlap": front,
        "side_overlap": side,
        "gimbal_pitch_deg": GIMBAL_PITCH_DEG,
    }
    log.info(
        "structure-scan: %d layers x %d photos, perimeter %.0f m",
        len(alts),
        per_layer,
        ring.length,
    )
    return Candidate("structure-scan", views, "fixed", info, stops=stops, why_not=why_not)
