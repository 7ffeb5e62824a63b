"""Proxy meshes: loading and validating them, remeshing them finely, and the facts we record.

A proxy is a triangle mesh in a local metric frame (ENU metres, z up). Real proxies are not
watertight, intersect themselves and mix tiny with very large triangles; all of that is normal
input. What is not: a missing or unreadable file, no faces, NaN/inf coordinates, or a mesh whose
size says it is in the wrong unit. Those raise :class:`MeshError` with one line naming the file
and the fix.
"""

from __future__ import annotations

import contextlib
import logging
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission import units
from avr_mission.errors import MeshError
from avr_mission.fileio import file_sha256

log = logging.getLogger(__name__)

SUPPORTED_SUFFIXES = (".ply", ".obj", ".stl", ".glb")
"""Mesh file formats :func:`load_mesh` and the renderer read (GLB and OBJ scenes are
flattened)."""
PROXY_SUFFIXES = (*SUPPORTED_SUFFIXES, ".dae")
"""What :func:`load_mesh` reads: those and COLLADA (its ``<unit>`` and ``<up_axis>`` applied)."""


@dataclass(frozen=True)
class MeshTolerances:
    """Every threshold used when loading and remeshing a proxy, in one place."""

    min_extent_m: float = 0.5
    """A largest bounding-box side below this (metres) means the file is in kilometres."""
    degenerate_area_m2: float = 1e-10
    """Faces with an area below this (m^2) are degenerate and dropped."""
    merge_distance_m: float = 1e-6
    """Vertices closer than this (metres) are merged into one."""
    max_subdivision_rounds: int = 40
    """Upper bound on edge-splitting rounds in :func:`prepare_proxy` (each halves long edges)."""


TOLERANCES = MeshTolerances()


def load_mesh(
    path: str | Path,
    tol: MeshTolerances = TOLERANCES,
    scale: float | None = None,
    georeferenced: bool = False,
) -> trimesh.Trimesh:
    """Load and validate a proxy mesh.

    Parameters
    ----------
    path
        A PLY, OBJ, STL or GLB file in local ENU metres (z up). A scene (GLB, multi-object
        OBJ) is flattened with its node transforms into one mesh. A COLLADA file (DAE, as
        Gazebo models ship) in its own ``<unit>`` and ``<up_axis>``: turned z up and scaled
        to metres by them (``scale``, when given, replaces the file's unit).
    tol
        Thresholds for units, degenerate faces and vertex merging.
    scale
        Metres per file unit (0.001 for millimetres, see :data:`units.UNIT_TO_M`). When
        given the vertices are scaled by it and the unit is not judged; when None the
        geometry must read as metres (:func:`units.check_units`).
    georeferenced
        The mesh is in a projected CRS (metres): the unit judgement then trusts metres.

    Returns
    -------
    trimesh.Trimesh
        Merged vertices, degenerate (zero-area) and duplicate faces dropped (with a logged
        warning giving the counts), face winding as in the file.

    Raises
    ------
    MeshError
        Missing file, unknown or unreadable format, no faces, NaN/inf vertices, nothing left
        after dropping degenerate faces, or a geometry that says another unit
        (:class:`units.MeshUnitsError`, with the scale factor).
    """
    p = Path(path)
    if not p.exists():
        raise MeshError(f"{p}: mesh file not found; check the path")
    if not p.is_file():
        raise MeshError(f"{p}: is not a file; give the path of a PLY, OBJ, STL, GLB or DAE mesh")
    suffix = p.suffix.lower()
    if suffix not in PROXY_SUFFIXES:
        raise MeshError(
            f"{p}: unknown mesh format '{p.suffix}'; export the proxy as PLY, OBJ, STL, GLB or DAE"
        )
    try:
        with quiet_trimesh():
            loaded = trimesh.load(str(p), file_type=suffix[1:], process=False)
    except Exception as exc:  # trimesh (and pycollada) raise many types for corrupt files
        raise MeshError(
            f"{p}: cannot read the {suffix[1:].upper()} file ({type(exc).__name__}: "
            f"{_first_line(exc)}); re-export it as a triangle mesh"
        ) from None
    vertices, faces = _flatten(loaded)
    if len(faces) == 0:
        raise MeshError(
            f"{p}: no triangles could be read (empty mesh, point cloud or not a valid "
            f"{suffix[1:].upper()} file); export the proxy as a triangle mesh"
        )
    bad = ~np.isfinite(vertices).all(axis=1)
    if bad.any():
        raise MeshError(
            f"{p}: {int(bad.sum())} vertices have NaN or infinite coordinates; "
            "repair or re-export the mesh"
        )
    if suffix == ".dae":
        unit_m, up = collada_frame(p)
        vertices = collada_z_up(vertices, up, p)
        if scale is None:
            scale = unit_m
            log.info("%s: COLLADA <unit> %g m per unit, <up_axis> %s", p, unit_m, up)
    if scale is not None:
        if not (scale > 0 and math.isfinite(scale)):
            raise MeshError(f"{p}: scale {scale!r} must be a positive number (metres per unit)")
        vertices = vertices * scale
    mesh = clean_mesh(vertices, faces, str(p), tol)
    if scale is None:
        check_units(mesh, str(p), tol, georeferenced or _has_crs(p))
    return mesh


