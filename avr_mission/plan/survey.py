"""The first visit: a lawnmower (zig-zag) survey that yields the coarse proxy.

Lines run at ``survey.line_angle_deg`` (default: along the longest side of the area's minimum
rotated rectangle), one photo spacing apart along each line and one line spacing apart across,
both from the camera footprint on flat ground at z = 0 and the front / side overlaps. Photos
are taken at waypoints (the same executor flies a survey and a planned tour); each line starts
with a lead-in transit one photo spacing before its first photo, so the vehicle already flies
along the line (and heads along it) when it takes that photo. ``cross_hatch`` adds a second
pass at 90 degrees.

Footprint: ``h`` is the flying height above z = 0, ``p`` the depression of the optical axis
(90 = nadir), ``a``/``b`` half the horizontal / vertical field of view. Along the line the
footprint reaches from ``h / tan(p + b)`` to ``h / tan(p - b)`` ahead of the vehicle (the far
edge capped at 5 degrees below the horizon); across it is ``2 tan(a) cos(b) h / sin(p + b)``
wide at its near edge (the narrowest). A GSD target sets the slant distance along the optical
axis: ``h = gsd * focal_px * sin(p)``.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from shapely.geometry import shape

from avr_mission import __version__
from avr_mission.config import Config, config_to_dict
from avr_mission.errors import ConfigError, MeshError, MissionFormatError, MissionValidationError
from avr_mission.export import write_missions
from avr_mission.geo import LocalFrame, Origin
from avr_mission.model import Plan, TourReport, View, Waypoint

log = logging.getLogger(__name__)

FAR_EDGE_MIN_DEPRESSION_DEG = 5.0
MIN_LINE_M = 1e-3
"""A line shorter than this (touching a corner) gets one photo."""


def flying_height_m(cfg: Config) -> float:
    """Survey flying height in metres above the ground (z = 0)."""
    sv = cfg.survey
    if sv.altitude_m is not None:
        return float(cfg.site.home_enu_m[2]) + sv.altitude_m
    if sv.gsd_cm is not None:
        return sv.gsd_cm / 100.0 * cfg.camera.focal_px * math.sin(math.radians(-sv.pitch_deg))
    raise ConfigError(f"{cfg.source}: [survey] needs altitude_m or gsd_cm; give one of them")


def footprint_m(cfg: Config, height_m: float) -> tuple[float, float, float]:
    """Ground footprint of one photo: (near, far) along the line ahead of the vehicle, and
    the across-line width at the near edge, metres."""
    p = math.radians(-cfg.survey.pitch_deg)
    if p <= 0.0:
        raise ConfigError(f"{cfg.source}: survey.pitch_deg must point below the horizon")
    a = math.radians(cfg.camera.hfov_deg) / 2.0
    b = math.radians(cfg.camera.vfov_deg) / 2.0
    near = height_m / math.tan(p + b)
    far = height_m / math.tan(max(p - b, math.radians(FAR_EDGE_MIN_DEPRESSION_DEG)))
    width = 2.0 * math.tan(a) * math.cos(b) * height_m / math.sin(p + b)
    return near, far, width


def default_line_angle_deg(area: shapely.Polygon) -> float:
    """Heading (clockwise from north) of the longest side of the minimum rotated rectangle."""
    rect = np.asarray(area.minimum_rotated_rectangle.exterior.coords)[:4]
    sides = np.diff(np.vstack([rect, rect[:1]]), axis=0)
    de, dn = sides[int(np.argmax(np.hypot(sides[:, 0], sides[:, 1])))]
    return float(math.degrees(math.atan2(de, dn)) % 180.0)


def _pass_lines(
    area: shapely.Geometry, angle_deg: float, line_spacing_m: float, photo_spacing_m: float
) -> list[NDArray[np.float64]]:
    """Footprint centres (east, north) of each line of one pass, (k, 2) float each, lines in
    order across and points in +u order; the ends sit on the area's edge."""
    th = math.radians(angle_deg)
    u_dir = np.array([math.sin(th), math.cos(th)])
    v_dir = np.array([math.cos(th), -math.sin(th)])
    coords = np.asarray(area.convex_hull.exterior.coords)
    u, v = coords @ u_dir, coords @ v_dir
    v0, v1 = float(v.min()), float(v.max())
    n_lines = 1 if v1 - v0 < 1e-9 else math.ceil((v1 - v0) / line_spacing_m - 1e-9) + 1
    offsets = [0.5 * (v0 + v1)] if n_lines == 1 else list(np.linspace(v0, v1, n_lines))
    zone = area.buffer(1e-6)
    pad = float(u.max() - u.min()) + 1.0
    lines = []
    for off in offsets:
        a_pt = v_dir * off + u_dir * (float(u.min()) - pad)
        b_pt = v_dir * off + u_dir * (float(u.max()) + pad)
        cut = zone.intersection(shapely.LineString([a_pt, b_pt]))
        if cut.is_empty:
            continue
        along = np.asarray(shapely.get_coordinates(cut)) @ u_dir
        lo, hi = float(along.min()), float(along.max())
        n = 1 if hi - lo < MIN_LINE_M else math.ceil((hi - lo) / photo_spacing_m - 1e-9) + 1
        t = np.array([0.5 * (lo + hi)]) if n == 1 else np.linspace(lo, hi, n)
        lines.append(v_dir * off + t[:, None] * u_dir)
    return lines


