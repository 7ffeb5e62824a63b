"""The loop as a user runs it: plan (or survey) -> mission files -> fly --sitl -> MCAP -> replay.

Real planner output, the real executor in its own process, the simulated PX4 vehicle over UDP
on 127.0.0.1, the MCAP log read back by replay: every planned photo must be taken once, within
1 m of its pose and with the gimbal within 2 deg.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from avr_mission.cli import main
from avr_mission.export.qgc import read_plan
from avr_mission.flight import load_timeline
from avr_mission.flight.replay import summarize
from avr_mission.model import Plan

pytestmark = [pytest.mark.slow, pytest.mark.timeout(400)]

CONFIG = """
[planning]
distance_m = 6.0
view_budget = 45
clearance_m = 1.5
[site]
home_enu_m = [-15.0, -15.0, 0.0]
[sim]
speed_factor = 30.0
[flight]
connect_timeout_s = 20.0
health_timeout_s = 60.0
[survey]
altitude_m = 20.0
"""


def _site() -> trimesh.Trimesh:
    """A small building with an overhanging roof on a ground patch."""
    ground = trimesh.creation.box((30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box((8.0, 6.0, 5.0))
    house.apply_translation((0.0, 0.0, 2.5))
    roof = trimesh.creation.box((12.0, 10.0, 0.4))
    roof.apply_translation((0.0, 0.0, 5.2))
    return trimesh.util.concatenate([ground, house, roof])


def _fly(mission: Path, cfg: Path, log: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MAVLINK20="1", MPLBACKEND="Agg")
    cmd = [
        sys.executable,
        "-m",
        "avr_mission.cli",
        "fly",
        str(mission),
        "--sitl",
        "--config",
        str(cfg),
        "--log",
        str(log),
        "--no-progress",
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env, check=False)


def _assert_every_photo_taken(log: Path, view_ids: list[int]) -> None:
    summary = summarize(load_timeline(log))
    assert summary.complete_log
    assert summary.photos_planned == len(view_ids)
    assert summary.photos_taken == len(view_ids)
    assert summary.duplicates == 0
    assert [p.view_id for p in summary.photos] == view_ids
    for p in summary.photos:
        assert p.taken and p.position_error_m is not None and p.position_error_m <= 1.0, p
        assert p.gimbal_error_deg is not None and p.gimbal_error_deg <= 2.0, p


def test_plan_fly_replay(tmp_path: Path) -> None:
    mesh = tmp_path / "site.ply"
    _site().export(mesh)
    cfg = tmp_path / "m.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "plan"
    assert main(["plan", str(mesh), "--config", str(cfg), "--out", str(out), "--no-plot"]) == 0
    plan = Plan.read(out / "plan.json")
    mission = out / "mission.plan"
    assert read_plan(mission).meta["photoViewIds"] == plan.photo_order
    log = tmp_path / "flight.mcap"
    run = _fly(mission, cfg, log)
    assert run.returncode == 0, run.stderr[-2000:]
    _assert_every_photo_taken(log, plan.photo_order)
    # the mission's flight-time estimate is what the vehicle flew, take-off to landing
    # (retakes, when a photo is taken again in flight, come on top)
    estimated = float(read_plan(mission).meta["estimatedFlightTime_s"])
    flown = summarize(load_timeline(log)).airborne_s
    print(f"take-off to landing: flown {flown} s, estimated {estimated:.0f} s")
    assert flown is not None and 0.85 * estimated <= flown <= 1.4 * estimated
    # replay as a user runs it writes its exports
    assert main(["replay", str(log), "--out", str(tmp_path / "replay"), "--no-plot"]) == 0
    track = json.loads((tmp_path / "replay" / "track.geojson").read_text())
    coords = np.array(track["features"][0]["geometry"]["coordinates"])
    assert len(coords) > 10 and np.isfinite(coords).all()


def test_survey_fly_replay(tmp_path: Path) -> None:
    area = tmp_path / "area.geojson"
    lat0, lon0 = 47.3977419, 8.5455938
    d_lat, d_lon = 20.0 / 111_320.0, 25.0 / (111_320.0 * np.cos(np.radians(lat0)))
    ring = [
        [lon0, lat0],
        [lon0 + d_lon, lat0],
        [lon0 + d_lon, lat0 + d_lat],
        [lon0, lat0 + d_lat],
        [lon0, lat0],
    ]
    area.write_text(
        json.dumps(
            {
                "type": "Feature",
                "properties": {},
                "geometry": {"type": "Polygon", "coordinates": [ring]},
            }
        )
    )
    cfg = tmp_path / "m.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "survey"
    assert main(["survey", str(area), "--config", str(cfg), "--out", str(out)]) == 0
    plan = Plan.read(out / "survey.json")
    assert len(plan.photo_order) >= 4
    log = tmp_path / "survey.mcap"
    run = _fly(out / "mission.plan", cfg, log)
    assert run.returncode == 0, run.stderr[-2000:]
    _assert_every_photo_taken(log, plan.photo_order)
