"""Mission configuration: frozen dataclasses loaded from ``missions/*.toml``.

Every TOML table maps to one dataclass below and every key to one field; the docstring under
each field gives its meaning and unit. Unknown keys, wrong types and impossible values raise
:class:`ConfigError` naming the file and the key.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from avr_mission.config_dji import DjiConfig, check_dji
from avr_mission.config_flight import (
    FlightConfig,
    GimbalConfig,
    MissionConfig,
    SimConfig,
    SurveyConfig,
)
from avr_mission.config_loop import EvaluateConfig, NextVisitConfig, ReconConfig, RenderConfig
from avr_mission.config_matching import MatchingConfig, check_matching
from avr_mission.errors import ConfigError

SQRT2_MINUS_1_HALF = (math.sqrt(2.0) - 1.0) / 2.0


@dataclass(frozen=True)
class CameraConfig:
    """The photo camera on the gimbal (pinhole model)."""

    image_width_px: int = 4000
    """Image width in pixels."""
    image_height_px: int = 3000
    """Image height in pixels."""
    hfov_deg: float = 84.0
    """Horizontal field of view in degrees; the vertical one follows from the aspect ratio."""

    @property
    def vfov_deg(self) -> float:
        """Vertical field of view in degrees."""
        half = math.radians(self.hfov_deg) / 2.0
        return math.degrees(
            2.0 * math.atan(math.tan(half) * self.image_height_px / self.image_width_px)
        )

    @property
    def focal_px(self) -> float:
        """Focal length in pixels."""
        return (self.image_width_px / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    def gsd_m(self, distance_m: float) -> float:
        """Ground sampling distance in metres per pixel at ``distance_m``."""
        return distance_m / self.focal_px


@dataclass(frozen=True)
class PlanningConfig:
    """View planning parameters (the paper's d, eps_d, r, theta range, t, Q*, B)."""

    distance_m: float | None = None
    """Viewing distance d in metres. Give this or ``gsd_cm``; default 8 m when neither."""
    gsd_cm: float | None = None
    """Target ground sampling distance in cm/pixel; sets d from the camera when given."""
    distance_tolerance_m: float | None = None
    """Distance tolerance eps_d in metres; default and cap (sqrt(2)-1)d/2."""
    grid_resolution_m: float | None = None
    """Viewing grid resolution r in metres; default d."""
    photo_spacing_m: float | None = None
    """Spacing of the photos along each sweep row of a viewing grid, metres (rows stay r
    apart). Default d tan(theta_max): neighbouring photos subtend at most theta_max, and a face
    gets about t views inside the distance band. Set it to the grid resolution for the paper's
    square grid of r."""
    triangulation_min_deg: float = 5.0
    """Smallest useful triangulation angle theta_min in degrees."""
    triangulation_max_deg: float = 20.0
    """Largest useful triangulation angle theta_max in degrees."""
    min_views_per_face: int = 3
    """t: every face should be seen by at least this many views (>= 2)."""
    quality_threshold: float | None = None
    """Q* in 1/m^2; default sin(theta_min) / (d + eps_d)^2, what two views at the far end of
    the distance band and the smallest useful angle give."""
    view_budget: int = 300
    """B: at most this many views; a larger grid is thinned coarse-to-fine."""
    fit_distance_to_budget: bool = True
    """Where far more grid views pass the safety checks at d than B holds (more than
    :data:`avr_mission.plan.avr_plan.BUDGET_FIT_SLACK` over), ours plans again from a larger
    d, d sqrt(views / B), until they fit: thinned to B, such a grid leaves islands of views
    that share no photo content, and they do not register into one model (the benchmark's
    village at d = 10 m, B = 150: 356 views fit the site, 150 of them kept registered 109 in
    three models; at the fitted d, 147 of 152 in one). The summary and plan.json's
    ``quality.distance_fit`` say the d asked for and the d planned. False keeps d and thins."""
    clusters: int = 0
    """Number of k-means face clusters (rectangles); 0 chooses it from the scene area and d."""
    clearance_m: float = 2.0
    """Minimum distance in metres from any view or flight segment to the proxy."""
    min_altitude_m: float = 2.0
    """Lowest allowed flight height in metres above the take-off point."""
    max_altitude_m: float = 120.0
    """Highest allowed flight height in metres above the take-off point."""
    cruise_speed_m_s: float = 5.0
    """Horizontal cruise speed in m/s between views."""
    improve_tour: bool = True
    """Try 2-opt/Or-opt (and LKH through elkai) on the tour; keep it only when shorter."""
    remesh_edge_m: float | None = None
    """Target edge length for remeshing the proxy in metres; default d/4."""
    memory_limit_gib: float | None = None
    """Most memory one plan (or all tiles planned at once) may take, GiB; default 80 % of the
    memory available when planning starts. A plan estimated above it is refused before the
    memory is spent."""
    seed: int = 0
    """Seed for k-means and every other random choice, so a plan is reproducible."""

    def resolved_distance_m(self, camera: CameraConfig) -> float:
        """Viewing distance d in metres, from ``distance_m`` or ``gsd_cm``."""
        if self.distance_m is not None:
            return self.distance_m
        if self.gsd_cm is not None:
            return self.gsd_cm / 100.0 * camera.focal_px
        return 8.0

    def resolved_tolerance_m(self, d: float) -> float:
        """eps_d in metres (default the paper's cap)."""
        cap = SQRT2_MINUS_1_HALF * d
        return cap if self.distance_tolerance_m is None else self.distance_tolerance_m

    def resolved_resolution_m(self, d: float) -> float:
        """Grid resolution r in metres (default d)."""
        return d if self.grid_resolution_m is None else self.grid_resolution_m

    def resolved_photo_spacing_m(self, d: float) -> float:
        """Photo spacing along sweep rows in metres."""
        if self.photo_spacing_m is not None:
            return self.photo_spacing_m
        return min(
            self.resolved_resolution_m(d), d * math.tan(math.radians(self.triangulation_max_deg))
        )

    def resolved_quality_threshold(self, d: float) -> float:
        """Q* in 1/m^2."""
        if self.quality_threshold is not None:
            return self.quality_threshold
        eps = self.resolved_tolerance_m(d)
        return math.sin(math.radians(self.triangulation_min_deg)) / (d + eps) ** 2


@dataclass(frozen=True)
class MeshConfig:
    """The proxy mesh file."""

    unit: Literal["auto", "m", "cm", "mm", "in", "ft"] = "auto"
    """Length unit of the mesh file; "auto" requires the geometry to read as metres and
    refuses one that looks like another unit (naming it and the scale factor)."""
    scale: float | None = None
    """Metres per file unit, when the unit is none of the above (overrides ``unit``)."""

    def scale_to_m(self) -> float | None:
        """Metres per file unit, or None when the unit is to be judged from the geometry."""
        if self.scale is not None:
            return self.scale
        return None if self.unit == "auto" else UNIT_TO_M[self.unit]


UNIT_TO_M: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "in": 0.0254, "ft": 0.3048}
"""Metres per unit of the length units in :attr:`MeshConfig.unit`."""