@contextlib.contextmanager
def quiet_trimesh() -> Iterator[None]:
    """Hide trimesh's tracebacks for images a model names but does not ship (a COLLADA
    file's specular or bump maps): the geometry is what is read here."""
    logger = logging.getLogger("trimesh")
    level = logger.level
    logger.setLevel(logging.CRITICAL)
    try:
        yield
    finally:
        logger.setLevel(level)


def collada_frame(path: Path) -> tuple[float, str]:
    """A COLLADA file's own unit (``<asset><unit meter=...>``, metres per unit; 1 when absent,
    as the COLLADA spec says) and up axis (``<up_axis>``, ``Y_UP`` when absent).

    Raises
    ------
    MeshError
        The file is not XML or its unit is not a positive number.
    """
    unit, up = 1.0, "Y_UP"
    try:
        for _, elem in ET.iterparse(str(path), events=("end",)):
            tag = elem.tag.rsplit("}", 1)[-1]
            if tag == "unit" and elem.get("meter") is not None:
                unit = float(elem.get("meter", "1"))
            elif tag == "up_axis" and elem.text:
                up = elem.text.strip().upper()
            elif tag == "asset":
                break
    except (ET.ParseError, ValueError) as exc:
        raise MeshError(f"{path}: cannot read the COLLADA <asset> ({exc}); re-export it") from None
    if not (unit > 0 and math.isfinite(unit)):
        raise MeshError(
            f"{path}: COLLADA <unit meter={unit!r}> is not a positive number; give plan --scale"
        )
    return unit, up


def collada_z_up(vertices: NDArray[np.float64], up: str, path: Path) -> NDArray[np.float64]:
    """Vertices of a COLLADA model turned so that its up axis is z, by the COLLADA spec's axis
    table (right, up, in: ``Y_UP`` x, y, z; ``X_UP`` -y, x, z; ``Z_UP`` x, z, -y): ``Z_UP`` as
    they are, ``Y_UP`` (x, y, z) -> (x, -z, y), ``X_UP`` (x, y, z) -> (-y, -z, x)."""
    v = np.asarray(vertices, dtype=np.float64)
    if up == "Z_UP":
        return v
    if up == "Y_UP":
        return np.column_stack([v[:, 0], -v[:, 2], v[:, 1]])
    if up == "X_UP":
        return np.column_stack([-v[:, 1], -v[:, 2], v[:, 0]])
    raise MeshError(f"{path}: COLLADA <up_axis> {up!r}; give X_UP, Y_UP or Z_UP")


