"""``evaluate``'s dense figures: which true surface no camera can see from anywhere, and the
dense cloud rendered into a photo for the paper's depth error and pixel completeness."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from avr_mission.raycast import SceneIndex
from avr_mission.recon.evaldense import (
    PointChunks,
    enclosed_samples,
    placement,
    point_spacing,
    render_points,
    rendered_samples,
    truth_depth,
)


def test_the_ground_under_a_closed_building_is_enclosed_and_the_open_ground_is_not() -> None:
    ground = trimesh.creation.box(extents=(30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box(extents=(8.0, 6.0, 5.0))  # closed: walls, roof and floor
    house.apply_translation((0.0, 0.0, 2.5))
    canopy = trimesh.creation.box(extents=(6.0, 6.0, 0.3))  # open underneath
    canopy.apply_translation((10.0, 0.0, 4.0))
    scene = trimesh.util.concatenate([ground, house, canopy])
    index = SceneIndex(scene)
    up = np.array([0.0, 0.0, 1.0])
    samples = np.array(
        [
            [0.0, 0.0, 0.0],  # the ground under the house
            [2.0, 1.0, 0.0],  # the same
            [-10.0, -10.0, 0.0],  # open ground
            [10.0, 0.0, 0.0],  # under the open canopy: a camera beside it sees it
            [0.0, 0.0, 5.0],  # the roof
        ]
    )
    enclosed = enclosed_samples(index, samples, np.tile(up, (len(samples), 1)))
    assert enclosed.tolist() == [True, True, False, False, False]


# a camera 10 m above the ground looking straight down: columns of R are its axes in ENU
# (x east, y south, z down)
DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])
K = np.array([[50.0, 0.0, 40.0], [0.0, 50.0, 30.0], [0.0, 0.0, 1.0]])
SHAPE = (60, 80)


def _ground(step: float) -> np.ndarray:
    g = np.arange(-12.0, 12.0, step)
    x, y = np.meshgrid(g, g)
    return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)]).astype(np.float32)


def test_a_dense_ground_renders_everywhere_at_its_depth_and_a_stray_point_stays_small() -> None:
    ground = _ground(0.1)  # 0.5 px apart at 10 m: every pixel gets a point
    stray = np.array([[0.0, 0.0, 5.0]], np.float32)  # 5 m above the ground, alone
    pts = np.vstack([ground, stray])
    spacing = point_spacing(cKDTree(pts))
    level = np.zeros(len(pts), np.uint32)
    level[-1] = 3
    c = np.array([0.0, 0.0, 10.0])
    chunks = PointChunks(pts, spacing, level)
    seen, sp, lev = chunks.in_view(DOWN, c, K, SHAPE, 4)
    assert 0 < len(seen) < len(pts)  # the cubes outside the view are left out
    depth, got = render_points(seen, sp, lev, DOWN, c, K, SHAPE)
    assert np.isfinite(depth).all()
    stray_px = got == 3
    # the stray point's spacing is capped at twice the cloud's median (0.2 m, not the 5 m to
    # its neighbours): at 5 m a 3 x 3 splat, not the largest, 9 x 9
    assert stray_px.sum() == 9
    assert np.allclose(depth[stray_px], 5.0, atol=1e-4)
    assert np.allclose(depth[~stray_px], 10.0, atol=1e-4)


def test_a_sparse_ground_is_splatted_to_close_its_gaps() -> None:
    ground = _ground(0.5)  # 2.5 px apart at 10 m
    spacing = point_spacing(cKDTree(ground))
    c = np.array([0.0, 0.0, 10.0])
    depth, _ = render_points(ground, spacing, np.zeros(len(ground), np.uint32), DOWN, c, K, SHAPE)
    assert np.isfinite(depth).mean() == 1.0


def test_pixel_completeness_counts_points_on_the_truth_and_not_the_backdrop(tmp_path) -> None:
    """Half the photo is the site's ground, half the backdrop (face ids past the truth's):
    only the site's half counts, and a point off the surface does not complete its pixels."""
    (tmp_path / "truth").mkdir()
    gt = np.full(SHAPE, 10.0, np.float32)
    faces = np.zeros(SHAPE, np.int32)
    faces[:, 40:] = 7  # the backdrop: the truth has 5 faces
    np.save(tmp_path / "truth" / "a.depth.npy", gt)
    np.save(tmp_path / "truth" / "a.faces.npy", faces)
    entry = {
        "name": "a.jpg",
        "depth": "truth/a.depth.npy",
        "faces": "truth/a.faces.npy",
        "render_R_enu_from_cam": DOWN.tolist(),
        "render_position_enu_m": [0.0, 0.0, 10.0],
    }
    _, valid = truth_depth(tmp_path, entry, 50.0, 5)
    assert valid.sum() == 60 * 40
    ground = _ground(0.1)
    west = ground[:, 0] < 0.0  # the site's half of the photo (east is +x, image right)
    dist = np.where(ground[:, 1] > 0.0, 0.3, 0.0)  # the north half lies 0.3 m off the truth
    camera = {"width_px": 80, "height_px": 60, "fx_px": 50.0, "fy_px": 50.0}
    camera |= {"cx_px": 40.0, "cy_px": 30.0}
    out = rendered_samples(
        ground,
        cKDTree(ground),
        dist,
        [("a.jpg", tmp_path, entry)],
        camera,
        50.0,
        (0.05, 0.1, 0.5),
        5,
    )
    assert out["pixel_coverage"] == 1.0
    at = [t["pixel_completeness"] for t in out["pixel_completeness_at_tau"]]
    assert abs(at[0] - 0.5) < 0.05 and at[1] == at[0] and at[2] == 1.0
    assert west.any()


def test_placement_recovers_a_known_shift_and_refuses_a_flat_site() -> None:
    ground = trimesh.creation.box(extents=(40.0, 40.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box(extents=(8.0, 6.0, 5.0))
    house.apply_translation((3.0, -2.0, 2.5))
    scene = trimesh.util.concatenate([ground, house])
    cloud, _ = trimesh.sample.sample_surface_even(scene, 60_000, seed=1)
    shift = np.array([0.03, -0.02, 0.045])  # what a GNSS-placed model is off by
    rng = np.random.default_rng(2)
    noisy = cloud - shift + rng.normal(0.0, 0.005, cloud.shape)
    fitted = placement(SceneIndex(scene), noisy)
    assert fitted is not None
    t, used = fitted
    assert np.allclose(t, shift, atol=0.002) and used > 40_000
    # the ground alone cannot say where along it the model sits
    flat, _ = trimesh.sample.sample_surface_even(ground, 20_000, seed=1)
    top = flat[flat[:, 2] > -0.01]
    assert placement(SceneIndex(ground), top - shift) is None
