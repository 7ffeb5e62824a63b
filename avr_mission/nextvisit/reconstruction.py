"""What the next visit reads from a reconstruction folder (``docs/CONTRACTS.md`` section 2).

- ``RECON/proxy.ply``: the proxy mesh in ENU metres with the reconstruction's evidence per
  face (:data:`EVIDENCE_PROPS`).
- ``RECON/report.json``: the origin, the photos' camera and every photo taken (registered or
  not) with its logged position prior.
- ``VISIT/photos.json`` of each visit the report lists: the logged camera attitude of every
  photo (``prior_yaw_deg``, ``prior_pitch_deg``).
- ``VISIT/<its log>`` (photos.json's ``log``): the flight's metadata, for the distance band
  its mission was planned in (``distance_band``, from the mission's
  ``avrMission.distanceBand``); a visit without it (a survey, a log not kept) has none.

The views that count are the photos actually taken, at their logged poses (what a real flight
knows for every photo), not the plan they were flown from.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission import mesh
from avr_mission.config import CameraConfig, Config
from avr_mission.errors import MeshError, NextVisitError
from avr_mission.fileio import read_json
from avr_mission.geo import Origin
from avr_mission.raycast import SceneIndex
from avr_mission.recon import REPORT_FORMAT
from avr_mission.recon.proxy import DENSE_PROPS, EVIDENCE_PROPS, face_properties

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

ORIGIN_TOLERANCE_M = 0.05
"""Largest offset between the reconstruction's origin and the config's site origin."""


@dataclass(frozen=True)
class CapturedViews:
    """The photos taken so far, as views of the quality model.

    Attributes
    ----------
    positions_enu_m : (n, 3) float
        Logged camera positions, ENU metres.
    looks_enu : (n, 3) float
        Unit optical axes from the logged yaw and pitch, ENU.
    visit : (n,) int
        Index of the visit (in ``visit_names``) each photo belongs to.
    registered : (n,) bool
        Whether the reconstruction registered the photo.
    """

    names: list[str]
    positions_enu_m: FloatArray
    looks_enu: FloatArray
    visit: NDArray[np.int64]
    registered: NDArray[np.bool_]
    visit_names: list[str]
    camera: CameraConfig
    """The photos' pinhole camera (from report.json), which bounds what each photo saw."""
    visit_bands: list[tuple[float, float] | None] = field(default_factory=list)
    """Per visit, the (d, eps_d) in metres its mission was planned in; None where the visit's
    flight log does not say (a survey, another tool's mission, no log kept)."""

    def last_band(self) -> tuple[int, float, float] | None:
        """(visit index, d, eps_d) of the latest visit that has a planned band."""
        for k in range(len(self.visit_bands) - 1, -1, -1):
            band = self.visit_bands[k]
            if band is not None:
                return k, band[0], band[1]
        return None


@dataclass
class Reconstruction:
    """A reconstruction folder, read and checked."""

    folder: Path
    report: dict[str, Any]
    proxy_path: Path
    views: CapturedViews


def read_reconstruction(folder: str | Path, cfg: Config) -> Reconstruction:
    """Read ``report.json`` and the captured views of a reconstruction folder.

    Raises
    ------
    NextVisitError
        Missing or malformed report.json or proxy.ply, an origin other than the config's, no
        photos, or a photo whose logged attitude cannot be found.
    """
    root = Path(folder)
    if not root.is_dir():
        raise NextVisitError(
            f"{root}: not a reconstruction folder; give the --out folder of `avr-mission "
            "reconstruct`"
        )
    report_path = root / "report.json"
    report = read_json(
        report_path, NextVisitError, f"missing; run `avr-mission reconstruct` into {root} first"
    )
    if not isinstance(report, dict) or report.get("format") != REPORT_FORMAT:
        raise NextVisitError(
            f"{report_path}: not an avr-mission reconstruction report (format "
            f"{report.get('format') if isinstance(report, dict) else None!r}, expected "
            f"{REPORT_FORMAT!r})"
        )
    proxy_path = root / "proxy.ply"
    if not proxy_path.is_file():
        raise NextVisitError(
            f"{proxy_path}: missing; the reconstruction has no proxy mesh, re-run "
            "`avr-mission reconstruct`"
        )
    _check_origin(report, report_path, cfg)
    views = _captured_views(report, report_path)
    return Reconstruction(folder=root, report=report, proxy_path=proxy_path, views=views)