def clean_mesh(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    name: str,
    tol: MeshTolerances = TOLERANCES,
) -> trimesh.Trimesh:
    """Merge vertices and drop degenerate and duplicate faces (see :func:`clean_mesh_kept`)."""
    return clean_mesh_kept(vertices, faces, name, tol)[0]


def clean_mesh_kept(
    vertices: NDArray[np.float64],
    faces: NDArray[np.int64],
    name: str,
    tol: MeshTolerances = TOLERANCES,
) -> tuple[trimesh.Trimesh, NDArray[np.int64]]:
    """Merge vertices and drop degenerate and duplicate faces; also say which faces stayed.

    Parameters
    ----------
    vertices
        (V, 3) float, ENU metres, all finite.
    faces
        (F, 3) int vertex indices.
    name
        File name or label for messages.

    Raises
    ------
    MeshError
        When no face is left.

    Returns
    -------
    mesh : trimesh.Trimesh
    kept : (F',) int
        For each face of ``mesh``, the index of the input face it is (face order is kept), so
        per-face data (colours, UVs) can follow.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if len(faces) and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise MeshError(f"{name}: faces refer to vertices that do not exist; re-export the mesh")
    mesh = trimesh.Trimesh(
        vertices=np.asarray(vertices, dtype=np.float64), faces=faces, process=False, validate=False
    )
    digits = max(0, int(-math.floor(math.log10(tol.merge_distance_m))))
    mesh.merge_vertices(digits_vertex=digits)
    f = mesh.faces
    area = mesh.area_faces
    degenerate = (
        (f[:, 0] == f[:, 1])
        | (f[:, 1] == f[:, 2])
        | (f[:, 0] == f[:, 2])
        | ~(area >= tol.degenerate_area_m2)
    )
    keep = ~degenerate
    unique = np.zeros(len(f), dtype=bool)
    if keep.any():
        kept_idx = np.flatnonzero(keep)
        _, first = np.unique(np.sort(f[kept_idx], axis=1), axis=0, return_index=True)
        unique[kept_idx[np.sort(first)]] = True
    n_degenerate = int(degenerate.sum())
    n_duplicate = int(keep.sum() - unique.sum())
    if not unique.any():
        raise MeshError(
            f"{name}: all {len(f)} faces are degenerate (zero area); the mesh has "
            "no surface, re-export it"
        )
    if n_degenerate or n_duplicate:
        log.warning(
            "%s: dropped %d degenerate and %d duplicate faces of %d",
            name,
            n_degenerate,
            n_duplicate,
            len(f),
        )
    mesh.update_faces(unique)
    mesh.remove_unreferenced_vertices()
    return mesh, np.flatnonzero(unique)


def faces_subset(mesh: trimesh.Trimesh, keep: NDArray[Any]) -> trimesh.Trimesh:
    """The faces of ``mesh`` that ``keep`` selects (a bool mask or an index), as a new mesh
    (vertices compacted)."""
    out = trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)
    out.remove_unreferenced_vertices()
    return out


def check_units(
    mesh: trimesh.Trimesh, name: str, tol: MeshTolerances = TOLERANCES, georeferenced: bool = False
) -> None:
    """Raise :class:`MeshError` unless ``mesh`` reads as metres (see :mod:`avr_mission.units`)."""
    extent = float(np.max(mesh.extents))
    if extent < tol.min_extent_m:
        raise MeshError(
            f"{name}: largest extent {extent:.3g} m looks like kilometres; scale "
            "the mesh by 1000 (metres, ENU, z up)"
        )
    units.check_units(mesh, name, georeferenced)


def _has_crs(path: Path) -> bool:
    """Whether the file's header names a CRS (a PLY comment "crs EPSG:..." or similar)."""
    if path.suffix.lower() != ".ply":
        return False
    with path.open("rb") as handle:
        head = handle.read(4096)
    end = head.find(b"end_header")
    header = head[: end if end >= 0 else len(head)].lower()
    return any(
        line.startswith((b"comment", b"obj_info")) and (b"epsg:" in line or b"crs" in line)
        for line in header.splitlines()
    )


