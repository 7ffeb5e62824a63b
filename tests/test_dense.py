"""The dense model on the CPU, for real: SGBM depth maps, COLMAP's fusion, Poisson mesh, the
dense evaluation against the rendered truth, resume after Ctrl-C.

The house of ``tests/test_recon.py`` (overhanging roof on ground), its two visits rendered the
same way: the nadir survey replayed from its recorded flight log and an oblique ring.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap
import pytest
import trimesh
from plyfile import PlyData

from avr_mission import observed
from avr_mission.config import Config, ReconConfig, config_from_dict
from avr_mission.raycast import SceneIndex
from avr_mission.recon import dense as dense_step
from avr_mission.recon import depthmaps as dm
from avr_mission.recon.evaluate import evaluate
from avr_mission.recon.reconstruct import reconstruct
from tests.test_recon import two_visits

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def _config(**recon: object) -> Config:
    return config_from_dict(
        {
            "camera": {"image_width_px": 640, "image_height_px": 480, "hfov_deg": 84.0},
            "render": {"width_px": 640, "height_px": 480},
            "recon": {
                "max_num_features": 2048,
                "spatial_neighbors": 10,
                "poisson_depth": 8,
                "sift_first_octave": -1,
                # the photos' own size: at 12 m a pixel is 3.4 cm, at half size 6.8 cm, too
                # coarse a point spacing for completeness at 5 cm
                "dense_max_image_size_px": 640,
                "mesh_poisson_depth": 9,
                "proxy_max_faces": 5000,
                **recon,
            },
            "evaluate": {"surface_samples": 50_000},
        },
        source="<test>",
    )


@dataclass
class Dense:
    root: Path
    truth: Path
    visits: list[Path]
    recon: Path
    metrics: dict
    cfg: Config


@pytest.fixture(scope="module")
def dense(tmp_path_factory: pytest.TempPathFactory) -> Dense:
    root = tmp_path_factory.mktemp("dense")
    cfg = _config()
    truth, visits = two_visits(root, cfg)
    recon = reconstruct(visits, root / "recon", cfg).out
    metrics = evaluate(recon, truth, root / "eval", cfg, plot=False)
    return Dense(root, truth, visits, recon, metrics, cfg)


def test_every_photo_gets_a_depth_map_and_the_fused_points_lie_on_the_truth(
    dense: Dense,
) -> None:
    report = json.loads((dense.recon / "report.json").read_text())
    d = report["dense"]
    assert report["model"] == "dense" and d["method"] == "cpu-sgbm"
    assert d["images"] == report["images_registered"]
    assert d["depth_maps"] + d["images_without_partner"] + d["images_without_depth"] == d["images"]
    assert d["depth_maps"] >= 0.9 * d["images"]
    ws = dense.recon / "dense"
    rec = pycolmap.Reconstruction(ws / "sparse")
    for img in rec.images.values():
        depth_file = dense_step.map_path(ws, "depth", img.name)
        if not depth_file.is_file():
            continue
        depth = dm.read_colmap_array(depth_file)
        normals = dm.read_colmap_array(dense_step.map_path(ws, "normal", img.name))
        w = dense.cfg.recon.dense_max_image_size_px
        assert depth.shape == (w * 3 // 4, w) and normals.shape == (w * 3 // 4, w, 3)
        has = depth > 0
        assert np.allclose(np.linalg.norm(normals[has], axis=1), 1.0, atol=1e-4)
    ply = PlyData.read(str(ws / "points.ply"))["vertex"].data
    assert {"nx", "ny", "nz", "red", "green", "blue"} <= set(ply.dtype.names)
    xyz = np.stack([ply["x"], ply["y"], ply["z"]], axis=1).astype(np.float64)
    assert len(xyz) == d["points"] > 10 * report["points"]  # far denser than the SfM points
    dist, _ = SceneIndex(trimesh.load(dense.truth)).closest_faces(xyz)
    assert np.median(dist) < 0.02 and np.mean(dist < 0.05) > 0.9
    counts = dense_step.read_visibility(ws / "points.ply.vis")
    assert len(counts) == len(xyz) and counts.min() >= 1


def test_the_space_the_photos_saw_free_is_written_beside_the_proxy(dense: Dense) -> None:
    space = observed.beside(dense.recon / "proxy.ply")
    assert space is not None
    # the box reaches up to the highest photo, and the photos' air is free, the ground not
    report = json.loads((dense.recon / "report.json").read_text())
    cams = np.array([im["position_enu_m"] for im in report["images"] if im["registered"]])
    assert space.top_z >= cams[:, 2].max()
    counts = np.bincount(space.states.ravel(), minlength=3)
    assert counts[observed.FREE] > 0 and counts[observed.OCCUPIED] > 0
    truth = trimesh.load(dense.truth)
    on_ground = truth.triangles_center[truth.face_normals[:, 2] > 0.9][:200] - [0.0, 0.0, 1.0]
    assert not (space.state_at(on_ground) == observed.FREE).any()


def test_the_mesh_follows_the_true_surface(dense: Dense) -> None:
    mesh = trimesh.load(dense.recon / "dense" / "mesh.ply", process=False)
    report = json.loads((dense.recon / "report.json").read_text())
    assert len(mesh.faces) == report["dense"]["mesh_faces"] > 10_000
    dist, _ = SceneIndex(trimesh.load(dense.truth)).closest_faces(mesh.triangles_center)
    assert np.median(dist) < 0.03 and np.percentile(dist, 90) < 0.15


def test_dense_completeness_is_far_above_the_sparse_one(dense: Dense) -> None:
    m = dense.metrics
    d = m["dense"]
    at = {round(t["tau_m"], 3): t for t in d["at_tau"]}
    assert set(at) == {0.05, 0.1, 0.2}
    assert at[0.05]["completeness"] > 5 * m["completeness"]  # sparse: tau_m = 0.05
    assert at[0.05]["completeness_observed"] > 0.5
    assert at[0.05]["completeness"] <= at[0.1]["completeness"] <= at[0.2]["completeness"]
    assert d["accuracy_mm"]["median"] < 30.0 and at[0.05]["precision"] > 0.9
    # the paper's depth figures, the dense cloud rendered into every photo: most pixels, not
    # 0.5 % of them, and a pixel within 50 mm of the truth only where one has a depth at all
    assert d["pixel_completeness"] > 0.5 > 0.05 > m["pixel_completeness"]
    assert d["pixel_coverage"] >= d["pixel_completeness"]
    near = [t["pixel_completeness"] for t in d["pixel_completeness_at_tau"]]
    assert near == sorted(near) and near[0] == d["pixel_completeness"]
    assert d["rendered_photos"] == m["images_total"]
    assert d["depth_error_mm"]["median"] < 30.0
    # where the logged positions placed it, and its shape with that placement removed
    placed = d["placement"]
    assert placed["offset_mm"] < 300.0 and placed["points_fitted"] > 1000
    assert [t["tau_m"] for t in placed["at_tau_placed"]] == [0.05, 0.1, 0.2]
    # and the depth maps' own, what each photo's matching kept
    assert d["depth_map_pixel_completeness"] > 0.3
    assert d["depth_photos_compared"] == d["depth_maps"]
    assert d["depth_map_error_mm"]["median"] < 30.0


def test_regions_say_what_is_missing_and_why(dense: Dense) -> None:
    r = dense.metrics["dense"]["regions"]
    assert math.isclose(
        sum(r[k]["area_share"] for k in ("roof", "wall", "under_overhang", "ground", "underside")),
        1.0,
    )
    # the roof is seen by the survey and the ring: nearly all of it is there
    assert r["roof"]["missing"] < 0.1
    # the bottom of the closed ground slab and the roof's underside: never seen
    under = r["underside"]
    assert under["missing"] > 0.9 and under["missing_not_seen"] > 0.8 * under["missing"]
    for k in ("roof", "wall", "under_overhang", "ground", "underside"):
        parts = [
            r[k][f"missing_{w}"] for w in ("not_seen", "seen_once", "seen_twice_no_dense_match")
        ]
        assert math.isclose(sum(parts), r[k]["missing"], abs_tol=1e-9)


def _view(centre: np.ndarray, look: np.ndarray, up: np.ndarray) -> dm.View:
    z = look / np.linalg.norm(look)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    K = np.array([[400.0, 0, 320], [0, 400.0, 240], [0, 0, 1]])
    return dm.View(0, "v", K, R, -R @ centre, (640, 480), 1.0)


@pytest.mark.parametrize("baseline", [(2.0, 0.0, 0.0), (0.0, 2.0, 0.0), (1.4, -1.4, 0.3)])
def test_rectification_makes_every_baseline_horizontal_stereo(baseline: tuple) -> None:
    """A vertical baseline in the image (north, for a nadir camera with north up in the
    photo) rectifies to horizontal stereo like a horizontal one: the same row in both
    rectified photos, disparity f B / Z."""
    rng = np.random.default_rng(0)
    ref = _view(np.array([0.0, 0.0, 10.0]), np.array([0.0, 0.0, -1.0]), np.array([0, 1.0, 0]))
    src = _view(
        np.array([0.0, 0.0, 10.0]) + baseline, np.array([0.05, 0.0, -1.0]), np.array([0, 1.0, 0])
    )
    rect = dm.rectify(ref, src)
    assert rect is not None
    world = np.column_stack([rng.uniform(-3, 3, 50), rng.uniform(-3, 3, 50), rng.uniform(0, 2, 50)])

    def pixel(v: dm.View, H: np.ndarray) -> np.ndarray:
        p = v.K @ (v.R @ world.T + v.t[:, None])
        q = H @ (p / p[2])
        return q[:2] / q[2]

    a, b = pixel(ref, rect.H_ref), pixel(src, rect.H_src)
    z = (rect.R_rect @ (world - ref.centre).T)[2]
    assert np.allclose(a[1], b[1], atol=1e-6)
    assert np.allclose(a[0] - b[0], rect.K_rect[0, 0] * rect.baseline_m / z, atol=1e-6)
    assert np.all(a[0] - b[0] > 0)  # SGBM's left image is the photo


@pytest.mark.parametrize("baseline_m", [1.0, 4.0, 12.0])
def test_the_disparity_range_fits_the_rectified_photo(baseline_m: float) -> None:
    """f B / Z past the photo's width (a wide baseline over near surface, small photos: the
    quick benchmark's 480 px) leaves SGBM no overlap to match; OpenCV then asked for a
    negative buffer (cv2.error 'Failed to allocate 18446744073708702927 bytes'). The range
    stays inside the width, or the pair is left out, and SGBM runs on what is left."""
    ref = _view(np.array([0.0, 0.0, 10.0]), np.array([0.0, 0.0, -1.0]), np.array([0, 1.0, 0]))
    src = _view(
        np.array([baseline_m, 0.0, 10.0]), np.array([0.0, 0.0, -1.0]), np.array([0, 1.0, 0])
    )
    rect = dm.rectify(ref, src)
    assert rect is not None
    points = np.column_stack([np.zeros(20), np.zeros(20), np.linspace(0.0, 8.0, 20)])  # 2-10 m
    cfg = config_from_dict({}, source="<test>").recon
    gray = np.random.default_rng(3).integers(0, 255, (480, 640), dtype=np.uint8)
    bounds = dm.disparity_bounds(rect, dm.rectified_points(rect, ref, points))
    assert bounds is not None
    rng = dm.disparity_range(rect, bounds, cfg.dense_max_disparities)
    depth = dm.pair_depth(ref, src, gray, gray, points, cfg)
    if rng is None:  # no room for the range in the width: the pair is left out
        assert depth is None
        return
    lo, num = rng
    assert num % 16 == 0 and num >= 16 and lo + num < rect.size_px[0]
    assert depth is not None and depth.shape == (480, 640)


def test_colmap_arrays_round_trip(tmp_path: Path) -> None:
    a = np.random.default_rng(1).random((7, 5, 3)).astype(np.float32)
    b = np.random.default_rng(2).random((7, 5)).astype(np.float32)
    assert np.array_equal(dm.read_colmap_array(dm.write_colmap_array(tmp_path / "a.bin", a)), a)
    assert np.array_equal(dm.read_colmap_array(dm.write_colmap_array(tmp_path / "b.bin", b)), b)
    # the layout COLMAP's read_array (scripts/python/read_write_dense.py) reads
    raw = (tmp_path / "a.bin").read_bytes()
    assert raw.startswith(b"5&7&3&")
    body = np.frombuffer(raw[6:], np.float32).reshape((5, 7, 3), order="F").transpose(1, 0, 2)
    assert np.array_equal(body, a)


def test_a_photo_without_a_partner_has_no_depth_map_and_the_report_counts_it(
    dense: Dense, tmp_path: Path
) -> None:
    copy = Path(shutil.copytree(dense.recon, tmp_path / "recon"))
    shutil.rmtree(copy / "dense" / "stereo")
    # no pair shares that many points, and the frame test is off
    cfg = _config(dense_min_shared_points=10**6, dense_min_frame_share=0.0)
    result = reconstruct(dense.visits, copy, cfg, resume=True)
    d = result.report["dense"]
    assert d["depth_maps"] == 0 and d["images_without_partner"] == d["images"] > 0
    assert result.report["model"] == "sparse" and "stereo partner" in result.dense_skipped
    assert not list((copy / "dense" / "stereo" / "depth_maps").rglob("*.bin"))


def test_partners_share_points_and_respect_the_baseline_ratio(dense: Dense) -> None:
    rec = pycolmap.Reconstruction(dense.recon / "dense" / "sparse")
    rc = dense.cfg.recon
    views = dm.views_of(rec, rc.dense_max_image_size_px)
    partners = dm.choose_partners(rec, views, rc)
    seen = dm.sparse_points_seen(rec)
    for i, ps in partners.items():
        assert len(ps) <= rc.dense_partners and i not in ps
        z = np.median((seen[i] @ views[i].R.T + views[i].t)[:, 2])
        for j in ps:
            ratio = np.linalg.norm(views[j].centre - views[i].centre) / z
            assert rc.dense_baseline_ratio[0] <= ratio <= rc.dense_baseline_ratio[1]
            assert dm.rectify(views[i], views[j]) is not None


def test_ctrl_c_in_the_dense_step_leaves_the_sparse_model_and_resume_finishes(
    dense: Dense, tmp_path: Path
) -> None:
    out = tmp_path / "recon"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    cfg_file = tmp_path / "cfg.toml"
    cfg_file.write_text(
        "[camera]\nimage_width_px = 640\nimage_height_px = 480\nhfov_deg = 84.0\n"
        "[recon]\nmax_num_features = 2048\nspatial_neighbors = 10\nsift_first_octave = -1\n"
        # depth maps at half the photos' size: the test is of the interruption, not the surface
        "dense_max_image_size_px = 320\nmesh_poisson_depth = 7\n"
    )
    args = [
        sys.executable,
        "-m",
        "avr_mission.cli",
        "reconstruct",
        str(dense.visits[0]),  # the survey alone: its 15 photos map in a minute
        "--out",
        str(out),
        "-c",
        str(cfg_file),
    ]
    # SIGINT as a terminal's Ctrl-C sends it; a shell's background job (CI) inherits it
    # ignored, and Python then raises no KeyboardInterrupt: give the child the default back
    proc = subprocess.Popen(
        args,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    maps = out / "dense" / "stereo" / "depth_maps"
    deadline = time.monotonic() + 600
    while not list(maps.rglob("*.photometric.bin")) and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 130, err.decode()
    done = len(list(maps.rglob("*.photometric.bin")))
    report = json.loads((out / "report.json").read_text())
    assert report["model"] == "sparse" and report["dense_state"].startswith("running")
    assert (out / "sparse" / "0" / "images.bin").is_file() and (out / "proxy.ply").is_file()
    assert not (out / "dense" / "points.ply").exists()
    assert not (out / observed.FILE).exists()  # the space is carved by the finished maps
    assert 1 <= done < report["images_registered"]
    resumed = subprocess.run([*args, "--resume"], env=env, capture_output=True, timeout=900)
    assert resumed.returncode == 0, resumed.stderr.decode()
    report = json.loads((out / "report.json").read_text())
    assert report["model"] == "dense" and "dense_state" not in report
    assert report["dense"]["depth_maps_reused"] == done
    assert (out / "dense" / "points.ply").is_file() and (out / "dense" / "mesh.ply").is_file()
    assert observed.beside(out / "proxy.ply") is not None


def test_resume_needs_the_same_visits(dense: Dense, tmp_path: Path) -> None:
    from avr_mission.cli import main

    code = main(["reconstruct", str(dense.visits[0]), "--out", str(dense.recon), "--resume"])
    assert code == 2


def test_dense_settings_are_checked() -> None:
    from avr_mission.errors import ConfigError

    with pytest.raises(ConfigError, match=r"recon\.dense_max_disparities"):
        dense_step.check_config(ReconConfig(dense_max_disparities=100))


def _photo_of_ground(view: dm.View, texture: np.ndarray, half_m: float) -> np.ndarray:
    """The photo ``view`` takes of the textured ground z = 0 (``texture`` over +-half_m)."""
    import cv2

    s = texture.shape[0]
    to_world = np.array([[2 * half_m / s, 0, -half_m], [0, 2 * half_m / s, -half_m], [0, 0, 1]])
    H = view.K @ np.column_stack([view.R[:, 0], view.R[:, 1], view.t]) @ to_world
    return cv2.warpPerspective(texture, H, view.size_px, flags=cv2.INTER_LINEAR)


def _ground_depth(view: dm.View) -> np.ndarray:
    """The true depth (camera z) of every pixel of ``view`` on the ground z = 0."""
    w, h = view.size_px
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.linalg.inv(view.K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    world = view.R.T @ rays  # ray directions in ENU for depth 1
    with np.errstate(divide="ignore"):
        s = -view.centre[2] / world[2]
    return np.where(np.isfinite(s) & (s > 0), s, 0.0).reshape(h, w)


def test_the_plane_prior_matches_ground_seen_obliquely_from_a_wide_baseline() -> None:
    """A close oblique photo of the ground and a partner 3.5 m aside, both turned towards
    the same spot (the AVR plan's neighbours: B / Z about 0.35, 20 deg apart): the ground's
    disparity runs over hundreds of pixels and its texture is sheared between the photos.
    With the photo's plane (from its sparse points) SGBM matches what is left off the plane,
    and gives the true depth over more of the photo than the search of the whole range."""
    import cv2

    rng = np.random.default_rng(7)
    noise = rng.random((1024, 1024)).astype(np.float32)
    texture = sum(cv2.resize(cv2.resize(noise, (n, n)), (1024, 1024)) for n in (32, 128, 512))
    texture = cv2.normalize(texture, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    target = np.array([0.0, 8.0, 0.0])
    ref = _view(
        np.array([0.0, 0.0, 4.0]), target - np.array([0.0, 0.0, 4.0]), np.array([0, 0, 1.0])
    )
    src_c = np.array([3.5, 0.5, 4.0])
    src = _view(src_c, np.array([0.5, 8.0, 0.0]) - src_c, np.array([0, 0, 1.0]))
    gray_ref = _photo_of_ground(ref, texture, 25.0)
    gray_src = _photo_of_ground(src, texture, 25.0)
    # the photo's sparse points: on the ground, where both photos see it
    truth = _ground_depth(ref)
    ys, xs = np.nonzero(truth > 0)
    pick = rng.choice(len(xs), 400, replace=False)
    rays = np.linalg.inv(ref.K) @ np.stack([xs[pick], ys[pick], np.ones(400)])
    points = (ref.R.T @ (rays * truth[ys[pick], xs[pick]])).T + ref.centre
    points = points[np.abs(points[:, 0]) < 20]
    seen = (points @ src.R.T + src.t)[:, 2] > 0
    points = points[seen]
    normal = dm.photo_plane(ref, points)
    assert normal is not None
    # n . X = 1 in the photo's frame: the ground through the camera 4 m above it
    cam = points @ ref.R.T + ref.t
    assert np.allclose(cam @ normal, 1.0, atol=1e-6)
    rect = dm.rectify(ref, src)
    assert rect is not None
    plane = dm.disparity_plane(rect, ref, normal, dm.rectified_points(rect, ref, points))
    assert plane is not None and np.abs(plane.residuals).max() < 1e-6

    cfg = config_from_dict({}, source="<test>").recon
    both = dm.pair_depth(ref, src, gray_ref, gray_src, points, cfg, normal)
    whole = dm.pair_depth(ref, src, gray_ref, gray_src, points, cfg)
    assert both is not None and whole is not None
    on_ground = truth > 0

    def good(depth: np.ndarray) -> float:
        ok = (depth > 0) & on_ground
        err = np.abs(depth[ok] - truth[ok]) / truth[ok]
        return float(np.sum(err < 0.01)) / float(on_ground.sum())

    print(f"within 1 %: plane prior {good(both):.3f}, whole range {good(whole):.3f}")
    assert good(both) > 0.5
    assert good(both) > good(whole) + 0.05