def _check_origin(report: dict[str, Any], where: Path, cfg: Config) -> None:
    """The reconstruction's ENU frame must be the config's, or the missions would be offset."""
    o = report.get("origin")
    try:
        lat, lon, alt = float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_amsl_m"])  # type: ignore[index]
    except (TypeError, KeyError, ValueError):
        raise NextVisitError(
            f"{where}: 'origin' must hold lat_deg, lon_deg and alt_amsl_m"
        ) from None
    site = Origin.from_site(cfg.site)
    north_m = math.radians(lat - site.latitude_deg) * 6_371_000.0
    east_m = math.radians(lon - site.longitude_deg) * 6_371_000.0 * math.cos(math.radians(lat))
    up_m = alt - site.height_amsl_m
    if math.sqrt(north_m**2 + east_m**2 + up_m**2) > ORIGIN_TOLERANCE_M:
        raise NextVisitError(
            f"{where}: the reconstruction's origin ({lat:.7f}, {lon:.7f}, {alt:.2f} m AMSL) is "
            f"not the site origin of {cfg.source} ({site.latitude_deg:.7f}, "
            f"{site.longitude_deg:.7f}, {site.height_amsl_m:.2f} m AMSL); plan the next visit "
            "with the config the earlier visits were flown with"
        )


def photo_camera(report: dict[str, Any], where: Path) -> CameraConfig:
    """The photos' pinhole camera from report.json's ``camera``."""
    cam = report.get("camera")
    try:
        w, h, fx = int(cam["width_px"]), int(cam["height_px"]), float(cam["fx_px"])  # type: ignore[index]
    except (TypeError, KeyError, ValueError):
        raise NextVisitError(f"{where}: 'camera' must hold width_px, height_px and fx_px") from None
    if w <= 0 or h <= 0 or fx <= 0:
        raise NextVisitError(f"{where}: camera width_px, height_px and fx_px must be > 0")
    hfov = math.degrees(2.0 * math.atan(w / (2.0 * fx)))
    return CameraConfig(image_width_px=w, image_height_px=h, hfov_deg=hfov)


def _visit_folder(entry: str, report_path: Path) -> Path:
    """A visit folder as report.json names it: as written, else next to the reconstruction."""
    p = Path(entry)
    if p.is_dir() or p.is_absolute():
        return p
    for base in (report_path.parent, report_path.parent.parent):
        if (base / p).is_dir():
            return base / p
    return p


