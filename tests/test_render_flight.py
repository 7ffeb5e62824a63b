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
    assert hooked == ["IMG_00001.jpg", "IMG_00002.jpg", "IMG_00003.jpg"]
    manifest = json.loads(finish_visit(visit / "flight.mcap", scene, cfg).read_text())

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
