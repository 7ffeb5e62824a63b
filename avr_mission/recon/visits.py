"""Visit folders as ``reconstruct`` reads them (``docs/CONTRACTS.md`` section 1).

A visit is ``VISIT/photos.json`` plus the JPEGs under ``VISIT/photos/``. Reconstruction uses
only what a real flight knows: the photos, the camera intrinsics and the logged pose priors
(``prior_*``). The ``render_*`` poses and ``truth/`` maps are for ``evaluate`` only.

Everything is checked before any work starts, so bad input fails fast with the file named and
nothing written.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, UnidentifiedImageError

from avr_mission.errors import VisitError
from avr_mission.geo import LocalFrame, Origin
from avr_mission.render.camera import Intrinsics

log = logging.getLogger(__name__)

PHOTOS_FORMAT = "avr-mission photos 1"
ORIGIN_TOLERANCE_M = 0.05
"""Largest distance between two visits' origins for them to share one ENU frame."""
GPS_TOLERANCE_M = 2.0
"""Largest distance between a photo's EXIF GPS position and its logged prior in photos.json
(both come from the flight log; farther means the photo is not the one the manifest lists)."""


@dataclass(frozen=True)
class Photo:
    """One photo of a visit, as the database and the report name it."""

    name: str
    """``<visit folder name>/IMG_00001.jpg``: unique across the visits of one database."""
    file: Path
    visit: int
    """Index of the visit in the reconstruction's visit list."""
    prior_position_enu_m: tuple[float, float, float]
    entry: dict[str, Any]
    """The photo's photos.json entry as written (``render_*`` and ``depth`` for evaluate)."""


@dataclass(frozen=True)
class Visit:
    """A checked visit folder."""

    folder: Path
    manifest: dict[str, Any]
    origin: Origin
    camera: Intrinsics
    photos: list[Photo]

    @property
    def name(self) -> str:
        return self.folder.name


