"""The executor against the simulated PX4 vehicle over real UDP on 127.0.0.1 (no mocks).

Each test flies a small synthetic grid mission at speed factor 20 and checks the outcome
through the MCAP log (replay), the vehicle's own state and the files written.
"""

from __future__ import annotations

import asyncio
import json
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np
import pytest

from avr_mission.config import Config, config_from_dict, replace
from avr_mission.errors import FlightLogError, MissionValidationError, VehicleError
from avr_mission.export.validate import validate_plan_file
from avr_mission.flight import fly, load_timeline, replay, summarize
from avr_mission.flight.captures import PhotoTracker, axis_angle_deg
from avr_mission.flight.items import planned_photos, read_mission
from avr_mission.flight.link import VehicleState
from avr_mission.flight.log import read_flight_log
from avr_mission.flight.schemas import METADATA_NAME
from avr_mission.flight.synthetic import (
    views_mission_items,
    write_grid_mission,
    write_items_plan,
)
from avr_mission.geo import LocalFrame, Origin
from avr_mission.sim.faults import Faults
from avr_mission.sim.gimbal import euler_to_quaternion
from avr_mission.sim.vehicle import SimVehicle

pytestmark = pytest.mark.timeout(180)

HOME = (47.3977419, 8.5455938, 488.0)
N_VIEWS = 5


def _cfg(speed_factor: float = 20.0, **flight: Any) -> Config:
    return config_from_dict(
        {
            "site": {
                "origin_latitude_deg": HOME[0],
                "origin_longitude_deg": HOME[1],
                "origin_height_m": HOME[2],
            },
            "sim": {"speed_factor": speed_factor},
            "flight": {"connect_timeout_s": 10.0, "health_timeout_s": 30.0, **flight},
        }
    )


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _plan(tmp_path: Path, n_views: int = N_VIEWS, settle_s: float = 0.5) -> Path:
    # settle_s: a NAV_DELAY after each capture, so PX4's deferred trigger fires before the
    # vehicle turns and the gimbal slews to the next view (see
    # test_photos_taken_turning_away_are_caught_and_reflown for the layout without it).
    return write_grid_mission(
        tmp_path / "grid.plan", *HOME, n_views=n_views, settle_s=settle_s, transits=True
    )


class Flight:
    """A simulated vehicle on a free port and the URL MAVSDK listens on."""

    def __init__(self, cfg: Config, faults: Faults | None = None, **sim_kwargs: Any) -> None:
        self.port = _free_port()
        self.url = f"udpin://127.0.0.1:{self.port}"
        self.sim = SimVehicle(cfg.sim, *HOME, target_port=self.port, faults=faults, **sim_kwargs)


@pytest.fixture
def sim_factory() -> Iterator[Any]:
    started: list[SimVehicle] = []

    def make(cfg: Config, faults: Faults | None = None, **kw: Any) -> Flight:
        f = Flight(cfg, faults, **kw)
        f.sim.start()
        started.append(f.sim)
        return f

    yield make
    for s in started:
        s.stop()


def _assert_all_photos_within(log: Path, tol_m: float = 1.0, tol_deg: float = 2.0) -> Any:
    s = summarize(load_timeline(log))
    assert s.photos_taken == s.photos_planned
    for p in s.photos:
        if p.previously_taken and p.captures == 0:
            continue
        assert p.captures == 1, p
        assert p.position_error_m is not None and p.position_error_m <= tol_m, p
        assert p.gimbal_error_deg is not None and p.gimbal_error_deg <= tol_deg, p
    assert s.duplicates == 0
    return s


