"""The renderer: one photo (RGB), its z-depth and its face ids, by Embree ray casting.

One ray per pixel through the pixel centre (pinhole, :mod:`avr_mission.render.camera`), cast
through :class:`~avr_mission.raycast.SceneIndex` (Embree). The hit's barycentric coordinates
give the texture coordinates and colours of the face corners; :mod:`~avr_mission.render.shading`
adds the detail texture and the light. Rows are rendered in tiles, spread over a few threads
(Embree, numpy and scipy release the GIL for the heavy parts).

Every step is deterministic: the same scene, settings and pose give the same bytes.
"""

from __future__ import annotations

import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from avr_mission.config import RenderConfig
from avr_mission.raycast import SceneIndex
from avr_mission.render.camera import CameraPose, Intrinsics
from avr_mission.render.scene import SceneAppearance
from avr_mission.render.shading import DetailTexture, sample_texture, sky_rgb, sun_direction_enu

log = logging.getLogger(__name__)

TILE_PIXELS = 1 << 16
"""Pixels per tile (bounds temporary memory; tiles are spread over the worker threads)."""
SHADOW_OFFSET_M = 2e-3
"""Shadow rays start this far off the surface, along its normal (avoids self-shadowing)."""
SHADOW_FAR_M = 1e5


@dataclass(frozen=True)
class RenderResult:
    """One rendered view."""

    rgb: NDArray[np.uint8]
    """(h, w, 3) sRGB."""
    depth_m: NDArray[np.float32]
    """(h, w) z-depth along the optical axis in metres, NaN where the ray hit nothing."""
    faces: NDArray[np.int32]
    """(h, w) index of the scene face hit, -1 for none."""


