"""``replay``: a flight log back into numbers, files and a picture.

:func:`load_timeline` rebuilds the log's timeline as arrays (poses, captures, gimbal, events)
for the post-flight stages; :func:`summarize` measures the flight against the plan that the log
records (its planned photos, derived from the uploaded items); :func:`replay` writes
``summary.json``, the flown track as GeoJSON, KML and CSV, and ``flight.png`` (planned vs
flown). Errors are recomputed here from the logged capture positions and angles, independently
of the executor's own bookkeeping: horizontal from latitude/longitude, vertical in the mission's
altitude reference (relative to home, or AMSL), gimbal as the angle between optical axes.
"""

from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from avr_mission.fileio import StagedDir
from avr_mission.flight.captures import GIMBAL_TOLERANCE_DEG, axis_angle_deg
from avr_mission.flight.items import PlannedPhoto
from avr_mission.flight.log import FlightLog, read_flight_log
from avr_mission.flight.schemas import METADATA_NAME, RESULT_METADATA_NAME
from avr_mission.geo import LocalFrame, Origin

FloatArray = NDArray[np.float64]


@dataclass
class Timeline:
    """A flight log as arrays. Times are unix nanoseconds (``*_t_ns``, int64)."""

    path: Path
    complete: bool
    """The log was closed cleanly (False: recovered from a crash)."""
    metadata: dict[str, Any]
    """The flight's metadata record (mission hash, origin, config, planned photos...)."""
    result: dict[str, Any]
    """The result record written at the end (empty for a crashed flight)."""
    origin: Origin | None
    planned: list[PlannedPhoto]
    pose_t_ns: NDArray[np.int64]
    position_enu_m: FloatArray
    """(n, 3) float, ENU metres."""
    orientation_xyzw: FloatArray
    """(n, 4) float, vehicle FLU body in ENU."""
    fix_t_ns: NDArray[np.int64]
    fix_lat_lon_alt: FloatArray
    """(m, 3) float: latitude_deg, longitude_deg, alt_amsl_m."""
    gimbal_t_ns: NDArray[np.int64]
    gimbal_pitch_deg: FloatArray
    gimbal_yaw_deg: FloatArray
    captures: list[dict[str, Any]]
    """Every ``/camera/capture`` payload, in time order (``t_ns`` added)."""
    events: list[tuple[int, str, str]]
    """(t_ns, kind, text) of ``/events``."""
    link: list[tuple[int, bool]]
    battery: list[tuple[int, float | None]]
    flight_modes: list[tuple[int, str]]
    in_air: list[tuple[int, bool]] = field(default_factory=list)
    """(t_ns, in_air) where the telemetry reported it."""

    @property
    def airborne_s(self) -> float | None:
        """Time in the air, take-off to landing, in the vehicle's seconds: wall time times the
        simulator's speed factor for a simulated flight (``sitl`` and ``speed_factor`` in the
        metadata); None when the log never saw the vehicle land after taking off."""
        total_ns, up = 0, None
        for t, flying in self.in_air:
            if flying and up is None:
                up = t
            elif not flying and up is not None:
                total_ns += t - up
                up = None
        if total_ns == 0 or up is not None:
            return None
        speed = self.metadata.get("speed_factor") if self.metadata.get("sitl") else None
        return total_ns / 1e9 * (float(speed) if speed else 1.0)

    @property
    def capture_t_ns(self) -> NDArray[np.int64]:
        return np.array([c["t_ns"] for c in self.captures], dtype=np.int64)

    @property
    def capture_position_enu_m(self) -> FloatArray:
        """(k, 3) float, ENU metres, every capture."""
        return np.array([c["position_enu_m"] for c in self.captures], dtype=np.float64).reshape(
            -1, 3
        )

    @property
    def capture_view_id(self) -> NDArray[np.int64]:
        """(k,) int, the planned view id of every capture (-1: none)."""
        return np.array(
            [-1 if c.get("view_id") is None else c["view_id"] for c in self.captures],
            dtype=np.int64,
        )


