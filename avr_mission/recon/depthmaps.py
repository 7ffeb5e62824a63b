"""Depth maps on the CPU: partner photos, rectification, semi-global matching, consistency.

For every registered photo of the undistorted model (PINHOLE cameras, poses in ENU metres):

1. :func:`choose_partners` — up to ``recon.dense_partners`` photos that share sparse points
   with it (or see ``recon.dense_min_frame_share`` of its points in their frame), at a
   baseline-to-depth ratio in ``recon.dense_baseline_ratio`` and an optical axis within
   ``recon.dense_max_view_angle_deg``, that :func:`rectify` can rectify with it; most shared
   points first.
2. :func:`pair_depth` — both photos rectified by one common rotation whose x axis is the
   baseline (so a mostly vertical baseline, where ``cv2.stereoRectify`` gives vertical stereo,
   is horizontal stereo here: the images are turned by the homographies, by 90 deg where the
   baseline runs along the image's y axis), OpenCV's SGBM over the disparity range of the
   photo's sparse depths (f B / Z), with its left-right check (``disp12MaxDiff``) and speckle
   filter; the disparities back to depth along each pixel's ray of the photo. With
   ``recon.sgbm_plane_prior`` the partner is first warped along its rows onto the photo's
   dominant plane (:func:`photo_plane`, RANSAC over its sparse points), and SGBM searches only
   the disparities left off that plane (:func:`disparity_plane`, :func:`residual_range`).
3. The depths of the partners are joined per pixel (median) into the photo's *photometric*
   map; :func:`consistent_depth` then keeps a depth only where at least
   ``recon.dense_min_agreeing_views`` other photos' maps agree with it (depth within
   ``dense_max_depth_error``, reprojection back within ``dense_max_reproj_px``), the others
   being its partners, the photos that took it as one and the ``recon.dense_consistency_views``
   photos sharing the most sparse points with it (:func:`consistency_views`): the
   *geometric* map, with normals from its gradients (:func:`depth_normals`).

Maps are written in COLMAP's dense workspace format (:func:`write_colmap_array`), so that
``pycolmap.stereo_fusion`` fuses them as it fuses PatchMatch's.
"""

from __future__ import annotations

import functools
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pycolmap
from numpy.typing import NDArray
from sklearn.linear_model import LinearRegression, RANSACRegressor

from avr_mission.config import ReconConfig
from avr_mission.fileio import atomic_write_bytes

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
Depth = NDArray[np.float32]


@dataclass(frozen=True)
class View:
    """One registered photo at the depth maps' size."""

    image_id: int
    name: str
    K: FloatArray
    """(3, 3) intrinsics at the depth maps' size."""
    R: FloatArray
    """(3, 3) rotation world -> camera."""
    t: FloatArray
    """(3,) translation world -> camera, metres."""
    size_px: tuple[int, int]
    """(width, height) of the depth map."""
    scale: float
    """Depth-map size over the photo's size."""

    @property
    def centre(self) -> FloatArray:
        return -self.R.T @ self.t


def views_of(rec: pycolmap.Reconstruction, max_size_px: int) -> dict[int, View]:
    """Every registered image of ``rec`` as a :class:`View`, downscaled to ``max_size_px``."""
    views = {}
    for image_id, img in rec.images.items():
        if not img.has_pose:
            continue
        cam = rec.camera(img.camera_id)
        scale = min(1.0, max_size_px / max(cam.width, cam.height))
        w, h = round(cam.width * scale), round(cam.height * scale)
        K = cam.calibration_matrix().copy()
        K[0, :] *= w / cam.width
        K[1, :] *= h / cam.height
        P = img.cam_from_world().matrix()
        views[image_id] = View(image_id, img.name, K, P[:, :3], P[:, 3], (w, h), scale)
    return views


def sparse_points_seen(rec: pycolmap.Reconstruction) -> dict[int, FloatArray]:
    """(n, 3) world points each registered image observes, by image id."""
    seen: dict[int, list[int]] = {i: [] for i, img in rec.images.items() if img.has_pose}
    for pid, p in rec.points3D.items():
        for e in p.track.elements:
            if e.image_id in seen:
                seen[e.image_id].append(pid)
    return {
        i: np.array([rec.points3D[p].xyz for p in ids]).reshape(-1, 3) for i, ids in seen.items()
    }