class Renderer:
    """Renders views of one scene.

    Parameters
    ----------
    scene
        The true mesh with its appearance.
    cfg
        Detail texture, light and threading settings (the resolution comes with the
        :class:`Intrinsics` of each call).
    """

    def __init__(self, scene: SceneAppearance, cfg: RenderConfig) -> None:
        self.scene = scene
        self.cfg = cfg
        self.index = SceneIndex(scene.mesh)
        self.detail = DetailTexture(
            cfg.detail_amplitude, cfg.detail_wavelength_m, cfg.detail_octaves, cfg.detail_seed
        )
        self.sun = sun_direction_enu(cfg)
        self._any_texture = bool((scene.face_texture >= 0).any())
        self._normals32 = self.index.face_normals.astype(np.float32)
        self._sun32 = self.sun.astype(np.float32)
        self._rays_for: Intrinsics | None = None
        self._rays: tuple[NDArray[np.float32], NDArray[np.float32]] = (
            np.zeros((3, 0), np.float32),
            np.zeros(0, np.float32),
        )

    def render(self, pose: CameraPose, intr: Intrinsics) -> RenderResult:
        """Render RGB, depth and face ids of one view."""
        h, w = intr.height_px, intr.width_px
        unit_cam, cos_axis = self._camera_rays(intr)
        rgb = np.empty((h * w, 3), np.uint8)
        depth = np.empty(h * w, np.float32)
        faces = np.empty(h * w, np.int32)
        r_enu = pose.rotation.astype(np.float32)
        origin = pose.position
        tiles = [slice(i, min(i + TILE_PIXELS, h * w)) for i in range(0, h * w, TILE_PIXELS)]

        def work(s: slice) -> None:
            cam = unit_cam[:, s]
            world = np.empty((s.stop - s.start, 3), np.float32)
            for i in range(3):  # R @ d, column by column (faster than a (n, 3) matmul)
                np.multiply(cam[0], r_enu[i, 0], out=world[:, i])
                world[:, i] += cam[1] * r_enu[i, 1]
                world[:, i] += cam[2] * r_enu[i, 2]
            rgb[s], depth[s], faces[s] = self._shade(origin, world, cos_axis[s])

        workers = max(1, self.cfg.workers)
        if workers == 1 or len(tiles) == 1:
            for t in tiles:
                work(t)
        else:
            with ThreadPoolExecutor(max_workers=workers) as pool:
                list(pool.map(work, tiles))
        return RenderResult(rgb.reshape(h, w, 3), depth.reshape(h, w), faces.reshape(h, w))

    def _camera_rays(self, intr: Intrinsics) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """Unit pixel rays (3, n) float32 in the camera frame and their z (cosine to the axis)."""
        if self._rays_for != intr:
            cam = intr.pixel_rays_cam()
            norm = np.linalg.norm(cam, axis=1)
            unit = np.ascontiguousarray((cam / norm[:, None]).T.astype(np.float32))
            self._rays = (unit, unit[2].copy())
            self._rays_for = intr
        return self._rays

    def _shade(
        self, origin: NDArray[np.float64], unit: NDArray[np.float32], cos_axis: NDArray[np.float32]
    ) -> tuple[NDArray[np.uint8], NDArray[np.float32], NDArray[np.int32]]:
        """Colour, z-depth and face of unit rays (n, 3) float32 (ENU) from ``origin``."""
        unit = np.ascontiguousarray(unit)
        face, dist, u, v = self.index.hits_from_point(origin, unit)
        hit = face >= 0
        depth = np.where(hit, dist * cos_axis, np.float32(np.nan))
        idx = np.flatnonzero(hit)
        miss = np.flatnonzero(~hit)
        colour = np.empty((len(unit), 3), np.float32)
        if len(miss):
            colour[miss] = sky_rgb(unit[miss])
        if len(idx):
            colour[idx] = self._surface(origin, unit[idx], dist[idx], face[idx], u[idx], v[idx])
        colour *= 255.0
        colour += 0.5
        np.clip(colour, 0.0, 255.0, out=colour)
        return colour.astype(np.uint8), depth, face

    def _surface(
        self,
        origin: NDArray[np.float64],
        unit: NDArray[np.float32],
        dist: NDArray[np.float32],
        face: NDArray[np.int32],
        b1: NDArray[np.float32],
        b2: NDArray[np.float32],
    ) -> NDArray[np.float32]:
        """(m, 3) shaded colour of surface hits (Embree's barycentrics ``b1``, ``b2``)."""
        points = origin + unit.astype(np.float64) * dist.astype(np.float64)[:, None]
        b0 = 1.0 - b1 - b2
        scene = self.scene
        c = scene.corner_rgb[face]
        albedo = c[:, 0] * b0[:, None] + c[:, 1] * b1[:, None] + c[:, 2] * b2[:, None]
        if self._any_texture:
            tex_ids = scene.face_texture[face]
            for t, image in enumerate(scene.textures):
                sel = np.flatnonzero(tex_ids == t)
                if len(sel):
                    cuv = scene.corner_uv[face[sel]]
                    uv = (
                        cuv[:, 0] * b0[sel, None]
                        + cuv[:, 1] * b1[sel, None]
                        + cuv[:, 2] * b2[sel, None]
                    )
                    albedo[sel] = sample_texture(image, uv)
        albedo *= self.detail.factor(points)[:, None]
        normals = self._normals32[face]
        back = np.einsum("ij,ij->i", normals, unit) > 0
        normals[back] *= -1.0
        cos_sun = normals @ self._sun32
        light = np.clip(cos_sun, 0.0, 1.0)
        if self.cfg.shadows:
            sel = np.flatnonzero(cos_sun > 0)
            if len(sel):
                start = points[sel] + normals[sel].astype(np.float64) * SHADOW_OFFSET_M
                light[sel[self.index.blocked_toward(start, self.sun, SHADOW_FAR_M)]] = 0.0
        light *= 1.0 - self.cfg.ambient
        light += self.cfg.ambient
        albedo *= light[:, None]
        return albedo
