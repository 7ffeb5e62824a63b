"""quality.py: Vis(f, s), kappa, Theta and Q against brute-force references."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from trimesh.ray.ray_triangle import RayMeshIntersector

from avr_mission import quality
from avr_mission.config import CameraConfig
from avr_mission.mesh import prepare_proxy
from avr_mission.raycast import SceneIndex

CAM = CameraConfig()
D = 8.0
EPS = (math.sqrt(2) - 1) / 2 * D


def _scene() -> trimesh.Trimesh:
    """Ground 40 x 40 m, a 6 m building and an overhanging slab on posts."""
    ground = trimesh.creation.box((40, 40, 0.2))
    ground.apply_translation((0, 0, -0.1))
    house = trimesh.creation.box((6, 6, 6))
    house.apply_translation((-6, 0, 3))
    slab = trimesh.creation.box((8, 5, 0.4))
    slab.apply_translation((6, 4, 4.0))
    return prepare_proxy(trimesh.util.concatenate([ground, house, slab]), 1.5)


@pytest.fixture(scope="module")
def index() -> SceneIndex:
    return SceneIndex(_scene())


def _reference_vis(index: SceneIndex, pos: np.ndarray, look: np.ndarray) -> np.ndarray:
    """(F, m) bool by brute force over every pair, rays by trimesh's pure-numpy intersector."""
    c, n = index.face_centers, index.face_normals
    lk, rt, up = quality.camera_axes(look)
    tan_h = math.tan(math.radians(CAM.hfov_deg) / 2)
    tan_v = math.tan(math.radians(CAM.vfov_deg) / 2)
    out = np.zeros((len(c), len(pos)), dtype=bool)
    ray = RayMeshIntersector(index.mesh)
    gap = 1e-3 * D + 1e-3
    for j in range(len(pos)):
        v = c - pos[j]
        dist = np.linalg.norm(v, axis=1)
        z = v @ lk[j]
        ok = (
            (np.abs(dist - D) <= EPS)
            & (z > 0)
            & (np.abs(v @ rt[j]) <= tan_h * z)
            & (np.abs(v @ up[j]) <= tan_v * z)
            & (np.einsum("ij,ij->i", v, n) < 0)
        )
        cand = np.flatnonzero(ok)
        if len(cand) == 0:
            continue
        locs, ray_idx, _ = ray.intersects_location(
            np.repeat(pos[j][None], len(cand), 0), v[cand] / dist[cand, None]
        )
        hit_d = np.linalg.norm(locs - pos[j], axis=1)
        blocked = np.zeros(len(cand), dtype=bool)
        blocked[ray_idx[hit_d < dist[cand][ray_idx] - gap]] = True
        out[cand[~blocked], j] = True
    return out