Line = tuple[NDArray[np.float64], NDArray[np.float64]]
"""Photo positions (k, 2) in flight order and the unit flight direction (2,)."""


def _serpentine(
    lines: list[NDArray[np.float64]],
    u_dir: NDArray[np.float64],
    start_en: NDArray[np.float64],
    center_m: float,
    lead_m: float,
) -> list[Line]:
    """Order and direct the lines as a zig-zag whose first lead-in is nearest ``start_en``.

    A camera pitched forward looks ``center_m`` ahead of the vehicle (its optical axis meets
    the ground there), so the vehicle flies that far behind each photo's aim point along its
    direction of flight."""
    best: list[Line] = []
    best_d = math.inf
    for order in (lines, lines[::-1]):
        for flip in (False, True):
            run: list[Line] = []
            for k, ground in enumerate(order):
                back = (k % 2 == 1) != flip
                d = -u_dir if back else u_dir
                pts = ground[::-1] if back else ground
                run.append((pts - center_m * d, d))
            dist = float(np.linalg.norm(run[0][0][0] - lead_m * run[0][1] - start_en))
            if dist < best_d:
                best, best_d = run, dist
    return best


def plan_survey(area_en: ArrayLike, cfg: Config, both_ways: bool = False) -> Plan:
    """Plan a lawnmower survey over a polygon.

    Parameters
    ----------
    area_en : (n, 2) float, (east, north) metres in the local frame, n >= 3
    both_ways : bool
        Fly every line out and back, so an oblique camera (facing along the flight) sees
        each line facing forward and facing backward (the oblique double grid).

    Returns
    -------
    Plan
        ``rectangles`` empty, one view per photo (``rect_id`` -1), waypoints home -> lead-in,
        photos per line ... -> home, and a TourReport whose lower bound is the total length of
        the survey lines.
    """
    pts = np.asarray(area_en, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 3:
        raise MissionFormatError("survey area needs at least 3 (east, north) points")
    area = shapely.Polygon(pts)
    if not area.is_valid:
        area = shapely.make_valid(area)
    if cfg.survey.margin_m > 0:
        area = area.buffer(cfg.survey.margin_m)
    if area.area < 1e-6:
        raise MissionFormatError(f"survey area has no area ({area.area:.3g} m^2)")
    sv = cfg.survey
    height = flying_height_m(cfg)
    home = np.asarray(cfg.site.home_enu_m, dtype=np.float64)
    near, far, width = footprint_m(cfg, height)
    line_spacing = width * (1.0 - sv.side_overlap)
    photo_spacing = (far - near) * (1.0 - sv.front_overlap)
    angle = sv.line_angle_deg if sv.line_angle_deg is not None else default_line_angle_deg(area)
    # an oblique camera aims its optical axis at the line: the vehicle flies h / tan(p)
    # behind the point it looks at (0 for nadir)
    center = height / math.tan(math.radians(-sv.pitch_deg))
    angles = [angle, angle + 90.0] if sv.cross_hatch else [angle]
    cursor = home[:2]
    runs: list[Line] = []
    for ang in angles:
        th = math.radians(ang % 360.0)
        u_dir = np.array([math.sin(th), math.cos(th)])
        lines = _pass_lines(area, ang % 360.0, line_spacing, photo_spacing)
        if both_ways:
            lines = [ln for ln in lines for _ in range(2)]
        runs += _serpentine(lines, u_dir, cursor, center, photo_spacing)
        cursor = runs[-1][0][-1]
    home_t = (float(home[0]), float(home[1]), float(home[2]))
    views: list[View] = []
    wps = [Waypoint(home_t)]
    line_length = 0.0
    pitch = math.radians(sv.pitch_deg)
    for ln, d in runs:
        lead = ln[0] - photo_spacing * d
        wps.append(Waypoint((float(lead[0]), float(lead[1]), height)))
        heading = math.atan2(d[0], d[1])
        look = (
            (0.0, 0.0, -1.0)
            if sv.pitch_deg <= -90.0
            else (
                math.sin(heading) * math.cos(pitch),
                math.cos(heading) * math.cos(pitch),
                math.sin(pitch),
            )
        )
        line_length += float(np.linalg.norm(ln[-1] - ln[0]))
        for e, n in ln:
            vid = len(views)
            views.append(View(vid, -1, (float(e), float(n), height), look))
            wps.append(Waypoint((float(e), float(n), height), vid))
    wps.append(Waypoint(home_t))
    path = np.array([w.position_enu_m for w in wps])
    length = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
    tour = TourReport(
        length_m=length,
        lower_bound_m=line_length,
        paper_length_m=length,
        bound_factor=1.0,
        mst_weight_m=0.0,
        area_bound_m=0.0,
    )
    gsd_cm = 100.0 * cfg.camera.gsd_m(height / math.sin(-pitch))
    params: dict[str, Any] = config_to_dict(cfg)
    params["survey_resolved"] = {
        "flying_height_m": height,
        "altitude_above_home_m": height - float(home[2]),
        "gsd_cm": gsd_cm,
        "line_spacing_m": line_spacing,
        "photo_spacing_m": photo_spacing,
        "footprint_near_m": near,
        "footprint_far_m": far,
        "footprint_width_m": width,
        "line_angle_deg": angle % 360.0,
        "lines": len(runs),
        "passes": len(angles),
        "both_ways": both_ways,
        "area_m2": float(area.area),
    }
    log.info(
        "survey: %d lines, %d photos at %.1f m (GSD %.2f cm), spacing %.1f m x %.1f m",
        len(runs),
        len(views),
        height,
        gsd_cm,
        line_spacing,
        photo_spacing,
    )
    return Plan(
        rectangles=[],
        views=views,
        waypoints=wps,
        tour=tour,
        origin=Origin.from_site(cfg.site).to_json(),
        home_enu_m=home_t,
        params=params,
        software=f"avr-mission {__version__}",
    )


# ------------------------------------------------------------------------- inputs


def read_area_en(path: str | Path, frame: LocalFrame) -> NDArray[np.float64]:
    """The survey polygon of a GeoJSON or KML file as (n, 2) (east, north) metres.

    Every polygon in the file is merged; several disjoint ones are covered by their hull.
    """
    p = Path(path)
    suffix = p.suffix.lower()
    try:
        if suffix in (".geojson", ".json"):
            geoms = _geojson_polygons(json.loads(p.read_text(encoding="utf-8")))
        elif suffix == ".kml":
            geoms = _kml_polygons(p)
        else:
            raise MissionFormatError(f"{p}: survey area must be .geojson, .json or .kml")
    except FileNotFoundError:
        raise MissionFormatError(f"{p}: survey area file not found") from None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise MissionFormatError(f"{p}: cannot read the survey area ({exc})") from None
    if not geoms:
        raise MissionFormatError(f"{p}: no Polygon in the survey area file")
    merged = shapely.union_all(geoms)
    if merged.geom_type != "Polygon":
        merged = merged.convex_hull
    lon_lat = np.asarray(merged.exterior.coords)[:-1, :2]
    if not (np.all(np.abs(lon_lat[:, 1]) <= 90) and np.all(np.abs(lon_lat[:, 0]) <= 180)):
        raise MissionFormatError(f"{p}: coordinates must be WGS84 longitude, latitude degrees")
    return frame.latlon_to_en(lon_lat[:, ::-1])


def _geojson_polygons(doc: Any) -> list[shapely.Geometry]:
    if not isinstance(doc, dict):
        raise ValueError(f"not GeoJSON (a {type(doc).__name__}, not an object)")
    if doc.get("type") == "FeatureCollection":
        return [g for f in doc["features"] for g in _geojson_polygons(f)]
    if doc.get("type") == "Feature":
        return _geojson_polygons(doc["geometry"]) if doc.get("geometry") else []
    if doc.get("type") == "GeometryCollection":
        return [g for sub in doc["geometries"] for g in _geojson_polygons(sub)]
    if doc.get("type") not in GEOJSON_GEOMETRIES:
        raise ValueError(f"not GeoJSON (type {doc.get('type')!r})")
    geom = shape(doc)
    return [geom] if geom.geom_type in ("Polygon", "MultiPolygon") else []


GEOJSON_GEOMETRIES = frozenset(
    ("Point", "MultiPoint", "LineString", "MultiLineString", "Polygon", "MultiPolygon")
)


def _kml_polygons(path: Path) -> list[shapely.Geometry]:
    from fastkml import kml

    doc = kml.KML.parse(path, strict=False)
    out: list[shapely.Geometry] = []
    stack = list(doc.features)
    while stack:
        f = stack.pop()
        stack.extend(getattr(f, "features", []) or [])
        geom = getattr(f, "kml_geometry", None)
        g = getattr(geom, "geometry", None)
        if g is not None and g.geom_type in ("Polygon", "MultiPolygon"):
            out.append(shape(g.__geo_interface__))
    return out


def mesh_footprint(mesh_path: str | Path) -> tuple[NDArray[np.float64], float]:
    """Convex hull of a proxy mesh's (east, north) projection, (n, 2) float, and its top z."""
    import trimesh

    p = Path(mesh_path)
    if not p.exists():
        raise MeshError(f"{p}: mesh file not found")
    try:
        mesh = trimesh.load(p, force="mesh")
    except Exception as exc:  # trimesh raises many types for bad files
        raise MeshError(f"{p}: cannot load the mesh ({exc})") from None
    verts = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
    if len(verts) < 3 or not np.all(np.isfinite(verts)):
        raise MeshError(f"{p}: the mesh has no usable vertices")
    hull = shapely.MultiPoint(verts[:, :2]).convex_hull
    if hull.geom_type != "Polygon":
        raise MeshError(f"{p}: the mesh's footprint has no area; is it in ENU metres, z up?")
    return np.asarray(hull.exterior.coords)[:-1], float(verts[:, 2].max())


def footprint_clearance_check(
    footprint_en: NDArray[np.float64], top_z_m: float, clearance_m: float
):
    """A path check: every point of every leg over the (buffered) footprint must fly at least
    ``clearance_m`` above the proxy's top. Legs are sampled every 0.5 m."""
    zone = shapely.Polygon(footprint_en).buffer(clearance_m)
    floor = top_z_m + clearance_m

    def check(enu: NDArray[np.float64]) -> list[tuple[int, str]]:
        out = []
        for k in range(len(enu)):
            a = enu[max(k - 1, 0)]
            n = max(2, int(np.linalg.norm(enu[k] - a) / 0.5) + 1)
            seg = a + np.linspace(0.0, 1.0, n)[:, None] * (enu[k] - a)
            low = shapely.covers(zone, shapely.points(seg[:, :2])) & (seg[:, 2] < floor - 1e-6)
            if low.any():
                out.append(
                    (
                        k,
                        f"flies at {seg[low, 2].min():.1f} m over the proxy, whose top "
                        f"is {top_z_m:.1f} m: below clearance_m {clearance_m}",
                    )
                )
        return out

    return check


def survey_to_dir(
    area_path: str | Path | None, mesh_path: str | Path | None, cfg: Config, out_dir: str | Path
) -> list[Path]:
    """The survey stage: ``survey.json`` and its mission files in ``out_dir``.

    The area is the polygon file when given, else the proxy mesh's footprint. With a mesh the
    flown path must clear the mesh's top by ``planning.clearance_m`` (checked, nothing is
    written otherwise); without one the ground is taken as flat at z = 0.
    """
    frame = LocalFrame(Origin.from_site(cfg.site))
    if area_path is None and mesh_path is None:
        raise MissionFormatError("survey needs an AREA file (GeoJSON or KML) or --mesh MESH")
    check = None
    if mesh_path is not None:
        foot, top = mesh_footprint(mesh_path)
        check = footprint_clearance_check(foot, top, cfg.planning.clearance_m)
        height = flying_height_m(cfg)
        if height < top + cfg.planning.clearance_m:
            raise MissionValidationError(
                f"survey flies at {height:.1f} m but the proxy {mesh_path} reaches "
                f"{top:.1f} m; with planning.clearance_m {cfg.planning.clearance_m} raise "
                f"survey.altitude_m to at least "
                f"{top + cfg.planning.clearance_m - cfg.site.home_enu_m[2]:.1f}"
            )
    area = read_area_en(area_path, frame) if area_path is not None else foot
    plan = plan_survey(area, cfg)
    if mesh_path is not None:
        plan.mesh = {"path": str(mesh_path)}
    out = Path(out_dir)
    files = write_missions(plan, cfg, out, path_check=check)
    return [plan.write(out / "survey.json"), *files]