@dataclass(frozen=True)
class TilesConfig:
    """Planning a large site in tiles, each planned on its own."""

    size_m: float | None = None
    """Side of a square tile in metres; default: no tiles, unless the site is wider than
    ``auto_above_m`` (then 250 m)."""
    auto_above_m: float = 600.0
    """Sites whose footprint (longest horizontal side) is wider than this are tiled."""
    overlap_m: float | None = None
    """Each tile's proxy reaches this far into its neighbours, metres; default and minimum d."""
    home: Literal["per-tile", "site"] = "per-tile"
    """Take-off for each tile's missions: a clear spot in each tile ("per-tile", found on
    the proxy's ground), or site.home_enu_m for every tile ("site")."""
    jobs: int = 1
    """Tiles planned at once: worker processes of the embedded Dask cluster (fewer when
    memory does not allow). Unused with ``cluster.scheduler``."""
    max_transit_share: float = 0.25
    """A tile with no clear take-off spot in its core flies from a neighbour's spot (or the
    site home) only if the way there and back, 2 x the distance to the core's farthest corner
    at planning.cruise_speed_m_s, takes at most this share of a flight's usable time
    (mission.flight_time_budget_s less the battery reserve)."""
    recon_overlap_m: float | None = None
    """``reconstruct --tiles``: a tile's partition takes the photos whose logged camera (east,
    north) lies within this many metres of the tile's core, so neighbouring partitions share
    the photos over their seam; default: the plan's tile overlap (plan.json ``overlap_m``)."""
    recon_centre_tolerance_m: float = 0.2
    """``reconstruct --tiles``: two partitions must place the photos they share with camera
    centres at most this far apart, metres; farther, the run warns and report.json flags the
    pair (``tiles.pairs``, ``tiles.centres_agree``)."""