def _photo_priors(visit: Path) -> dict[str, dict[str, Any]]:
    """``photos.json`` entries of a visit by photo file name (empty when it is missing)."""
    manifest = visit / "photos.json"
    try:
        raw = json.loads(manifest.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as exc:
        raise NextVisitError(f"{manifest}: not readable JSON ({exc})") from None
    photos = raw.get("photos") if isinstance(raw, dict) else None
    if not isinstance(photos, list):
        raise NextVisitError(f"{manifest}: no 'photos' list; re-render the visit")
    return {str(p.get("name")): p for p in photos if isinstance(p, dict)}


def _visit_band(visit: Path) -> tuple[float, float] | None:
    """The (d, eps_d) a visit's mission was planned in, from its flight log's metadata
    (photos.json's ``log``); None where the visit has no log or the log no band."""
    from avr_mission.errors import FlightLogError
    from avr_mission.flight.log import read_flight_log
    from avr_mission.flight.schemas import METADATA_NAME

    try:
        raw = json.loads((visit / "photos.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    name = raw.get("log") if isinstance(raw, dict) else None
    if not isinstance(name, str) or not (visit / name).is_file():
        return None
    try:
        meta = read_flight_log(visit / name).metadata.get(METADATA_NAME, {})
    except FlightLogError as exc:
        log.warning("%s: %s; its distance band is not known", visit / name, exc)
        return None
    band = meta.get("distance_band")
    if not isinstance(band, dict) and isinstance(meta.get("mission_path"), str):
        from avr_mission.export import mission_file_band

        flown = meta.get("planned_photos")
        ids = [x.get("view_id") for x in flown] if isinstance(flown, list) else None
        band = mission_file_band(meta["mission_path"], ids)  # a log from before logs said it
    try:
        d, eps = float(band["d_m"]), float(band["eps_d_m"])  # type: ignore[index]
    except (KeyError, TypeError, ValueError):
        return None
    return (d, eps) if math.isfinite(d) and math.isfinite(eps) and d > 0 and eps >= 0 else None


def _logged_attitude(prior: dict[str, Any] | None) -> tuple[float, float] | None:
    """(yaw, pitch) in degrees of a photos.json entry; None where either is missing, null
    (``render`` writes null where the log had no heading or gimbal pitch) or not finite."""
    if prior is None:
        return None
    try:
        yaw, pitch = float(prior["prior_yaw_deg"]), float(prior["prior_pitch_deg"])
    except (KeyError, TypeError, ValueError):
        return None
    return (yaw, pitch) if math.isfinite(yaw) and math.isfinite(pitch) else None


def _captured_views(report: dict[str, Any], where: Path) -> CapturedViews:
    camera = photo_camera(report, where)
    visits = report.get("visits")
    images = report.get("images")
    if not isinstance(visits, list) or not visits or not isinstance(images, list):
        raise NextVisitError(f"{where}: 'visits' and 'images' must be non-empty lists")
    if not images:
        raise NextVisitError(f"{where}: lists no photos; nothing was captured")
    folders = [_visit_folder(str(v), where) for v in visits]
    priors = [_photo_priors(f) for f in folders]
    names: list[str] = []
    pos: list[list[float]] = []
    looks: list[FloatArray] = []
    visit_idx: list[int] = []
    registered: list[bool] = []
    for i, im in enumerate(images):
        try:
            name = str(im["name"])
            k = int(im["visit"])
            p = [float(x) for x in im["prior_position_enu_m"]]
        except (TypeError, KeyError, ValueError):
            raise NextVisitError(
                f"{where}: images[{i}] needs name, visit and prior_position_enu_m"
            ) from None
        if not 0 <= k < len(visits) or len(p) != 3 or not all(map(math.isfinite, p)):
            raise NextVisitError(
                f"{where}: images[{i}] ({name}): visit {k} or position {p} is not valid"
            )
        prior = priors[k].get(Path(name).name)
        attitude = _logged_attitude(prior)
        if attitude is not None:
            look = _look(*attitude)
        elif im.get("registered") and im.get("R_enu_from_cam") is not None:
            look = np.asarray(im["R_enu_from_cam"], dtype=np.float64)[:, 2]
        elif prior is not None:
            raise NextVisitError(
                f"{folders[k] / 'photos.json'}: {Path(name).name} has no logged attitude "
                f"(prior_yaw_deg {prior.get('prior_yaw_deg')!r}, prior_pitch_deg "
                f"{prior.get('prior_pitch_deg')!r}: the flight log had no heading or gimbal "
                "pitch at its capture) and it did not register; drop the photo from the "
                "visit or reconstruct with it registered"
            )
        else:
            raise NextVisitError(
                f"{where}: images[{i}] ({name}): its logged attitude is not in "
                f"{folders[k] / 'photos.json'}; keep the visit folders where the "
                "reconstruction found them"
            )
        names.append(name)
        pos.append(p)
        looks.append(look / np.linalg.norm(look))
        visit_idx.append(k)
        registered.append(bool(im.get("registered", False)))
    return CapturedViews(
        names=names,
        positions_enu_m=np.asarray(pos, dtype=np.float64),
        looks_enu=np.asarray(looks, dtype=np.float64),
        visit=np.asarray(visit_idx, dtype=np.int64),
        registered=np.asarray(registered, dtype=bool),
        visit_names=[f.name for f in folders],
        camera=camera,
        visit_bands=[_visit_band(f) for f in folders],
    )


def _look(yaw_deg: float, pitch_deg: float) -> FloatArray:
    """Unit optical axis in ENU from a heading (clockwise from north) and pitch (down < 0)."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    return np.array([math.sin(y) * math.cos(p), math.cos(y) * math.cos(p), math.sin(p)])


def read_face_evidence(path: Path) -> tuple[trimesh.Trimesh, dict[str, FloatArray]]:
    """The proxy as stored and its per-face evidence, in the file's face order.

    Raises
    ------
    NextVisitError
        When the PLY has none of :data:`EVIDENCE_PROPS` as face properties.
    """
    try:
        raw = trimesh.load(str(path), file_type="ply", process=False)
    except Exception as exc:  # trimesh raises many types for corrupt files
        raise NextVisitError(f"{path}: cannot read the PLY file ({type(exc).__name__})") from None
    if not isinstance(raw, trimesh.Trimesh) or len(raw.faces) == 0:
        raise NextVisitError(f"{path}: holds no triangle mesh; re-run `avr-mission reconstruct`")
    data, names = face_properties(raw)
    missing = [k for k in EVIDENCE_PROPS if k not in names]
    if missing:
        raise NextVisitError(
            f"{path}: face properties {', '.join(missing)} are missing; this is not a proxy "
            "written by `avr-mission reconstruct`"
        )
    props = {
        k: np.asarray(data[k], dtype=np.float64).reshape(len(raw.faces)) for k in EVIDENCE_PROPS
    }
    for k in DENSE_PROPS:  # a dense proxy's (``unobserved``: the frontier, recon.frontier)
        if k in names:
            props[k] = np.asarray(data[k], dtype=np.float64).reshape(len(raw.faces))
    for k, v in props.items():
        if not np.isfinite(v).all():
            raise NextVisitError(f"{path}: face property {k} has NaN or infinite values")
    return raw, props


def load_proxy(path: Path, edge_m: float) -> tuple[trimesh.Trimesh, dict[str, FloatArray]]:
    """The proxy, validated and remeshed to ``edge_m`` as the planner does, with the evidence
    carried to every face of the result (each face takes the evidence of the stored face it
    lies on)."""
    raw, props = read_face_evidence(path)
    try:
        proxy = mesh.prepare_proxy(mesh.load_mesh(path), edge_m)
    except MeshError as exc:
        raise NextVisitError(str(exc)) from None
    raw_index = SceneIndex(
        trimesh.Trimesh(vertices=raw.vertices, faces=raw.faces, process=False, validate=False)
    )
    _, parent = raw_index.closest_faces(proxy.triangles_center)
    return proxy, {k: v[parent] for k, v in props.items()}
