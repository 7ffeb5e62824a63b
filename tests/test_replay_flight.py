"""Replay on flight logs built in code: known offsets must come back as the measured errors."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avr_mission.flight.items import planned_photos, read_mission
from avr_mission.flight.log import FlightLogWriter
from avr_mission.flight.replay import load_timeline, replay, summarize
from avr_mission.flight.schemas import METADATA_NAME, RESULT_METADATA_NAME
from avr_mission.flight.synthetic import write_grid_mission
from avr_mission.geo import LocalFrame, Origin

HOME = (47.3977419, 8.5455938, 488.0)
T0 = 1_700_000_000 * 10**9


def _write_log(
    path: Path,
    tmp: Path,
    offsets_m: list[tuple[float, float, float]],
    pitch_err_deg: float = 0.0,
    outage: tuple[float, float] | None = None,
) -> Path:
    """A log of a grid mission whose k-th photo is taken offsets_m[k] (E, N, U) off."""
    plan = write_grid_mission(tmp / "m.plan", *HOME, n_views=len(offsets_m))
    m = read_mission(plan)
    photos = planned_photos(m.items, m.view_ids)
    origin = Origin(*HOME)
    frame = LocalFrame(origin)
    with FlightLogWriter(path) as w:
        w.add_metadata(
            METADATA_NAME,
            {
                "origin": origin.to_json(),
                "planned_photos": [p.to_json() for p in photos],
                "previously_taken": [],
            },
        )
        t = T0
        for i in range(200):  # 20 s of poses at 10 Hz along x
            t = T0 + i * 100_000_000
            if outage and outage[0] <= i / 10 < outage[1]:
                continue
            w.write(
                "/vehicle/pose",
                {
                    "frame_id": "enu",
                    "pose": {
                        "position": {"x": 0.5 * i, "y": 0.0, "z": 10.0},
                        "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    },
                },
                t,
            )
        if outage:
            w.write(
                "/link/state",
                {"connected": False, "reason": "x", "down_for_s": None},
                T0 + int(outage[0] * 1e9),
            )
            w.write(
                "/link/state",
                {"connected": True, "reason": "x", "down_for_s": outage[1] - outage[0]},
                T0 + int(outage[1] * 1e9),
            )
        for k, (p, off) in enumerate(zip(photos, offsets_m, strict=True)):
            planned = frame.latlon_amsl_to_enu(
                [p.latitude_deg, p.longitude_deg, HOME[2] + p.alt_m]
            )[0]
            flown = planned + np.asarray(off)
            lat, lon, amsl = frame.enu_to_latlon_amsl(flown)[0]
            w.write(
                "/camera/capture",
                {
                    "capture_index": k,
                    "image_index": k,
                    "component_id": 1,
                    "leg": "mission",
                    "planned_photo": p.index,
                    "view_id": p.view_id,
                    "latitude_deg": lat,
                    "longitude_deg": lon,
                    "alt_amsl_m": amsl,
                    "alt_rel_m": amsl - HOME[2],
                    "position_enu_m": list(flown),
                    "gimbal_pitch_deg": p.gimbal_pitch_deg + pitch_err_deg,
                    "gimbal_yaw_deg": 0.0,
                    "camera_yaw_deg": p.camera_yaw_deg,
                    "status": "ok",
                    "image_file": f"img{k}.jpg",
                },
                T0 + k * 10**9,
            )
        w.add_metadata(RESULT_METADATA_NAME, {"status": "complete"})
    return path


@settings(max_examples=15, deadline=None)
@given(
    offs=st.lists(st.tuples(*[st.floats(-3, 3)] * 3), min_size=1, max_size=4),
    pitch=st.floats(-5, 5),
)
def test_errors_are_the_offsets(
    tmp_path_factory: pytest.TempPathFactory, offs: list[tuple[float, float, float]], pitch: float
) -> None:
    tmp = tmp_path_factory.mktemp("r")
    s = summarize(load_timeline(_write_log(tmp / "f.mcap", tmp, offs, pitch)))
    for check, off in zip(s.photos, offs, strict=True):
        assert check.position_error_m == pytest.approx(math.dist(off, (0, 0, 0)), abs=2e-3)
        assert check.horizontal_error_m == pytest.approx(math.hypot(off[0], off[1]), abs=2e-3)
        assert check.vertical_error_m == pytest.approx(off[2], abs=2e-3)
        assert check.gimbal_error_deg == pytest.approx(abs(pitch), abs=1e-6)
        good = math.dist(off, (0, 0, 0)) <= 1.0 and abs(pitch) <= 2.0
        assert check.taken == good or not (abs(math.dist(off, (0, 0, 0)) - 1.0) > 1e-3)


def test_summary_numbers_and_exports(tmp_path: Path) -> None:
    log = _write_log(tmp_path / "f.mcap", tmp_path, [(0.1, 0, 0), (0, 0.2, 0), (5, 0, 0)])
    s = replay(log, tmp_path / "out")
    assert (s.photos_planned, s.photos_taken, s.captures, s.duplicates) == (3, 2, 3, 0)
    assert s.status == "complete" and s.complete_log
    assert s.duration_s == pytest.approx(19.9)
    assert s.distance_m == pytest.approx(99.5)
    assert s.pose_rate_hz == pytest.approx(10.0)
    assert s.max_pose_gap_s == pytest.approx(0.1)
    out = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert out["photos"][2]["position_error_m"] == pytest.approx(5.0, abs=1e-3)
    assert not out["photos"][2]["taken"]
    assert (tmp_path / "out" / "flight.png").stat().st_size > 10_000


def test_a_gap_during_a_link_outage_is_not_a_logging_gap(tmp_path: Path) -> None:
    log = _write_log(tmp_path / "f.mcap", tmp_path, [(0, 0, 0)], outage=(5.0, 8.0))
    s = summarize(load_timeline(log))
    assert s.link_outages == 1
    assert s.max_pose_gap_s == pytest.approx(0.1)
    tl = load_timeline(log)
    assert float(np.diff(tl.pose_t_ns).max()) / 1e9 == pytest.approx(3.1)


def test_timeline_arrays(tmp_path: Path) -> None:
    log = _write_log(tmp_path / "f.mcap", tmp_path, [(0, 0, 0), (0, 0, 1)])
    tl = load_timeline(log)
    assert tl.position_enu_m.shape == (200, 3) and tl.orientation_xyzw.shape == (200, 4)
    assert tl.pose_t_ns.dtype == np.int64 and np.all(np.diff(tl.pose_t_ns) > 0)
    assert tl.capture_position_enu_m.shape == (2, 3)
    assert list(tl.capture_view_id) == [100, 101]
    assert [c["image_file"] for c in tl.captures] == ["img0.jpg", "img1.jpg"]
