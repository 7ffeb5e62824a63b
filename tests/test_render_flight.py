"""Photos in simulation: the capture hook and ``render`` from the log give the same files.

A short synthetic grid mission is flown against the simulated vehicle over real UDP, with the
photo sink plugged into the simulated camera; afterwards the same log is rendered again with
``render``. Scenes are built in code.
"""

from __future__ import annotations

import json
import socket
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import trimesh

from avr_mission.config import Config, config_from_dict
from avr_mission.flight import fly
from avr_mission.flight.log import read_flight_log
from avr_mission.flight.synthetic import write_grid_mission
from avr_mission.geo import LocalFrame, Origin
from avr_mission.render.sink import PhotoSink
from avr_mission.render.visit import finish_visit, render_visit
from avr_mission.sim.vehicle import SimVehicle

pytestmark = pytest.mark.timeout(300)

HOME = (47.3977419, 8.5455938, 488.0)


def _cfg(**render: Any) -> Config:
    return config_from_dict(
        {
            "site": {
                "origin_latitude_deg": HOME[0],
                "origin_longitude_deg": HOME[1],
                "origin_height_m": HOME[2],
            },
            "sim": {"speed_factor": 20.0},
            "flight": {"connect_timeout_s": 10.0, "health_timeout_s": 30.0},
            "render": {"width_px": 96, "height_px": 72, "workers": 1, **render},
        }
    )


def site_scene(path: Path) -> Path:
    """A 60 m ground square with a 6 x 6 x 5 m block at (15, 15), as PLY."""
    ground = trimesh.creation.box(extents=(60.0, 60.0, 0.2))
    ground.apply_translation((20.0, 20.0, -0.1))
    block = trimesh.creation.box(extents=(6.0, 6.0, 5.0))
    block.apply_translation((15.0, 15.0, 2.5))
    mesh = trimesh.util.concatenate([ground, block])
    mesh.export(path)
    return path


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.slow
def test_hook_and_log_render_give_identical_photos(tmp_path: Path) -> None:
    cfg = _cfg()
    scene = site_scene(tmp_path / "true.ply")
    plan = write_grid_mission(tmp_path / "grid.plan", *HOME, n_views=3, settle_s=0.5)
    visit = tmp_path / "visit"
    sink = PhotoSink(scene, visit, Origin.from_site(cfg.site), cfg)
    port = _free_port()
    sim = SimVehicle(cfg.sim, *HOME, target_port=port, capture_sinks=[sink])
    sim.start()
    try:
        result = fly(plan, cfg, visit / "flight.mcap", connect_url=f"udpin://127.0.0.1:{port}")
    finally:
        sim.stop()
        sink.close()
    assert result.status == "complete"
    assert not sink.errors
    hooked = sorted(p.name for p in (visit / "photos").iterdir())
    # the three views, and any photo taken again in flight (out of tolerance while the
    # vehicle wandered about its waypoint)
    assert len(hooked) >= 3 and hooked == [f"IMG_{k:05d}.jpg" for k in range(1, len(hooked) + 1)]
    manifest = json.loads(finish_visit(visit / "flight.mcap", scene, cfg).read_text())
    assert len({p["view_id"] for p in manifest["photos"]}) == 3

    again = tmp_path / "again"
    render_visit(visit / "flight.mcap", scene, again, cfg)
    for sub in ("photos", "truth"):
        names = sorted(p.name for p in (visit / sub).iterdir())
        assert names == sorted(p.name for p in (again / sub).iterdir())
        for n in names:
            assert (visit / sub / n).read_bytes() == (again / sub / n).read_bytes(), n

    # the render pose is the camera component's true pose, the prior the autopilot's
    log = read_flight_log(visit / "flight.mcap")
    frame = LocalFrame(Origin.from_site(cfg.site))
    cams = {c.image_index: c for c in sim.camera_captures}
    for photo in manifest["photos"]:
        true = np.array(cams[photo["image_index"]].pose.true_pos_enu_m)
        assert np.linalg.norm(np.array(photo["render_position_enu_m"]) - true) < 0.02
        assert photo["view_id"] is not None
    assert len(log.topic("/camera/image_captured")) >= 6
    assert frame is not None


@pytest.mark.slow
def test_fly_sitl_scene_renders_through_the_simulated_camera(tmp_path: Path) -> None:
    import os
    import subprocess
    import sys

    scene = site_scene(tmp_path / "true.ply")
    plan = write_grid_mission(tmp_path / "grid.plan", *HOME, n_views=2, settle_s=0.5)
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        f"[site]\norigin_latitude_deg = {HOME[0]}\norigin_longitude_deg = {HOME[1]}\n"
        f"origin_height_m = {HOME[2]}\n[sim]\nspeed_factor = 20.0\n"
        "[flight]\nconnect_timeout_s = 10.0\nhealth_timeout_s = 30.0\n"
        "[render]\nwidth_px = 64\nheight_px = 48\n"
    )
    env = dict(os.environ, MAVLINK20="1", MPLBACKEND="Agg")

    def cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "avr_mission.cli", *map(str, args)]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)

    visit = tmp_path / "visit"
    r = cli("fly", plan, "--sitl", "-c", cfg, "--scene", scene, "--log", visit / "flight.mcap",
            "--no-progress")  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert "finishing" in (visit / "flight.sim.log").read_text()  # the hook rendered them
    m = json.loads((visit / "photos.json").read_text())
    names = [p["name"] for p in m["photos"]]
    # both views, and any photo the executor took again in flight (a capture out of
    # tolerance while the vehicle wandered about its waypoint), each rendered once
    assert len({p["view_id"] for p in m["photos"]}) == 2
    assert names == [f"IMG_{k:05d}.jpg" for k in range(1, len(names) + 1)]
    assert sorted(p.name for p in (visit / "photos").iterdir()) == names
    assert (visit / "flight-photos.mcap").is_file()
    r = cli("render", visit / "flight.mcap", "--scene", scene, "-o", tmp_path / "again")
    assert r.returncode == 0, r.stderr
    for p in m["photos"]:
        for rel in (f"photos/{p['name']}", p["depth"], p["faces"]):
            assert (visit / rel).read_bytes() == (tmp_path / "again" / rel).read_bytes(), rel
