"""Which length unit a proxy mesh file is in, judged from its geometry.

CAD and BIM tools export millimetres or inches, some photogrammetry tools centimetres, and a
mesh file carries no unit. A mesh in the wrong unit is not a small error: a 20 m building in
millimetres reads as a 20 km site, and remeshing that at d/4 takes tens of GiB. So the unit
is judged from several facts, not from the largest extent alone:

- the footprint (largest horizontal side) and the height, read in each candidate unit: a
  drone site is metres to kilometres across, and nothing built is taller than about 830 m;
- the ratio of height to footprint: a single structure (ratio >= 0.2) is between 2.5 m and
  830 m tall; only terrain may be kilometres high, and then it is much wider than high;
- storey heights: upward-facing horizontal surfaces (floors, roofs, the ground) stand at
  levels; in a building with three or more levels the typical gap between them is a storey,
  2.4 to 6 m;
- the number of faces per square metre: a dense mesh (photogrammetry) of more than
  :attr:`UnitTolerances.dense_mesh_faces` faces has between 1e-3 and 1e5 faces per m^2;
- a geo-reference (a CRS in the config or in the file's header): projected CRSs are in
  metres, so metres are then taken as given.

:func:`judge_units` scores every candidate unit and returns the best; :func:`check_units`
raises :class:`MeshUnitsError` with the scale factor when metres is not the best reading.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission.config import UNIT_TO_M
from avr_mission.errors import MeshError

__all__ = ["UNIT_TO_M", "MeshUnitsError", "check_units", "judge_units"]

UNIT_NAMES = {
    "m": "metres",
    "cm": "centimetres",
    "mm": "millimetres",
    "in": "inches",
    "ft": "feet",
}


class MeshUnitsError(MeshError):
    """The proxy's geometry says it is not in metres; the message gives the scale factor."""

    def __init__(self, message: str, unit: str, scale: float) -> None:
        super().__init__(message)
        self.unit = unit
        """The unit the mesh looks like it is in ("mm", "in", ...)."""
        self.scale = scale
        """Metres per file unit: the factor to pass as ``plan --scale``."""


@dataclass(frozen=True)
class UnitTolerances:
    """Every threshold of the unit judgement, in metres unless named otherwise."""

    min_footprint_m: float = 3.0
    """A site narrower than this is unlikely (small objects are not drone sites)."""
    max_footprint_m: float = 30_000.0
    """A site wider than this is not a drone site (and not planned in one go)."""
    max_structure_m: float = 830.0
    """Tallest built structure; a site whose height/footprint ratio says it is a structure
    cannot be taller."""
    max_terrain_relief_m: float = 4_000.0
    """Largest height range of terrain in one site."""
    structure_ratio: float = 0.2
    """Height / footprint at and above which the site is one structure, not terrain."""
    min_structure_m: float = 2.5
    """A structure lower than this is unlikely as a site."""
    storey_m: tuple[float, float] = (2.4, 6.0)
    """Range of typical storey heights."""
    storey_levels: int = 3
    """Upward-facing levels needed before storeys are judged (ground + 2 floors)."""
    prior: dict[str, float] = dataclasses.field(
        default_factory=lambda: {"m": 1.0, "mm": 0.3, "in": 0.2, "cm": 0.1, "ft": 0.1}
    )
    """Points for each unit before the facts: metres are the norm, then what CAD exports most
    (millimetres, inches); they only break ties between readings the facts leave open."""
    dense_mesh_faces: int = 20_000
    """Meshes with more faces than this are judged by their face density."""
    faces_per_m2: tuple[float, float] = (1e-3, 1e5)
    """Plausible face density of a dense mesh, faces per m^2."""


TOLERANCES = UnitTolerances()


@dataclass(frozen=True)
class UnitJudgement:
    """What :func:`judge_units` found: the best unit and the score of every candidate."""

    unit: str
    scores: dict[str, float]
    reasons: dict[str, list[str]]
    """Per unit, why it lost points (for the message)."""
    storey_gap: float | None
    """Typical gap between upward levels in file units (None when fewer than 3 levels)."""


def upward_levels(mesh: trimesh.Trimesh) -> NDArray[np.float64]:
    """Heights (file units) of the upward-facing horizontal levels, lowest first.

    Faces whose normal is within ~18 degrees of +z are grouped by height (to 1/500 of the
    height range); a level counts when it holds at least 1 % of the largest level's area.
    """
    normals = np.asarray(mesh.face_normals)
    up = normals[:, 2] > 0.95
    if not up.any():
        return np.zeros(0)
    z = np.asarray(mesh.triangles_center)[up, 2]
    area = np.asarray(mesh.area_faces)[up]
    z_range = float(np.ptp(mesh.bounds[:, 2]))
    if z_range <= 0:
        return np.zeros(0)
    step = z_range / 500.0
    bins = np.round(z / step).astype(np.int64)
    keys, inverse = np.unique(bins, return_inverse=True)
    level_area = np.bincount(inverse, weights=area)
    keep = level_area >= 0.01 * level_area.max()
    return np.asarray(np.sort(keys[keep] * step), dtype=np.float64)