def load_timeline(log: str | Path | FlightLog) -> Timeline:
    """Rebuild a flight log's timeline (also from a truncated log)."""
    fl = log if isinstance(log, FlightLog) else read_flight_log(log)
    meta = fl.metadata.get(METADATA_NAME, {})
    origin = Origin.from_json(meta["origin"]) if isinstance(meta.get("origin"), dict) else None
    planned = [PlannedPhoto.from_json(p) for p in meta.get("planned_photos", [])]
    poses = fl.topic("/vehicle/pose")
    pos = np.array(
        [[m["pose"]["position"][k] for k in "xyz"] for _, m in poses], dtype=np.float64
    ).reshape(-1, 3)
    ori = np.array(
        [[m["pose"]["orientation"][k] for k in "xyzw"] for _, m in poses], dtype=np.float64
    ).reshape(-1, 4)
    fixes = fl.topic("/vehicle/fix")
    gim = fl.topic("/gimbal/attitude")
    return Timeline(
        path=fl.path,
        complete=fl.complete,
        metadata=meta,
        result=fl.metadata.get(RESULT_METADATA_NAME, {}),
        origin=origin,
        planned=planned,
        pose_t_ns=np.array([t for t, _ in poses], dtype=np.int64),
        position_enu_m=pos,
        orientation_xyzw=ori,
        fix_t_ns=np.array([t for t, _ in fixes], dtype=np.int64),
        fix_lat_lon_alt=np.array(
            [[m["latitude"], m["longitude"], m["altitude"]] for _, m in fixes], dtype=np.float64
        ).reshape(-1, 3),
        gimbal_t_ns=np.array([t for t, _ in gim], dtype=np.int64),
        gimbal_pitch_deg=np.array([m["pitch_deg"] for _, m in gim], dtype=np.float64),
        gimbal_yaw_deg=np.array([m["yaw_deg"] for _, m in gim], dtype=np.float64),
        captures=[{**m, "t_ns": t} for t, m in fl.topic("/camera/capture")],
        events=[(t, m.get("kind", ""), m.get("text", "")) for t, m in fl.topic("/events")],
        link=[(t, bool(m.get("connected"))) for t, m in fl.topic("/link/state")],
        battery=[(t, m.get("remaining_percent")) for t, m in fl.topic("/vehicle/battery")],
        flight_modes=[(t, m.get("flight_mode", "")) for t, m in fl.topic("/vehicle/flight_mode")],
        in_air=[
            (t, bool(m["in_air"]))
            for t, m in fl.topic("/vehicle/flight_mode")
            if isinstance(m.get("in_air"), bool)
        ],
    )


@dataclass
class PhotoCheck:
    """One planned photo against its best capture."""

    planned_photo: int
    view_id: int | None
    taken: bool
    captures: int
    """Good captures of it in this log (more than one is a duplicate)."""
    previously_taken: bool
    position_error_m: float | None
    horizontal_error_m: float | None
    vertical_error_m: float | None
    gimbal_error_deg: float | None


@dataclass
class ReplaySummary:
    """What :func:`summarize` measured."""

    log: str
    complete_log: bool
    duration_s: float
    """Wall-clock length of the log."""
    airborne_s: float | None
    """Take-off to landing in the vehicle's seconds (see :attr:`Timeline.airborne_s`)."""
    distance_m: float
    photos_planned: int
    photos_taken: int
    """Planned photos with a good capture in this log or the logs it resumed."""
    captures: int
    duplicates: int
    max_position_error_m: float | None
    max_gimbal_error_deg: float | None
    pose_rate_hz: float
    max_pose_gap_s: float
    """Largest gap between poses while the link was up."""
    link_outages: int
    status: str
    photos: list[PhotoCheck] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _errors(
    cap: dict[str, Any], p: PlannedPhoto, frame: LocalFrame | None
) -> tuple[float, float, float, float | None]:
    """(3D, horizontal, vertical, gimbal) error of a capture against a planned photo."""
    if frame is not None:
        a = frame.latlon_to_en([[cap["latitude_deg"], cap["longitude_deg"]]])[0]
        b = frame.latlon_to_en([[p.latitude_deg, p.longitude_deg]])[0]
        horiz = float(np.hypot(*(a - b)))
    else:  # no origin in the log: a local flat-earth approximation
        k = 111_320.0
        horiz = math.hypot(
            (cap["latitude_deg"] - p.latitude_deg) * k,
            (cap["longitude_deg"] - p.longitude_deg) * k * math.cos(math.radians(p.latitude_deg)),
        )
    flown_alt = cap["alt_rel_m"] if p.alt_reference == "relative" else cap["alt_amsl_m"]
    vert = float(flown_alt - p.alt_m)
    gim = None
    pitch = cap.get("gimbal_pitch_deg")
    if p.gimbal_pitch_deg is not None and pitch is not None:
        gim = axis_angle_deg(
            p.camera_yaw_deg, p.gimbal_pitch_deg, cap.get("camera_yaw_deg"), float(pitch)
        )
    return math.hypot(horiz, vert), horiz, vert, gim


