"""Mission files from a plan: QGroundControl ``.plan``, WPL 110 ``.waypoints``, KML and the
DJI WPML KMZ.

:func:`write_missions` is the export stage: it turns the plan's tour into the item layout of
``docs/ARCHITECTURE.md``, splits it when it exceeds the flight-time budget, validates every
mission (:mod:`avr_mission.export.validate`) and only then writes the files, all together.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from avr_mission.config import Config
from avr_mission.errors import AvrMissionError, MissionValidationError
from avr_mission.export.items import BuiltMission, tour_stops
from avr_mission.export.kml import write_kml
from avr_mission.export.qgc import write_plan
from avr_mission.export.split import build_missions
from avr_mission.export.validate import (
    LegRouter,
    PathCheck,
    validate_mission,
    validate_plan_file,
)
from avr_mission.export.wpl import write_wpl
from avr_mission.export.wpml import kmz_bytes, write_kmz
from avr_mission.fileio import StagedDir
from avr_mission.geo import LocalFrame, Origin
from avr_mission.model import Plan, jsonable

__all__ = [
    "MISSION_FILE",
    "gimbal_drops",
    "mission_names",
    "plan_sha256",
    "prepare_missions",
    "validate_plan_file",
    "write_missions",
]

log = logging.getLogger(__name__)

SUFFIXES = (".plan", ".waypoints", ".kml", ".kmz")
MISSION_FILE = re.compile(r"^mission(_\d+)?\.(plan|waypoints|kml|kmz)$")
"""The names of the mission files an export writes (:func:`mission_names`, ``SUFFIXES``)."""


def plan_sha256(plan: Plan) -> str:
    """Content hash of a plan: SHA-256 of its plan.json document with sorted keys, compact
    separators and without what the planner measures after exporting (``timings_s`` and
    ``mesh.memory_peak_gib``).

    Recompute it from a file with ``plan_sha256(Plan.read(path))`` to tell whether a mission
    belongs to that plan.json.
    """
    doc = plan.to_json_dict()
    doc.pop("timings_s", None)
    if isinstance(doc.get("mesh"), dict):
        doc["mesh"] = {k: v for k, v in doc["mesh"].items() if k != "memory_peak_gib"}
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=False, default=jsonable)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def mission_names(count: int) -> list[str]:
    """File stems: ``mission`` for one mission, ``mission_1`` .. ``mission_n`` for more."""
    return ["mission"] if count == 1 else [f"mission_{k}" for k in range(1, count + 1)]


def gimbal_drops(plan: Plan, cfg: Config) -> list[dict[str, object]]:
    """Views the gimbal cannot point at: ``{"id", "position_enu_m", "reason"}`` each."""
    return tour_stops(plan, cfg)[1]


def _check_site(plan: Plan, cfg: Config) -> LocalFrame:
    origin = Origin.from_json(plan.origin)
    site = Origin.from_site(cfg.site)
    if (
        abs(origin.latitude_deg - site.latitude_deg) > 1e-9
        or abs(origin.longitude_deg - site.longitude_deg) > 1e-9
        or abs(origin.height_ellipsoid_m - site.height_ellipsoid_m) > 1e-3
    ):
        raise MissionValidationError(
            f"plan origin ({origin.latitude_deg}, {origin.longitude_deg}, "
            f"{origin.height_ellipsoid_m} m) differs from the config's site origin "
            f"({site.latitude_deg}, {site.longitude_deg}, {site.height_ellipsoid_m} m) in "
            f"{cfg.source}; export with the config the plan was made with"
        )
    off = float(np.linalg.norm(np.subtract(plan.home_enu_m, cfg.site.home_enu_m)))
    if off > 1e-3:
        raise MissionValidationError(
            f"plan home {plan.home_enu_m} differs from site.home_enu_m {cfg.site.home_enu_m} "
            f"in {cfg.source} by {off:.2f} m; export with the config the plan was made with"
        )
    return LocalFrame(origin)


def prepare_missions(
    plan: Plan, cfg: Config, path_check: PathCheck | None = None, route: LegRouter | None = None
) -> tuple[list[BuiltMission], LocalFrame]:
    """Build, split and validate the missions of a plan without writing anything.

    Raises
    ------
    MissionValidationError
        Naming the mission, item, waypoint and rule of every failed check.
    """
    frame = _check_site(plan, cfg)
    stops, dropped = tour_stops(plan, cfg)
    for d in dropped:
        log.warning("view %s dropped from the mission: %s", d["id"], d["reason"])
    if not any(s.view_id is not None for s in stops):
        raise MissionValidationError(
            "the plan has no view the gimbal can take; check gimbal.pitch_min_deg / pitch_max_deg"
        )
    missions = build_missions(stops, cfg, frame, plan.home_enu_m, path_check, route)
    names = mission_names(len(missions))
    for m, name in zip(missions, names, strict=True):
        m.dropped_views = dropped
        validate_mission(m, cfg, frame, name=f"{name}.plan", path_check=path_check)
    return missions, frame


def distance_band(plan: Plan) -> dict[str, float] | None:
    """The d +- eps_d a plan's views were planned in (its ``params.resolved``), for the
    mission's ``avrMission.distanceBand``; None for a plan without one (a survey)."""
    resolved = plan.params.get("resolved")
    if not isinstance(resolved, dict):
        return None
    try:
        d, eps = float(resolved["d_m"]), float(resolved["eps_d_m"])
    except (KeyError, TypeError, ValueError):
        return None
    if not (math.isfinite(d) and math.isfinite(eps) and d > 0 and eps >= 0):
        return None
    return {"d_m": d, "eps_d_m": eps}


