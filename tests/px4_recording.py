"""The recorded PX4 flight of our own mission (../shared/px4-reference/project-mission-flight/)
reduced to per-photo figures, and the same figures for a simulated flight, so both are compared
the same way.

No tests live here; test_sim_px4_calibration and tools/bench_flight.py import it.
"""

from __future__ import annotations

import csv
import gzip
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from avr_mission.flight.captures import GIMBAL_TOLERANCE_DEG, axis_angle_deg
from avr_mission.flight.items import PlannedPhoto, planned_photos, read_mission
from avr_mission.flight.log import read_flight_log
from avr_mission.geo import LocalFrame
from avr_mission.sim.camera import Capture

SHARED = Path(os.environ.get("AVR_SHARED_DIR", Path(__file__).resolve().parents[2] / "shared"))
"""../shared beside the repository (CI), or ``$AVR_SHARED_DIR``."""
RECORDING = SHARED / "px4-reference"
FLIGHT = RECORDING / "project-mission-flight"
RECORDED_HOME_AT_TAKEOFF_AMSL_M = 487.5447
"""PX4's home from take-off on (``ulog/home_position``, update_count 2954)."""
TOLERANCE_M = 1.0
"""flight.capture_tolerance_m of the recorded flight."""


@dataclass
class PhotoFigures:
    """Per-photo errors of one flight's mission leg (the first capture of every photo item)."""

    horizontal_m: np.ndarray
    """(n,) float: distance from the planned position, horizontally."""
    vertical_vs_plan_m: np.ndarray
    """(n,) float: captured AMSL minus planned AMSL (relative altitude + plannedHomePosition)."""
    vertical_vs_home_m: np.ndarray
    """(n,) float: captured AMSL minus (relative altitude + the vehicle's home)."""
    heading_deg: np.ndarray
    """(n,) float: camera heading off the planned one, absolute."""
    axis_deg: np.ndarray
    """(n,) float: optical axis off the planned one (heading and gimbal pitch)."""
    climb_m: np.ndarray
    """(n,) float: the planned altitude change from the mission's photo before (0 for the
    first): PX4 ends a climb still below its waypoint and a descent above it."""
    home_amsl_m: float
    """The home the vehicle flew relative altitudes against."""

    def outside_tolerance(self) -> float:
        """Share of photos further than 1 m from their pose (judged against the vehicle's home)
        or aimed more than 2 deg off: what the executor does not confirm."""
        dist = np.hypot(self.horizontal_m, self.vertical_vs_home_m)
        bad = (dist > TOLERANCE_M) | (self.axis_deg > GIMBAL_TOLERANCE_DEG)
        return float(bad.mean())


def _figures(
    photos: list[PlannedPhoto],
    frame: LocalFrame,
    planned_home_amsl_m: float,
    home_amsl_m: float,
    rows: list[tuple[PlannedPhoto, float, float, float, float, float]],
) -> PhotoFigures:
    """rows: (photo, lat, lon, alt_amsl, camera_yaw_deg, gimbal_pitch_deg)."""
    h, vp, vh, hd, ax, climb = [], [], [], [], [], []
    for p, lat, lon, amsl, cam_yaw, pitch in rows:
        climb.append(p.alt_m - photos[p.index - 1].alt_m if p.index > 0 else 0.0)
        flown = frame.latlon_amsl_to_enu([lat, lon, amsl])[0]
        plan = frame.latlon_amsl_to_enu([p.latitude_deg, p.longitude_deg, p.alt_m])[0]
        h.append(math.hypot(*(flown - plan)[:2]))
        vp.append(amsl - (p.alt_m + planned_home_amsl_m))
        vh.append(amsl - (p.alt_m + home_amsl_m))
        want = p.camera_yaw_deg if p.camera_yaw_deg is not None else cam_yaw
        hd.append(abs((cam_yaw - want + 180.0) % 360.0 - 180.0))
        ax.append(axis_angle_deg(want, p.gimbal_pitch_deg or 0.0, cam_yaw, pitch))
    return PhotoFigures(
        np.array(h),
        np.array(vp),
        np.array(vh),
        np.array(hd),
        np.array(ax),
        np.array(climb),
        home_amsl_m,
    )