def _link_down_intervals(tl: Timeline) -> list[tuple[int, int]]:
    out, down = [], None
    for t, up in tl.link:
        if not up and down is None:
            down = t
        elif up and down is not None:
            out.append((down, t))
            down = None
    if down is not None:
        out.append((down, int(tl.pose_t_ns[-1]) if len(tl.pose_t_ns) else down))
    return out


def summarize(tl: Timeline, tolerance_m: float | None = None) -> ReplaySummary:
    """Measure a flight against the plan its log records."""
    frame = LocalFrame(tl.origin) if tl.origin is not None else None
    if tolerance_m is None:
        tolerance_m = float(
            tl.metadata.get("config", {}).get("flight", {}).get("capture_tolerance_m", 1.0)
        )
    previously = {int(i) for i in tl.metadata.get("previously_taken", [])}
    checks = []
    for p in tl.planned:
        best: tuple[float, float, float, float | None] | None = None
        best_good = False
        good = 0
        for c in tl.captures:
            if c.get("planned_photo") != p.index or c.get("status") == "extra":
                continue
            err = _errors(c, p, frame)
            is_good = err[0] <= tolerance_m and (err[3] is None or err[3] <= GIMBAL_TOLERANCE_DEG)
            good += is_good
            if best is None or (is_good, -err[0]) > (best_good, -best[0]):
                best, best_good = err, is_good
        checks.append(
            PhotoCheck(
                planned_photo=p.index,
                view_id=p.view_id,
                taken=good > 0 or p.index in previously,
                captures=good,
                previously_taken=p.index in previously,
                position_error_m=None if best is None else best[0],
                horizontal_error_m=None if best is None else best[1],
                vertical_error_m=None if best is None else best[2],
                gimbal_error_deg=None if best is None else best[3],
            )
        )
    t0_ns = int(tl.pose_t_ns[0]) if len(tl.pose_t_ns) else 0
    t = (tl.pose_t_ns - t0_ns).astype(np.float64) / 1e9
    pos = tl.position_enu_m
    distance = float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()) if len(pos) > 1 else 0.0
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    gaps = np.diff(t) if len(t) > 1 else np.zeros(0)
    if len(gaps):
        keep = np.ones(len(gaps), dtype=bool)
        for a, b in _link_down_intervals(tl):
            # a gap that overlaps an outage is the outage, not a logging gap
            keep &= ~((t[1:] >= (a - t0_ns) / 1e9) & (t[:-1] <= (b - t0_ns) / 1e9))
        max_gap = float(gaps[keep].max()) if keep.any() else 0.0
    else:
        max_gap = 0.0
    pos_errs = [c.position_error_m for c in checks if c.position_error_m is not None]
    gim_errs = [c.gimbal_error_deg for c in checks if c.gimbal_error_deg is not None]
    result = tl.result.get("status") if isinstance(tl.result.get("status"), str) else None
    return ReplaySummary(
        log=str(tl.path),
        complete_log=tl.complete,
        duration_s=duration,
        airborne_s=tl.airborne_s,
        distance_m=distance,
        photos_planned=len(tl.planned),
        photos_taken=sum(c.taken for c in checks),
        captures=len(tl.captures),
        duplicates=sum(max(0, c.captures - 1) for c in checks),
        max_position_error_m=max(pos_errs) if pos_errs else None,
        max_gimbal_error_deg=max(gim_errs) if gim_errs else None,
        pose_rate_hz=(len(t) - 1) / duration if duration > 0 else 0.0,
        max_pose_gap_s=max_gap,
        link_outages=len(_link_down_intervals(tl)),
        status=result or "",
        photos=checks,
    )


# ---------------------------------------------------------------- exports


def track_geojson(tl: Timeline) -> dict[str, Any]:
    """The flown track (LineString) and every capture (Points), WGS84 lon/lat/alt."""
    line = [[float(lon), float(lat), float(alt)] for lat, lon, alt in tl.fix_lat_lon_alt]
    feats: list[dict[str, Any]] = [
        {
            "type": "Feature",
            "properties": {"name": "flown track", "log": str(tl.path)},
            "geometry": {"type": "LineString", "coordinates": line},
        }
    ]
    for c in tl.captures:
        feats.append(
            {
                "type": "Feature",
                "properties": {
                    k: c.get(k)
                    for k in (
                        "capture_index",
                        "view_id",
                        "status",
                        "position_error_m",
                        "image_file",
                    )
                },
                "geometry": {
                    "type": "Point",
                    "coordinates": [c["longitude_deg"], c["latitude_deg"], c["alt_amsl_m"]],
                },
            }
        )
    return {"type": "FeatureCollection", "features": feats}


