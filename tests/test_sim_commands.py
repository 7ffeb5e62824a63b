"""``avr-mission sim`` as a subprocess, and the PX4 SITL launcher (with a stand-in PX4 binary)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from avr_mission.errors import VehicleError
from avr_mission.sim.px4 import SCRIPT, start_px4_sitl
from tests.test_sim_support import Gcs

pytestmark = pytest.mark.timeout(60)
ROOT = Path(__file__).resolve().parents[1]


def test_sim_command_prints_ready_streams_and_stops_on_sigterm():
    gcs = Gcs()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "avr_mission.cli",
            "sim",
            "--port",
            str(gcs.port),
            "--speed-factor",
            "20",
            "--fault",
            "loss=0.1",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline()
        assert line.startswith("sim ready port=") and f"target=127.0.0.1:{gcs.port}" in line
        hb = gcs.wait("HEARTBEAT", lambda m: m.get_srcComponent() == 1, timeout_s=5)
        assert hb is not None and hb.autopilot == 12
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        gcs.close()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--home", "91,8,400"], "--home"),
        (["--home", "47,8"], "LAT,LON,ALT"),
        (["--fault", "outage=abc"], "--fault"),
        (["--speed-factor", "0"], "speed_factor"),
    ],
)
def test_sim_command_bad_input_exits_2_with_one_line(args, needle):
    res = subprocess.run(
        [sys.executable, "-m", "avr_mission.cli", "sim", *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=30,
    )
    assert res.returncode == 2
    assert needle in res.stderr and "Traceback" not in res.stderr


def test_start_px4_sitl_needs_px4_dir(tmp_path, monkeypatch):
    monkeypatch.delenv("PX4_DIR", raising=False)
    with pytest.raises(VehicleError, match="PX4_DIR"):
        start_px4_sitl((47.0, 8.0, 400.0), 10.0)
    with pytest.raises(VehicleError, match="make px4_sitl"):
        start_px4_sitl((47.0, 8.0, 400.0), 10.0, px4_dir=tmp_path)


def test_launch_script_without_px4_dir_explains(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PX4_DIR"}
    res = subprocess.run(
        ["bash", str(SCRIPT), "47", "8", "400"], capture_output=True, text=True, env=env, timeout=10
    )
    assert res.returncode == 2 and "PX4_DIR is not set" in res.stderr


def fake_px4(root: Path) -> Path:
    """A stand-in px4 binary that records its environment and the params it would source."""
    binary = root / "build" / "px4_sitl_default" / "bin" / "px4"
    binary.parent.mkdir(parents=True)
    binary.write_text(
        "#!/usr/bin/env bash\n"
        'out="$PX4_DIR/record.txt"\n'
        'echo "args=$*" > "$out"\n'
        "env | grep '^PX4_' | sort >> \"$out\"\n"
        'cat "$(command -v px4-rc.params)" >> "$out"\n'
    )
    binary.chmod(0o755)
    return root / "record.txt"


def test_launcher_places_the_vehicle_at_home_with_camera_and_gimbal_params(tmp_path):
    record = fake_px4(tmp_path)
    proc = start_px4_sitl(
        (47.3977419, 8.5455938, 488.5), 10.0, px4_dir=tmp_path, log_path=tmp_path / "px4.log"
    )
    assert proc.wait(timeout=20) == 0
    deadline = time.monotonic() + 5
    while not record.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    text = record.read_text()
    for line in (
        "PX4_SYS_AUTOSTART=10040",
        "PX4_SIM_MODEL=sihsim_quadx",
        "PX4_SIM_SPEED_FACTOR=10",
        "param set TRIG_INTERFACE 3",
        "param set TRIG_MODE 1",
        "param set MNT_MODE_IN 4",
        "param set MNT_MODE_OUT 0",
        "param set SIH_LOC_LAT0 473977419",
        "param set SIH_LOC_LON0 85455938",
        "param set SIH_LOC_H0 488.500",
    ):
        assert line in text, line
    assert "-d -i 0 -w" in text