@pytest.mark.slow
def test_small_mission_end_to_end(tmp_path: Path, sim_factory: Any) -> None:
    cfg = _cfg()
    plan = _plan(tmp_path)
    f = sim_factory(cfg)
    log = tmp_path / "flight.mcap"
    result = fly(plan, cfg, log, connect_url=f.url)
    assert result.status == "complete"
    assert result.photos_confirmed == result.photos_planned == N_VIEWS
    assert result.retake_path is None and result.remainder_path is None
    assert not f.sim.armed and f.sim.landed_state == 1  # on the ground, disarmed
    # the vehicle took each photo once; where the executor paused for the last photo's late
    # report and let the mission go on, PX4 took the last view twice more (it resumes at the
    # position item before the pause and replays the capture item beside running it)
    again = 2 if "pause" in result.states else 0
    seqs = [c.pose.mission_seq for c in f.sim.captures]
    assert len(seqs) == N_VIEWS + again, (seqs, result.states)

    s = _assert_all_photos_within(log)
    assert s.complete_log and s.status == "complete"
    assert s.pose_rate_hz >= 10.0 and s.max_pose_gap_s < 0.2
    assert s.distance_m > 50.0
    fl = read_flight_log(log)
    meta = fl.metadata[METADATA_NAME]
    assert meta["mission_sha256"] == read_mission(plan).sha256
    assert meta["origin"]["latitude_deg"] == HOME[0]
    assert {
        "/vehicle/pose",
        "/vehicle/fix",
        "/gimbal/attitude",
        "/camera/capture",
        "/vehicle/flight_mode",
        "/vehicle/battery",
        "/events",
    } <= set(fl.messages)
    states = [m["state"] for _, m in fl.topic("/events") if m["kind"] == "state"]
    assert states[:6] == ["connect", "wait_health", "upload", "arm", "start", "mission"]
    assert states[-2:] == ["landed", "done"]
    # the planned views the log records are the ones the file plans
    planned = planned_photos(read_mission(plan).items, read_mission(plan).view_ids)
    assert [p["view_id"] for p in meta["planned_photos"]] == [p.view_id for p in planned]

    out = tmp_path / "replay"
    replay(log, out, plot=True)
    gj = json.loads((out / "track.geojson").read_text())
    assert gj["features"][0]["geometry"]["type"] == "LineString"
    assert len(gj["features"][0]["geometry"]["coordinates"]) == len(fl.topic("/vehicle/fix"))
    rows = (out / "track.csv").read_text().splitlines()
    assert len(rows) == 1 + len(fl.topic("/vehicle/pose"))
    ns = {"k": "http://www.opengis.net/kml/2.2"}
    root = ElementTree.parse(out / "track.kml").getroot()
    coords = root.find(".//k:LineString/k:coordinates", ns)
    assert coords is not None and len((coords.text or "").split()) == len(fl.topic("/vehicle/fix"))
    assert len(root.findall(".//k:Point", ns)) == len(fl.topic("/camera/capture"))
    assert (out / "flight.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["photos_taken"] == N_VIEWS


@pytest.mark.slow
def test_dropped_triggers_are_reflown_before_landing(tmp_path: Path, sim_factory: Any) -> None:
    cfg = _cfg()
    plan = _plan(tmp_path)
    f = sim_factory(cfg, Faults(drop_triggers=(1, N_VIEWS - 1)))
    log = tmp_path / "flight.mcap"
    result = fly(plan, cfg, log, connect_url=f.url)
    assert result.status == "complete" and result.retake_rounds == 1
    assert "retake" in result.states and result.retake_path is None
    tl = load_timeline(log)
    by_leg = {(c["planned_photo"], c["leg"]) for c in tl.captures if c["status"] == "ok"}
    assert (1, "retake-1") in by_leg and (N_VIEWS - 1, "retake-1") in by_leg
    assert (0, "mission") in by_leg
    _assert_all_photos_within(log)
    assert not f.sim.armed


@pytest.mark.slow
def test_photos_taken_turning_away_are_caught_and_reflown(tmp_path: Path, sim_factory: Any) -> None:
    # The architecture's layout (no delay after a capture, the next view's gimbal item right
    # after it): PX4 triggers 4-52 ms (rarely 0.36 s) after the capture item, having already
    # run the next view's gimbal item, so its report carries that view's gimbal angles: off.
    # The camera's own report (its measured attitude) finds some of them good after all; the
    # rest are re-flown.
    cfg = _cfg()
    plan = write_grid_mission(tmp_path / "grid.plan", *HOME, n_views=4)
    f = sim_factory(cfg)
    log = tmp_path / "flight.mcap"
    result = fly(plan, cfg, log, connect_url=f.url)
    tl = load_timeline(log)
    autopilot = [c for c in tl.captures if c["leg"] == "mission" and c["component_id"] == 1]
    assert len(autopilot) == 4 and any(c["status"] == "off" for c in autopilot)
    for c in autopilot:
        if c["status"] == "off":
            assert c["gimbal_error_deg"] > 2.0
    good = {
        c["planned_photo"] for c in tl.captures if c["leg"] == "mission" and c["status"] == "ok"
    }
    assert result.status == "complete", result
    retaken = {
        c["planned_photo"] for c in tl.captures if c["leg"] == "retake-1" and c["status"] == "ok"
    }
    assert retaken == set(range(4)) - good
    assert result.retake_rounds == (1 if retaken else 0)
    # judged by where the camera really pointed (the simulated vehicle's own record)
    mission = read_mission(plan)
    for p, shot in zip(planned_photos(mission.items), f.sim.camera.captures[:4], strict=True):
        assert p.gimbal_pitch_deg is not None
        aim = (shot.pose.camera_yaw_deg, shot.pose.gimbal_pitch_deg)
        err = axis_angle_deg(p.camera_yaw_deg, p.gimbal_pitch_deg, *aim)
        assert (p.index in good) == (err <= 2.0) or abs(err - 2.0) < 0.1, (p.index, err)
    s = summarize(tl)
    assert s.photos_taken == 4
    assert all(p.gimbal_error_deg is not None and p.gimbal_error_deg <= 2.0 for p in s.photos)


@pytest.mark.slow
def test_a_late_progress_report_of_the_last_mission_does_not_end_the_retake(
    tmp_path: Path, sim_factory: Any
) -> None:
    # The CI run that showed it: 0.8 s after the retake leg started, a MISSION_CURRENT of the
    # main mission came in; the executor took the retake as past its photos, paused it, and
    # waited with the vehicle holding until the battery ran down to 20 %. The late report
    # comes 2 s of vehicle time after the retake's upload; at speed factor 20 that is 100 ms of
    # wall clock, and in a fresh-clone run on two cores loaded by other work the pause never
    # came (the flight completed with its retake all the same, so nothing here was tested;
    # the test passed alone): at 5 it is 400 ms.
    cfg = _cfg(speed_factor=5.0)
    plan = write_grid_mission(tmp_path / "grid.plan", *HOME, n_views=4)  # photos go "off"
    f = sim_factory(cfg, Faults(stale_mission_current=True))
    log = tmp_path / "flight.mcap"
    result = fly(plan, cfg, log, connect_url=f.url)
    assert result.retake_rounds == 1
    assert result.status == "complete", result
    tl = load_timeline(log)
    retaken = [c for c in tl.captures if c["leg"] == "retake-1" and c["status"] == "ok"]
    assert retaken and summarize(tl).photos_taken == 4
    # paused on the late report, then went on: the vehicle had not flown the photos yet
    assert any("the photos are still ahead" in text for _, _, text in tl.events)


def _turning_plan(tmp_path: Path) -> Path:
    """Three views; the second (view 101, heading 180) is flown to heading north on the mission
    and north-north-west on the retake from the third, whose transit point lies 1 m from it: a
    long turn on a short leg either way. The third is far off and faces the way it is flown."""
    views = np.array([[0.0, 2.0, 10.0], [0.0, 8.0, 10.0], [6.0, -16.0, 10.0]])
    b_to_c = views[2] - views[1]
    yaws = [0.0, 180.0, float(np.degrees(np.arctan2(b_to_c[0], b_to_c[1])) % 360.0)]
    items = views_mission_items(
        *HOME,
        views,
        yaws,
        hold_s=2.0,
        transits=True,
        settle_s=0.5,
        transit_fractions=[0.5, 0.5, 1.0 / float(np.linalg.norm(b_to_c))],
        arrive=True,
    )
    return write_items_plan(tmp_path / "turns.plan", items, *HOME)


def _turning_cfg(yaw_timeout_s: float) -> Config:
    """PX4's yaw rate lowered to a heavier airframe's 20 deg/s, so the turns outlast the holds
    as photo 60's did on real PX4; a calm estimator, so each hold starts where it starts
    (the wandering one makes the 0.5 m radius take seconds more to reach, the turn done)."""
    cfg = _cfg(
        vehicle_params=[
            ["MIS_YAW_ERR", 1.0],
            ["MIS_YAW_TMT", yaw_timeout_s],
            ["MPC_YAWRAUTO_MAX", 20.0],
        ]
    )
    return replace(cfg, "sim", gps_noise_m=0.0, velocity_bias_m_s=0.0, climb_bias_m_s=0.0)


@pytest.mark.slow
def test_a_view_photographed_again_after_the_executor_moved_on_is_credited(
    tmp_path: Path, sim_factory: Any
) -> None:
    # Issue 24's second run on real PX4 v1.15.4 with MIS_YAW_TMT = 10: PX4 then accepts a
    # waypoint's heading at once, so photo 60 fired 36 deg off; its retake fired 12 deg off;
    # the executor paused and continued the retake to its return, and PX4, resuming at the
    # position item before the pause, took the view twice more within 52 ms, both good. They
    # came after the executor had moved on and were never credited: 148 of 149, exit 3.
    cfg = _turning_cfg(10.0)
    plan = _turning_plan(tmp_path)
    f = sim_factory(cfg)
    log = tmp_path / "flight.mcap"
    result = fly(plan, cfg, log, connect_url=f.url)
    assert result.status == "complete", result
    assert result.photos_confirmed == result.photos_planned == 3
    assert result.retake_rounds == 1 and result.retake_path is None
    tl = load_timeline(log)
    view = [c for c in tl.captures if c["planned_photo"] == 1 and c["component_id"] == 1]
    moved_on = next(
        t for t, kind, text in tl.events if "continuing the mission to its return" in text
    )
    early = [c for c in view if c["t_ns"] < moved_on]
    late = [c for c in view if c["t_ns"] > moved_on]
    # off on the mission, off on the retake (twice where PX4 double-triggers, 1 item in 345),
    # both judged on the heading (still turning), not the position
    assert [c["leg"] for c in early][:2] == ["mission", "retake-1"], early
    assert all(c["status"] == "off" for c in early), early
    assert all(c["position_error_m"] <= 1.0 and c["gimbal_error_deg"] > 2.0 for c in early)
    # then, after the executor had moved on to the return, two good photos of one resume
    # (PX4: 48 ms apart, one navigator cycle), well inside the 2 s of a further hold: the
    # first credited, the second an extra. The vehicle time between them is wall-clock
    # scheduling times the speed factor (20): 240 ms on a loaded CI machine, so 1 s
    assert len(late) >= 2 and all(c["leg"] == "retake-1" for c in late), late
    assert [c["status"] for c in late] == ["ok"] + ["extra"] * (len(late) - 1), late
    assert abs(late[1]["time_boot_ms"] - late[0]["time_boot_ms"]) <= 1000
    assert any(text.startswith("view 101: good photo during") for _, _, text in tl.events)
    # the vehicle's own record: its two last photos of the view were aimed right
    for c in late:
        shot = next(s for s in f.sim.camera.captures if s.image_index == c["image_index"])
        assert abs(shot.pose.camera_yaw_deg % 360.0 - 180.0) <= 2.0, shot.pose
    assert result.states[-2:] == ["landed", "done"]


@pytest.mark.slow
def test_the_default_params_make_px4_settle_the_heading_before_each_photo(
    tmp_path: Path, sim_factory: Any
) -> None:
    # MIS_YAW_TMT = -1 (the default): PX4 waits at each arrive waypoint for its heading
    # within MIS_YAW_ERR, then holds, so the same turns give good photos the first time
    cfg = _turning_cfg(-1.0)
    plan = _turning_plan(tmp_path)
    f = sim_factory(cfg)
    result = fly(plan, cfg, tmp_path / "flight.mcap", connect_url=f.url)
    assert result.status == "complete" and result.retake_rounds == 0, result
    tl = load_timeline(tmp_path / "flight.mcap")
    first = {}
    for c in tl.captures:
        if c["component_id"] == 1:
            first.setdefault(c["planned_photo"], c)
    assert sorted(first) == [0, 1, 2]
    assert all(c["status"] == "ok" and c["gimbal_error_deg"] <= 2.0 for c in first.values())


def test_a_capture_reported_before_the_next_attitude_is_judged_at_its_own_time() -> None:
    # The CI run that showed it: a retake photo aimed 88 deg (1.9 deg from the view) was
    # judged at 113 deg, the heading of the attitude sample 1.5 s of vehicle time before it.
    state = VehicleState(frame=LocalFrame(Origin(*HOME)))
    state.heading_deg = 113.0
    state.heading_history.extend([(149_000, 117.0), (150_000, 113.0)])

    async def attitude_arrives() -> None:
        await asyncio.sleep(0.05)
        state.add_heading(151_000, 79.0)

    async def judge() -> tuple[float | None, float | None]:
        task = asyncio.create_task(attitude_arrives())
        heading = await state.heading_at_capture(150_750)
        await task
        # nothing after it within the wait: the latest heading, as before
        return heading, await state.heading_at_capture(160_000, wait_s=0.05)

    at_its_time, latest = asyncio.run(judge())
    assert at_its_time == pytest.approx(87.5) and latest == 79.0


def test_the_cameras_own_attitude_decides_a_photo_the_autopilot_report_had_off(
    tmp_path: Path,
) -> None:
    # The same CI run: the autopilot's report (vehicle heading + commanded gimbal angles) put
    # the photo at 113 deg, the camera's own earth-frame quaternion at 88 deg (view: 90 deg).
    mission = read_mission(_plan(tmp_path))
    photos = planned_photos(mission.items, mission.view_ids)
    tracker = PhotoTracker(photos, LocalFrame(mission.origin), HOME[2], 1.0)
    p = photos[1]
    assert (p.camera_yaw_deg, p.gimbal_pitch_deg) == (90.0, -75.0)

    def report(image_index: int, q: list[float]) -> dict[str, Any]:
        alt_amsl = HOME[2] + p.alt_m
        return {
            "image_index": image_index,
            "time_boot_ms": 150_600,
            "lat": round(p.latitude_deg * 1e7),
            "lon": round(p.longitude_deg * 1e7),
            "alt": round(alt_amsl * 1000),
            "q": q,
            "capture_result": 1,
        }

    pitch_only = list(euler_to_quaternion(0.0, -75.0, 0.0))
    first = tracker.add(1, 1, report(4, pitch_only), p.item_index, 113.0)
    assert first.status == "off"
    assert first.gimbal_error_deg is not None and first.gimbal_error_deg > 5.0
    assert p in tracker.leg_missing() and p.index not in tracker.confirmed

    def camera(t_ns: int, image_index: int, yaw_deg: float) -> Any:
        q = list(euler_to_quaternion(0.0, -75.0, yaw_deg))  # earth-frame, as a camera has it
        return tracker.add(t_ns, 100, report(image_index, q), p.item_index, 113.0, q_is_earth=True)

    cam = camera(2, 4, 88.0)
    assert cam.status == "ok" and cam.planned_photo == p.index
    assert cam.gimbal_error_deg is not None and cam.gimbal_error_deg < 1.0
    assert p.index in tracker.confirmed
    # a camera report of a photo already good stays a second report
    again = camera(3, 5, 60.0)
    assert again.status == "extra" and p.index in tracker.confirmed


def test_the_cameras_report_of_a_photo_is_not_taken_for_the_next_view_a_metre_away(
    tmp_path: Path,
) -> None:
    # gvs views lie 1 m apart, inside the 1 m tolerance: the camera's (compid 100) report of
    # the photo the autopilot reported a moment before, 0.1-0.7 m from it, was matched to the
    # next view (judged off there), and every capture after it to the view after its own: 21
    # of 97 views re-flown on the truss bridge. Paired by time_utc where both carry it (the
    # camera 0.6 m off, nearer the next view than its own), else by position (0.15 m off).
    plan = write_grid_mission(tmp_path / "dense.plan", *HOME, n_views=4, spacing_m=0.8)
    mission = read_mission(plan)
    photos = planned_photos(mission.items, mission.view_ids)
    frame = LocalFrame(mission.origin)
    tracker = PhotoTracker(photos, frame, HOME[2], 1.0)

    def report(p: Any, image_index: int, east_m: float = 0.0, utc_us: int = 0) -> dict[str, Any]:
        enu = frame.latlon_amsl_to_enu([p.latitude_deg, p.longitude_deg, HOME[2] + p.alt_m])[0]
        lat, lon, alt = frame.enu_to_geodetic([enu + np.array([east_m, 0.0, 0.0])])[0]
        return {
            "image_index": image_index,
            "time_boot_ms": 100_000 + 5_000 * image_index,
            "time_utc": utc_us,
            "lat": round(lat * 1e7),
            "lon": round(lon * 1e7),
            "alt": round(alt * 1000),
            "q": list(euler_to_quaternion(0.0, p.gimbal_pitch_deg or 0.0, p.gimbal_yaw_deg or 0.0)),
            "capture_result": 1,
        }

    t0_us = 1_797_498_441_000_000
    for k, p in enumerate(photos):
        utc_us = t0_us + 200_000 * k if k % 2 == 0 else 0  # 0.2 s apart: speed factor 20
        pilot = tracker.add(2 * k, 1, report(p, k, utc_us=utc_us), p.item_index, p.vehicle_yaw_deg)
        # the camera's own position and clock
        cam = report(p, k, east_m=0.6, utc_us=utc_us + 500) if utc_us else report(p, k, 0.15)
        cam["q"] = list(
            euler_to_quaternion(0.0, p.gimbal_pitch_deg or 0.0, p.camera_yaw_deg or 0.0)
        )
        second = tracker.add(2 * k + 1, 100, cam, p.item_index, p.vehicle_yaw_deg, q_is_earth=True)
        assert (pilot.status, pilot.planned_photo) == ("ok", p.index), pilot
        assert (second.status, second.planned_photo) == ("extra", p.index), second
    assert tracker.confirmed == {p.index for p in photos} and not tracker.off


@pytest.mark.slow
def test_link_outage_mid_mission_keeps_flying(tmp_path: Path, sim_factory: Any) -> None:
    # speed 10: the 20 s outage lasts 2 s of wall clock, longer than the telemetry timeout
    cfg = _cfg(speed_factor=10.0)
    plan = _plan(tmp_path, n_views=6)
    f = sim_factory(cfg, Faults(link_outage=(30.0, 20.0)))
    log = tmp_path / "flight.mcap"
    result = fly(plan, cfg, log, connect_url=f.url)
    assert len(result.link_outages_s) == 1 and result.link_outages_s[0] > 1.0
    assert result.status == "complete"
    tl = load_timeline(log)
    assert [up for _, up in tl.link] == [False, True]
    # no RTL was commanded for the outage: it stayed below flight.link_loss_timeout_s
    assert not any(k == "command" and "return to launch" in t for _, k, t in tl.events)
    s = _assert_all_photos_within(log)
    assert s.link_outages == 1 and s.max_pose_gap_s < 0.2  # outside the outage


@pytest.mark.slow
def test_long_link_outage_returns_and_writes_the_remainder(
    tmp_path: Path, sim_factory: Any
) -> None:
    cfg = _cfg(speed_factor=10.0, link_loss_timeout_s=1.0)
    plan = _plan(tmp_path, n_views=8)
    f = sim_factory(cfg, Faults(link_outage=(30.0, 20.0)))
    log = tmp_path / "flight.mcap"
    result = fly(plan, cfg, log, connect_url=f.url)
    assert result.status == "link_lost"
    assert "return" in result.states
    tl = load_timeline(log)
    assert any(k == "command" and t == "return to launch" for _, k, t in tl.events)
    assert result.remainder_path is not None
    rest = read_mission(result.remainder_path)
    assert set(rest.view_ids or ()) == set(result.missing_view_ids)
    assert not f.sim.armed


@pytest.mark.slow
def test_low_battery_returns_and_writes_the_remainder(tmp_path: Path, sim_factory: Any) -> None:
    # The drop comes at a fixed sim time since boot, and the vehicle sits on the ground for
    # 5-40 sim s while the executor connects (at 10x, more on a loaded machine): 80 s leaves
    # 40-75 s in the air for 16 views, a few of them photographed before it, never all (at
    # 40 s and 8 views a take-off as slow as PX4's had left none).
    cfg = _cfg(speed_factor=10.0)
    plan = _plan(tmp_path, n_views=16)
    f = sim_factory(cfg, Faults(low_battery_at_s=80.0, low_battery_percent=10.0))
    log = tmp_path / "flight.mcap"
    result = fly(plan, cfg, log, connect_url=f.url)
    assert result.status == "low_battery"
    assert 0 < result.photos_confirmed < 16
    assert result.remainder_path is not None
    rest = read_mission(result.remainder_path)
    taken = {c["view_id"] for c in load_timeline(log).captures if c["status"] == "ok"}
    assert set(rest.view_ids or ()) == {100 + k for k in range(16)} - taken
    validate_plan_file(result.remainder_path, cfg)  # flyable as it is, by the same checks
    assert not f.sim.armed and f.sim.landed_state == 1


def test_unreachable_vehicle_is_a_vehicle_error(tmp_path: Path) -> None:
    cfg = _cfg(connect_timeout_s=1.0)
    with pytest.raises(VehicleError, match="no autopilot heartbeat"):
        fly(
            _plan(tmp_path),
            cfg,
            tmp_path / "f.mcap",
            connect_url=f"udpin://127.0.0.1:{_free_port()}",
        )
    assert read_flight_log(tmp_path / "f.mcap").complete


def test_refused_upload_leaves_the_vehicle_disarmed(tmp_path: Path, sim_factory: Any) -> None:
    cfg = _cfg()
    f = sim_factory(cfg, max_mission_items=5)
    with pytest.raises(VehicleError, match="refused the mission upload"):
        fly(_plan(tmp_path), cfg, tmp_path / "f.mcap", connect_url=f.url)
    assert not f.sim.armed


def test_a_refused_parameter_restores_the_ones_set_before_it(
    tmp_path: Path, sim_factory: Any
) -> None:
    """flight.vehicle_params are set in order; when the vehicle refuses one, those already
    changed are put back before the executor gives up, and it never arms."""
    cfg = _cfg(vehicle_params=[["MIS_YAW_ERR", 7.0], ["NO_SUCH_PARAM", 1.0]])
    f = sim_factory(cfg)
    before = f.sim.params["MIS_YAW_ERR"]
    assert before != 7.0
    with pytest.raises(VehicleError, match="refused NO_SUCH_PARAM"):
        fly(_plan(tmp_path), cfg, tmp_path / "f.mcap", connect_url=f.url)
    assert f.sim.params["MIS_YAW_ERR"] == before and not f.sim.armed
    texts = [m["text"] for _, m in read_flight_log(tmp_path / "f.mcap").topic("/events")]
    assert any(f"MIS_YAW_ERR 7 -> {before:g} (restored)" in t for t in texts), texts


def test_vehicle_without_position_is_never_armed(tmp_path: Path, sim_factory: Any) -> None:
    cfg = _cfg(health_timeout_s=1.0)
    f = sim_factory(cfg, ekf_ready_s=1e6)
    with pytest.raises(VehicleError, match="global position and home did not happen"):
        fly(_plan(tmp_path), cfg, tmp_path / "f.mcap", connect_url=f.url)
    assert not f.sim.armed


def test_unwritable_log_fails_before_connecting(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("")
    with pytest.raises(FlightLogError, match="pass a writable --log"):
        fly(_plan(tmp_path), _cfg(), blocker / "f.mcap", connect_url="udpin://127.0.0.1:9")


def test_mission_failing_validation_fails_before_connecting(tmp_path: Path) -> None:
    cfg = config_from_dict(
        {
            "site": {
                "origin_latitude_deg": HOME[0],
                "origin_longitude_deg": HOME[1],
                "origin_height_m": HOME[2],
            },
            "planning": {"max_altitude_m": 9.0, "min_altitude_m": 1.0, "clearance_m": 1.0},
        }
    )
    with pytest.raises(MissionValidationError):
        fly(_plan(tmp_path), cfg, tmp_path / "f.mcap", connect_url="udpin://127.0.0.1:9")
    assert not (tmp_path / "f.mcap").exists()
