"""The CPU depth maps' filters on synthetic depth maps of a tilted plane (no rendering, no
SGBM): the geometric consistency check, the partners' median and the normals."""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
import pytest

from avr_mission.config import config_from_dict
from avr_mission.recon import depthmaps as dm

NORMAL = np.array([-0.1, 0.05, 1.0]) / np.linalg.norm([-0.1, 0.05, 1.0])
"""The plane z = 0.1 x - 0.05 y through the origin, unit normal (upwards)."""


def _view(i: int, centre: np.ndarray, look: np.ndarray, size: tuple[int, int]) -> dm.View:
    z = look / np.linalg.norm(look)
    x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z])
    w, h = size
    K = np.array([[0.8 * w, 0, w / 2 - 0.5], [0, 0.8 * w, h / 2 - 0.5], [0, 0, 1]])
    return dm.View(i, f"v{i}", K, R, -R @ centre, size, 1.0)


def _plane_depth(view: dm.View) -> np.ndarray:
    w, h = view.size_px
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.linalg.inv(view.K) @ np.stack([u.ravel(), v.ravel(), np.ones(w * h)])
    lam = -(NORMAL @ view.centre) / (NORMAL @ (view.R.T @ rays))
    return lam.reshape(h, w).astype(np.float32)


def _views() -> list[dm.View]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(4):
        c = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(9, 11)])
        look = np.array([rng.uniform(-0.1, 0.1), rng.uniform(-0.1, 0.1), -1.0])
        out.append(_view(i, c, look, (160, 120) if i != 2 else (120, 90)))
    return out


def test_a_depth_is_kept_where_other_views_agree_and_dropped_where_none_does() -> None:
    views = _views()
    depths = [_plane_depth(v) for v in views]
    ref, others = views[0], list(zip(views[1:], depths[1:], strict=True))
    photometric = depths[0].copy()
    wrong = np.zeros(photometric.shape, bool)
    wrong[40:60, 60:100] = True
    photometric[wrong] *= 1.05  # 5 % off: beyond dense_max_depth_error (1 %)
    photometric[:5] = 0.0  # no depth
    rc = config_from_dict({}, source="<test>").recon
    geo, count = dm.consistent_depth(ref, photometric, others, rc)
    assert geo.dtype == np.float32 and count.shape == geo.shape
    assert not geo[wrong].any() and not count[wrong].any()
    assert not geo[:5].any() and not count[:5].any()
    right = ~wrong
    right[:5] = False
    # the plane's true depth agrees with every view that sees that part of it
    assert (count[right] >= 1).mean() > 0.9 and (count[right] == 3).mean() > 0.5
    assert np.array_equal(geo[count >= 1], photometric[count >= 1])
    two = dataclasses.replace(rc, dense_min_agreeing_views=2)
    geo2, count2 = dm.consistent_depth(ref, photometric, others, two)
    assert np.array_equal(count2, count) and np.array_equal(geo2 > 0, count >= 2)
    # nothing agrees with a view that sees nothing
    empty, none = dm.consistent_depth(ref, np.zeros_like(photometric), others, rc)
    assert not empty.any() and not none.any()


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_the_partners_join_is_the_median_of_their_depths(k: int) -> None:
    rng = np.random.default_rng(k)
    depths = [
        np.where(rng.random((30, 40)) < 0.3, 0.0, rng.uniform(5, 15, (30, 40))).astype(np.float32)
        for _ in range(k)
    ]
    stack = np.stack(depths)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels: no depth
        want = np.nan_to_num(np.nanmedian(np.where(stack > 0, stack, np.nan), axis=0))
    assert np.array_equal(dm.join_partners(depths), want.astype(np.float32))


def test_normals_of_a_plane_are_its_normal_facing_the_camera() -> None:
    view = _views()[0]
    depth = _plane_depth(view)
    depth[50:52, 70:72] = 0.0
    n = dm.depth_normals(view, depth)
    assert n.dtype == np.float32 and n.shape == (120, 160, 3)
    up = view.R @ NORMAL  # towards the camera above the plane: negative z in its frame
    inner = np.zeros(depth.shape, bool)
    inner[2:-2, 2:-2] = True
    inner[46:56, 66:76] = False  # next to the hole: the reversed ray
    assert np.allclose(n[inner], up, atol=1e-4) and up[2] < 0
    assert not n[50:52, 70:72].any()
    assert np.allclose(np.linalg.norm(n[depth > 0], axis=1), 1.0, atol=1e-5)


def test_each_map_is_checked_against_its_partners_and_the_photos_sharing_most_points() -> None:
    partners = {1: [2], 2: [1], 3: [], 4: [1], 5: [4]}
    shared = {(1, 3): 50, (1, 5): 30, (1, 4): 10, (2, 3): 25, (3, 5): 19, (2, 5): 40}
    rc = config_from_dict({}, source="<test>").recon
    # partners, and the photos that took the photo as one
    off = dm.consistency_views(shared, partners, dataclasses.replace(rc, dense_consistency_views=0))
    assert off == {1: {2, 4}, 2: {1}, 3: set(), 4: {1, 5}, 5: {4}}
    # and the two sharing the most points (of those sharing recon.dense_min_shared_points = 20)
    two = dm.consistency_views(shared, partners, dataclasses.replace(rc, dense_consistency_views=2))
    assert two == {1: {2, 3, 4, 5}, 2: {1, 3, 5}, 3: {1, 2}, 4: {1, 5}, 5: {1, 2, 4}}
