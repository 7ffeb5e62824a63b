"""Adaptive viewing rectangles: clusters, lifting, fitting, normal splits and merging."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from avr_mission import scenes
from avr_mission.errors import PlanError
from avr_mission.plan import avr


def _faces(mesh: trimesh.Trimesh):
    return mesh.triangles_center, mesh.face_normals, mesh.area_faces


def _plane_patch(size: float = 20.0, edge: float = 1.0) -> trimesh.Trimesh:
    return scenes.heightfield(size / 2, size / 4, edge, lambda x, y: np.zeros_like(x))


def test_auto_cluster_count_rule():
    assert avr.auto_cluster_count(0.0, 8.0) == 1
    assert avr.auto_cluster_count(256.0, 8.0) == 1
    assert avr.auto_cluster_count(257.0, 8.0) == 2
    assert avr.auto_cluster_count(1e9, 1.0) == avr.MAX_AUTO_CLUSTERS
    with pytest.raises(PlanError, match="d = 0"):
        avr.auto_cluster_count(100.0, 0.0)


def test_cluster_faces_labels_are_contiguous_and_seeded():
    mesh = scenes.random_scene(1)
    c, _, a = _faces(mesh)
    lab = avr.cluster_faces(c, a, 12, seed=4)
    assert lab.shape == (len(c),)
    assert set(np.unique(lab).tolist()) == set(range(12))
    assert np.array_equal(lab, avr.cluster_faces(c, a, 12, seed=4))
    assert (avr.cluster_faces(c, a, 1) == 0).all()


def test_flat_patch_gives_a_rectangle_lifted_by_d():
    mesh = _plane_patch()
    c, n, a = _faces(mesh)
    rects, lab = avr.build_rectangles(c, n, a, np.zeros(len(c), dtype=np.int64), d=6.0, r=6.0)
    assert len(rects) == 1 and (lab == 0).all()
    rect = rects[0]
    assert rect.normal == pytest.approx((0.0, 0.0, 1.0), abs=1e-9)
    assert rect.center_enu_m[2] == pytest.approx(6.0)
    assert sorted(rect.size_m) == pytest.approx([10.0, 20.0], abs=1.0)
    assert rect.size_m[0] >= rect.size_m[1]
    assert rect.cluster_area_m2 == pytest.approx(mesh.area)


def test_narrow_cluster_is_widened_to_r():
    strip = scenes.heightfield(10.0, 0.5, 0.5, lambda x, y: np.zeros_like(x))
    c, n, a = _faces(strip)
    rects, _ = avr.build_rectangles(c, n, a, np.zeros(len(c), dtype=np.int64), d=5.0, r=5.0)
    assert min(rects[0].size_m) == pytest.approx(5.0)


def test_mixed_normal_cluster_is_split_and_faces_its_surfaces():
    box = scenes.grid_box((10.0, 10.0, 10.0), 1.0)
    c, n, a = _faces(box)
    one = np.zeros(len(c), dtype=np.int64)  # the whole box as one cluster
    rects, lab = avr.build_rectangles(c, n, a, one, d=8.0, r=8.0)
    assert len(rects) == 6
    normals = np.array([r.normal for r in rects])
    agree = np.sum(n * normals[lab], axis=1) > math.cos(math.radians(60))
    assert agree.all()
    # each rectangle stands d in front of its face
    for rect in rects:
        faces = lab == rect.id
        depth = (np.asarray(rect.center_enu_m) - c[faces]) @ np.asarray(rect.normal)
        assert depth == pytest.approx(np.full(faces.sum(), 8.0), abs=1e-6)


def test_roof_over_its_ground_gets_its_own_rectangle_in_band():
    # one cluster: 40 x 40 m of ground and, 6 m over it, the 10 x 10 m flat roof of a house
    # (walls left out: they split off by normal). At d = 10 m the roof is 4 m from the ground's
    # rectangle, out of the band d +- eps_d (eps_d = 2.07 m)
    ground = scenes.heightfield(20.0, 20.0, 1.0, lambda x, y: np.zeros_like(x))
    roof = scenes.heightfield(5.0, 5.0, 1.0, lambda x, y: np.full_like(x, 6.0))
    c, n, a = (np.concatenate(x) for x in zip(_faces(ground), _faces(roof), strict=True))
    is_roof = np.arange(len(c)) >= len(ground.faces)
    d = 10.0
    rects, lab = avr.build_rectangles(c, n, a, np.zeros(len(c), dtype=np.int64), d=d, r=d)
    assert len(rects) == 2
    roof_rect = rects[int(np.bincount(lab[is_roof]).argmax())]
    assert (lab[is_roof] == roof_rect.id).all() and (lab[~is_roof] != roof_rect.id).all()
    assert roof_rect.center_enu_m[2] == pytest.approx(6.0 + d)
    eps_d = (math.sqrt(2.0) - 1.0) / 2.0 * d
    for rect in rects:
        faces = lab == rect.id
        depth = (np.asarray(rect.center_enu_m) - c[faces]) @ np.asarray(rect.normal)
        assert (np.abs(depth - d) <= eps_d).all()
    # the same roof 1 m up stays in its ground's band and in its rectangle
    low = scenes.heightfield(5.0, 5.0, 1.0, lambda x, y: np.full_like(x, 1.0))
    c, n, a = (np.concatenate(x) for x in zip(_faces(ground), _faces(low), strict=True))
    rects, _ = avr.build_rectangles(c, n, a, np.zeros(len(c), dtype=np.int64), d=d, r=d)
    assert len(rects) == 1


def test_overhang_underside_gives_a_down_facing_rectangle():
    slab = scenes.grid_box(
        (12.0, 12.0, 0.5), 1.0, trimesh.transformations.translation_matrix([0, 0, 10.0])
    )
    c, n, a = _faces(slab)
    k = avr.auto_cluster_count(slab.area, 4.0)
    rects, _ = avr.build_rectangles(c, n, a, avr.cluster_faces(c, a, k), d=4.0, r=4.0)
    down = [r for r in rects if r.normal[2] < -0.9]
    assert down and all(
        r.center_enu_m[2] == pytest.approx(10.0 - 0.25 - 4.0, abs=0.5) for r in down
    )


def _rect(c, u, v, a, b):
    c, u, v = (np.asarray(x, dtype=float) for x in (c, u, v))
    return avr._Rect(c=c, u=u, v=v, n=np.cross(u, v), a=a, b=b, faces=np.array([0]))


def test_intersecting_rectangles_keep_their_largest_pieces():
    # inside corner: a wall's rectangle and a second wall's rectangle cross at x = 8
    ri = _rect((5, 8, 5), (1, 0, 0), (0, 0, 1), 10.0, 10.0)  # plane y = 8, normal +y
    rj = _rect((8, 5, 5), (0, 1, 0), (0, 0, -1), 10.0, 10.0)  # plane x = 8, normal +x
    assert avr._resolve_pair(ri, rj, 4.0, 2.0)
    assert ri.a == pytest.approx(8.0) and ri.c[0] == pytest.approx(4.0)
    assert rj.a == pytest.approx(8.0) and rj.c[1] == pytest.approx(4.0)
    assert not avr._resolve_pair(ri, rj, 4.0, 2.0)  # now they only touch


def test_coplanar_overlap_is_split_at_the_bisector_or_merged():
    ri = _rect((0, 0, 8), (1, 0, 0), (0, 1, 0), 10.0, 6.0)
    rj = _rect((8, 0, 8), (1, 0, 0), (0, 1, 0), 10.0, 6.0)
    assert avr._resolve_pair(ri, rj, 4.0, 2.0)
    assert ri.c[0] + ri.a / 2 == pytest.approx(4.0)
    assert rj.c[0] - rj.a / 2 == pytest.approx(4.0)
    big = _rect((0, 0, 8), (1, 0, 0), (0, 1, 0), 20.0, 20.0)
    small = _rect((1, 1, 8.5), (1, 0, 0), (0, 1, 0), 4.0, 4.0)
    assert avr._resolve_pair(big, small, 4.0, 2.0)
    assert not small.alive and len(big.faces) == 2


@pytest.mark.parametrize("name", scenes.SCENE_NAMES)
def test_scene_rectangles_face_their_faces(name):
    mesh = scenes.build_scene(name, seed=0, edge_m=2.0)
    c, n, a = _faces(mesh)
    d = 8.0
    lab0 = avr.cluster_faces(c, a, avr.auto_cluster_count(mesh.area, d))
    rects, lab = avr.build_rectangles(c, n, a, lab0, d=d, r=d)
    assert [r.id for r in rects] == list(range(len(rects)))
    assert lab.min() == 0 and lab.max() == len(rects) - 1
    normals = np.array([r.normal for r in rects])
    agree = np.sum(n * normals[lab], axis=1) > math.cos(math.radians(60))
    assert a[agree].sum() / a.sum() > 0.85
    assert all(min(r.size_m) >= d / 2 - 1e-9 for r in rects)
    assert sum(r.cluster_face_count for r in rects) == len(c)


def test_mismatched_inputs_raise():
    with pytest.raises(PlanError, match="one of each per face"):
        avr.build_rectangles(
            np.zeros((3, 3)), np.zeros((2, 3)), np.ones(3), np.zeros(3, dtype=np.int64), 5.0, 5.0
        )
