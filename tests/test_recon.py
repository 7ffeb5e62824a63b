"""``reconstruct`` and ``evaluate`` on photos rendered from flight logs (no simulator).

A house with an overhanging roof on ground, built in code (the renderer's detail texture makes
it matchable). Visit 1 is a nadir survey at 12 m: the flight log recorded from the simulated
vehicle (``tests/data/survey_house_flight.mcap``: ``survey`` over the house's 12 m footprint,
``fly --sitl``; 14 of 15 photos confirmed in flight, the renderer renders every capture). Visit 2
is an oblique ring that sees the walls and the ground under the eaves, its log written in
code as the executor writes it. ``render`` turns the logs into visit folders; pycolmap really
extracts, matches, maps and adjusts. One session fixture renders and reconstructs once.
"""

from __future__ import annotations

import hashlib
import json
import math
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
import pytest
import trimesh
from plyfile import PlyData

from avr_mission.config import Config, config_from_dict, replace
from avr_mission.nextvisit.stage import next_visit
from avr_mission.raycast import SceneIndex
from avr_mission.recon.evaluate import evaluate
from avr_mission.recon.points import Points, write_points_ply
from avr_mission.recon.proxy import EVIDENCE_PROPS
from avr_mission.recon.reconstruct import reconstruct
from avr_mission.render.visit import render_visit
from tests.test_render_log import write_log

pytestmark = pytest.mark.slow

WALL_HALF_M = (3.0, 2.0)
"""Half sizes (east, north) of the house walls; the roof overhangs them by 1.25 m."""
ROOF_HALF_M = (4.25, 3.25)
ROOF_Z_M = (3.0, 3.3)


