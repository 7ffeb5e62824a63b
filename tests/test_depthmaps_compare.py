"""TEMPORARY (removed in the next commit): the rewritten consistency filter, partner join and normals against the old
(float64) ones on synthetic depth maps of a tilted plane, with noise, holes and outliers."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from avr_mission.config import ReconConfig, config_from_dict
from avr_mission.recon import depthmaps as dm
from avr_mission.recon.depthmaps import Depth, FloatArray, View


def _rays(view: View) -> FloatArray:
    w, h = view.size_px
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return np.linalg.inv(view.K) @ np.stack([u.ravel(), v.ravel(), np.ones(w * h)])


def old_join_partners(depths: list[Depth]) -> Depth:
    """Per-pixel median of the partners' depths (0 = none) into one photometric map."""
    stack = np.stack(depths).astype(np.float32)
    has = stack > 0
    stack[~has] = np.nan
    joined = np.zeros(stack.shape[1:], np.float32)
    any_ = has.any(axis=0)
    joined[any_] = np.nanmedian(stack[:, any_], axis=0)
    return joined


def old_consistent_depth(
    ref: View, depth: Depth, others: list[tuple[View, Depth]], cfg: ReconConfig
) -> tuple[Depth, NDArray[np.int16]]:
    """The photometric ``depth`` of ``ref`` kept where at least
    ``cfg.dense_min_agreeing_views`` of the ``others``' photometric maps agree; (geometric
    depth, (h, w) count of agreeing views)."""
    w, h = ref.size_px
    z = depth.ravel().astype(np.float64)
    has = z > 0
    rays = _rays(ref)[:, has]
    world = ref.R.T @ (rays * z[has] - ref.t[:, None])
    agree = np.zeros(int(has.sum()), np.int16)
    for other, od in others:
        cam = other.R @ world + other.t[:, None]
        zc = cam[2]
        front = zc > 1e-6
        uv = other.K @ cam
        with np.errstate(all="ignore"):
            col = np.nan_to_num(np.round(uv[0] / uv[2]), nan=-1, posinf=-1, neginf=-1)
            row = np.nan_to_num(np.round(uv[1] / uv[2]), nan=-1, posinf=-1, neginf=-1)
        col, row = col.astype(np.int64), row.astype(np.int64)
        ow, oh = other.size_px
        ok = front & (col >= 0) & (col < ow) & (row >= 0) & (row < oh)
        idx = np.flatnonzero(ok)
        z_o = od[row[idx], col[idx]].astype(np.float64)
        good = z_o > 0
        idx, z_o = idx[good], z_o[good]
        rel = np.abs(z_o - zc[idx]) / zc[idx]
        close = rel <= cfg.dense_max_depth_error
        idx, z_o = idx[close], z_o[close]
        # the other's point back into ref: it must land near the pixel it came from
        o_rays = np.linalg.inv(other.K) @ np.stack([col[idx], row[idx], np.ones(len(idx))])
        back = ref.K @ (ref.R @ (other.R.T @ (o_rays * z_o - other.t[:, None])) + ref.t[:, None])
        mine = ref.K @ rays[:, idx]
        with np.errstate(all="ignore"):
            err = np.hypot(back[0] / back[2] - mine[0], back[1] / back[2] - mine[1])
        agree[idx[err <= cfg.dense_max_reproj_px]] += 1
    out = np.zeros(w * h, np.float32)
    count = np.zeros(w * h, np.int16)
    count[has] = agree
    keep = has.copy()
    keep[has] = agree >= cfg.dense_min_agreeing_views
    out[keep] = z[keep]
    return out.reshape(h, w), count.reshape(h, w)