def flatten_parts(loaded: Any) -> list[trimesh.Trimesh]:
    """The triangle meshes of whatever trimesh loaded (scene nodes with their transforms)."""
    if isinstance(loaded, trimesh.Scene):
        return [
            g
            for g in loaded.dump(concatenate=False)
            if isinstance(g, trimesh.Trimesh) and len(g.faces)
        ]
    if isinstance(loaded, trimesh.Trimesh):
        return [loaded] if len(loaded.faces) else []
    return []  # point clouds, paths


def _flatten(loaded: Any) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Vertices and faces of whatever trimesh loaded, scenes flattened with node transforms."""
    parts = flatten_parts(loaded)
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    offsets = np.cumsum([0] + [len(g.vertices) for g in parts[:-1]])
    vertices = np.concatenate([np.asarray(g.vertices, dtype=np.float64) for g in parts])
    faces = np.concatenate(
        [np.asarray(g.faces, dtype=np.int64) + o for g, o in zip(parts, offsets, strict=True)]
    )
    return vertices, faces


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0][:120] if text else "no details"


# --------------------------------------------------------------------------- remeshing


def prepare_proxy(
    mesh: trimesh.Trimesh, max_edge_m: float, tol: MeshTolerances = TOLERANCES
) -> trimesh.Trimesh:
    """A fine, even triangulation of ``mesh`` with no edge longer than ``max_edge_m``.

    Every edge longer than ``max_edge_m`` is split at its midpoint, and the split is shared by
    both faces on that edge, so the result stays conforming (no T-junctions, vertices merged).
    A face with one split edge becomes two triangles, with two becomes three, with three
    becomes four; rounds repeat until no edge is too long. The geometry is kept exactly (every
    new vertex lies on an original edge or face) and each new triangle keeps its parent's
    winding, so normals stay as they were.

    Parameters
    ----------
    mesh
        A proxy from :func:`load_mesh`.
    max_edge_m
        Longest allowed edge in metres (> 0).

    Returns
    -------
    trimesh.Trimesh
        A new mesh; ``mesh`` is not modified.
    """
    if not (max_edge_m > 0 and math.isfinite(max_edge_m)):
        raise MeshError(
            f"remesh edge length {max_edge_m!r} m must be a positive number; set "
            "planning.remesh_edge_m > 0"
        )
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces, dtype=np.int64)
    for _ in range(tol.max_subdivision_rounds):
        vertices, faces, split = _split_long_edges(vertices, faces, max_edge_m)
        if not split:
            break
    else:
        raise MeshError(
            f"remeshing to {max_edge_m} m edges did not finish in "
            f"{tol.max_subdivision_rounds} rounds; raise planning.remesh_edge_m"
        )
    out = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    log.info("remeshed %d faces to %d (edges <= %.3g m)", len(mesh.faces), len(faces), max_edge_m)
    return out


def _split_long_edges(
    vertices: NDArray[np.float64], faces: NDArray[np.int64], max_edge_m: float
) -> tuple[NDArray[np.float64], NDArray[np.int64], bool]:
    """One round of conforming midpoint splits of every edge longer than ``max_edge_m``."""
    # face edge k runs from corner k to corner (k + 1) % 3
    a = faces
    b = np.roll(faces, -1, axis=1)
    lengths = np.linalg.norm(vertices[b] - vertices[a], axis=2)
    long = lengths > max_edge_m
    if not long.any():
        return vertices, faces, False
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    keys = lo[long] * len(vertices) + hi[long]
    unique_keys, inverse = np.unique(keys, return_inverse=True)
    ea, eb = unique_keys // len(vertices), unique_keys % len(vertices)
    midpoints = (vertices[ea] + vertices[eb]) / 2.0
    mid = np.full(faces.shape, -1, dtype=np.int64)
    mid[long] = len(vertices) + inverse
    vertices = np.concatenate([vertices, midpoints])

    n_split = long.sum(axis=1)
    pieces = [faces[n_split == 0]]
    # one long edge k: split from the opposite corner into two triangles
    sel = np.flatnonzero(n_split == 1)
    if len(sel):
        k = np.argmax(long[sel], axis=1)
        f, m = _rotate(faces[sel], mid[sel], k)
        pieces += [
            np.column_stack([f[:, 0], m[:, 0], f[:, 2]]),
            np.column_stack([m[:, 0], f[:, 1], f[:, 2]]),
        ]
    # two long edges: the corner between them is cut off, the rest is a quad split in two
    sel = np.flatnonzero(n_split == 2)
    if len(sel):
        k = np.argmin(long[sel], axis=1)  # the edge that stays; rotate it to edge 2
        f, m = _rotate(faces[sel], mid[sel], (k + 1) % 3)
        v0, v1, v2 = f[:, 0], f[:, 1], f[:, 2]
        m01, m12 = m[:, 0], m[:, 1]
        pieces.append(np.column_stack([m01, v1, m12]))
        # quad v0, m01, m12, v2: cut along the shorter diagonal
        d1 = np.linalg.norm(vertices[v0] - vertices[m12], axis=1)
        d2 = np.linalg.norm(vertices[m01] - vertices[v2], axis=1)
        use1 = d1 <= d2
        t1 = np.where(
            use1[:, None], np.column_stack([v0, m01, m12]), np.column_stack([v0, m01, v2])
        )
        t2 = np.where(
            use1[:, None], np.column_stack([v0, m12, v2]), np.column_stack([m01, m12, v2])
        )
        pieces += [t1, t2]
    # three long edges: four similar triangles
    sel = np.flatnonzero(n_split == 3)
    if len(sel):
        f, m = faces[sel], mid[sel]
        pieces += [
            np.column_stack([f[:, 0], m[:, 0], m[:, 2]]),
            np.column_stack([m[:, 0], f[:, 1], m[:, 1]]),
            np.column_stack([m[:, 2], m[:, 1], f[:, 2]]),
            np.column_stack([m[:, 0], m[:, 1], m[:, 2]]),
        ]
    return vertices, np.concatenate(pieces), True


def _rotate(
    faces: NDArray[np.int64], mid: NDArray[np.int64], k: NDArray[np.int64]
) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Cyclically rotate each face (and its edge midpoints) so that corner/edge k becomes 0."""
    idx = (k[:, None] + np.arange(3)[None, :]) % 3
    rows = np.arange(len(faces))[:, None]
    return faces[rows, idx], mid[rows, idx]


# --------------------------------------------------------------------------- facts


def mesh_facts(
    mesh: trimesh.Trimesh, path: str | Path, unit: str = "m", scale_to_m: float = 1.0
) -> dict[str, Any]:
    """What plan.json records about the proxy file planned on.

    Parameters
    ----------
    unit, scale_to_m
        The file's length unit and the factor (metres per unit) it was scaled by on loading.

    Returns
    -------
    dict
        {"path", "sha256" (of the file bytes), "unit", "scale_to_m", "faces", "vertices",
        "area_m2", "bounds_m" [[min x, y, z], [max x, y, z]], "watertight"}, all JSON-able,
        in metres after scaling.
    """
    p = Path(path)
    return {
        "path": str(p),
        "sha256": file_sha256(p),
        "unit": unit,
        "scale_to_m": float(scale_to_m),
        "faces": len(mesh.faces),
        "vertices": len(mesh.vertices),
        "area_m2": float(mesh.area),
        "bounds_m": [[float(x) for x in mesh.bounds[0]], [float(x) for x in mesh.bounds[1]]],
        "watertight": bool(mesh.is_watertight),
    }
