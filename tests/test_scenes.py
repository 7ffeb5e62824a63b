"""Synthetic scenes: deterministic, evenly remeshed, with the structures they promise."""

from __future__ import annotations

import numpy as np
import pytest

from avr_mission import scenes


@pytest.fixture(scope="module", params=scenes.SCENE_NAMES)
def scene(request):
    return request.param, scenes.build_scene(request.param, seed=0, edge_m=2.0)


def test_same_seed_same_mesh(scene):
    name, mesh = scene
    again = scenes.build_scene(name, seed=0, edge_m=2.0)
    assert np.array_equal(mesh.vertices, again.vertices)
    assert np.array_equal(mesh.faces, again.faces)


def test_other_seed_other_mesh():
    a = scenes.build_scene("village", seed=0, edge_m=2.0)
    b = scenes.build_scene("village", seed=1, edge_m=2.0)
    assert len(a.faces) != len(b.faces) or not np.allclose(a.vertices, b.vertices)


def test_no_edge_longer_than_target(scene):
    _, mesh = scene
    lengths = mesh.edges_unique_length
    assert lengths.max() <= 2.0 + 1e-9
    assert np.median(lengths) > 0.5  # even, not over-refined
    assert len(mesh.nondegenerate_faces()) == len(mesh.faces)


def test_ground_at_zero_and_clear_pad_at_origin(scene):
    _, mesh = scene
    c, n = mesh.triangles_center, mesh.face_normals
    assert mesh.bounds[0, 2] == pytest.approx(0.0, abs=0.05)
    near = np.linalg.norm(c[:, :2], axis=1) < scenes.CLEAR_PAD_RADIUS_M
    assert near.sum() > 20
    assert (n[near, 2] > 0.9).all()  # only ground up there
    assert c[near, 2].max() < 1.5  # the valley floor undulates by about a metre


def test_village_has_overhangs_and_several_buildings():
    mesh = scenes.build_scene("village", seed=0, edge_m=2.0)
    c, n, a = mesh.triangles_center, mesh.face_normals, mesh.area_faces
    under = (n[:, 2] < -0.9) & (c[:, 2] > 2.5)  # roof and arcade undersides
    assert a[under].sum() > 100.0
    walls = (np.abs(n[:, 2]) < 0.1) & (c[:, 2] > 1.0)
    # several buildings: wall faces face many different directions (random yaws)
    headings = np.round(np.degrees(np.arctan2(n[walls, 1], n[walls, 0])) / 10.0)
    assert len(np.unique(headings)) >= 8
    assert 8.0 < mesh.bounds[1, 2] < 14.0


def test_plant_has_tall_column_and_elevated_pipes():
    mesh = scenes.build_scene("plant", seed=0, edge_m=2.0)
    c, n = mesh.triangles_center, mesh.face_normals
    assert mesh.bounds[1, 2] > 18.0  # the column
    pipes = (c[:, 2] > 5.0) & (c[:, 2] < 7.5) & (c[:, 1] < -10.0)
    assert (n[pipes, 2] < -0.5).sum() > 20  # pipe and beam undersides, high above ground


def test_bridge_spans_a_valley():
    mesh = scenes.build_scene("bridge", seed=0, edge_m=2.0)
    c, n = mesh.triangles_center, mesh.face_normals
    rims = c[np.abs(c[:, 0]) > 45.0, 2]
    assert rims.mean() > 10.0  # rims high, floor at 0
    deck_under = (n[:, 2] < -0.9) & (c[:, 2] > 12.0)
    assert deck_under.sum() > 30


def test_random_scene_is_seeded_and_small():
    a = scenes.random_scene(3)
    b = scenes.random_scene(3)
    assert np.array_equal(a.faces, b.faces)
    assert len(a.faces) < 20_000
    assert a.edges_unique_length.max() <= 40.0 / 20.0 + 1e-9


def test_unknown_scene_names_the_choices():
    with pytest.raises(scenes.SceneError, match="village"):
        scenes.build_scene("castle")
    with pytest.raises(scenes.SceneError, match="edge_m"):
        scenes.build_scene("plant", edge_m=0.0)


def test_split_long_edges_is_conforming():
    box = scenes.grid_box((10.0, 1.0, 1.0), 10.0)
    v, f = scenes.split_long_edges(box.vertices, box.faces, 0.8)
    import trimesh

    m = trimesh.Trimesh(v, f)
    assert m.is_watertight
    assert m.volume == pytest.approx(10.0)
    assert m.edges_unique_length.max() <= 0.8