def shared_points(
    rec: pycolmap.Reconstruction, views: dict[int, View]
) -> dict[tuple[int, int], int]:
    """The number of sparse points each pair of ``views`` shares, keyed (lower id, higher id)."""
    shared: dict[tuple[int, int], int] = {}
    for p in rec.points3D.values():
        ids = sorted({e.image_id for e in p.track.elements if e.image_id in views})
        for a in range(len(ids)):
            for b in range(a + 1, len(ids)):
                key = (ids[a], ids[b])
                shared[key] = shared.get(key, 0) + 1
    return shared


def consistency_views(
    shared: dict[tuple[int, int], int], partners: dict[int, list[int]], cfg: ReconConfig
) -> dict[int, set[int]]:
    """The photos each photo's depth map is checked against (:func:`consistent_depth`): its
    partners, the photos that took it as one, and up to ``recon.dense_consistency_views``
    more, those sharing the most sparse points with it (at least
    ``recon.dense_min_shared_points``)."""
    checked = {i: set(p) for i, p in partners.items()}
    for i, p in partners.items():
        for j in p:
            checked[j].add(i)
    if cfg.dense_consistency_views == 0:
        return checked
    ranked: dict[int, list[tuple[int, int]]] = {i: [] for i in partners}
    for (a, b), n in shared.items():
        if n >= cfg.dense_min_shared_points and a in ranked and b in ranked:
            ranked[a].append((n, b))
            ranked[b].append((n, a))
    for i, r in ranked.items():
        r.sort(reverse=True)
        checked[i].update(j for _, j in r[: cfg.dense_consistency_views])
    return checked


def choose_partners(
    rec: pycolmap.Reconstruction,
    views: dict[int, View],
    cfg: ReconConfig,
    shared: dict[tuple[int, int], int] | None = None,
) -> dict[int, list[int]]:
    """Partner image ids of every view (possibly none), best first (``shared``: the views'
    :func:`shared_points`, counted here when not given)."""
    if shared is None:
        shared = shared_points(rec, views)
    seen = sparse_points_seen(rec)
    lo, hi = cfg.dense_baseline_ratio
    cos_max = np.cos(np.radians(cfg.dense_max_view_angle_deg))
    partners: dict[int, list[int]] = {}
    for i, v in views.items():
        pts = seen.get(i, np.zeros((0, 3)))
        depth = (pts @ v.R.T + v.t)[:, 2] if len(pts) else np.zeros(0)
        depth = depth[depth > 0]
        ranked: list[tuple[int, int]] = []
        if len(depth):
            z_m = float(np.median(depth))
            for j, u in views.items():
                n = shared.get((min(i, j), max(i, j)), 0)
                if j == i:
                    continue
                if n < cfg.dense_min_shared_points and not (
                    cfg.dense_min_frame_share > 0
                    and frame_share(pts, u) >= cfg.dense_min_frame_share
                ):
                    continue
                base = u.centre - v.centre
                ratio = float(np.linalg.norm(base)) / z_m
                if not lo <= ratio <= hi or float(v.R[2] @ u.R[2]) < cos_max:
                    continue
                # a baseline along the optical axis gives no parallax at the image centre
                if abs(float(v.R[2] @ base)) > 0.7 * float(np.linalg.norm(base)):
                    continue
                # and a pair that cannot be rectified gives no depth at all: without this
                # test, 33 of the 151 photos of ours on the benchmark's gas station kept only
                # such partners (70 pairs, each turned too far to rectify) and had no map
                if rectify(v, u) is None:
                    continue
                ranked.append((n, j))
        ranked.sort(reverse=True)
        partners[i] = [j for _, j in ranked[: cfg.dense_partners]]
    return partners


def frame_share(points: FloatArray, view: View) -> float:
    """The share of ``points`` (n, 3 ENU) in front of ``view`` that project into its frame."""
    if len(points) == 0:
        return 0.0
    cam = points @ view.R.T + view.t
    front = cam[:, 2] > 0
    uv = cam[front] @ view.K.T
    uv = uv[:, :2] / uv[:, 2:]
    w, h = view.size_px
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    return float(inside.sum()) / len(points)


@dataclass(frozen=True)
class Rectified:
    """A pair in the common rectified frame: both cameras ``R_rect`` (world -> rect), the same
    intrinsics ``K_rect``, the partner ``baseline_m`` along +x."""

    R_rect: FloatArray
    K_rect: FloatArray
    size_px: tuple[int, int]
    H_ref: FloatArray
    """(3, 3) homography: photo pixel -> rectified pixel."""
    H_src: FloatArray
    baseline_m: float