def _views(index: SceneIndex, seed: int, m: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    f = rng.choice(len(index.face_centers), m, p=index.face_areas / index.face_areas.sum())
    jitter = rng.normal(scale=0.2, size=(m, 3))
    look = -index.face_normals[f] + jitter
    pos = index.face_centers[f] + D * index.face_normals[f] + rng.normal(scale=1.0, size=(m, 3))
    return pos, look / np.linalg.norm(look, axis=1, keepdims=True)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_visibility_matches_brute_force(index: SceneIndex, seed: int) -> None:
    pos, look = _views(index, seed, 12)
    stats = quality.VisibilityStats()
    vis = quality.visibility(index, pos, look, CAM, D, EPS, stats=stats)
    ref = _reference_vis(index, pos, look)
    got = vis.toarray()
    assert vis.shape == ref.shape and vis.dtype == bool
    assert (got != ref).sum() <= max(2, 0.002 * ref.sum()), "float32 vs float64 edge cases only"
    assert stats.visible_pairs == vis.nnz
    assert stats.rays_cast >= stats.visible_pairs
    assert stats.pairs_tested >= stats.rays_cast


def test_nadir_view_sees_the_distance_band_disc_and_nothing_in_shadow() -> None:
    ground = prepare_proxy(trimesh.creation.box((60, 60, 0.01)), 0.5)
    occluder = trimesh.creation.box((1.0, 1.0, 0.2))
    occluder.apply_translation((0, 0, 4.0))
    index = SceneIndex(trimesh.util.concatenate([ground, occluder]))
    pos = np.array([[0.0, 0.0, D]])
    vis = quality.visibility(index, pos, [[0, 0, -1]], CAM, D, EPS).toarray()[:, 0]
    c = index.face_centers
    on_ground = c[:, 2] > 0.004
    r = np.linalg.norm(c[:, :2], axis=1)
    seen = vis & on_ground
    # band: distance <= d + eps -> radius <= sqrt((d + eps)^2 - (d - 0.005)^2)
    assert r[seen].max() <= math.sqrt((D + EPS) ** 2 - (D - 0.005) ** 2) + 1e-9
    assert seen.sum() > 100
    # the occluder's shadow (centre disc under it) is hidden; its top, 3.9 m from the camera,
    # is outside the distance band
    assert not (vis & on_ground & (np.abs(c[:, 0]) < 0.45) & (np.abs(c[:, 1]) < 0.45)).any()
    shadow_ring = on_ground & (r > 0.8) & (r < 1.5)
    assert vis[shadow_ring].any()
    assert not vis[c[:, 2] > 4.09].any()


def test_frustum_uses_horizontal_image_axis() -> None:
    wall = prepare_proxy(trimesh.creation.box((80, 0.01, 80)), 0.4)
    index = SceneIndex(wall)
    cam = CameraConfig(image_width_px=4000, image_height_px=1000, hfov_deg=60.0)
    pos = np.array([[0.0, -7.0, 0.0]])  # south of the wall, looking north
    vis = quality.visibility(index, pos, [[0, 1, 0]], cam, 7.0, 3.0).toarray()[:, 0]
    c = index.face_centers[vis]
    depth = c[:, 1] - pos[0, 1]
    assert (np.abs(c[:, 0]) <= math.tan(math.radians(30.0)) * depth + 1e-9).all()
    assert (np.abs(c[:, 2]) <= math.tan(math.radians(cam.vfov_deg / 2)) * depth + 1e-9).all()
    assert np.abs(c[:, 0]).max() > 2.5 * np.abs(c[:, 2]).max()


def test_back_faces_are_never_visible() -> None:
    plane = prepare_proxy(trimesh.creation.box((30, 30, 0.01)), 1.0)
    index = SceneIndex(plane)
    below = np.array([[0.0, 0.0, -D]])
    vis = quality.visibility(index, below, [[0, 0, 1]], CAM, D, EPS).toarray()[:, 0]
    bottom = index.face_normals[:, 2] < -0.9
    assert vis[bottom].sum() > 50 and not vis[~bottom].any()


def test_face_quality_matches_the_definition(index: SceneIndex) -> None:
    pos, look = _views(index, 3, 40)
    vis = quality.visibility(index, pos, look, CAM, D, EPS)
    fq = quality.face_quality(vis, index, pos)
    dense = vis.toarray()
    assert (fq.kappa == dense.sum(axis=1)).all()
    rng = np.random.default_rng(0)
    faces = rng.choice(np.flatnonzero(fq.kappa >= 2), 150, replace=False)
    for f in np.concatenate([faces, np.flatnonzero(fq.kappa < 2)[:20]]):
        views = np.flatnonzero(dense[f])
        if len(views) < 2:
            assert fq.theta_deg[f] == 0 and fq.quality[f] == 0
            assert (fq.best_pair[f] == -1).all()
            continue
        rays = index.face_centers[f] - pos[views]
        best, arg = -1.0, (0, 0)
        in_range = False
        for i in range(len(views)):
            for j in range(i + 1, len(views)):
                cosang = rays[i] @ rays[j] / np.linalg.norm(rays[i]) / np.linalg.norm(rays[j])
                ang = math.degrees(math.acos(max(-1.0, min(1.0, cosang))))
                in_range |= 5.0 <= ang <= 20.0
                if ang > best:
                    best, arg = ang, (i, j)
        assert fq.theta_deg[f] == pytest.approx(best, abs=1e-6)
        assert bool(fq.pair_in_range[f]) == in_range
        i, j = arg
        q = math.sin(math.radians(best)) / (np.linalg.norm(rays[i]) * np.linalg.norm(rays[j]))
        assert fq.quality[f] == pytest.approx(q, rel=1e-6)


def test_quality_report_is_area_weighted() -> None:
    fq = quality.FaceQuality(
        kappa=np.array([0, 1, 3, 4]),
        theta_deg=np.array([0.0, 0.0, 10.0, 30.0]),
        quality=np.array([0.0, 0.0, 0.02, 0.01]),
        best_pair=np.full((4, 2), -1),
        pair_in_range=np.array([False, False, True, True]),
    )
    area = np.array([1.0, 2.0, 3.0, 4.0])
    rep = quality.quality_report(fq, area, 3, 0.015, 5.0, 20.0)
    assert rep["share_seen"] == pytest.approx(0.9)
    assert rep["share_kappa_ge_t"] == pytest.approx(0.7)
    assert rep["share_theta_in_range"] == pytest.approx(0.3)
    assert rep["share_q_ge_qstar"] == pytest.approx(0.3)
    assert rep["share_all"] == pytest.approx(0.3)
    assert rep["share_pair_in_range"] == pytest.approx(0.7)
    assert rep["share_reconstructable"] == pytest.approx(0.3)
    assert rep["kappa_median"] == 3.0
    assert rep["faces"] == 4 and rep["area_m2"] == 10.0
    assert all(isinstance(v, int | float) for v in rep.values())


def test_no_views_gives_empty_matrix(index: SceneIndex) -> None:
    vis = quality.visibility(index, np.zeros((0, 3)), np.zeros((0, 3)), CAM, D, EPS)
    assert vis.shape == (len(index.face_centers), 0)
    fq = quality.face_quality(vis, index, np.zeros((0, 3)))
    assert (fq.kappa == 0).all()
