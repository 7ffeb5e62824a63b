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
from scipy.spatial.transform import Rotation

from avr_mission.config import RenderConfig

F32 = NDArray[np.float32]
F64 = NDArray[np.float64]

NOISE_TABLE_SIZE = 64
"""Lattice size of the noise table per axis (a power of two: indices wrap with a mask)."""
OCTAVE_RATIO = 2.5
"""Each noise octave's wavelength is this many times the previous one's."""
SKY_ZENITH_RGB = (0.45, 0.62, 0.85)
SKY_HORIZON_RGB = (0.78, 0.85, 0.92)


class DetailTexture:
    """Deterministic multi-octave 3D value noise attached to the surface (see module doc).

    Each octave looks up a periodic lattice of random values (:data:`NOISE_TABLE_SIZE` cells
    a side) with smoothed trilinear interpolation, in a frame rotated and shifted at random
    per octave, so neither the lattice axes nor its period line up between octaves.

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
        table = (rng.random((n, n, n)) * 2.0 - 1.0).astype(np.float32)
        self._z_pairs = (table + 1j * np.roll(table, -1, axis=2)).astype(np.complex64).ravel()
        """Each lattice value with its +z neighbour (real, imag): one gather fetches both."""
        wavelengths = np.array([wavelength_m * OCTAVE_RATIO**k for k in range(octaves)])
        rotations = Rotation.random(octaves, random_state=seed).as_matrix()
        # lattice coordinates = points @ (R / lambda).T + offset
        self._maps = rotations / wavelengths[:, None, None]
        self._offsets = rng.random((octaves, 3)) * n
        sample = rng.random((4096, 3)) * 50.0
        self._scale = 1.0
        self._scale = 1.0 / max(2.0 * float(np.std(self._raw(sample))), 1e-6)
        """Normalises the summed octaves to a standard deviation of 0.5."""

    def _raw(self, points_enu: F64) -> F32:
        # lattice coordinates relative to an anchor in float32 (the anchor's own part, reduced
        # modulo the period in float64, is a constant per octave): half the cost of float64
        anchor = np.round(points_enu[0]) if len(points_enu) else np.zeros(3)
        rel = (points_enu - anchor).astype(np.float32)
        total = np.zeros(len(points_enu), np.float32)
        period = float(NOISE_TABLE_SIZE)
        for m, off in zip(self._maps, self._offsets, strict=True):
            const = np.mod(m @ anchor + off, period).astype(np.float32)
            total += self._octave(rel, m.astype(np.float32), const)
        return total * np.float32(self._scale)

    def _octave(self, p: F32, m: F32, const: F32) -> F32:
        n = NOISE_TABLE_SIZE
        mask = n - 1
        idx, w = [], []
        for axis in range(3):
            c = p[:, 0] * m[axis, 0]
            c += p[:, 1] * m[axis, 1]
            c += p[:, 2] * m[axis, 2]
            c += const[axis]
            f = np.floor(c)
            c -= f
            c *= c * (3.0 - 2.0 * c)  # smoothstep of the fraction
            w.append(c)
            idx.append(f.astype(np.int32) & mask)
        ix, iy, iz = idx
        wx, wy, wz = w
        ix0, ix1 = ix * (n * n), ((ix + 1) & mask) * (n * n)
        iy0, iy1 = iy * n, ((iy + 1) & mask) * n
        pairs = self._z_pairs
        row_z = iz

        def lerp_z(row: NDArray[np.int32]) -> F32:
            g = pairs[row + row_z]  # both z neighbours in one gather
            lo = g.real.copy()
            lo += (g.imag - lo) * wz
            return lo

        y0 = lerp_z(ix0 + iy0)
        y0 += (lerp_z(ix0 + iy1) - y0) * wy
        y1 = lerp_z(ix1 + iy0)
        y1 += (lerp_z(ix1 + iy1) - y1) * wy
        y1 -= y0
        y1 *= wx
        y1 += y0
        return y1

    def factor(self, points_enu: F64) -> F32:
        """(n,) float32 multiplicative factor in ``[1 - a, 1 + a]`` at world points (n, 3)."""
        if self.amplitude == 0.0 or len(points_enu) == 0:
            return np.ones(len(points_enu), np.float32)
        n = np.clip(self._raw(points_enu), -1.0, 1.0)
        n *= np.float32(self.amplitude)
        n += 1.0
        return n


def sample_texture(image: F32, uv: NDArray[np.floating]) -> F32:
    """(n, 3) bilinear samples of an (h, w, 3) texture at (n, 2) UVs; UVs wrap.

    OpenGL convention: v = 0 is the bottom row of the image.
    """
    h, w = image.shape[:2]
    flat = image.reshape(-1, 3)
    uv = np.asarray(uv, dtype=np.float32)
    col = uv[:, 0] - np.floor(uv[:, 0])  # wrap into [0, 1) first: small numbers below
    col *= w
    col -= 0.5
    row = uv[:, 1] - np.floor(uv[:, 1])
    row = (1.0 - row) * h - 0.5
    c0, r0 = np.floor(col), np.floor(row)
    col -= c0
    row -= r0
    c0i, r0i = c0.astype(np.int32), r0.astype(np.int32)
    c0i[c0i < 0] += w
    r0i[r0i < 0] += h
    c1i, r1i = c0i + 1, r0i + 1
    c0i[c0i >= w] -= w
    c1i[c1i >= w] -= w
    r0i[r0i >= h] -= h
    r1i[r1i >= h] -= h
    r0i *= w
    r1i *= w
    fc, fr = col[:, None], row[:, None]
    top = flat[r0i + c0i]
    top += (flat[r0i + c1i] - top) * fc
    bottom = flat[r1i + c0i]
    bottom += (flat[r1i + c1i] - bottom) * fc
    bottom -= top
    bottom *= fr
    top += bottom
    return top


def sun_direction_enu(cfg: RenderConfig) -> F64:
    """(3,) unit vector towards the sun in ENU."""
    az, el = math.radians(cfg.sun_azimuth_deg), math.radians(cfg.sun_elevation_deg)
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


def sky_rgb(dirs_enu: NDArray[np.floating]) -> F32:
    """(n, 3) sky colour along unit view directions (a smooth zenith-horizon gradient)."""
    t = np.clip(dirs_enu[:, 2], 0.0, 1.0)[:, None]
    zen, hor = np.asarray(SKY_ZENITH_RGB), np.asarray(SKY_HORIZON_RGB)
    return (hor + (zen - hor) * t).astype(np.float32)