@dataclass(frozen=True)
class ClusterConfig:
    """Where a tiled plan's tiles are planned: an embedded Dask cluster or a running one."""

    scheduler: str = ""
    """Address of a running Dask scheduler ("tcp://HOST:PORT", plan --scheduler); empty: an
    embedded local cluster of tiles.jobs worker processes."""
    connect_timeout_s: float = 30.0
    """How long to wait for the scheduler (and for a first worker) before giving up, s."""


@dataclass(frozen=True)
class SiteConfig:
    """Where the local frame sits on the globe, home, and the geofence."""

    origin_latitude_deg: float = 47.3977419
    """Latitude of the local ENU origin (WGS84 degrees)."""
    origin_longitude_deg: float = 8.5455938
    """Longitude of the local ENU origin (WGS84 degrees)."""
    origin_height_m: float = 488.0
    """Height of the local origin in metres, in the datum ``origin_height_datum``."""
    origin_height_datum: Literal["amsl", "ellipsoid"] = "amsl"
    """Datum of ``origin_height_m``: "amsl" (above mean sea level) or "ellipsoid" (WGS84)."""
    geoid_separation_m: float = 0.0
    """Geoid height N at the origin in metres (ellipsoidal = AMSL + N); converts between the
    two datums. Leave 0 when only relative altitudes are flown."""
    crs: str = ""
    """CRS of a geo-referenced mesh (e.g. "EPSG:2056"); empty when the mesh is in local ENU."""
    home_enu_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Home / take-off position in the local ENU frame, metres."""
    altitude_reference: Literal["relative", "amsl"] = "relative"
    """Mission altitudes relative to home (PX4/MAVSDK default) or AMSL."""
    geofence_latlon_deg: tuple[tuple[float, float], ...] = ()
    """Inclusion geofence polygon as (latitude, longitude) pairs in degrees; empty = none."""
    geofence_enu_m: tuple[tuple[float, float], ...] = ()
    """Inclusion geofence polygon as (east, north) pairs in local metres; empty = none."""


@dataclass(frozen=True)
class Config:
    """A whole mission config: one field per TOML table."""

    camera: CameraConfig = field(default_factory=CameraConfig)
    planning: PlanningConfig = field(default_factory=PlanningConfig)
    mesh: MeshConfig = field(default_factory=MeshConfig)
    tiles: TilesConfig = field(default_factory=TilesConfig)
    cluster: ClusterConfig = field(default_factory=ClusterConfig)
    site: SiteConfig = field(default_factory=SiteConfig)
    gimbal: GimbalConfig = field(default_factory=GimbalConfig)
    mission: MissionConfig = field(default_factory=MissionConfig)
    survey: SurveyConfig = field(default_factory=SurveyConfig)
    flight: FlightConfig = field(default_factory=FlightConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    next: NextVisitConfig = field(default_factory=NextVisitConfig)
    recon: ReconConfig = field(default_factory=ReconConfig)
    evaluate: EvaluateConfig = field(default_factory=EvaluateConfig)
    render: RenderConfig = field(default_factory=RenderConfig)
    dji: DjiConfig = field(default_factory=DjiConfig)
    matching: MatchingConfig = field(default_factory=MatchingConfig)
    source: str = "<defaults>"
    """Where this config came from (file path), for messages."""


# --------------------------------------------------------------------------- loading


def _coerce(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against the type ``hint``; return it normalised (lists -> tuples)."""
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: wrong type")
    if origin is Literal:
        if value not in args:
            choices = ", ".join(repr(a) for a in args)
            raise ConfigError(f"{where}: {value!r} is not one of {choices}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(
            _coerce(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: {value!r} is not a finite number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    raise ConfigError(f"{where}: unsupported type {hint}")  # pragma: no cover


def _build(cls: type, table: Any, where: str) -> Any:
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: expected a table, got {type(table).__name__}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls) if f.name != "source"}
    unknown = sorted(set(table) - names)
    if unknown:
        known = ", ".join(sorted(names))
        raise ConfigError(f"{where}.{unknown[0]}: unknown key; known keys are: {known}")
    kwargs = {k: _coerce(v, hints[k], f"{where}.{k}") for k, v in table.items()}
    return cls(**kwargs)


