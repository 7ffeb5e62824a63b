"""raycast.py: Embree first hits, occlusion, distance bounds and segment clearance."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from avr_mission.mesh import prepare_proxy
from avr_mission.raycast import SceneIndex


@pytest.fixture(scope="module")
def box_index() -> SceneIndex:
    """A 10 m cube centred at (0, 0, 5), remeshed to 1 m edges."""
    box = trimesh.creation.box((10.0, 10.0, 10.0))
    box.apply_translation((0, 0, 5))
    return SceneIndex(prepare_proxy(box, 1.0))


def test_attributes_match_the_mesh(box_index: SceneIndex) -> None:
    m = box_index.mesh
    assert np.allclose(box_index.face_centers, m.triangles_center)
    assert np.allclose(box_index.face_normals, m.face_normals)
    assert np.allclose(box_index.face_areas, m.area_faces)
    assert box_index.face_areas.sum() == pytest.approx(600.0)


def test_first_hit_distances_and_faces(box_index: SceneIndex) -> None:
    o = np.array([[-20, 0, 5], [0, 0, 30], [-20, 20, 5], [3, 2, 5], [-20, 0, 5]])
    d = np.array([[1, 0, 0], [0, 0, -3], [1, 0, 0], [0, 0, 1], [0, 0, 0]])
    face, dist = box_index.first_hit(o, d)
    assert dist[0] == pytest.approx(15.0, abs=1e-4)
    assert dist[1] == pytest.approx(20.0, abs=1e-4)
    assert face[2] == -1 and np.isinf(dist[2])
    assert dist[3] == pytest.approx(5.0, abs=1e-4)  # from inside, the roof
    assert face[4] == -1  # zero direction never hits
    assert np.allclose(box_index.face_normals[face[0]], [-1, 0, 0])
    assert np.allclose(box_index.face_normals[face[1]], [0, 0, 1])


def test_segments_blocked_strictly_between(box_index: SceneIndex) -> None:
    a = np.array([[-20, 0, 5], [-20, 0, 5], [-20, 0, 5], [-20, 20, 5], [-5, 0, 5]])
    b = np.array([[20, 0, 5], [-6, 0, 5], [-5, 0, 5], [20, 20, 5], [-20, 0, 5]])
    assert box_index.segments_blocked(a, b).tolist() == [True, False, False, False, False]


def test_precision_far_from_the_origin() -> None:
    box = trimesh.creation.box((10.0, 10.0, 10.0))
    box.apply_translation((2_600_000.0, 1_200_000.0, 500.0))
    index = SceneIndex(box)
    o = np.array([[2_600_000.0 - 20.0, 1_200_000.0, 500.0]])
    _, dist = index.first_hit(o, np.array([[1.0, 0, 0]]))
    assert dist[0] == pytest.approx(15.0, abs=1e-3)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_distance_never_overestimates_and_is_exact_below_threshold(seed: int) -> None:
    rng = np.random.default_rng(seed)
    parts = []
    for _ in range(3):
        b = trimesh.creation.box(rng.uniform(1, 8, 3))
        b.apply_translation(rng.uniform(-8, 8, 3))
        parts.append(b)
    # a coarse mesh with a few large triangles, as real proxies have
    index = SceneIndex(trimesh.util.concatenate(parts))
    pts = rng.uniform(-15, 15, size=(300, 3))
    _, truth, _ = trimesh.proximity.closest_point(index.mesh, pts)
    lower = index.distance_to_surface(pts)
    assert (lower <= truth + 1e-9).all()
    assert (truth - lower).max() <= index.sample_error_m + 1e-9
    thr = 3.0
    refined = index.distance_to_surface(pts, exact_below_m=thr)
    assert (refined <= truth + 1e-9).all()
    near = refined < thr
    assert np.allclose(refined[near], truth[near], atol=1e-9)
    assert ((refined >= thr) == (truth >= thr)).all()


def test_closest_faces(box_index: SceneIndex) -> None:
    dist, face = box_index.closest_faces(np.array([[0.3, 0.2, 13.0], [-7.0, 0.1, 4.0]]))
    assert dist.tolist() == pytest.approx([3.0, 2.0])
    assert np.allclose(box_index.face_normals[face], [[0, 0, 1], [-1, 0, 0]])


def test_segment_clearance_against_analytic_distance(box_index: SceneIndex) -> None:
    # horizontal segments passing the cube's west face (x = -5) at known distances
    gaps = np.array([0.5, 1.9, 1.99, 2.01, 2.1, 3.0, 6.0])
    a = np.column_stack([-5 - gaps, np.full(len(gaps), -20.0), np.full(len(gaps), 5.0)])
    b = a + np.array([0.0, 40.0, 0.0])
    ok = box_index.segments_clearance_ok(a, b, 2.0)
    assert ok.tolist() == [False, False, False, True, True, True, True]
    # a segment through the cube and one ending inside it
    through = box_index.segments_clearance_ok(
        [[-20, 0, 5], [-20, 0, 5]], [[20, 0, 5], [0, 0, 5]], 2.0
    )
    assert not through.any()


def test_segment_clearance_zero_length_and_vertical(box_index: SceneIndex) -> None:
    p = np.array([[-8.0, 0, 5], [-6.5, 0, 5], [0, 0, 13], [0, 0, 11.5]])
    ok = box_index.segments_clearance_ok(p[[0, 1, 2]], p[[0, 1, 3]], 2.0)
    assert ok.tolist() == [True, False, False]