def track_kml(tl: Timeline) -> str:
    """KML of the flown track (absolute altitudes) and the captures."""
    import simplekml

    kml = simplekml.Kml(name=f"flight {tl.path.name}")
    ls = kml.newlinestring(
        name="flown track",
        coords=[(float(lon), float(lat), float(alt)) for lat, lon, alt in tl.fix_lat_lon_alt],
    )
    ls.altitudemode = simplekml.AltitudeMode.absolute
    for c in tl.captures:
        pt = kml.newpoint(
            name=f"photo {c['capture_index']} view {c.get('view_id')}",
            coords=[(c["longitude_deg"], c["latitude_deg"], c["alt_amsl_m"])],
        )
        pt.altitudemode = simplekml.AltitudeMode.absolute
        pt.description = f"status {c.get('status')}, error {c.get('position_error_m')} m"
    return str(kml.kml())


def track_csv(tl: Timeline) -> str:
    """One row per logged pose: time, ENU position and orientation."""
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["t_ns", "t_s", "east_m", "north_m", "up_m", "qx", "qy", "qz", "qw"])
    t0 = int(tl.pose_t_ns[0]) if len(tl.pose_t_ns) else 0
    for t, p, q in zip(tl.pose_t_ns, tl.position_enu_m, tl.orientation_xyzw, strict=True):
        w.writerow(
            [
                int(t),
                f"{(int(t) - t0) / 1e9:.3f}",
                *(f"{v:.3f}" for v in p),
                *(f"{v:.6f}" for v in q),
            ]
        )
    return buf.getvalue()


def plot_flight(tl: Timeline, path: Path) -> Path:
    """``flight.png``: planned photos and flown track from above, and altitude over time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    frame = LocalFrame(tl.origin) if tl.origin is not None else None
    fig, (top, side) = plt.subplots(1, 2, figsize=(13, 5.5))
    p = tl.position_enu_m
    if len(p):
        top.plot(p[:, 0], p[:, 1], "-", color="tab:blue", lw=1, label="flown")
    if frame is not None and tl.planned:
        en = frame.latlon_to_en([[q.latitude_deg, q.longitude_deg] for q in tl.planned])
        top.plot(en[:, 0], en[:, 1], "o", mfc="none", color="tab:green", label="planned photo")
    cp = tl.capture_position_enu_m
    if len(cp):
        status = np.array([str(c.get("status")) for c in tl.captures])
        ok, off = status == "ok", status == "off"
        top.plot(cp[ok, 0], cp[ok, 1], "x", color="tab:red", label="photo taken")
        if off.any():
            top.plot(
                cp[off, 0],
                cp[off, 1],
                "s",
                mfc="none",
                color="tab:orange",
                label="photo off its pose (re-flown)",
            )
        # "extra": a second report of a photo already matched (the camera component's own
        # CAMERA_IMAGE_CAPTURED beside the autopilot's), not drawn
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("east (m)")
    top.set_ylabel("north (m)")
    top.legend(loc="best", fontsize=8)
    top.set_title("planned vs flown (top view, ENU)")
    if len(p):
        t = (tl.pose_t_ns - tl.pose_t_ns[0]) / 1e9
        side.plot(t, p[:, 2], color="tab:blue", lw=1)
        if len(cp):
            side.plot((tl.capture_t_ns - tl.pose_t_ns[0]) / 1e9, cp[:, 2], "x", color="tab:red")
    side.set_xlabel("time since first pose (s, wall clock)")
    side.set_ylabel("up (m, ENU)")
    side.set_title("altitude")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def replay(log_path: str | Path, out_dir: str | Path, plot: bool = True) -> ReplaySummary:
    """Write ``summary.json``, ``track.geojson``, ``track.kml``, ``track.csv`` and (with
    ``plot``) ``flight.png`` into ``out_dir``; return the summary."""
    tl = load_timeline(log_path)
    summary = summarize(tl)
    with StagedDir(out_dir) as stage:
        d = stage.path
        (d / "summary.json").write_text(json.dumps(summary.to_json(), indent=1) + "\n")
        (d / "track.geojson").write_text(json.dumps(track_geojson(tl)) + "\n")
        (d / "track.kml").write_text(track_kml(tl))
        (d / "track.csv").write_text(track_csv(tl))
        if plot:
            plot_flight(tl, d / "flight.png")
    return summary