def old_depth_normals(view: View, depth: Depth) -> NDArray[np.float32]:
    """(h, w, 3) unit normals in the camera frame from the depth map's gradients (central
    differences over 2 pixels), facing the camera; the reversed ray where a neighbour has no
    depth."""
    w, h = view.size_px
    rays = _rays(view).T.reshape(h, w, 3)
    pts = rays * depth[:, :, None]
    nrm = -rays / np.linalg.norm(rays, axis=2, keepdims=True)
    dx = np.zeros_like(pts)
    dy = np.zeros_like(pts)
    dx[:, 2:-2] = pts[:, 4:] - pts[:, :-4]
    dy[2:-2, :] = pts[4:, :] - pts[:-4, :]
    valid = depth > 0
    both = np.zeros_like(valid)
    both[2:-2, 2:-2] = (
        valid[2:-2, 4:] & valid[2:-2, :-4] & valid[4:, 2:-2] & valid[:-4, 2:-2] & valid[2:-2, 2:-2]
    )
    n = np.cross(dx, dy)
    length = np.linalg.norm(n, axis=2)
    both &= length > 0
    n[both] /= length[both][:, None]
    flip = np.einsum("hwi,hwi->hw", n, pts) > 0
    n[flip] *= -1.0
    nrm[both] = n[both]
    nrm[~valid] = 0.0
    return nrm.astype(np.float32)


def _view(i: int, centre: np.ndarray, look: np.ndarray, up: np.ndarray, size=(160, 120)) -> View:
    z = look / np.linalg.norm(look)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    w, h = size
    K = np.array([[0.8 * w, 0, w / 2 - 0.5], [0, 0.8 * w, h / 2 - 0.5], [0, 0, 1]])
    return View(i, f"v{i}", K, R, -R @ centre, size, 1.0)


def _plane_depth(view: View, rng: np.random.Generator) -> Depth:
    """Depth of the plane z = 0.1 x - 0.05 y seen by ``view``, with 0.5 % noise on a third of
    the pixels, 15 % holes and 10 % outliers."""
    n = np.array([-0.1, 0.05, 1.0])
    rays = _rays(view)
    d = view.R.T @ rays
    lam = -(n @ view.centre) / (n @ d)
    w, h = view.size_px
    z = lam.reshape(h, w).astype(np.float32)
    z[z < 0] = 0
    noisy = rng.random(z.shape) < 0.33
    z[noisy] *= (1 + rng.normal(0, 0.005, noisy.sum())).astype(np.float32)
    z[rng.random(z.shape) < 0.15] = 0
    out = rng.random(z.shape) < 0.1
    z[out] *= rng.uniform(0.5, 1.5, out.sum()).astype(np.float32)
    return z


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_new_equals_old(seed: int) -> None:
    rng = np.random.default_rng(seed)
    cfg: ReconConfig = config_from_dict({}, source="<t>").recon
    views = []
    for i in range(5):
        c = np.array([rng.uniform(-3, 3), rng.uniform(-3, 3), rng.uniform(9, 12)])
        look = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), -1.0])
        size = (160, 120) if i != 3 else (120, 90)
        views.append(_view(i, c, look, np.array([0.0, 1.0, 0.0]), size))
    depths = [_plane_depth(v, rng) for v in views]
    ref, others = views[0], list(zip(views[1:], depths[1:], strict=True))
    old_geo, old_count = old_consistent_depth(ref, depths[0], others, cfg)
    new_geo, new_count = dm.consistent_depth(ref, depths[0], others, cfg)
    differ = (old_count != new_count).sum()
    print(
        "pixels with depth",
        (depths[0] > 0).sum(),
        "agreeing >=1",
        (old_count > 0).sum(),
        "count differs",
        differ,
    )
    assert (old_count > 0).sum() > 1000 and (old_count == 0).sum() > 1000
    assert differ <= 0.0005 * old_count.size
    same = (old_geo > 0) == (new_geo > 0)
    assert (~same).sum() <= 0.0005 * old_geo.size
    assert np.array_equal(old_geo[same], new_geo[same])
    # join
    for k in (1, 2, 3, 4):
        stack = depths[1 : 1 + k] if k < 4 else [depths[1], depths[2], depths[4], depths[4] * 1.01]
        stack = [s[:90, :120] for s in stack]
        assert np.array_equal(old_join_partners(stack), dm.join_partners(stack))
    # normals
    on = old_depth_normals(ref, old_geo)
    nn = dm.depth_normals(ref, old_geo)
    assert on.dtype == nn.dtype and on.shape == nn.shape
    print("normals max diff", np.abs(on - nn).max())
    assert np.abs(on - nn).max() < 1e-4