def _true_scene(path: Path) -> Path:
    ground = trimesh.creation.box(extents=(30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    walls = trimesh.creation.box(extents=(6.0, 4.0, 3.0))
    walls.apply_translation((0.0, 0.0, 1.5))
    roof = trimesh.creation.box(extents=(8.5, 6.5, 0.3))
    roof.apply_translation((0.0, 0.0, 3.15))
    trimesh.util.concatenate([ground, walls, roof]).export(path)
    return path


SURVEY_LOG = Path(__file__).parent / "data" / "survey_house_flight.mcap"


def _ring_views(n: int = 16) -> list:
    """Oblique photos from 5 m up on a circle of 8 m around the house, looking at it: they see
    the walls and the ground under the eaves (the nadir survey sees neither)."""
    views = []
    for k in range(n):
        a = 2.0 * math.pi * k / n
        pos = (8.0 * math.sin(a), 8.0 * math.cos(a), 5.0)
        views.append((pos, (math.degrees(a) + 180.0) % 360.0, -25.0))
    return views


def _config() -> Config:
    return config_from_dict(
        {
            "camera": {"image_width_px": 640, "image_height_px": 480, "hfov_deg": 84.0},
            "render": {"width_px": 640, "height_px": 480},
            # 640 x 480 photos: SIFT from the 2x upsampled octave, as COLMAP does by default
            # (from the photo's own resolution, visit 2 adds too few points at tau = 5 cm)
            "recon": {
                "max_num_features": 2048,
                "spatial_neighbors": 10,
                "poisson_depth": 8,
                "sift_first_octave": -1,
                "dense": False,  # the sparse model's figures; tests/test_dense.py: the dense
            },
            "evaluate": {"surface_samples": 50_000},
        },
        source="<test>",
    )


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@dataclass
class Runs:
    root: Path
    truth: Path
    visit1: Path
    visit2: Path
    recon1: Path
    recon2: Path
    db1_sha: str
    metrics1: dict
    metrics2: dict
    cfg: Config


def two_visits(root: Path, cfg: Config) -> tuple[Path, list[Path]]:
    """The true scene and its two visits rendered under ``root``: the survey, then the ring
    of oblique views; (true mesh, [visit1, visit2])."""
    truth = _true_scene(root / "true.ply")
    render_visit(SURVEY_LOG, truth, root / "visit1", cfg)
    ring_log = write_log(root / "logs" / "visit2" / "flight.mcap", _ring_views())
    render_visit(ring_log, truth, root / "visit2", cfg)
    return truth, [root / "visit1", root / "visit2"]


@pytest.fixture(scope="session")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Runs:
    root = tmp_path_factory.mktemp("recon")
    cfg = _config()
    truth, visits = two_visits(root, cfg)
    r1 = reconstruct([visits[0]], root / "recon1", cfg).out
    db1_sha = _sha(r1 / "database.db")
    r2 = reconstruct(visits, root / "recon2", cfg, from_recon=r1).out
    m1 = evaluate(r1, truth, root / "eval1", cfg)
    m2 = evaluate(r2, truth, root / "eval2", cfg)
    return Runs(root, truth, visits[0], visits[1], r1, r2, db1_sha, m1, m2, cfg)


def test_most_photos_register_and_the_model_is_in_enu(runs: Runs) -> None:
    for recon in (runs.recon1, runs.recon2):
        report = json.loads((recon / "report.json").read_text())
        assert report["format"] == "avr-mission recon 1" and report["model"] == "sparse"
        assert report["images_registered"] >= 0.8 * report["images_total"]
        rec = pycolmap.Reconstruction(recon / "sparse" / "0")  # the model loads in pycolmap
        assert rec.num_reg_images() == report["images_registered"]
        assert rec.num_points3D() == report["points"] > 1000
        cam = next(iter(rec.cameras.values()))
        assert cam.model == pycolmap.CameraModelId.PINHOLE and rec.num_cameras() == 1
        # the camera centres are where the photos were rendered from (ENU metres)
        truth = {}
        for visit in (runs.visit1, runs.visit2):
            for p in json.loads((visit / "photos.json").read_text())["photos"]:
                truth[f"{visit.name}/{p['name']}"] = p
        for img in report["images"]:
            if img["registered"]:
                t = truth[img["name"]]
                assert (
                    np.linalg.norm(np.subtract(img["position_enu_m"], t["render_position_enu_m"]))
                    < 0.05
                )
                R = np.array(img["R_enu_from_cam"]) @ np.array(t["render_R_enu_from_cam"]).T
                assert math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 0.5


def test_points_lie_on_the_true_surface(runs: Runs) -> None:
    ply = PlyData.read(str(runs.recon1 / "points.ply"))["vertex"]
    assert {"red", "green", "blue", "track_length", "reproj_error_px"} <= {
        p.name for p in ply.properties
    }
    xyz = np.column_stack([ply["x"], ply["y"], ply["z"]])
    truth = trimesh.load(runs.truth, process=False)
    dist, _ = SceneIndex(truth).closest_faces(xyz)
    assert np.median(dist) < 0.02
    # evaluate's accuracy is over the points in the truth's box grown by tau (the crop box)
    tau = runs.cfg.evaluate.tau_m
    lo, hi = truth.bounds
    crop = np.all((xyz >= lo - tau) & (xyz <= hi + tau), axis=1)
    assert runs.metrics1["points_outside_crop"] == int((~crop).sum())
    assert runs.metrics1["accuracy_mm"]["median"] == pytest.approx(
        np.median(dist[crop]) * 1000, rel=1e-6
    )
    assert np.all(np.asarray(ply["track_length"]) >= 2)


def test_second_visit_reuses_features_and_raises_completeness(runs: Runs) -> None:
    r1 = json.loads((runs.recon1 / "report.json").read_text())
    r2 = json.loads((runs.recon2 / "report.json").read_text())
    n2 = len(json.loads((runs.visit2 / "photos.json").read_text())["photos"])
    assert r1["images_extracted"] == r1["images_total"]
    assert r2["images_extracted"] == n2  # visit 1's photos were not extracted again
    assert _sha(runs.recon1 / "database.db") == runs.db1_sha  # --from is only read
    db1 = pycolmap.Database.open(runs.recon1 / "database.db")
    db2 = pycolmap.Database.open(runs.recon2 / "database.db")
    try:
        for img in db1.read_all_images():
            same = db2.read_image_with_name(img.name)
            assert same.image_id == img.image_id
            assert np.array_equal(
                db1.read_keypoints(img.image_id), db2.read_keypoints(same.image_id)
            )
        assert db2.num_matched_image_pairs() > db1.num_matched_image_pairs()
    finally:
        db1.close()
        db2.close()
    assert r2["images_total"] == r1["images_total"] + n2
    # sparse points cover a few per cent of the surface at 5 cm; the walls and the ground
    # under the eaves that visit 2 adds raise that share by more than a tenth
    assert runs.metrics2["completeness_observed"] > 1.1 * runs.metrics1["completeness_observed"]
    assert runs.metrics2["completeness"] > runs.metrics1["completeness"]


def test_the_same_photos_reconstruct_the_same(runs: Runs, tmp_path: Path) -> None:
    # the benchmark's figures must be repeatable: image ids in flight order (not in the order
    # the extractor's threads finish), seeded two-view RANSAC, seeded mapping
    again = reconstruct([runs.visit1], tmp_path / "again", runs.cfg).out
    db1 = pycolmap.Database.open(runs.recon1 / "database.db")
    db2 = pycolmap.Database.open(again / "database.db")
    try:
        names = [i.name for i in sorted(db1.read_all_images(), key=lambda i: i.image_id)]
        assert names == sorted(names)  # flight order
        assert {i.image_id: i.name for i in db2.read_all_images()} == dict(
            enumerate(names, start=1)
        )
        pairs = [db.read_two_view_geometries() for db in (db1, db2)]
        assert pairs[0][0] == pairs[1][0]
        assert [len(g.inlier_matches) for g in pairs[0][1]] == [
            len(g.inlier_matches) for g in pairs[1][1]
        ]
    finally:
        db1.close()
        db2.close()
    a = pycolmap.Reconstruction(runs.recon1 / "sparse" / "0")
    b = pycolmap.Reconstruction(again / "sparse" / "0")
    assert a.num_points3D() == b.num_points3D() and a.num_reg_images() == b.num_reg_images()
    # Ceres' two threads may sum in another order: the same model to far below a millimetre
    for img in a.images.values():
        other = b.find_image_with_name(img.name)
        assert np.allclose(img.projection_center(), other.projection_center(), atol=1e-6)


def _eave_points() -> np.ndarray:
    """(n, 2) xy points all around the house under the overhang (outside the walls)."""
    t = np.linspace(-0.8, 0.8, 11)
    (wx, wy), (rx, ry) = WALL_HALF_M, ROOF_HALF_M
    xs = np.linspace(wx + 0.15, rx - 0.25, 4)
    ys = np.linspace(wy + 0.15, ry - 0.25, 4)
    pts = [(s * x, u * wy) for x in xs for u in t for s in (-1, 1)]
    pts += [(u * wx, s * y) for y in ys for u in t for s in (-1, 1)]
    return np.array(pts)


def _down_hits(mesh: trimesh.Trimesh, xy: np.ndarray) -> np.ndarray:
    """(n,) int: surfaces a vertical ray from 20 m down through each xy crosses."""
    origins = np.column_stack([xy, np.full(len(xy), 20.0)])
    down = np.tile([0.0, 0.0, -1.0], (len(xy), 1))
    _, ray, _ = mesh.ray.intersects_location(origins, down, multiple_hits=True)
    return np.bincount(ray, minlength=len(xy))


def test_proxy_is_2_5d_after_the_survey_and_3d_with_overhangs_after_visit_2(runs: Runs) -> None:
    eave = _eave_points()
    for recon, kind in ((runs.recon1, "heightfield"), (runs.recon2, "poisson")):
        assert json.loads((recon / "report.json").read_text())["proxy"] == kind
        mesh = trimesh.load(recon / "proxy.ply", process=False)
        data = mesh.metadata["_ply_raw"]["face"]["data"]  # trimesh reads the face properties
        ply = PlyData.read(str(recon / "proxy.ply"))["face"]  # and so does plyfile
        for k in EVIDENCE_PROPS:
            assert np.allclose(np.asarray(data[k]).ravel(), ply[k])
            assert np.isfinite(ply[k]).all() and (ply[k] >= 0).all()
        assert (ply["point_density_per_m2"] > 0).mean() > 0.5
        hits = _down_hits(mesh, eave)
        if kind == "heightfield":
            assert (hits <= 1).all()  # a height field has one surface over every point
            assert (hits == 1).mean() > 0.8
        else:  # the roof, then the ground under the eave: a surface under the overhang
            assert (hits >= 2).mean() > 0.8


def test_evaluate_figures_on_a_known_case(runs: Runs, tmp_path: Path) -> None:
    m = runs.metrics1
    for k in ("accuracy.png", "completeness.png", "depth_error.png", "metrics.json"):
        assert (runs.root / "eval1" / k).stat().st_size > 1000
    # a dense sample of the true surface is exact and complete; shifted up by 3 cm, it is
    # 30 mm off on the horizontal surfaces (most of the area) and exact on the walls
    truth = trimesh.load(runs.truth, process=False)
    samples, _ = trimesh.sample.sample_surface(truth, 400_000, seed=1)
    cfg = replace(runs.cfg, "evaluate", tau_m=0.2)
    # 1000 points far outside the truth's bounding box (a backdrop) are cropped away
    backdrop = np.column_stack([np.full(1000, 40.0), np.linspace(-5, 5, 1000), np.zeros(1000)])
    for shift_m in (0.0, 0.03):
        recon = tmp_path / f"shift{shift_m}"
        shutil.copytree(runs.recon1, recon)
        xyz = np.vstack([samples + np.array([0.0, 0.0, shift_m]), backdrop])
        n = len(xyz)
        pts = Points(
            xyz,
            np.zeros((n, 3), np.uint8),
            np.full(n, 2),
            np.zeros(n),
            np.zeros(n),
            np.zeros((n, 3)),
        )
        write_points_ply(pts, recon / "points.ply")
        known = evaluate(recon, runs.truth, tmp_path / f"eval{shift_m}", cfg, plot=False)
        assert known["completeness"] > 0.99 and known["f_score"] > 0.99
        assert known["points_outside_crop"] == len(backdrop)
        assert known["accuracy_mm"]["median"] == pytest.approx(shift_m * 1000, abs=0.5)
    # the F-score's recall is the whole true surface's completeness (Tanks and Temples), not
    # that of the faces this flight's photos saw, so methods that see less are not let off
    p, c = m["precision"], m["completeness"]
    assert m["completeness_observed"] > c
    assert m["f_score"] == pytest.approx(2 * p * c / (p + c))
    # the sparse points' depths at their pixels agree with the rendered depth maps
    assert m["model"] == "sparse" and "sparse" in m["note"]
    assert m["depth_error_mm"]["median"] < 20.0
    assert 0.0 < m["pixel_completeness"] < 0.2
    assert m["depth_photos_compared"] == runs.metrics1["images_registered"]


def test_next_visit_from_the_replayed_survey_looks_at_what_it_missed(
    runs: Runs, tmp_path: Path
) -> None:
    """The recorded survey log -> render -> reconstruct -> next, with no simulator: the nadir
    survey left the walls short of views, and the next visit's new views look at them."""
    cfg = replace(runs.cfg, "planning", distance_m=6.0, view_budget=80, clearance_m=1.0)
    cfg = replace(cfg, "site", home_enu_m=(-13.0, -13.0, 0.0))
    out = tmp_path / "next"
    result = next_visit(runs.recon1, cfg, out, plot=False)
    assert result.status == "planned", result.reason
    assert (out / "plan.json").is_file() and len(list(out.glob("mission*.plan"))) == 1
    plan = result.plan_result
    assert plan is not None and len(plan.plan.views) > 0
    # the photos taken (the survey) looked straight down; the new views look sideways at the
    # walls and under the eaves (24 of 80 from the incremental mapper's model, 18 of 80 from
    # the global mapper's, whose survey model is the same to 0.2 points of precision and
    # 0.04 of completeness: the search's choice among near-equal views moves with the points)
    pitch = np.array([math.degrees(math.asin(v.look_enu[2])) for v in plan.plan.views])
    assert (pitch > -60.0).mean() >= 0.2
    # and the share of the visible proxy with t views and Q >= Q* rises
    before, after = result.visits[-2], result.visits[-1]
    assert after["name"] == "next (planned)"
    assert after["share_ok"] > before["share_ok"] + 0.1
