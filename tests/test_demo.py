"""`avr-mission demo` end to end on a tiny site: every stage really runs (simulated flights,
rendered photos, pycolmap, next, evaluate), with tiny budgets and renders."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from avr_mission import scenes
from avr_mission.cli import main
from avr_mission.config import load_config
from avr_mission.geo import LocalFrame, Origin

CONFIG = """
[camera]
image_width_px = 400
image_height_px = 300
hfov_deg = 84.0
[planning]
distance_m = 6.0
view_budget = 40
clearance_m = 1.5
max_altitude_m = 30.0
[site]
home_enu_m = [-14.0, -14.0, 0.0]
[mission]
takeoff_altitude_m = 8.0
flight_time_budget_s = 7200.0
[survey]
altitude_m = 10.0
[sim]
speed_factor = 10.0
[render]
width_px = 400
height_px = 300
shadows = false
[recon]
max_num_features = 2048
spatial_neighbors = 10
[next]
view_budget = 25
"""


def _site(tmp: Path) -> tuple[Path, Path, Path]:
    """A 8 x 6 x 4 m block on a 24 x 24 m ground plate, its config and survey area."""
    building = scenes.grid_box(
        (8.0, 6.0, 4.0), 1.0, trimesh.transformations.translation_matrix((0, 0, 2))
    )
    ground = trimesh.creation.box(
        (24.0, 24.0, 0.2), trimesh.transformations.translation_matrix((0, 0, -0.1))
    )
    site = trimesh.util.concatenate([building, ground])
    rng = np.random.default_rng(0)
    site.visual.face_colors = rng.integers(90, 200, size=(len(site.faces), 4)).astype(np.uint8)
    scene = tmp / "site.ply"
    site.export(scene)
    cfg_path = tmp / "demo.toml"
    cfg_path.write_text(CONFIG)
    frame = LocalFrame(Origin.from_site(load_config(cfg_path).site))
    corners = frame.enu_to_geodetic(
        np.array([[-9.0, -9.0, 0], [9.0, -9.0, 0], [9.0, 9.0, 0], [-9.0, 9.0, 0], [-9.0, -9.0, 0]])
    )
    area = tmp / "area.geojson"
    area.write_text(
        json.dumps({"type": "Polygon", "coordinates": [[[lon, lat] for lat, lon, _ in corners]]})
    )
    return scene, cfg_path, area


@pytest.mark.slow
def test_demo_runs_the_loop_and_reports(tmp_path: Path) -> None:
    scene, cfg_path, area = _site(tmp_path)
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--config", str(cfg_path), "--scene", str(scene)]
    assert main([*args, "--area", str(area)]) == 0
    run = json.loads((out / "demo.json").read_text())
    assert [v["visit"] for v in run["visits"]] == [1, 2, 3]
    for name in ("report.md", "quality.png", "coverage.png", "flights.png", "photos.png"):
        assert (out / name).stat().st_size > 0
    comp = [v["metrics"]["completeness"] for v in run["visits"]]
    assert comp[2] > comp[0]  # the later visits add what the survey could not see
    assert (out / "plan3" / "next.json").is_file() and (out / "plan4" / "next.json").is_file()
    for k in (1, 2, 3):
        photos = json.loads((out / f"visit{k}" / "photos.json").read_text())["photos"]
        assert photos and all((out / f"visit{k}" / "photos" / p["name"]).is_file() for p in photos)
    report = (out / "report.md").read_text()
    assert "Time per stage" in report and "visit 3" in report
    # a second run replaces the demo folder; a folder that is not a demo's is refused
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("x")
    assert main([*args[:1], "--out", str(other), *args[3:], "--area", str(area)]) == 2
    assert (other / "keep.txt").read_text() == "x"