def recorded_figures() -> PhotoFigures:
    """The recorded flight's mission leg, from the executor's own log (``flight.mcap``)."""
    mission = read_mission(FLIGHT / "mission.plan")
    photos = planned_photos(mission.items, mission.view_ids)
    log = read_flight_log(FLIGHT / "flight.mcap")
    rows = []
    seen: set[int] = set()
    for _, c in log.topic("/camera/capture"):
        k = c.get("planned_photo")
        if c["leg"] != "mission" or c["status"] == "extra" or k is None or k in seen:
            continue
        seen.add(k)
        rows.append(
            (
                photos[k],
                c["latitude_deg"],
                c["longitude_deg"],
                c["alt_amsl_m"],
                c["camera_yaw_deg"],
                c["gimbal_pitch_deg"],
            )
        )
    return _figures(
        photos,
        LocalFrame(mission.origin),
        mission.home_alt_amsl_m,
        RECORDED_HOME_AT_TAKEOFF_AMSL_M,
        rows,
    )


def simulated_figures(
    captures: list[Capture],
    photos: list[PlannedPhoto],
    frame: LocalFrame,
    planned_home_amsl_m: float,
    home_amsl_m: float,
) -> PhotoFigures:
    """A simulated flight's figures from the autopilot's captures (their true-to-PX4 report:
    estimated position, heading, commanded gimbal angles)."""
    by_item = {p.item_index: p for p in photos}
    rows = []
    seen: set[int] = set()
    for c in captures:
        p = by_item.get(c.pose.mission_seq if c.pose.mission_seq is not None else -1)
        if p is None or p.index in seen:
            continue
        seen.add(p.index)
        pose = c.pose
        cam_yaw = (pose.vehicle_yaw_deg + pose.commanded_yaw_deg) % 360.0
        rows.append(
            (p, pose.lat_deg, pose.lon_deg, pose.alt_amsl_m, cam_yaw, pose.commanded_pitch_deg)
        )
    return _figures(photos, frame, planned_home_amsl_m, home_amsl_m, rows)


def describe(f: PhotoFigures) -> str:
    """One line of the figures compared."""
    return (
        f"n {len(f.horizontal_m)}, horizontal median {np.median(f.horizontal_m):.2f} m p90 "
        f"{np.percentile(f.horizontal_m, 90):.2f} m, heading median "
        f"{np.median(f.heading_deg):.1f} p90 {np.percentile(f.heading_deg, 90):.1f} deg, "
        f"> 5 deg {int((f.heading_deg > 5).sum())}, vertical vs plan "
        f"{f.vertical_vs_plan_m.mean():+.2f} m (home {f.home_amsl_m:.2f} m), outside tolerance "
        f"{f.outside_tolerance():.1%}"
    )


def _ulog_rows(topic: str) -> list[dict[str, str]]:
    with gzip.open(FLIGHT / "ulog" / f"{topic}.csv.gz", "rt", newline="") as f:
        return list(csv.DictReader(f))


def recorded_photo_times_s() -> np.ndarray:
    """PX4's time (seconds since boot) of every trigger of the mission leg: ``camera_trigger``
    between the start of Mission mode (nav_state 3) and the first mode after it in
    ``vehicle_status`` (254 triggers, the first 72.5 s, the last 1495.0 s: 1423 s apart)."""
    status = [
        (int(r["timestamp"]) / 1e6, int(r["nav_state"])) for r in _ulog_rows("vehicle_status")
    ]
    start = next(t for t, state in status if state == 3)
    end = next(t for t, state in status if t > start and state != 3)
    t = np.array([int(r["timestamp"]) / 1e6 for r in _ulog_rows("camera_trigger")])
    return t[(t > start) & (t < end)]


def simulated_photo_times_s(captures: list[Capture]) -> np.ndarray:
    """The simulated vehicle's time of the first trigger of each photo item, in order."""
    first: dict[int, float] = {}
    for c in captures:
        if c.compid == 1 and c.pose.mission_seq is not None:
            first.setdefault(c.pose.mission_seq, c.pose.t_s)
    return np.array(sorted(first.values()))