def _load_manifest(folder: Path) -> dict[str, Any]:
    if not folder.is_dir():
        raise VisitError(
            f"{folder}: visit folder not found; give the folder `fly` or `render` wrote"
        )
    manifest = folder / "photos.json"
    if not manifest.is_file():
        hint = (
            f"render its photos first: avr-mission render {folder / 'flight.mcap'} --scene TRUE.ply"
            if (folder / "flight.mcap").is_file()
            else "it holds no photos.json; fly or render the visit first"
        )
        raise VisitError(f"{manifest}: missing; {hint}")
    try:
        raw = json.loads(manifest.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise VisitError(f"{manifest}: not readable JSON ({exc}); render the visit again") from None
    if not isinstance(raw, dict) or raw.get("format") != PHOTOS_FORMAT:
        got = raw.get("format") if isinstance(raw, dict) else None
        raise VisitError(f"{manifest}: format {got!r}, expected {PHOTOS_FORMAT!r}")
    return raw


def _camera(raw: dict[str, Any], manifest: Path) -> Intrinsics:
    cam = raw.get("camera")
    try:
        camera = Intrinsics(
            width_px=int(cam["width_px"]),  # type: ignore[index]
            height_px=int(cam["height_px"]),  # type: ignore[index]
            fx_px=float(cam["fx_px"]),  # type: ignore[index]
            fy_px=float(cam["fy_px"]),  # type: ignore[index]
            cx_px=float(cam["cx_px"]),  # type: ignore[index]
            cy_px=float(cam["cy_px"]),  # type: ignore[index]
        )
    except (TypeError, KeyError, ValueError):
        raise VisitError(
            f"{manifest}: 'camera' must hold width_px, height_px, fx_px, fy_px, cx_px, cy_px"
        ) from None
    if cam.get("model", "PINHOLE") != "PINHOLE":  # type: ignore[union-attr]
        raise VisitError(f"{manifest}: camera model {cam.get('model')!r}; only PINHOLE is read")  # type: ignore[union-attr]
    values = [camera.fx_px, camera.fy_px, camera.cx_px, camera.cy_px]
    if (
        camera.width_px <= 0
        or camera.height_px <= 0
        or not all(math.isfinite(v) and v > 0 for v in values)
    ):
        raise VisitError(f"{manifest}: camera sizes and intrinsics must be finite and > 0")
    return camera


def _origin(raw: dict[str, Any], manifest: Path) -> Origin:
    o = raw.get("origin")
    try:
        return Origin(float(o["lat_deg"]), float(o["lon_deg"]), float(o["alt_amsl_m"]))  # type: ignore[index]
    except (TypeError, KeyError, ValueError):
        raise VisitError(
            f"{manifest}: 'origin' must hold lat_deg, lon_deg and alt_amsl_m"
        ) from None


def _jpeg_facts(path: Path) -> tuple[tuple[int, int], tuple[float, float, float] | None]:
    """Pixel size and EXIF GPS (latitude_deg, longitude_deg, alt_amsl_m) of a JPEG (read with
    Pillow; None without GPS)."""
    try:
        with Image.open(path) as im:
            if im.format != "JPEG":
                raise VisitError(f"{path}: not a JPEG ({im.format}); photos must be JPEGs")
            gps = im.getexif().get_ifd(0x8825)
            size = (int(im.width), int(im.height))
    except (OSError, UnidentifiedImageError) as exc:
        raise VisitError(f"{path}: cannot read the photo ({exc}); re-render the visit") from None
    try:
        lat = sum(float(v) / 60**i for i, v in enumerate(gps[2])) * (-1 if gps[1] == "S" else 1)
        lon = sum(float(v) / 60**i for i, v in enumerate(gps[4])) * (-1 if gps[3] == "W" else 1)
        alt = float(gps.get(6, 0.0)) * (-1 if gps.get(5) in (1, b"\x01") else 1)
    except (KeyError, TypeError, ValueError, ZeroDivisionError):
        return size, None
    return size, (lat, lon, alt)


def read_visit(folder: str | Path, visit_index: int = 0) -> Visit:
    """Read and check one visit folder.

    Raises
    ------
    VisitError
        No folder or photos.json, a malformed manifest, no captures, a listed photo missing, a
        photo whose size is not the manifest's camera, or JPEGs the manifest does not list.
    """
    root = Path(folder)
    raw = _load_manifest(root)
    manifest = root / "photos.json"
    camera = _camera(raw, manifest)
    origin = _origin(raw, manifest)
    frame = LocalFrame(origin)
    entries = raw.get("photos")
    if not isinstance(entries, list):
        raise VisitError(f"{manifest}: no 'photos' list; render the visit again")
    if not entries:
        raise VisitError(
            f"{manifest}: the visit has no captures (its flight log recorded no photo); "
            "fly the mission again or drop this visit"
        )
    photos: list[Photo] = []
    seen: set[str] = set()
    for i, e in enumerate(entries):
        where = f"{manifest}: photos[{i}]"
        if not isinstance(e, dict) or not isinstance(e.get("name"), str):
            raise VisitError(f"{where}: each photo needs a 'name'")
        name = e["name"]
        if name in seen or Path(name).name != name:
            raise VisitError(f"{where}: photo name {name!r} is repeated or not a plain file name")
        seen.add(name)
        try:
            prior = tuple(float(v) for v in e["prior_position_enu_m"])
        except (KeyError, TypeError, ValueError):
            prior = ()
        if len(prior) != 3 or not all(math.isfinite(v) for v in prior):
            raise VisitError(f"{where} ({name}): 'prior_position_enu_m' must be 3 finite numbers")
        file = root / "photos" / name
        if not file.is_file():
            raise VisitError(
                f"{file}: missing, but {manifest.name} lists it; render the visit again"
            )
        size, gps = _jpeg_facts(file)
        if size != (camera.width_px, camera.height_px):
            raise VisitError(
                f"{file}: {size[0]}x{size[1]} pixels, but {manifest.name} says "
                f"{camera.width_px}x{camera.height_px}; the photos do not match the manifest, "
                "render the visit again"
            )
        if gps is not None:
            off_m = float(np.linalg.norm(frame.latlon_amsl_to_enu([gps])[0] - prior))
            if off_m > GPS_TOLERANCE_M:
                raise VisitError(
                    f"{file}: its EXIF GPS position is {off_m:.1f} m from the logged position "
                    f"of {name} in {manifest.name}; the photos do not match the log, render "
                    "the visit again"
                )
        photos.append(
            Photo(
                name=f"{root.name}/{name}",
                file=file,
                visit=visit_index,
                prior_position_enu_m=(prior[0], prior[1], prior[2]),
                entry=e,
            )
        )
    listed = {p.file.name for p in photos}
    extra = sorted(
        p.name
        for p in (root / "photos").iterdir()
        if p.suffix.lower() in (".jpg", ".jpeg") and p.name not in listed
    )
    if extra:
        raise VisitError(
            f"{root / 'photos' / extra[0]}: not in {manifest} ({len(extra)} unlisted photo(s)); "
            "the photos do not match the manifest, render the visit again"
        )
    return Visit(folder=root, manifest=raw, origin=origin, camera=camera, photos=photos)


def read_visits(folders: list[Path]) -> list[Visit]:
    """Read several visits that share one ENU frame and one camera.

    Raises
    ------
    VisitError
        Any visit's error, two visits with the same folder name (the database names photos
        ``<visit>/<photo>``), origins more than :data:`ORIGIN_TOLERANCE_M` apart, or different
        cameras.
    """
    if not folders:
        raise VisitError("no visit folder given; pass at least one VISIT folder")
    visits = [read_visit(f, i) for i, f in enumerate(folders)]
    names = [v.name for v in visits]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise VisitError(
                f"{visits[i].folder}: another visit is also named {n!r}; photos are stored as "
                "<visit folder name>/<photo>, so give each visit its own folder name"
            )
    frame = LocalFrame(visits[0].origin)
    for v in visits[1:]:
        o = v.origin
        off = frame.latlon_amsl_to_enu(
            np.array([[o.latitude_deg, o.longitude_deg, o.height_amsl_m]])
        )
        if float(np.linalg.norm(off)) > ORIGIN_TOLERANCE_M:
            raise VisitError(
                f"{v.folder / 'photos.json'}: origin is {float(np.linalg.norm(off)):.2f} m from "
                f"{visits[0].folder / 'photos.json'}'s; visits must share the mission's ENU frame"
            )
        if v.camera != visits[0].camera:
            raise VisitError(
                f"{v.folder / 'photos.json'}: camera {v.camera} differs from "
                f"{visits[0].folder / 'photos.json'}'s; all visits must use one camera"
            )
    return visits
