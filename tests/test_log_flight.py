"""The MCAP flight log: round trip, crash safety (a SIGKILLed writer) and truncated files."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jsonschema
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from avr_mission.errors import FlightLogError
from avr_mission.flight.log import FlightLogWriter, read_flight_log
from avr_mission.flight.schemas import CHANNELS


def _pose(i: int) -> dict:
    return {
        "frame_id": "enu",
        "pose": {
            "position": {"x": float(i), "y": 2.0 * i, "z": 10.0},
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    }


def test_round_trip_every_message_and_metadata(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    with FlightLogWriter(path) as w:
        w.add_metadata("avr_mission.flight", {"mission_sha256": "ab" * 32, "origin": {"a": 1}})
        for i in range(500):
            w.write("/vehicle/pose", _pose(i), t_ns=1_000_000_000 + i * 50_000_000)
        w.write(
            "/link/state",
            {"connected": True, "reason": "start", "down_for_s": None},
            t_ns=1_000_000_000,
        )
    log = read_flight_log(path)
    assert log.complete and log.end_error == ""
    poses = log.topic("/vehicle/pose")
    assert [p["pose"]["position"]["x"] for _, p in poses] == [float(i) for i in range(500)]
    assert poses[3][1]["timestamp"] == {"sec": 1, "nsec": 150_000_000}
    assert log.metadata["avr_mission.flight"]["origin"] == {"a": 1}
    assert log.metadata["avr_mission.flight"]["mission_sha256"] == "ab" * 32


def test_messages_validate_against_their_schemas(tmp_path: Path) -> None:
    path = tmp_path / "f.mcap"
    with FlightLogWriter(path) as w:
        w.write("/vehicle/pose", _pose(1))
        w.write(
            "/vehicle/fix",
            {
                "frame_id": "wgs84",
                "latitude": 47.0,
                "longitude": 8.0,
                "altitude": 500.0,
                "position_covariance": [0.0] * 9,
                "position_covariance_type": 0,
            },
        )
    log = read_flight_log(path)
    for topic, msgs in log.messages.items():
        for _, payload in msgs:
            jsonschema.validate(payload, CHANNELS[topic])


_WRITER = """
import sys, time
from avr_mission.flight.log import FlightLogWriter
w = FlightLogWriter(sys.argv[1], flush_interval_s=0.2)
w.add_metadata("avr_mission.flight", {"k": "v"})
i = 0
while True:
    w.write("/vehicle/pose", {"frame_id": "enu", "pose": {"position": {"x": float(i), "y": 0.0,
            "z": 0.0}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}})
    i += 1
    if i == 50:
        print("ready", flush=True)
    time.sleep(0.002)
"""


def test_sigkilled_writer_leaves_a_readable_log(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(path)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(1.5)
    size_before_kill = path.stat().st_size
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    log = read_flight_log(path)
    assert not log.complete
    xs = [p["pose"]["position"]["x"] for _, p in log.topic("/vehicle/pose")]
    # every message up to the last flush (<= 0.2 s before the kill) is there, in order
    assert xs == [float(i) for i in range(len(xs))]
    assert len(xs) > 100
    assert size_before_kill > 0
    assert log.metadata["avr_mission.flight"] == {"k": "v"}
    last_t = log.topic("/vehicle/pose")[-1][0]
    assert time.time_ns() - last_t < 60e9


@settings(max_examples=25, deadline=None)
@given(cut=st.floats(min_value=0.0, max_value=1.0))
def test_truncated_anywhere_keeps_a_prefix(
    tmp_path_factory: pytest.TempPathFactory, cut: float
) -> None:
    d = tmp_path_factory.mktemp("cut")
    path = d / "f.mcap"
    with FlightLogWriter(path, flush_interval_s=0.0) as w:
        for i in range(200):
            w.write("/vehicle/pose", _pose(i), t_ns=10**9 + i)
    data = path.read_bytes()
    n = max(8, int(len(data) * cut))
    (d / "t.mcap").write_bytes(data[:n])
    log = read_flight_log(d / "t.mcap")
    xs = [p["pose"]["position"]["x"] for _, p in log.topic("/vehicle/pose")]
    assert xs == [float(i) for i in range(len(xs))]
    if n == len(data):
        assert log.complete and len(xs) == 200


def test_unwritable_log_path_is_a_flight_log_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(FlightLogError, match="cannot create the flight log"):
        FlightLogWriter(blocker / "sub" / "f.mcap")


def test_reading_a_non_mcap_file_names_it(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_text(json.dumps({"a": 1}))
    with pytest.raises(FlightLogError, match="not an MCAP file"):
        read_flight_log(p)
    with pytest.raises(FlightLogError, match="cannot open"):
        read_flight_log(tmp_path / "missing.mcap")