def rectify(ref: View, src: View, max_grow: float = 2.5) -> Rectified | None:
    """The pair's rectification (Fusiello's: x along the baseline, z near the photo's axis);
    None when the rectified photo would grow past ``max_grow`` times its area (a baseline
    along the photo's diagonal turns it by 45 deg: 2.04 times the area of a 4:3 photo)."""
    b = src.centre - ref.centre
    base = float(np.linalg.norm(b))
    x = b / base
    y = np.cross(ref.R[2], x)
    y /= np.linalg.norm(y)
    z = np.cross(x, y)
    R_rect = np.stack([x, y, z])
    f = float(ref.K[0, 0])
    w, h = ref.size_px
    M = R_rect @ ref.R.T @ np.linalg.inv(ref.K)
    corners = np.array([[0, 0, 1], [w, 0, 1], [0, h, 1], [w, h, 1]], dtype=np.float64).T
    c = M @ corners
    if np.any(c[2] <= 0):
        return None
    uv = f * c[:2] / c[2]
    lo, hi = uv.min(axis=1), uv.max(axis=1)
    size = (int(np.ceil(hi[0] - lo[0])), int(np.ceil(hi[1] - lo[1])))
    if size[0] * size[1] > max_grow * w * h:
        return None
    K_rect = np.array([[f, 0.0, -lo[0]], [0.0, f, -lo[1]], [0.0, 0.0, 1.0]])
    H_ref = K_rect @ M
    H_src = K_rect @ R_rect @ src.R.T @ np.linalg.inv(src.K)
    return Rectified(R_rect, K_rect, size, H_ref, H_src, base)


def rectified_points(rect: Rectified, ref: View, points: FloatArray) -> FloatArray:
    """The photo's sparse points in the pair's rectified frame, those in front of it."""
    cam = (points - ref.centre) @ rect.R_rect.T
    return cam[cam[:, 2] > 0]


def disparity_bounds(rect: Rectified, cam: FloatArray) -> tuple[float, float] | None:
    """(lowest, highest) disparity of the photo's sparse points ``cam``
    (:func:`rectified_points`), f B / Z at their 95 % and 5 % depth quantiles, with a 25 %
    margin; None without points."""
    if len(cam) == 0:
        return None
    fb = rect.K_rect[0, 0] * rect.baseline_m
    z = cam[:, 2]
    return float(fb / np.percentile(z, 95) * 0.75), float(fb / np.percentile(z, 5) * 1.25)


