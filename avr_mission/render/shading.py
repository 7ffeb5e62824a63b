"""Surface colour and light: UV texture lookup, the detail texture, sun and ambient shading.

The detail texture is a simulation choice, made here and nowhere else. The Gazebo models'
own textures are too coarse for SIFT (median texel 9 cm against 1.6 cm pixels at 10 m, half of
a building flat colour), so the renderer multiplies every surface colour by ``1 + a n(p)``, with
``n`` a deterministic 3D value noise of the world point ``p`` (``a`` = ``render.detail_amplitude``,
about +-30 %). Being a function of the surface point, not of the pixel, it is the same from
every view, as real surface detail is; measured on the gas station it raised the share of
SIFT points on the building from 12 % to 45 % (``DEPENDENCIES.md``). ``photos.json`` records
it under ``simulation``.

Shading is Lambert with a sun and a uniform ambient term; surfaces are lit from whichever side
faces the camera (the meshes are not closed). Sun shadows are an optional Embree occlusion ray.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.ndimage import map_coordinates
from scipy.spatial.transform import Rotation

from avr_mission.config import RenderConfig

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

NOISE_TABLE_SIZE = 61
"""Lattice size of the noise table per axis (prime, so octaves do not line up)."""
OCTAVE_RATIO = 2.5
"""Each noise octave's wavelength is this many times the previous one's."""
SKY_ZENITH_RGB = (0.45, 0.62, 0.85)
SKY_HORIZON_RGB = (0.78, 0.85, 0.92)


class DetailTexture:
    """Deterministic multi-octave 3D value noise attached to the surface (see module doc).

    Parameters
    ----------
    amplitude
        Colour factor range: ``1 +- amplitude``.
    wavelength_m
        Lattice spacing of the finest octave in metres.
    octaves
        Number of octaves (each :data:`OCTAVE_RATIO` coarser), equally weighted.
    seed
        Seeds the lattice values and each octave's rotation and offset.
    """

    def __init__(self, amplitude: float, wavelength_m: float, octaves: int, seed: int) -> None:
        self.amplitude = amplitude
        rng = np.random.default_rng(seed)
        n = NOISE_TABLE_SIZE
        self._table = (rng.random((n, n, n)) * 2.0 - 1.0).astype(np.float32)
        self._wavelengths = [wavelength_m * OCTAVE_RATIO**k for k in range(octaves)]
        # a random rotation and offset per octave keep the lattice axes out of sight
        self._rotations = Rotation.random(octaves, random_state=seed).as_matrix()
        self._offsets = rng.random((octaves, 3)) * n
        sample = rng.random((4096, 3)) * 50.0
        raw = self._raw(sample)
        self._scale = 1.0 / max(2.0 * float(np.std(raw)), 1e-6)
        """Normalises the summed octaves to a standard deviation of 0.5."""

    def _raw(self, points_enu: F64) -> F64:
        total = np.zeros(len(points_enu))
        for lam, rot, off in zip(self._wavelengths, self._rotations, self._offsets, strict=True):
            coords = (points_enu @ rot.T) / lam + off
            total += map_coordinates(self._table, coords.T, order=1, mode="grid-wrap")
        return total

    def factor(self, points_enu: F64) -> F32:
        """(n,) float32 multiplicative factor in ``[1 - a, 1 + a]`` at world points (n, 3)."""
        if self.amplitude == 0.0 or len(points_enu) == 0:
            return np.ones(len(points_enu), np.float32)
        n = np.clip(self._raw(points_enu) * self._scale, -1.0, 1.0)
        return (1.0 + self.amplitude * n).astype(np.float32)


def sample_texture(image: F32, uv: NDArray[np.floating]) -> F32:
    """(n, 3) bilinear samples of an (h, w, 3) texture at (n, 2) UVs; UVs wrap.

    OpenGL convention: v = 0 is the bottom row of the image.
    """
    h, w = image.shape[:2]
    uv = np.asarray(uv, dtype=np.float64)
    col = uv[:, 0] * w - 0.5
    row = (1.0 - uv[:, 1]) * h - 0.5
    coords = np.vstack([row, col])
    out = np.empty((len(uv), 3), np.float32)
    for c in range(3):
        out[:, c] = map_coordinates(image[:, :, c], coords, order=1, mode="grid-wrap")
    return out


def sun_direction_enu(cfg: RenderConfig) -> F64:
    """(3,) unit vector towards the sun in ENU."""
    az, el = math.radians(cfg.sun_azimuth_deg), math.radians(cfg.sun_elevation_deg)
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


def sky_rgb(dirs_enu: NDArray[np.floating]) -> F32:
    """(n, 3) sky colour along unit view directions (a smooth zenith-horizon gradient)."""
    t = np.clip(dirs_enu[:, 2], 0.0, 1.0)[:, None]
    zen, hor = np.asarray(SKY_ZENITH_RGB), np.asarray(SKY_HORIZON_RGB)
    return (hor + (zen - hor) * t).astype(np.float32)