def _positive(value: float | None, where: str, allow_zero: bool = False) -> None:
    if value is None:
        return
    if value < 0 or (value == 0 and not allow_zero):
        raise ConfigError(f"{where} = {value}: must be {'>= 0' if allow_zero else '> 0'}")


def validate(cfg: Config) -> Config:
    """Check values that types cannot; raise :class:`ConfigError` naming the key."""
    src = cfg.source
    cam, pl, site, gim, mis, sv = (
        cfg.camera,
        cfg.planning,
        cfg.site,
        cfg.gimbal,
        cfg.mission,
        cfg.survey,
    )
    if cam.image_width_px <= 0 or cam.image_height_px <= 0:
        raise ConfigError(f"{src}: camera.image_width_px/image_height_px must be > 0")
    if not 1.0 < cam.hfov_deg < 179.0:
        raise ConfigError(f"{src}: camera.hfov_deg = {cam.hfov_deg}: must be in (1, 179)")
    _positive(pl.distance_m, f"{src}: planning.distance_m")
    _positive(pl.gsd_cm, f"{src}: planning.gsd_cm")
    if pl.distance_m is not None and pl.gsd_cm is not None:
        raise ConfigError(
            f"{src}: planning.distance_m and planning.gsd_cm are both set; give one of them"
        )
    d = pl.resolved_distance_m(cam)
    cap = SQRT2_MINUS_1_HALF * d
    if pl.distance_tolerance_m is not None:
        if pl.distance_tolerance_m <= 0:
            raise ConfigError(f"{src}: planning.distance_tolerance_m must be > 0")
        if pl.distance_tolerance_m > cap + 1e-9:
            raise ConfigError(
                f"{src}: planning.distance_tolerance_m = "
                f"{pl.distance_tolerance_m}: above the cap (sqrt(2)-1)d/2 = "
                f"{cap:.3f} m for d = {d:.3f} m; lower it"
            )
    _positive(pl.grid_resolution_m, f"{src}: planning.grid_resolution_m")
    _positive(pl.photo_spacing_m, f"{src}: planning.photo_spacing_m")
    if not 0.0 < pl.triangulation_min_deg < pl.triangulation_max_deg < 180.0:
        raise ConfigError(
            f"{src}: planning.triangulation_min_deg must be > 0 and smaller than "
            f"triangulation_max_deg (< 180), got {pl.triangulation_min_deg} .. "
            f"{pl.triangulation_max_deg}"
        )
    if pl.min_views_per_face < 2:
        raise ConfigError(
            f"{src}: planning.min_views_per_face = {pl.min_views_per_face}: "
            "must be >= 2 (a point needs two views to triangulate)"
        )
    _positive(pl.quality_threshold, f"{src}: planning.quality_threshold")
    if pl.view_budget < pl.min_views_per_face:
        raise ConfigError(
            f"{src}: planning.view_budget = {pl.view_budget}: smaller than "
            f"min_views_per_face = {pl.min_views_per_face}, so no face can be "
            "covered; raise the budget"
        )
    if pl.clusters < 0:
        raise ConfigError(f"{src}: planning.clusters must be >= 0 (0 = automatic)")
    _positive(pl.clearance_m, f"{src}: planning.clearance_m", allow_zero=True)
    if pl.clearance_m >= d - pl.resolved_tolerance_m(d):
        raise ConfigError(
            f"{src}: planning.clearance_m = {pl.clearance_m}: must be smaller "
            f"than d - eps_d = {d - pl.resolved_tolerance_m(d):.2f} m, or no "
            "view can be placed"
        )
    if pl.min_altitude_m >= pl.max_altitude_m:
        raise ConfigError(f"{src}: planning.min_altitude_m must be below max_altitude_m")
    _positive(pl.cruise_speed_m_s, f"{src}: planning.cruise_speed_m_s")
    _positive(pl.remesh_edge_m, f"{src}: planning.remesh_edge_m")
    _positive(pl.memory_limit_gib, f"{src}: planning.memory_limit_gib")
    _positive(cfg.mesh.scale, f"{src}: mesh.scale")
    _positive(cfg.tiles.size_m, f"{src}: tiles.size_m")
    _positive(cfg.tiles.auto_above_m, f"{src}: tiles.auto_above_m")
    if cfg.tiles.overlap_m is not None and cfg.tiles.overlap_m < d:
        raise ConfigError(
            f"{src}: tiles.overlap_m = {cfg.tiles.overlap_m}: must be at least d = {d:.2f} m"
        )
    if cfg.tiles.jobs < 1:
        raise ConfigError(f"{src}: tiles.jobs = {cfg.tiles.jobs}: must be >= 1")
    if not 0.0 < cfg.tiles.max_transit_share < 1.0:
        raise ConfigError(
            f"{src}: tiles.max_transit_share = {cfg.tiles.max_transit_share}: must be in (0, 1)"
        )
    _positive(cfg.tiles.recon_overlap_m, f"{src}: tiles.recon_overlap_m", allow_zero=True)
    _positive(cfg.tiles.recon_centre_tolerance_m, f"{src}: tiles.recon_centre_tolerance_m")
    sched = cfg.cluster.scheduler
    if sched and not sched.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        raise ConfigError(
            f"{src}: cluster.scheduler = {sched!r}: give a Dask address such as tcp://HOST:8786"
        )
    _positive(cfg.cluster.connect_timeout_s, f"{src}: cluster.connect_timeout_s")
    if not -90.0 <= site.origin_latitude_deg <= 90.0:
        raise ConfigError(f"{src}: site.origin_latitude_deg must be in [-90, 90]")
    if not -180.0 <= site.origin_longitude_deg <= 180.0:
        raise ConfigError(f"{src}: site.origin_longitude_deg must be in [-180, 180]")
    if site.geofence_latlon_deg and site.geofence_enu_m:
        raise ConfigError(
            f"{src}: site.geofence_latlon_deg and site.geofence_enu_m are both set; give one"
        )
    for key in ("geofence_latlon_deg", "geofence_enu_m"):
        poly = getattr(site, key)
        if poly and len(poly) < 3:
            raise ConfigError(f"{src}: site.{key} needs at least 3 points")
    for i, (lat, lon) in enumerate(site.geofence_latlon_deg):
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise ConfigError(
                f"{src}: site.geofence_latlon_deg[{i}] = ({lat}, {lon}) is not "
                "a valid (latitude, longitude)"
            )
    if not -180.0 <= gim.pitch_min_deg < gim.pitch_max_deg <= 180.0:
        raise ConfigError(f"{src}: gimbal.pitch_min_deg must be below gimbal.pitch_max_deg")
    if not gim.yaw_min_deg < gim.yaw_max_deg:
        raise ConfigError(f"{src}: gimbal.yaw_min_deg must be below gimbal.yaw_max_deg")
    _positive(gim.slew_rate_deg_s, f"{src}: gimbal.slew_rate_deg_s")
    _positive(mis.hold_s, f"{src}: mission.hold_s", allow_zero=True)
    _positive(mis.capture_delay_s, f"{src}: mission.capture_delay_s", allow_zero=True)
    _positive(mis.acceptance_radius_m, f"{src}: mission.acceptance_radius_m")
    _positive(mis.takeoff_altitude_m, f"{src}: mission.takeoff_altitude_m")
    _positive(mis.flight_time_budget_s, f"{src}: mission.flight_time_budget_s")
    if not 0.0 <= mis.battery_reserve_fraction < 1.0:
        raise ConfigError(f"{src}: mission.battery_reserve_fraction must be in [0, 1)")
    if not 0 < mis.max_items <= 65535:
        raise ConfigError(f"{src}: mission.max_items must be in 1..65535")
    for key in ("front_overlap", "side_overlap"):
        v = getattr(sv, key)
        if not 0.0 <= v < 1.0:
            raise ConfigError(f"{src}: survey.{key} = {v}: must be in [0, 1)")
    _positive(sv.altitude_m, f"{src}: survey.altitude_m")
    _positive(sv.gsd_cm, f"{src}: survey.gsd_cm")
    if not -90.0 <= sv.pitch_deg <= 0.0:
        raise ConfigError(f"{src}: survey.pitch_deg must be in [-90, 0]")
    _positive(cfg.sim.speed_factor, f"{src}: sim.speed_factor")
    nx = cfg.next
    for key in ("target_share", "min_gain"):
        v = getattr(nx, key)
        if not 0.0 <= v <= 1.0:
            raise ConfigError(f"{src}: next.{key} = {v}: must be a share in [0, 1]")
    _positive(nx.min_point_density_per_m2, f"{src}: next.min_point_density_per_m2", True)
    if not 0.0 <= nx.min_dense_density_share < 1.0:
        raise ConfigError(f"{src}: next.min_dense_density_share must be in [0, 1)")
    _positive(nx.min_region_area_m2, f"{src}: next.min_region_area_m2", True)
    if nx.view_budget < 0:
        raise ConfigError(f"{src}: next.view_budget must be >= 0 (0 = planning.view_budget)")
    rc = cfg.recon
    for key in ("num_threads", "max_image_size_px", "max_num_features", "spatial_neighbors"):
        if getattr(rc, key) < 1:
            raise ConfigError(f"{src}: recon.{key} must be >= 1")
    for key in ("spatial_max_distance_m", "align_max_error_m", "heightfield_cell_m"):
        _positive(getattr(rc, key), f"{src}: recon.{key}")
    _positive(rc.support_radius_m, f"{src}: recon.support_radius_m")
    _positive(rc.carry_distance_m, f"{src}: recon.carry_distance_m", True)
    _positive(rc.frontier_voxel_m, f"{src}: recon.frontier_voxel_m", True)
    _positive(rc.frontier_max_gap_m, f"{src}: recon.frontier_max_gap_m")
    for key in ("frontier_min_voxels", "frontier_min_free_views", "frontier_min_points"):
        if getattr(rc, key) < 1:
            raise ConfigError(f"{src}: recon.{key} must be >= 1")
    if not 1.0 < rc.global_ba_growth <= 10.0:
        raise ConfigError(f"{src}: recon.global_ba_growth must be in (1, 10]")
    if rc.sift_first_octave not in (-1, 0, 1):
        raise ConfigError(f"{src}: recon.sift_first_octave must be -1, 0 or 1")
    if not 0.0 < rc.min_registered_fraction <= 1.0:
        raise ConfigError(f"{src}: recon.min_registered_fraction must be in (0, 1]")
    if not 0.0 <= rc.dense_min_frame_share <= 1.0:
        raise ConfigError(f"{src}: recon.dense_min_frame_share must be in [0, 1] (0: off)")
    if not 0.0 < rc.global_min_registered_share <= 1.0:
        raise ConfigError(f"{src}: recon.global_min_registered_share must be in (0, 1]")
    if not 5 <= rc.poisson_depth <= 14 or rc.normal_neighbors < 3:
        raise ConfigError(f"{src}: recon.poisson_depth must be 5..14, normal_neighbors >= 3")
    _positive(cfg.evaluate.tau_m, f"{src}: evaluate.tau_m")
    _positive(cfg.evaluate.max_depth_m, f"{src}: evaluate.max_depth_m")
    _positive(cfg.evaluate.crop_margin_m, f"{src}: evaluate.crop_margin_m", True)
    if cfg.evaluate.surface_samples < 1000:
        raise ConfigError(f"{src}: evaluate.surface_samples must be >= 1000")
    _check_render(cfg.render, src)
    check_dji(
        cfg.dji,
        src,
        cruise_speed_m_s=pl.cruise_speed_m_s,
        takeoff_altitude_m=mis.takeoff_altitude_m,
    )
    check_matching(cfg.matching, src)
    return cfg


