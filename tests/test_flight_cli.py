"""``avr-mission fly`` / ``replay`` as a user runs them: real processes, real UDP, real files.

The crash test SIGKILLs the executor mid-mission (its simulated vehicle dies with it), reads
the torn log, and resumes from it with ``--resume``.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from avr_mission.errors import FlightLogError
from avr_mission.flight import load_timeline
from avr_mission.flight.items import read_mission
from avr_mission.flight.log import read_flight_log
from avr_mission.flight.schemas import METADATA_NAME
from avr_mission.flight.synthetic import write_grid_mission

pytestmark = pytest.mark.timeout(240)

HOME = (47.3977419, 8.5455938, 488.0)


def _config(path: Path, speed_factor: float = 20.0, connect_timeout_s: float = 10.0) -> Path:
    path.write_text(
        "[site]\n"
        f"origin_latitude_deg = {HOME[0]}\norigin_longitude_deg = {HOME[1]}\n"
        f"origin_height_m = {HOME[2]}\n"
        "[sim]\n"
        f"speed_factor = {speed_factor}\n"
        "[flight]\n"
        f"connect_timeout_s = {connect_timeout_s}\nhealth_timeout_s = 30.0\n"
    )
    return path


def _cli(*args: str | Path) -> list[str]:
    return [sys.executable, "-m", "avr_mission.cli", *map(str, args)]


def _run(*args: str | Path, timeout: float = 180) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MAVLINK20="1", MPLBACKEND="Agg")
    return subprocess.run(
        _cli(*args), capture_output=True, text=True, timeout=timeout, env=env, check=False
    )


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _ok_photos(log: Path) -> list[int]:
    return [c["planned_photo"] for c in load_timeline(log).captures if c["status"] == "ok"]


def _photos_so_far(log: Path) -> list[int]:
    """The photos of a log still being written; none while its writer has only created it
    (the file exists a moment before the MCAP magic reaches it: CI once read it then)."""
    try:
        return _ok_photos(log)
    except FlightLogError:
        return []


@pytest.mark.slow
def test_sigkill_then_resume_finishes_without_duplicates(tmp_path: Path) -> None:
    n = 10
    plan = write_grid_mission(tmp_path / "m.plan", *HOME, n_views=n, settle_s=0.5)
    band = {"d_m": 14.5, "eps_d_m": 3.0}  # as plan writes it: the band next judges it in
    doc = json.loads(plan.read_text())
    doc["avrMission"]["distanceBand"] = band
    plan.write_text(json.dumps(doc))
    cfg = _config(tmp_path / "m.toml", speed_factor=10.0)
    first = tmp_path / "first.mcap"
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.Popen(
        _cli("fly", plan, "--sitl", "builtin", "--log", first, "-c", cfg, "--no-progress"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if first.exists() and len(_photos_so_far(first)) >= 3:
                break
            assert proc.poll() is None, "the flight ended before it could be killed"
            time.sleep(0.1)
        else:
            pytest.fail("no 3 photos within 120 s")
        time.sleep(0.3)
        killed_at_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    log = read_flight_log(first)
    assert not log.complete  # torn, but readable
    assert log.metadata[METADATA_NAME]["distance_band"] == band
    last_pose_ns = log.topic("/vehicle/pose")[-1][0]
    assert killed_at_ns - last_pose_ns < 1.0e9  # readable up to the last second
    taken_first = _ok_photos(first)
    assert 3 <= len(taken_first) < n
    assert len(set(taken_first)) == len(taken_first)

    second = tmp_path / "second.mcap"
    r = _run(
        "fly",
        plan,
        "--sitl",
        "builtin",
        "--resume",
        first,
        "--log",
        second,
        "-c",
        cfg,
        "--no-progress",
    )
    assert r.returncode == 0, r.stderr
    meta = read_flight_log(second).metadata[METADATA_NAME]
    assert sorted(meta["previously_taken"]) == sorted(taken_first)
    assert meta["distance_band"] == band
    taken_second = _ok_photos(second)
    assert not set(taken_first) & set(taken_second)  # no photo twice
    assert sorted(taken_first + taken_second) == list(range(n))

    out = tmp_path / "replay"
    r = _run("replay", second, "--out", out, "--no-plot")
    assert r.returncode == 0, r.stderr
    assert f"photos {n}/{n} (0 duplicates)" in r.stdout
    assert (out / "summary.json").is_file() and not (out / "flight.png").exists()


def _one_line_error(r: subprocess.CompletedProcess[str], *needles: str) -> None:
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error:")
    for needle in needles:
        assert needle in lines[0], lines[0]


def test_unreachable_vehicle_exits_2_with_one_line(tmp_path: Path) -> None:
    plan = write_grid_mission(tmp_path / "m.plan", *HOME, n_views=2)
    cfg = _config(tmp_path / "m.toml", connect_timeout_s=1.0)
    url = f"udpin://127.0.0.1:{_free_port()}"
    r = _run(
        "fly", plan, "--connect", url, "--log", tmp_path / "f.mcap", "-c", cfg, "--no-progress"
    )
    _one_line_error(r, "no autopilot heartbeat", url)


def test_unwritable_log_exits_2_with_one_line(tmp_path: Path) -> None:
    plan = write_grid_mission(tmp_path / "m.plan", *HOME, n_views=2)
    cfg = _config(tmp_path / "m.toml")
    (tmp_path / "file").write_text("")
    r = _run(
        "fly",
        plan,
        "--connect",
        "udpin://127.0.0.1:9",
        "--log",
        tmp_path / "file" / "f.mcap",
        "-c",
        cfg,
        "--no-progress",
    )
    _one_line_error(r, "cannot create the flight log", "--log")


def test_mission_failing_validation_exits_2(tmp_path: Path) -> None:
    plan = write_grid_mission(tmp_path / "m.plan", *HOME, n_views=2)
    cfg = tmp_path / "m.toml"
    cfg.write_text(
        _config(tmp_path / "base.toml").read_text()
        + "[planning]\nmax_altitude_m = 9.0\nmin_altitude_m = 1.0\nclearance_m = 1.0\n"
    )
    r = _run(
        "fly",
        plan,
        "--connect",
        "udpin://127.0.0.1:9",
        "--log",
        tmp_path / "f.mcap",
        "-c",
        cfg,
        "--no-progress",
    )
    assert r.returncode == 2, r.stderr
    assert "error:" in r.stderr and "altitude" in r.stderr
    assert not (tmp_path / "f.mcap").exists()


def test_resume_from_another_missions_log_is_refused(tmp_path: Path) -> None:
    a = write_grid_mission(tmp_path / "a.plan", *HOME, n_views=2)
    b = write_grid_mission(tmp_path / "b.plan", *HOME, n_views=3)
    cfg = _config(tmp_path / "m.toml", connect_timeout_s=1.0)
    log = tmp_path / "a.mcap"
    r = _run(
        "fly",
        a,
        "--connect",
        f"udpin://127.0.0.1:{_free_port()}",
        "--log",
        log,
        "-c",
        cfg,
        "--no-progress",
    )
    assert r.returncode == 2 and log.exists()
    r = _run("fly", b, "--resume", log, "--log", tmp_path / "b.mcap", "-c", cfg, "--no-progress")
    _one_line_error(r, "flown with another mission")


@pytest.mark.slow
def test_sigterm_returns_to_launch_with_a_clean_log(tmp_path: Path) -> None:
    n = 10
    plan = write_grid_mission(tmp_path / "m.plan", *HOME, n_views=n, settle_s=0.5)
    cfg = _config(tmp_path / "m.toml", speed_factor=10.0)
    log = tmp_path / "f.mcap"
    env = dict(os.environ, MAVLINK20="1")
    proc = subprocess.Popen(
        _cli("fly", plan, "--sitl", "builtin", "--log", log, "-c", cfg, "--no-progress"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        deadline = time.monotonic() + 120
        while not (log.exists() and len(_photos_so_far(log)) >= 2):
            assert proc.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    fl = read_flight_log(log)
    assert fl.complete  # closed cleanly, with its summary section
    tl = load_timeline(fl)
    assert any(k == "command" and t == "return to launch" for _, k, t in tl.events)
    assert tl.result["status"] == "interrupted"
    modes = [m for _, m in tl.flight_modes]
    assert "RETURN_TO_LAUNCH" in modes
    rest = Path(tl.result["remainder_path"])
    taken = set(_ok_photos(log))
    assert rest.is_file() and 2 <= len(taken) < n
    assert set(read_mission(rest).view_ids or ()) == {100 + k for k in range(n) if k not in taken}


@pytest.mark.slow
def test_an_incomplete_flight_exits_3_and_names_the_retake_mission(tmp_path: Path) -> None:
    plan = write_grid_mission(tmp_path / "m.plan", *HOME, n_views=3, settle_s=0.5)
    cfg = _config(tmp_path / "m.toml", speed_factor=20.0)
    # photos cannot be within 1 cm of their pose, and no retake in the air: photos stay missing
    cfg.write_text(cfg.read_text() + "capture_tolerance_m = 0.01\nretake = false\n")
    log = tmp_path / "f.mcap"
    r = _run("fly", plan, "--sitl", "--log", log, "-c", cfg, "--no-progress")
    assert r.returncode == 3, (r.stdout, r.stderr)
    retake = log.with_suffix(".retake.plan")
    assert retake.is_file()
    assert "flight incomplete" in r.stdout
    # the command to run next is one line, its path whole however long (rich once broke it
    # as ".../f.retak" + newline + "e.plan" at 80 columns)
    assert f"photo(s) missing: fly {retake} to take them (exit 3)\n" in r.stdout, r.stdout