def judge_units(
    mesh: trimesh.Trimesh, georeferenced: bool = False, tol: UnitTolerances = TOLERANCES
) -> UnitJudgement:
    """Score every unit in :data:`UNIT_TO_M` as the reading of ``mesh``; the best wins.

    A reading that breaks a hard rule (footprint outside the site range, a structure taller
    than any built, terrain relief of more than 4 km) scores -inf; the soft facts (storeys,
    face density, structure height) add or take points; metres get a small prior, and all
    the points when the mesh is geo-referenced.
    """
    ext = np.asarray(mesh.extents, dtype=np.float64)
    footprint, height = float(max(ext[0], ext[1])), float(ext[2])
    levels = upward_levels(mesh)
    gaps = np.diff(levels)
    gaps = gaps[gaps > 0]
    storey = float(np.median(gaps)) if len(levels) >= tol.storey_levels and len(gaps) else None
    n_faces, area = len(mesh.faces), float(mesh.area)
    scores: dict[str, float] = {}
    reasons: dict[str, list[str]] = {}
    for unit, s in UNIT_TO_M.items():
        why: list[str] = []
        score = tol.prior[unit]
        f_m, h_m = footprint * s, height * s
        ratio = h_m / f_m if f_m > 0 else math.inf
        if f_m > tol.max_footprint_m:
            why.append(f"a {f_m / 1000:,.0f} km site")
            score = -math.inf
        elif f_m < tol.min_footprint_m:
            why.append(f"a {f_m:.2g} m site")
            score -= 3.0
        if ratio >= tol.structure_ratio:
            if h_m > tol.max_structure_m:
                why.append(f"a structure {h_m:,.0f} m tall")
                score = -math.inf
            elif h_m < tol.min_structure_m:
                why.append(f"a structure {h_m:.2g} m tall")
                score -= 2.0
            else:
                score += 1.0
        elif h_m > tol.max_terrain_relief_m:
            why.append(f"{h_m:,.0f} m of relief")
            score = -math.inf
        if storey is not None:
            g = storey * s
            lo, hi = tol.storey_m
            if lo <= g <= hi:
                score += 2.0
            else:  # no penalty: irregular roof heights are common
                why.append(f"storeys {g:.3g} m high")
        if n_faces > tol.dense_mesh_faces and area > 0:
            density = n_faces / (area * s * s)
            lo, hi = tol.faces_per_m2
            if not lo <= density <= hi:
                why.append(f"{density:.3g} faces per m^2")
                score -= 2.0
        if georeferenced and unit == "m" and math.isfinite(score):
            score += 100.0
        scores[unit], reasons[unit] = score, why
    best = max(scores, key=lambda u: (scores[u], u == "m"))
    return UnitJudgement(unit=best, scores=scores, reasons=reasons, storey_gap=storey)


def check_units(
    mesh: trimesh.Trimesh,
    name: str,
    georeferenced: bool = False,
    tol: UnitTolerances = TOLERANCES,
) -> None:
    """Raise :class:`MeshUnitsError` unless metres is the best reading of ``mesh``.

    The message names the file, the facts that rule metres out, the unit the geometry fits
    and the scale factor, and how to apply it (``plan --scale`` or ``mesh.unit``).
    """
    j = judge_units(mesh, georeferenced, tol)
    if j.unit == "m":
        return
    ext = np.asarray(mesh.extents, dtype=np.float64)
    size = f"{max(ext[0], ext[1]):,.4g} x {ext[2]:,.4g} units (footprint x height)"
    if not math.isfinite(j.scores[j.unit]):
        raise MeshUnitsError(
            f"{name}: {size} fits no length unit (m, cm, mm, in, ft) of a drone site; "
            "check the export and scale it to metres (plan --scale F)",
            "m",
            1.0,
        )
    s = UNIT_TO_M[j.unit]
    as_m = ", ".join(j.reasons["m"]) or "less likely"
    fits = f"a {max(ext[0], ext[1]) * s:,.3g} m x {ext[2] * s:,.3g} m site"
    if j.storey_gap is not None:
        fits += f" with {j.storey_gap * s:.2g} m storeys"
    raise MeshUnitsError(
        f"{name}: {size} look like {UNIT_NAMES[j.unit]}: read as metres this is {as_m}, in "
        f"{UNIT_NAMES[j.unit]} {fits}; scale by {s:g} (plan --scale {s:g}, or mesh.unit = "
        f'"{j.unit}" in the config), or set mesh.unit = "m" if metres are right',
        j.unit,
        s,
    )