def _check_render(rc: RenderConfig, src: str) -> None:
    for key in ("width_px", "height_px", "preview_width_px", "workers", "detail_octaves"):
        if getattr(rc, key) < 1:
            raise ConfigError(f"{src}: render.{key} must be >= 1")
    if not 1 <= rc.jpeg_quality <= 95:
        raise ConfigError(f"{src}: render.jpeg_quality must be in 1..95")
    if not 0.0 <= rc.detail_amplitude < 1.0:
        raise ConfigError(f"{src}: render.detail_amplitude must be in [0, 1)")
    _positive(rc.detail_wavelength_m, f"{src}: render.detail_wavelength_m")
    if not 0.0 <= rc.ambient <= 1.0:
        raise ConfigError(f"{src}: render.ambient must be in [0, 1]")
    if not -90.0 <= rc.sun_elevation_deg <= 90.0:
        raise ConfigError(f"{src}: render.sun_elevation_deg must be in [-90, 90]")
    if not all(0.0 <= c <= 1.0 for c in rc.base_rgb):
        raise ConfigError(f"{src}: render.base_rgb values must be in [0, 1]")


def load_config(path: str | Path | None) -> Config:
    """Load and validate a mission config; ``None`` gives the defaults.

    Raises
    ------
    ConfigError
        On a missing or unparsable file, an unknown key, a wrong type or an impossible value.
    """
    if path is None:
        return validate(Config())
    p = Path(path)
    try:
        raw = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{p}: config file not found; pass an existing --config") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read config ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    return config_from_dict(raw, source=str(p))


