"""Where a plan made on a reconstruction may fly: over the surfaces it reconstructed.

``reconstruct`` carves the site's voxels by the depth maps (:func:`avr_mission.recon.frontier
.carve`: free where photos saw past a voxel, occupied where fused points lie, unknown else) and
writes the grid beside ``proxy.ply`` (:data:`FILE`). A proxy made from a reconstruction holds
only the surfaces the photos matched: a bridge deck that the survey's photos flew 5 m over and
never registered is not in it, and a plan on that proxy put 68 of its 152 photos within 3 m of
the true deck, the closest 0.04 m from it (the benchmark's bridge, visit 2, on 5a8e0f4). So
``plan`` on such a proxy and ``next`` take as unsafe a point under the photos (inside the
grid's box, which reaches up to the highest of them) over ground where the reconstruction has
no surface (no occupied voxel in the point's column; :mod:`avr_mission.plan.safety`), as they
take a point too close to the proxy; a crossing over such ground goes above the photos. Where
the column holds a reconstructed surface the proxy's clearance rules alone hold, as on any
proxy, which assumes that the photos that matched it saw it from above: not so under the
bridge's deck, whose ground was matched from beside it (7 views stayed within 2 m of the deck).
Above the box and beside it the grid says nothing. Measured on that visit 2: of its 68 views
within 3 m of the true surface, 62 lay in columns with no reconstructed surface (27 of the 84
farther ones). Requiring the voxel itself
to have been seen free as well caught 67 of the 68, but the carving is as sparse as the depth
maps (60 of the 84 safe views were not in seen-free voxels either) and no tour could be routed
through what was left.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from avr_mission.errors import ReconstructionError
from avr_mission.fileio import atomic_write_bytes

FILE = "observed_space.npz"
"""The grid's file, beside the reconstruction's ``proxy.ply``."""

UNKNOWN, FREE, OCCUPIED = 0, 1, 2


@dataclass(frozen=True)
class ObservedSpace:
    """Voxel states (``UNKNOWN`` / ``FREE`` / ``OCCUPIED``) of the site's box in ENU metres."""

    states: NDArray[np.uint8]
    """(nx, ny, nz) voxel states."""
    origin_enu_m: NDArray[np.float64]
    """(3,) the box's lowest corner."""
    voxel_m: float
    _surface: NDArray[np.bool_] | None = field(default=None, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_surface", np.any(self.states == OCCUPIED, axis=2))

    @property
    def top_z(self) -> float:
        """The box's top (ENU z, metres): above every photo of the reconstruction."""
        return float(self.origin_enu_m[2] + self.states.shape[2] * self.voxel_m)

    def with_ground_at(self, east_m: float, north_m: float, radius_m: float) -> ObservedSpace:
        """A copy that takes the ground within ``radius_m`` of (east, north) as reconstructed:
        home, where the pilot stands and the vehicle takes off straight up, is often beside
        the site, where no photo looked (the quick benchmark's visit 2 was refused its
        take-off without this)."""
        states = self.states.copy()
        n = states.shape
        c = (np.arange(n[0]) + 0.5) * self.voxel_m + self.origin_enu_m[0]
        r = (np.arange(n[1]) + 0.5) * self.voxel_m + self.origin_enu_m[1]
        near = np.hypot(c[:, None] - east_m, r[None, :] - north_m) <= radius_m + self.voxel_m
        column = states[near]
        column[:, 0] = OCCUPIED
        states[near] = column
        return ObservedSpace(states, self.origin_enu_m, self.voxel_m)

    def _cells(self, p: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
        """(n, 3) voxel index of each point and whether it lies in the box."""
        ijk = np.floor((p - self.origin_enu_m) / self.voxel_m).astype(np.int64)
        return ijk, np.all((ijk >= 0) & (ijk < np.array(self.states.shape)), axis=1)

    def state_at(self, points: ArrayLike) -> NDArray[np.int16]:
        """(n,) the state of the voxel holding each point ((n, 3) ENU metres), -1 outside the
        box."""
        ijk, inside = self._cells(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        out = np.full(len(ijk), -1, np.int16)
        if inside.any():
            i, j, k = ijk[inside].T
            out[inside] = self.states[i, j, k]
        return out

    def unseen(self, points: ArrayLike) -> NDArray[np.bool_]:
        """(n,) whether each point ((n, 3) ENU metres) lies in the box (under the photos) over
        ground where the reconstruction has no surface (no occupied voxel in its column).

        Seen-free voxels there do not make it safe: a view in such a pocket could be reached
        only through the unknown space around it (the climb at a stop goes straight up), and
        the bridge's visit 3 could not route between two of them."""
        ijk, inside = self._cells(np.asarray(points, dtype=np.float64).reshape(-1, 3))
        assert self._surface is not None
        out = np.zeros(len(ijk), dtype=bool)
        out[inside] = ~self._surface[ijk[inside, 0], ijk[inside, 1]]
        return out

    def save(self, path: Path) -> Path:
        """Write the grid to ``path`` (temp file, then rename)."""
        buf = io.BytesIO()
        np.savez_compressed(
            buf,
            states=self.states,
            origin_enu_m=self.origin_enu_m,
            voxel_m=np.float64(self.voxel_m),
        )
        return atomic_write_bytes(path, buf.getvalue())


def load(path: Path) -> ObservedSpace:
    """The grid written by :meth:`ObservedSpace.save`.

    Raises
    ------
    ReconstructionError
        ``path`` is not such a grid (which file, and what to do).
    """
    try:
        with np.load(path) as z:
            states = np.asarray(z["states"], dtype=np.uint8)
            origin = np.asarray(z["origin_enu_m"], dtype=np.float64).reshape(3)
            voxel = float(z["voxel_m"])
    except (OSError, KeyError, ValueError) as exc:
        raise ReconstructionError(
            f"{path}: not an observed-space grid ({exc}); run reconstruct again or delete it"
        ) from None
    if states.ndim != 3 or not voxel > 0:
        raise ReconstructionError(f"{path}: not an observed-space grid; run reconstruct again")
    return ObservedSpace(states, origin, voxel)


def beside(proxy_path: str | Path) -> ObservedSpace | None:
    """The grid beside a reconstruction's ``proxy.ply``; None where there is none (a proxy
    that is not a reconstruction's, or a sparse one)."""
    path = Path(proxy_path).with_name(FILE)
    return load(path) if path.is_file() else None
