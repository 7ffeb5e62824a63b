"""Viewing grids: spacing, single rows, look directions aimed at the cluster's faces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from avr_mission import scenes
from avr_mission.config import CameraConfig
from avr_mission.model import Rectangle
from avr_mission.plan import avr, grid

CAM = CameraConfig()
EPS = (math.sqrt(2.0) - 1.0) / 2.0


def _rect(size, rid=0, z=6.0):
    return Rectangle(
        id=rid,
        center_enu_m=(0.0, 0.0, z),
        axis_u=(1.0, 0.0, 0.0),
        axis_v=(0.0, 1.0, 0.0),
        normal=(0.0, 0.0, 1.0),
        size_m=size,
    )


def test_grid_points_cover_the_rectangle_at_resolution_r():
    pts = grid.grid_points(_rect((20.0, 9.0)), 4.0)
    assert len(pts) == 5 * 3
    xs, ys = np.unique(pts[:, 0].round(9)), np.unique(pts[:, 1].round(9))
    assert np.diff(xs) == pytest.approx(np.full(4, 4.0))
    assert np.diff(ys) == pytest.approx(np.full(2, 3.0))
    assert pts.mean(axis=0) == pytest.approx([0.0, 0.0, 6.0])
    assert xs[0] == pytest.approx(-8.0)  # cell centres: half a cell in from the edge


def test_narrow_rectangle_gets_a_single_row():
    pts = grid.grid_points(_rect((12.0, 2.0)), 4.0)
    assert len(pts) == 3
    assert np.allclose(pts[:, 1], 0.0)


def _ground(half: float, edge: float = 1.0):
    mesh = scenes.heightfield(half, half, edge, lambda x, y: np.zeros_like(x))
    return mesh.triangles_center, mesh.face_normals, mesh.area_faces


def test_views_over_their_faces_look_straight_down():
    c, n, a = _ground(10.0)
    rect = _rect((20.0, 20.0))
    views = grid.build_views(
        [rect], np.zeros(len(c), dtype=np.int64), c, n, a, CAM, 6.0, EPS * 6.0, 6.0
    )
    assert [v.id for v in views] == list(range(16))
    assert all(v.rect_id == 0 for v in views)
    for v in views:
        look = np.asarray(v.look_enu)
        assert np.isfinite(look).all() and np.linalg.norm(look) == pytest.approx(1.0)
        assert v.pitch_deg < -75.0  # nearly nadir; tilted only toward the patch centre


def test_views_past_the_edge_tilt_onto_the_cluster_or_are_dropped():
    c, n, a = _ground(5.0)  # a 10 m patch under a 40 m rectangle
    rect = _rect((40.0, 40.0))
    d = 6.0
    views = grid.build_views([rect], np.zeros(len(c), dtype=np.int64), c, n, a, CAM, d, EPS * d, d)
    assert 0 < len(views) < len(grid.grid_points(rect, d))
    half = 0.5 * math.radians(min(CAM.hfov_deg, CAM.vfov_deg))
    for v in views:
        p, look = np.asarray(v.position_enu_m), np.asarray(v.look_enu)
        rel = c - p
        cosang = rel @ look / np.linalg.norm(rel, axis=1)
        assert (cosang >= math.cos(half) - 1e-9).any()  # sees faces of its cluster
        hit = p + look * (-p[2] / look[2])  # where the optical axis meets the ground
        assert np.abs(hit[:2]).max() <= 5.0 + 1e-6  # on the patch, never into the sky


def test_underside_views_look_up():
    c, n, a = _ground(8.0)
    n = -n  # the underside of a canopy
    c = c + np.array([0.0, 0.0, 12.0])
    rects, lab = avr.build_rectangles(c, n, a, np.zeros(len(c), dtype=np.int64), 6.0, 6.0)
    views = grid.build_views(rects, lab, c, n, a, CAM, 6.0, EPS * 6.0, 6.0)
    assert views and all(v.pitch_deg > 60.0 for v in views)
    assert all(v.position_enu_m[2] == pytest.approx(6.0) for v in views)


@pytest.mark.parametrize("name", scenes.SCENE_NAMES)
def test_scene_views_each_see_their_own_cluster(name):
    mesh = scenes.build_scene(name, seed=0, edge_m=2.0)
    c, n, a = mesh.triangles_center, mesh.face_normals, mesh.area_faces
    d = 8.0
    lab0 = avr.cluster_faces(c, a, avr.auto_cluster_count(mesh.area, d))
    rects, lab = avr.build_rectangles(c, n, a, lab0, d, d)
    views = grid.build_views(rects, lab, c, n, a, CAM, d, EPS * d, d)
    assert len(views) >= len(rects) // 2
    half = 0.5 * math.radians(min(CAM.hfov_deg, CAM.vfov_deg))
    for v in views:
        faces = lab == v.rect_id
        rel = c[faces] - np.asarray(v.position_enu_m)
        dist = np.linalg.norm(rel, axis=1)
        look = np.asarray(v.look_enu)
        seen = (rel @ look >= math.cos(half) * dist) & (np.sum(rel * n[faces], axis=1) < 0)
        assert seen.any(), f"view {v.id} sees no face of rectangle {v.rect_id}"
