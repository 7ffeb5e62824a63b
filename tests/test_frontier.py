"""The frontier of the observed space (``avr_mission.recon.frontier``): depth maps rendered by
ray casts of a scene built in code (a ground and a canopy on it, seen from a nadir grid),
carved into free / occupied / unknown voxels; the frontier must stand where a nadir survey
cannot look (under the canopy), face the free side, and move once photos look under it."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from avr_mission.config import ReconConfig
from avr_mission.raycast import SceneIndex
from avr_mission.recon import depthmaps as dm
from avr_mission.recon.frontier import FREE, OCCUPIED, UNKNOWN, carve, frontier_faces

W, H, F = 160, 120, 110.0
CANOPY = (-5.0, 5.0, -5.0, 5.0, 4.0, 4.5)  # x0 x1 y0 y1 z0 z1, metres; walls at +-18 m


def _scene() -> trimesh.Trimesh:
    ground = trimesh.creation.box(extents=(40.0, 40.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    x0, x1, y0, y1, z0, z1 = CANOPY
    canopy = trimesh.creation.box(extents=(x1 - x0, y1 - y0, z1 - z0))
    canopy.apply_translation(((x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2))
    walls = []  # the neighbours around the site: what a low photo sees past the canopy
    for along_x in (True, False):
        for at in (-18.0, 18.0):
            wall = trimesh.creation.box(extents=(36.0, 0.5, 8.0) if along_x else (0.5, 36.0, 8.0))
            wall.apply_translation((0.0, at, 4.0) if along_x else (at, 0.0, 4.0))
            walls.append(wall)
    return trimesh.util.concatenate([ground, canopy, *walls])


def _look_at(centre: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 3) rotation world -> camera (x right, y down, z forward) looking at ``target``."""
    z = target - centre
    z /= np.linalg.norm(z)
    up = np.array([0.0, 1.0, 0.0]) if abs(z[2]) > 0.99 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])


def _photo(index: SceneIndex, centre: np.ndarray, target: np.ndarray) -> tuple[dm.View, dm.Depth]:
    K = np.array([[F, 0.0, W / 2], [0.0, F, H / 2], [0.0, 0.0, 1.0]])
    R = _look_at(centre, target)
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    rays_cam = np.linalg.inv(K) @ np.stack([u.ravel(), v.ravel(), np.ones(W * H)])
    dirs = (R.T @ rays_cam).T
    face, dist = index.first_hit(np.broadcast_to(centre, dirs.shape), dirs)
    z = np.where(face >= 0, dist / np.linalg.norm(rays_cam, axis=0), 0.0)
    view = dm.View(0, "p.jpg", K, R, -R @ centre, (W, H), 1.0)
    return view, z.reshape(H, W).astype(np.float32)


def _points(views: list[tuple[dm.View, dm.Depth]]) -> np.ndarray:
    """The surface points the depth maps hold (as fusion would give them), ENU metres."""
    out = []
    for view, depth in views:
        v, u = np.nonzero(depth > 0)
        rays = np.linalg.inv(view.K) @ np.stack([u + 0.5, v + 0.5, np.ones(len(u))])
        out.append((view.R.T @ (rays * depth[v, u] - view.t[:, None])).T)
    return np.concatenate(out)


def _nadir(index: SceneIndex) -> list[tuple[dm.View, dm.Depth]]:
    return [
        _photo(index, np.array([x, y, 15.0]), np.array([x, y, 0.0]))
        for x in (-8.0, -4.0, 0.0, 4.0, 8.0)
        for y in (-8.0, -4.0, 0.0, 4.0, 8.0)
    ]


def _under_canopy(mesh: trimesh.Trimesh) -> np.ndarray:
    x0, x1, y0, y1, z0, _ = CANOPY
    c = mesh.triangles_center
    return (
        (c[:, 0] > x0 - 1)
        & (c[:, 0] < x1 + 1)
        & (c[:, 1] > y0 - 1)
        & (c[:, 1] < y1 + 1)
        & (c[:, 2] < z0)
    )


@pytest.fixture(scope="module")
def index() -> SceneIndex:
    return SceneIndex(_scene())


RC = ReconConfig(frontier_voxel_m=0.5, frontier_max_gap_m=2.0)


def test_a_nadir_survey_leaves_the_space_under_a_canopy_unknown_and_its_frontier_faces_out(
    index: SceneIndex,
) -> None:
    views = _nadir(index)
    xyz = _points(views)
    states, origin, voxel = carve(views, xyz, RC)
    centre = np.floor((np.array([0.0, 0.0, 2.0]) - origin) / voxel).astype(int)
    assert states[tuple(centre)] == UNKNOWN  # under the canopy: no photo saw it
    open_air = np.floor((np.array([4.0, 9.0, 2.0]) - origin) / voxel).astype(int)
    assert states[tuple(open_air)] == FREE
    ground = np.floor((np.array([12.0, 12.0, 0.01]) - origin) / voxel).astype(int)
    assert states[tuple(ground)] == OCCUPIED

    front = frontier_faces(states, origin, voxel, RC)
    under = _under_canopy(front)
    assert front.area_faces[under].sum() > 30.0  # the canopy's curtain, 40 m around, 4 m high
    # every curtain face looks away from the canopy's middle, into the free space beside it
    c, n = front.triangles_center[under], front.face_normals[under]
    side = under.copy()
    side[under] = np.abs(n[:, 2]) < 0.5
    c, n = front.triangles_center[side], front.face_normals[side]
    assert len(c) > 0
    assert np.all(np.einsum("ij,ij->i", c[:, :2], n[:, :2]) > 0)
    # none over the open ground, away from the canopy and the edge of the photos
    c = front.triangles_center
    open_ground = (np.abs(c[:, 0]) > 7) & (np.abs(c[:, 0]) < 11) & (np.abs(c[:, 1]) < 11)
    assert not open_ground.any()


def test_photos_that_look_under_the_canopy_move_its_frontier(index: SceneIndex) -> None:
    nadir = _nadir(index)
    before = frontier_faces(*carve(nadir, _points(nadir), RC), RC)
    low = [
        _photo(index, np.array([12.0 * np.cos(a), 12.0 * np.sin(a), 2.0]), np.zeros(3))
        for a in np.linspace(0.0, 2 * np.pi, 12, endpoint=False)
    ]
    views = nadir + low
    after = frontier_faces(*carve(views, _points(views), RC), RC)
    a0 = before.area_faces[_under_canopy(before)].sum()
    a1 = after.area_faces[_under_canopy(after)].sum()
    assert a1 < 0.3 * a0