def config_from_dict(raw: dict[str, Any], source: str = "<dict>") -> Config:
    """Build and validate a :class:`Config` from nested dicts (as TOML gives them)."""
    hints = typing.get_type_hints(Config)
    sections = {f.name for f in dataclasses.fields(Config) if f.name != "source"}
    unknown = sorted(set(raw) - sections)
    if unknown:
        raise ConfigError(
            f"{source}: [{unknown[0]}]: unknown table; known tables are: "
            + ", ".join(sorted(sections))
        )
    kwargs = {name: _build(hints[name], raw[name], f"{source}: {name}") for name in raw}
    return validate(Config(**kwargs, source=source))


def config_to_dict(cfg: Config) -> dict[str, Any]:
    """Every parameter as plain JSON-able dicts (tuples become lists)."""
    out = dataclasses.asdict(cfg)
    out.pop("source", None)
    return typing.cast(dict[str, Any], _listify(out))


def _listify(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _listify(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_listify(v) for v in obj]
    return obj


def replace(cfg: Config, section: str, **changes: Any) -> Config:
    """Return ``cfg`` with fields of one section changed (for CLI overrides), validated."""
    new_section = dataclasses.replace(getattr(cfg, section), **changes)
    return validate(dataclasses.replace(cfg, **{section: new_section}))