def disparity_range(
    rect: Rectified, bounds: tuple[float, float], max_disparities: int
) -> tuple[int, int] | None:
    """(minDisparity, numDisparities) covering the sparse points' ``bounds``
    (:func:`disparity_bounds`), numDisparities a multiple of 16, the range inside the
    rectified photo's width (SGBM matches pixel x against x - d; a range past the width has
    no overlap to match, and OpenCV's buffers go negative); None without room."""
    d_lo, d_hi = bounds
    num = int(np.ceil((d_hi - d_lo) / 16.0)) * 16
    lo = int(np.floor(d_lo))
    if num > max_disparities:
        lo = max(0, int((d_lo + d_hi) / 2) - max_disparities // 2)
        num = max_disparities
    num = min(max(16, num), (rect.size_px[0] - 1 - lo) // 16 * 16)
    return (lo, num) if num >= 16 else None


@dataclass(frozen=True)
class DisparityPlane:
    """The disparity ``d = a x + b y + c`` of a plane over the rectified photo (pixels): in
    a rectified pair every plane's disparity is affine in the pixel."""

    a: float
    b: float
    c: float
    residuals: FloatArray
    """The sparse points' disparities off the plane, in the warped partner's pixels."""
    median_disparity: float
    """The sparse points' median disparity (pixels)."""


def photo_plane(ref: View, points: FloatArray) -> FloatArray | None:
    """The dominant plane of the photo's sparse points, as ``n`` with ``n . X = 1`` for the
    points X of the plane in the photo's camera frame (so ``1 / z = n . (x / z, y / z, 1)``,
    affine in the pixel): RANSAC over the points' inverse depths, a point on the plane within
    2 % of its depth or half their median deviation; None with fewer than 20 points in front
    or under half of them on the plane."""
    cam = points @ ref.R.T + ref.t
    cam = cam[cam[:, 2] > 0]
    if len(cam) < 20:
        return None
    inv_z = 1.0 / cam[:, 2]
    rays = cam / cam[:, 2:]
    spread = float(np.median(np.abs(inv_z - np.median(inv_z))))
    fit = RANSACRegressor(
        LinearRegression(fit_intercept=False),
        residual_threshold=max(0.02 * float(np.median(inv_z)), 0.5 * spread),
        random_state=0,
    ).fit(rays, inv_z)
    if float(np.mean(fit.inlier_mask_)) < 0.5:
        return None
    return np.asarray(fit.estimator_.coef_, dtype=np.float64)


def disparity_plane(
    rect: Rectified, ref: View, plane: FloatArray, cam: FloatArray, max_slope: float = 0.5
) -> DisparityPlane | None:
    """The photo's plane (:func:`photo_plane`) as a disparity plane of the rectified pair,
    with the residuals of its sparse points ``cam`` (:func:`rectified_points`, not none);
    None where its slope along the baseline is
    past ``max_slope`` (the partner would be stretched past 2x to follow it). Past the
    plane's horizon (an oblique photo of the ground) its disparity is negative: the warp
    holds there all the same, and SGBM's disparities are added to it as anywhere."""
    # n . X = 1 in the photo's frame is (R_rect R^T n) . X_rect = 1, and 1 / z_rect of the
    # pixel (x, y) is that normal . K_rect^-1 (x, y, 1): d = f B / z_rect is affine in (x, y)
    n_rect = rect.R_rect @ ref.R.T @ plane
    a, b, c = rect.K_rect[0, 0] * rect.baseline_m * (n_rect @ np.linalg.inv(rect.K_rect))
    if abs(a) > max_slope:
        return None
    uv = cam @ rect.K_rect.T
    x, y = uv[:, 0] / uv[:, 2], uv[:, 1] / uv[:, 2]
    d = rect.K_rect[0, 0] * rect.baseline_m / cam[:, 2]
    residuals = (d - (a * x + b * y + c)) / (1.0 - a)
    return DisparityPlane(float(a), float(b), float(c), residuals, float(np.median(d)))


PLANE_MIN_SLANT_PX = 16.0
"""The plane prior is used where the plane's disparity changes by at least this much across
the rectified photo. A flatter one (a nadir photo of flat ground) is a shift, and SGBM
matched less with it than without: on the zig-zag's photos of the gas station (their planes
change by 1-10 px from side to side, ours' by 49-1,146), dense completeness at 50 mm was
48.0 % without the plane and 47.0 % with it on every pair, median accuracy 12.7 against
14.8 mm."""


def residual_bounds(plane: DisparityPlane) -> tuple[float, float]:
    """(lowest, highest) disparity left after the plane: the sparse points' 2 % to 98 %,
    zero inside, with a margin of 16 pixels, a quarter of that span or a quarter of the
    plane's median disparity at the points (a roof over the ground plane the few sparse
    points on it leave out of the 98 %: the whole range's 25 % margin in depth covers it)."""
    r = plane.residuals
    lo_r, hi_r = float(np.percentile(r, 2)), float(np.percentile(r, 98))
    margin = max(16.0, 0.25 * (hi_r - lo_r), 0.25 * plane.median_disparity)
    return min(lo_r, 0.0) - margin, max(hi_r, 0.0) + margin


def residual_range(
    plane: DisparityPlane, bounds: tuple[float, float], width_px: int, max_disparities: int
) -> tuple[int, int] | None:
    """(minDisparity, numDisparities) over the residuals' ``bounds`` (:func:`residual_bounds`),
    at most ``max_disparities`` about their median, inside the rectified photo's width."""
    lo_r, hi_r = bounds
    lo = int(np.floor(lo_r))
    num = int(np.ceil((hi_r - lo) / 16.0)) * 16
    if num > max_disparities:
        lo = int(np.median(plane.residuals)) - max_disparities // 2
        num = max_disparities
    num = min(num, (width_px - 1 - abs(lo)) // 16 * 16)
    return (lo, num) if num >= 16 else None


def pair_depth(
    ref: View,
    src: View,
    ref_gray: NDArray[np.uint8],
    src_gray: NDArray[np.uint8],
    points: FloatArray,
    cfg: ReconConfig,
    normal: FloatArray | None = None,
) -> Depth | None:
    """(h, w) float32 depth of ``ref`` from the pair with ``src`` (0 where none); None when
    the pair cannot be rectified or has no disparity range.

    Given the photo's plane ``normal`` (:func:`photo_plane`; ``recon.sgbm_plane_prior``), the
    partner is first warped along its rows onto it (:func:`disparity_plane`), so SGBM matches
    what is left off that plane: a surface seen obliquely keeps its shape between the two
    photos and its disparities lie in a narrow range. Without a plane, SGBM searches the
    whole range of f B / Z (:func:`disparity_range`), as where the plane is nearly flat in
    the pair (:data:`PLANE_MIN_SLANT_PX`) or what is left off it spans more disparities than
    that range (the photo is not one plane)."""
    rect = rectify(ref, src)
    if rect is None:
        return None
    size = rect.size_px
    cam = rectified_points(rect, ref, points)
    whole = disparity_bounds(rect, cam)
    if whole is None:
        return None
    plane = None if normal is None else disparity_plane(rect, ref, normal, cam)
    rng = None
    if plane is not None:
        lo_r, hi_r = residual_bounds(plane)
        slant_px = abs(plane.a) * size[0] + abs(plane.b) * size[1]
        if slant_px >= PLANE_MIN_SLANT_PX and hi_r - lo_r <= whole[1] - whole[0]:
            rng = residual_range(plane, (lo_r, hi_r), size[0], cfg.dense_max_disparities)
        if rng is None:
            plane = None
    if plane is None:
        rng = disparity_range(rect, whole, cfg.dense_max_disparities)
        if rng is None:
            return None
        H_src = rect.H_src
    else:
        a, b, c = plane.a, plane.b, plane.c
        # partner pixel x_r -> (x_r + b y + c) / (1 - a): a point of the plane lands on its x
        onto_plane = np.array([[1.0, b, c], [0.0, 1.0 - a, 0.0], [0.0, 0.0, 1.0 - a]])
        H_src = onto_plane @ rect.H_src
    assert rng is not None
    lo, num = rng
    left = cv2.warpPerspective(ref_gray, rect.H_ref, size, flags=cv2.INTER_LINEAR)
    right = cv2.warpPerspective(src_gray, H_src, size, flags=cv2.INTER_LINEAR)
    inside = cv2.warpPerspective(
        np.full(ref_gray.shape, 255, np.uint8), rect.H_ref, size, flags=cv2.INTER_NEAREST
    )
    bs = cfg.sgbm_block_size_px
    sgbm = cv2.StereoSGBM_create(  # type: ignore[attr-defined]
        minDisparity=lo,
        numDisparities=num,
        blockSize=bs,
        P1=8 * bs * bs,
        P2=32 * bs * bs,
        disp12MaxDiff=1,
        uniquenessRatio=cfg.sgbm_uniqueness_pct,
        speckleWindowSize=100,
        speckleRange=2,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )
    disp = sgbm.compute(left, right).astype(np.float32) / np.float32(16.0)
    valid = (disp >= lo) & (inside > 0)  # SGBM marks a pixel it gives up as lo - 1
    if plane is not None:
        u_r, v_r = pixel_grid(*size)
        disp = (
            np.float32(plane.a) * u_r
            + np.float32(plane.b) * v_r
            + np.float32(plane.c)
            + np.float32(1.0 - plane.a) * disp
        )
        # within the sparse depths, as the whole range's search is: near the plane's horizon
        # a few pixels of disparity are hundreds of metres, and fused, such points would
        # stretch the Poisson mesh's octree over them (the gas station's mesh: 997 faces)
        valid &= (disp >= whole[0]) & (disp <= whole[1])
    disp[~valid | (disp <= 0)] = 0.0
    # every pixel p of the photo takes the disparity at H_ref p in the rectified photo
    w, h = ref.size_px
    d = cv2.warpPerspective(
        disp,
        rect.H_ref,
        (w, h),
        flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_CONSTANT,
        borderValue=0.0,
    )
    # and the z of its ray in the rectified frame: linear in (u, v)
    m = (rect.R_rect @ ref.R.T @ np.linalg.inv(ref.K))[2]
    u, v = pixel_grid(w, h)
    ray_z = float(m[0]) * u + float(m[1]) * v + np.float32(m[2])
    depth = np.zeros((h, w), np.float32)
    ok = d > 0
    depth[ok] = np.float32(rect.K_rect[0, 0] * rect.baseline_m) / (d[ok] * ray_z[ok])
    return depth


def join_partners(depths: list[Depth]) -> Depth:
    """Per-pixel median of the partners' depths (0 = none) into one photometric map (the
    mean of the two middle depths where their number is even, as ``np.nanmedian``)."""
    layers = [np.where(d > 0, d, np.float32(np.inf)).astype(np.float32) for d in depths]
    n = np.zeros(layers[0].shape, np.int64)
    for d in depths:
        n += d > 0
    # sorted per pixel by compare-exchange (a few partners: faster than a sort along the stack)
    for i in range(len(layers)):
        for j in range(len(layers) - 1 - i):
            a, b = layers[j], layers[j + 1]
            layers[j], layers[j + 1] = np.minimum(a, b), np.maximum(a, b)
    stack = np.stack(layers)
    lo = np.take_along_axis(stack, np.maximum(n - 1, 0)[None] // 2, axis=0)[0]
    hi = np.take_along_axis(stack, (n // 2)[None], axis=0)[0]
    with np.errstate(invalid="ignore"):
        mid = (lo + hi) / np.float32(2.0)
    return np.where(n > 0, mid, np.float32(0.0)).astype(np.float32)


@functools.lru_cache(maxsize=8)
def pixel_grid(w: int, h: int) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
    """(1, w) column and (h, 1) row coordinates of a map's pixels (float32, read-only), at
    integer pixel coordinates as COLMAP's fusion reads its depth maps
    (``inv_P * (col d, row d, d, 1)``)."""
    u = np.arange(w, dtype=np.float32)[None, :]
    v = np.arange(h, dtype=np.float32)[:, None]
    u.flags.writeable = False
    v.flags.writeable = False
    return u, v


def _ray_maps(K: FloatArray, size_px: tuple[int, int]) -> list[NDArray[np.float32]]:
    """The rays K^-1 [u v 1] of every pixel as three (h, w) float32 maps (x, y, z)."""
    u, v = pixel_grid(*size_px)
    Ki = np.linalg.inv(K)
    return [float(r[0]) * u + float(r[1]) * v + np.float32(r[2]) for r in Ki]


def _pixel_to_pixel(a: View, b: View) -> NDArray[np.float32]:
    """(3, 4) matrix taking ``(u z, v z, z)`` of a pixel (u, v) of ``a`` at depth z to
    ``(u' z', v' z', z')`` in ``b`` (z' its depth there): K_b [R | t] of b from a's camera,
    after a's K^-1."""
    R = b.R @ a.R.T
    t = b.t - R @ a.t
    return np.hstack([b.K @ R @ np.linalg.inv(a.K), (b.K @ t)[:, None]]).astype(np.float32)


def consistent_depth(
    ref: View, depth: Depth, others: list[tuple[View, Depth]], cfg: ReconConfig
) -> tuple[Depth, NDArray[np.int16]]:
    """The photometric ``depth`` of ``ref`` kept where at least
    ``cfg.dense_min_agreeing_views`` of the ``others``' photometric maps agree; (geometric
    depth, (h, w) count of agreeing views).

    A depth agrees with another photo's map when its point projects in front of that photo,
    onto a pixel (rounded to the nearest) with a depth that differs from the point's depth
    there by at most ``dense_max_depth_error`` of it, and that pixel's point projects back
    within ``dense_max_reproj_px`` of the pixel it came from. float32 throughout, each
    projection one (3, 4) matrix (``cv2.transform``)."""
    w, h = ref.size_px
    flat = np.ascontiguousarray(depth, dtype=np.float32).ravel()
    has = np.flatnonzero(flat > 0)
    count = np.zeros(w * h, np.int16)
    out = np.zeros(w * h, np.float32)
    if len(has) == 0:
        return out.reshape(h, w), count.reshape(h, w)
    z = flat[has]
    u = (has % w).astype(np.float32)
    v = (has // w).astype(np.float32)
    pts = np.empty((len(has), 1, 3), np.float32)
    pts[:, 0, 0] = u * z
    pts[:, 0, 1] = v * z
    pts[:, 0, 2] = z
    agree = np.zeros(len(has), np.int16)
    eps = np.float32(cfg.dense_max_depth_error)
    max_err2 = np.float32(cfg.dense_max_reproj_px) ** 2
    for other, od in others:
        ow, oh = other.size_px
        q = cv2.transform(pts, _pixel_to_pixel(ref, other))[:, 0, :]
        idx = np.flatnonzero(q[:, 2] > 1e-6)  # in front of the other photo
        zc = q[idx, 2]
        col = np.rint(q[idx, 0] / zc)
        row = np.rint(q[idx, 1] / zc)
        ok = (col >= 0) & (col < ow) & (row >= 0) & (row < oh)
        idx, zc, col, row = idx[ok], zc[ok], col[ok], row[ok]
        z_o = np.asarray(od, np.float32).ravel()[row.astype(np.int64) * ow + col.astype(np.int64)]
        close = (z_o > 0) & (np.abs(z_o - zc) <= eps * zc)
        idx, col, row, z_o = idx[close], col[close], row[close], z_o[close]
        if len(idx) == 0:
            continue
        # the other's point back into ref: it must land near the pixel it came from
        back_pts = np.stack([col * z_o, row * z_o, z_o], axis=1)[:, None, :]
        back = cv2.transform(back_pts, _pixel_to_pixel(other, ref))[:, 0, :]
        with np.errstate(all="ignore"):
            du = back[:, 0] / back[:, 2] - u[idx]
            dv = back[:, 1] / back[:, 2] - v[idx]
        agree[idx[du * du + dv * dv <= max_err2]] += 1
    count[has] = agree
    keep = has[agree >= cfg.dense_min_agreeing_views]
    out[keep] = flat[keep]
    return out.reshape(h, w), count.reshape(h, w)


def depth_normals(view: View, depth: Depth) -> NDArray[np.float32]:
    """(h, w, 3) unit normals in the camera frame from the depth map's gradients (central
    differences over 2 pixels), facing the camera; the reversed ray where a neighbour has no
    depth, 0 where the pixel has none. float32, per component."""
    w, h = view.size_px
    d = np.asarray(depth, np.float32)
    rays = _ray_maps(view.K, view.size_px)
    inv_len = np.float32(1.0) / np.sqrt(rays[0] ** 2 + rays[1] ** 2 + rays[2] ** 2)
    valid = d > 0
    out = np.zeros((h, w, 3), np.float32)
    for k in range(3):
        out[:, :, k] = np.where(valid, -rays[k] * inv_len, np.float32(0.0))
    if h < 5 or w < 5:
        return out
    pts = [r * d for r in rays]
    c = (slice(2, -2), slice(2, -2))
    dx = [p[2:-2, 4:] - p[2:-2, :-4] for p in pts]
    dy = [p[4:, 2:-2] - p[:-4, 2:-2] for p in pts]
    n = [
        dx[1] * dy[2] - dx[2] * dy[1],
        dx[2] * dy[0] - dx[0] * dy[2],
        dx[0] * dy[1] - dx[1] * dy[0],
    ]
    length = np.sqrt(n[0] ** 2 + n[1] ** 2 + n[2] ** 2)
    both = (valid[2:-2, 4:] & valid[2:-2, :-4] & valid[4:, 2:-2] & valid[:-4, 2:-2] & valid[c]) & (
        length > 0
    )
    facing = n[0] * pts[0][c] + n[1] * pts[1][c] + n[2] * pts[2][c]
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(facing > 0, np.float32(-1.0), np.float32(1.0)) / length
        for k in range(3):
            inner = out[2:-2, 2:-2, k]
            inner[both] = (n[k] * scale)[both]
    return out


def write_colmap_array(path: Path, array: NDArray[np.float32]) -> Path:
    """COLMAP's dense map file (``mvs::Mat::Write``): ``width&height&channels&`` then the
    float32 values, channel by channel, each row-major; written atomically."""
    a = np.asarray(array, np.float32)
    if a.ndim == 2:
        a = a[:, :, None]
    h, w, c = a.shape
    head = f"{w}&{h}&{c}&".encode("ascii")
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_bytes(path, head + np.ascontiguousarray(a.transpose(2, 0, 1)).tobytes())


def read_colmap_array(path: Path) -> NDArray[np.float32]:
    """A map :func:`write_colmap_array` (or COLMAP) wrote: (h, w) or (h, w, c) float32."""
    raw = Path(path).read_bytes()
    fields, pos = [], 0
    for _ in range(3):
        end = raw.index(b"&", pos)
        fields.append(int(raw[pos:end]))
        pos = end + 1
    w, h, c = fields
    a = np.frombuffer(raw, dtype=np.float32, offset=pos, count=w * h * c).reshape(c, h, w)
    return a[0].copy() if c == 1 else a.transpose(1, 2, 0).copy()