def mission_file_band(
    path: str | Path, view_ids: Sequence[int | None] | None = None
) -> dict[str, float] | None:
    """The band of a ``.plan`` on disk: its ``avrMission.distanceBand``, else (a mission
    written before missions carried it) the band of the plan.json beside it where that is the
    plan it was exported from (``avrMission.planSha256``); None where neither says, or where
    ``view_ids`` (the photos a log says it flew) are not the file's photos."""
    p = Path(path)
    try:
        raw = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    avr = raw.get("avrMission") if isinstance(raw, dict) else None
    if not isinstance(avr, dict):
        return None
    if view_ids is not None and avr.get("photoViewIds") != list(view_ids):
        return None
    band = avr.get("distanceBand")
    if isinstance(band, dict):
        return dict(band)
    plan_json = p.parent / "plan.json"
    if not plan_json.is_file():
        return None
    try:
        plan = Plan.read(plan_json)
    except (AvrMissionError, OSError, ValueError):
        return None
    return distance_band(plan) if plan_sha256(plan) == avr.get("planSha256") else None


def _fence_lat_lon(cfg: Config, frame: LocalFrame) -> list[tuple[float, float]] | None:
    site = cfg.site
    if site.geofence_latlon_deg:
        return [(float(a), float(b)) for a, b in site.geofence_latlon_deg]
    if site.geofence_enu_m:
        en = np.asarray(site.geofence_enu_m, dtype=np.float64)
        g = frame.enu_to_geodetic(np.column_stack([en, np.zeros(len(en))]))
        return [(float(a), float(b)) for a, b in g[:, :2]]
    return None


def write_missions(
    plan: Plan,
    cfg: Config,
    out_dir: str | Path,
    path_check: PathCheck | None = None,
    route: LegRouter | None = None,
) -> list[Path]:
    """Validate the plan's missions, then write ``.plan``, ``.waypoints``, ``.kml`` and
    ``.kmz`` (DJI WPML) files.

    One mission gives ``mission.plan``, ``mission.waypoints``, ``mission.kml``,
    ``mission.kmz``; a tour split for the flight-time budget gives ``mission_1.*`` ..
    ``mission_n.*``, the KMZ of each the same mission as its ``.plan``. All files appear
    together (staged, then renamed); mission files of an earlier export in ``out_dir`` that
    this one does not replace are removed, so no stale mission is left next to the new ones.

    Parameters
    ----------
    route : optional ``(a, b) -> intermediate points``, a safe leg between two points; used
        for the legs from and to home that splitting adds (default: over the top when
        ``path_check`` blocks the straight leg)
    path_check : optional ``(enu (n, 3) float) -> [(waypoint index, rule), ...]``
        Clearance check of the flown path on the proxy (the planner passes
        ``safety.check_path``).

    Returns
    -------
    list of Path
        The written files, mission by mission (.plan, .waypoints, .kml, .kmz).

    Raises
    ------
    MissionValidationError
        A check failed (DJI WPML's limits included); nothing is written.
    """
    out = Path(out_dir)
    missions, frame = prepare_missions(plan, cfg, path_check, route)
    sha = plan_sha256(plan)
    band = distance_band(plan)
    fence = _fence_lat_lon(cfg, frame)
    names = mission_names(len(missions))
    dji = cfg.dji.preset != "none"
    kmz = [kmz_bytes(m, cfg, frame, name) for m, name in zip(missions, names, strict=True) if dji]
    written: list[Path] = []
    with StagedDir(out, stale=MISSION_FILE) as stage:
        for m, name in zip(missions, names, strict=True):
            write_plan(
                stage.path / f"{name}.plan",
                m,
                cruise_speed_m_s=cfg.planning.cruise_speed_m_s,
                geofence_lat_lon_deg=fence,
                plan_sha256=sha,
                band=band,
            )
            write_wpl(stage.path / f"{name}.waypoints", m.items, m.home_lat_lon_amsl)
            title = name if m.count == 1 else f"{name} ({m.index} of {m.count})"
            write_kml(stage.path / f"{name}.kml", m, frame, title)
            if dji:
                write_kmz(stage.path / f"{name}.kmz", kmz[m.index - 1])
            written += [out / f"{name}{s}" for s in SUFFIXES if dji or s != ".kmz"]
    total = sum(m.estimated_flight_time_s for m in missions)
    log.info(
        "wrote %d mission(s), %d photos, estimated %.0f s in all",
        len(missions),
        sum(len(m.photo_view_ids) for m in missions),
        total,
    )
    return written
