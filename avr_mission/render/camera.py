"""The rendering camera: pinhole intrinsics and a camera pose in the ENU frame.

Frames: ENU metres of the mission's local frame (:mod:`avr_mission.geo`); the camera frame is
OpenCV's (x right, y down, z forward along the optical axis), so ``R_enu_from_cam @ (0, 0, 1)``
is the optical axis. Pixel centres follow COLMAP: the centre of the top-left pixel is (0.5, 0.5),
so a pixel (col, row) looks along ``((col + 0.5 - cx) / fx, (row + 0.5 - cy) / fy, 1)``.

The attitude comes from CAMERA_IMAGE_CAPTURED's ``q``: for a MAVLink camera component it is the
camera's attitude in the NED earth frame, the camera body being x forward (optical axis), y
right, z down (FRD).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from avr_mission.config import CameraConfig

FloatArray = NDArray[np.float64]

ENU_FROM_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
"""(3, 3) ENU from NED (a proper rotation's matrix times a reflection: swaps x/y, flips z)."""
FRD_FROM_CV = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
"""(3, 3) camera body FRD (x forward, y right, z down) from OpenCV (x right, y down, z fwd)."""


@dataclass(frozen=True)
class Intrinsics:
    """A pinhole camera without distortion (COLMAP's PINHOLE model)."""

    width_px: int
    height_px: int
    fx_px: float
    fy_px: float
    cx_px: float
    cy_px: float

    @classmethod
    def from_fov(cls, camera: CameraConfig, width_px: int, height_px: int) -> Intrinsics:
        """The camera's horizontal field of view at a render resolution of its own.

        Pixels are square, so the vertical field of view follows the render aspect ratio.
        """
        f = (width_px / 2.0) / math.tan(math.radians(camera.hfov_deg) / 2.0)
        return cls(width_px, height_px, f, f, width_px / 2.0, height_px / 2.0)

    def to_json(self) -> dict[str, float | int | str]:
        """As recorded in photos.json's ``camera``."""
        return {
            "model": "PINHOLE",
            "width_px": self.width_px,
            "height_px": self.height_px,
            "fx_px": self.fx_px,
            "fy_px": self.fy_px,
            "cx_px": self.cx_px,
            "cy_px": self.cy_px,
        }

    @property
    def params(self) -> list[float]:
        """COLMAP PINHOLE parameters ``fx, fy, cx, cy``."""
        return [self.fx_px, self.fy_px, self.cx_px, self.cy_px]

    @property
    def K(self) -> FloatArray:
        """(3, 3) float, the calibration matrix."""
        return np.array(
            [[self.fx_px, 0.0, self.cx_px], [0.0, self.fy_px, self.cy_px], [0.0, 0.0, 1.0]]
        )

    def scaled(self, width_px: int) -> Intrinsics:
        """The same field of view at another width (height keeps the aspect, rounded)."""
        s = width_px / self.width_px
        height = max(1, round(self.height_px * s))
        return Intrinsics(
            width_px, height, self.fx_px * s, self.fy_px * s, width_px / 2.0, height / 2.0
        )

    def pixel_rays_cam(self, rows: slice | None = None) -> FloatArray:
        """(n, 3) float: ray directions (z = 1) of the pixels of ``rows``, row-major."""
        r = range(self.height_px)[rows] if rows is not None else range(self.height_px)
        v = (np.arange(r.start, r.stop, r.step, dtype=np.float64) + 0.5 - self.cy_px) / self.fy_px
        u = (np.arange(self.width_px, dtype=np.float64) + 0.5 - self.cx_px) / self.fx_px
        uu, vv = np.meshgrid(u, v)
        return np.column_stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])


@dataclass(frozen=True)
class CameraPose:
    """Where a photo is taken from: the camera centre and attitude in ENU."""

    position_enu_m: tuple[float, float, float]
    R_enu_from_cam: tuple[tuple[float, ...], ...]
    """(3, 3) rotation, camera frame OpenCV (x right, y down, z forward) to ENU."""

    @property
    def rotation(self) -> FloatArray:
        """(3, 3) float, ``R_enu_from_cam`` as an array."""
        return np.array(self.R_enu_from_cam, dtype=np.float64)

    @property
    def position(self) -> FloatArray:
        """(3,) float, ENU metres."""
        return np.array(self.position_enu_m, dtype=np.float64)

    @classmethod
    def from_arrays(cls, position_enu_m: FloatArray, r_enu_from_cam: FloatArray) -> CameraPose:
        p = np.asarray(position_enu_m, dtype=np.float64).reshape(3)
        r = np.asarray(r_enu_from_cam, dtype=np.float64).reshape(3, 3)
        return cls(
            (float(p[0]), float(p[1]), float(p[2])),
            tuple(tuple(float(v) for v in row) for row in r),
        )


def quat_ned_to_r_enu_from_cam(q_wxyz: tuple[float, float, float, float]) -> FloatArray:
    """(3, 3) ``R_enu_from_cam`` (OpenCV camera) from a camera attitude ``q`` in NED (FRD body).

    Raises
    ------
    ValueError
        When ``q`` is not finite or has zero length.
    """
    w, x, y, z = (float(c) for c in q_wxyz)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f"camera quaternion {q_wxyz} is not a rotation")
    w, x, y, z = w / n, x / n, y / n, z / n
    r_ned_from_frd = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )
    return ENU_FROM_NED @ r_ned_from_frd @ FRD_FROM_CV


def r_enu_from_cam_yaw_pitch_roll(yaw_deg: float, pitch_deg: float, roll_deg: float) -> FloatArray:
    """(3, 3) ``R_enu_from_cam`` from heading (clockwise from north), pitch (negative down)
    and roll, as a gimbal's ZYX Euler angles in NED."""
    from avr_mission.sim.gimbal import euler_to_quaternion

    return quat_ned_to_r_enu_from_cam(euler_to_quaternion(roll_deg, pitch_deg, yaw_deg))


def yaw_pitch_roll_deg(r_enu_from_cam: FloatArray) -> tuple[float, float, float]:
    """(yaw clockwise from north, pitch negative down, roll) in degrees of a camera attitude."""
    r_ned_from_frd = ENU_FROM_NED.T @ np.asarray(r_enu_from_cam) @ FRD_FROM_CV.T
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -float(r_ned_from_frd[2, 0])))))
    yaw = math.degrees(math.atan2(float(r_ned_from_frd[1, 0]), float(r_ned_from_frd[0, 0])))
    roll = math.degrees(math.atan2(float(r_ned_from_frd[2, 1]), float(r_ned_from_frd[2, 2])))
    return yaw % 360.0, pitch, roll
