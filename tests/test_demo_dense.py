"""The demo report's dense part: the per-visit table, the missing surface per region, and the
mesh picture coloured by the error against the truth (rendered by the project's ray caster)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh
from PIL import Image

from avr_mission.config import CameraConfig
from avr_mission.demo.dense import (
    dense_section,
    oblique_pose,
    plot_meshes,
    render_error,
    site_bounds,
    vertex_error_mm,
)
from avr_mission.raycast import SceneIndex
from avr_mission.render.camera import Intrinsics


def _site() -> trimesh.Trimesh:
    ground = trimesh.creation.box((30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box((8.0, 6.0, 5.0))
    house.apply_translation((0.0, 0.0, 2.5))
    return trimesh.util.concatenate([ground, house])


def _dense_metrics(c50: float) -> dict:
    region = {
        "area_share": 0.5,
        "enclosed": 0.25,
        "missing": 0.4,
        "missing_not_seen": 0.1,
        "missing_seen_once": 0.2,
        "missing_seen_twice_no_dense_match": 0.1,
    }
    return {
        "points": 123_456,
        "accuracy_mm": {"median": 8.0, "p90": 40.0},
        "at_tau": [
            {"tau_m": t, "completeness": c, "f_score": c, "precision": 0.9}
            for t, c in ((0.05, c50), (0.1, c50 + 0.1), (0.2, c50 + 0.2))
        ],
        "depth_error_mm": {"mean": 25.6, "median": 13.6, "std": 40.0},
        "pixel_completeness": 0.747,
        "pixel_coverage": 0.9,
        "depth_map_pixel_completeness": 0.5,
        "images_without_partner": 2,
        "regions": {"tau_m": 0.2, "roof": region, "under_overhang": region},
    }


def test_the_dense_section_gives_every_dense_visit_and_the_last_ones_regions() -> None:
    sparse = {"visit": 1, "metrics": {"model": "sparse"}}
    assert dense_section([sparse]) == []
    visits = [
        sparse,
        {"visit": 2, "metrics": {"dense": _dense_metrics(0.3)}},
        {"visit": 3, "metrics": {"dense": _dense_metrics(0.6)}},
    ]
    text = "\n".join(dense_section(visits))
    assert "completeness at 50 / 100 / 200 mm" in text
    assert "| 2 | 123,456 | 30.0 % / 40.0 % / 50.0 % |" in text
    assert "| 3 | 123,456 | 60.0 % / 70.0 % / 80.0 % |" in text
    assert "| 26 / 14 | 74.7 % (90.0 %) | 50.0 % | 2 |" in text
    assert "What visit 3's dense model misses at 200 mm" in text
    assert "| under overhang | 50.0 % | 25.0 % | 40.0 % | 10.0 % | 20.0 % | 10.0 % |" in text


def test_the_mesh_picture_is_coloured_by_the_distance_to_the_truth(tmp_path: Path) -> None:
    truth = _site()
    index = SceneIndex(truth)
    exact = truth.subdivide()
    assert np.abs(vertex_error_mm(exact, index)).max() < 1e-3
    lifted = exact.copy()
    lifted.vertices = lifted.vertices + np.array([0.0, 0.0, 0.5])  # 500 mm above ground, roof
    err = vertex_error_mm(lifted, index)
    assert np.median(err) > 200.0

    camera = CameraConfig()
    intr = Intrinsics.from_fov(camera, 160, 120)
    pose = oblique_pose(site_bounds(truth), intr)
    good, s_good = render_error(exact, index, pose, intr)
    bad, s_bad = render_error(lifted, index, pose, intr)
    assert s_good["median_mm"] < 1.0 and s_bad["median_mm"] > 200.0
    # where the mesh is hit: green (on the truth) against red (past the colour map's cap)
    hit = np.abs(good.astype(int) - bad.astype(int)).sum(axis=2) > 30
    assert hit.mean() > 0.2
    g, b = good[hit].astype(float), bad[hit].astype(float)
    assert (g[:, 1] > g[:, 0]).mean() > 0.9 and (b[:, 0] > b[:, 1]).mean() > 0.9

    # the backdrop ground past the truth (the world's ground the photos also saw) is grey
    # and not judged: the figures are those inside the truth's box
    backdrop = trimesh.creation.box((40.0, 40.0, 0.2))
    backdrop.apply_translation((60.0, 0.0, -3.0))
    with_backdrop = trimesh.util.concatenate([exact, backdrop])
    box = np.asarray(truth.bounds)
    _, s_box = render_error(with_backdrop, index, pose, intr, box)
    _, s_all = render_error(with_backdrop, index, pose, intr)
    assert s_box["median_mm"] < 1.0 and s_all["p90_mm"] > 1000.0

    # one panel per visit, a visit without a dense mesh says so
    (tmp_path / "r2" / "dense").mkdir(parents=True)
    exact.export(tmp_path / "r2" / "dense" / "mesh.ply")
    (tmp_path / "r1").mkdir()
    png = plot_meshes(
        [("visit 1", tmp_path / "r1"), ("visit 2", tmp_path / "r2")],
        truth,
        camera,
        tmp_path / "meshes.png",
    )
    with Image.open(png) as im:
        assert im.size[0] > 2 * im.size[1]
