"""The new proxy mesh ``proxy.ply`` from the reconstruction's points (never the true mesh).

Two surfaces:

- :func:`heightfield_mesh` — 2.5D: the points thinned to one per xy cell (median height),
  Delaunay on xy, triangles over holes dropped. Fine after the nadir survey, which sees roofs
  and ground but no overhang.
- :func:`poisson_mesh` — true 3D that keeps overhangs: oriented points (normal from a PCA of
  the nearest points, flipped toward the cameras that saw the point), screened Poisson through
  ``pycolmap.poisson_meshing`` (PoissonRecon with its density trimming), then faces farther than
  ``support_radius_m`` from every point trimmed.

After a later visit (``reconstruct --from``), :func:`with_earlier_faces` adds the faces of the
earlier proxy that the new surface does not cover: a Poisson surface holds only what the points
support, and without them the parts of the site not reconstructed yet (under a canopy, behind
a wall) would drop out of the loop, and no next visit would look at them.

Every face then carries the reconstruction's evidence (:func:`face_evidence`), written as PLY
face properties by :func:`write_proxy_ply` with plyfile; trimesh reads them back from
``mesh.metadata['_ply_raw']['face']['data']`` and plyfile from ``PlyData.read(p)['face']``.
"""

from __future__ import annotations

import logging
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray
from plyfile import PlyData, PlyElement
from scipy.spatial import Delaunay, cKDTree

from avr_mission.config import ReconConfig
from avr_mission.errors import ReconstructionError
from avr_mission.fileio import atomic_open
from avr_mission.mesh import faces_subset
from avr_mission.recon.points import Points

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

EVIDENCE_PROPS = (
    "point_density_per_m2",
    "track_length_mean",
    "tri_angle_deg_median",
    "reproj_error_px_mean",
)
"""The per-face properties of ``proxy.ply`` (``docs/CONTRACTS.md`` section 2), 0 where no
support."""

MIN_POINTS = 20
"""Fewer reconstructed points than this cannot make a proxy."""


def heightfield_mesh(points: Points, cfg: ReconConfig) -> trimesh.Trimesh:
    """A 2.5D surface (z up) over the points: median height per cell, Delaunay on xy."""
    xyz = points.xyz_enu_m
    cell = cfg.heightfield_cell_m
    ij = np.floor(xyz[:, :2] / cell).astype(np.int64)
    order = np.lexsort((xyz[:, 2], ij[:, 1], ij[:, 0]))
    ij_sorted = ij[order]
    new_cell = np.ones(len(order), dtype=bool)
    new_cell[1:] = np.any(ij_sorted[1:] != ij_sorted[:-1], axis=1)
    starts = np.flatnonzero(new_cell)
    counts = np.diff(np.append(starts, len(order)))
    median = order[starts + (counts - 1) // 2]  # the point of median height in each cell
    v = xyz[median]
    if len(v) < 3:
        raise ReconstructionError(
            f"the reconstruction's points fill only {len(v)} cells of "
            f"recon.heightfield_cell_m = {cell} m; no surface can be built"
        )
    tri = Delaunay(v[:, :2])
    faces = tri.simplices.astype(np.int64)
    e = v[faces]
    edge = np.max(
        np.linalg.norm(e[:, [1, 2, 0], :2] - e[:, :, :2], axis=2), axis=1
    )  # longest xy edge
    faces = faces[edge <= 3.0 * cell]
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    up = np.cross(b - a, c - a)[:, 2] < 0
    faces[up] = faces[up][:, [0, 2, 1]]  # normals up
    mesh = trimesh.Trimesh(v, faces, process=False)
    mesh.remove_unreferenced_vertices()
    return mesh


def point_normals(points: Points, k: int) -> FloatArray:
    """(n, 3) unit normals: PCA of the ``k`` nearest points, flipped toward the cameras."""
    xyz = points.xyz_enu_m
    k = min(k, len(xyz))
    _, nn = cKDTree(xyz).query(xyz, k=k, workers=-1)
    nb = xyz[nn] - xyz[nn].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    normals = vecs[:, :, 0]  # eigenvector of the smallest eigenvalue
    flip = np.einsum("ni,ni->n", normals, points.view_dir) < 0
    normals[flip] *= -1.0
    return normals


def poisson_mesh(points: Points, cfg: ReconConfig) -> trimesh.Trimesh:
    """Screened Poisson on the oriented points, trimmed where the support is thin."""
    normals = point_normals(points, cfg.normal_neighbors)
    with tempfile.TemporaryDirectory(prefix="avr-poisson-") as tmp:
        src, dst = Path(tmp) / "oriented.ply", Path(tmp) / "poisson.ply"
        v = np.empty(
            len(points),
            dtype=[(n, "f4") for n in ("x", "y", "z", "nx", "ny", "nz")]
            + [(n, "u1") for n in ("red", "green", "blue")],
        )
        for i, n in enumerate("xyz"):
            v[n] = points.xyz_enu_m[:, i]
            v["n" + n] = normals[:, i]
        v["red"], v["green"], v["blue"] = points.rgb.T
        PlyData([PlyElement.describe(v, "vertex")], text=False).write(str(src))
        import pycolmap  # here: the CLI and the planner's tile processes import this module

        from avr_mission.recon.sfm import quiet_glog

        options = pycolmap.PoissonMeshingOptions(
            depth=cfg.poisson_depth, trim=cfg.poisson_trim, num_threads=cfg.num_threads
        )
        quiet_glog()
        pycolmap.poisson_meshing(src, dst, options)
        if not dst.is_file():
            raise ReconstructionError("screened Poisson meshing produced no surface")
        mesh = trimesh.load(str(dst), file_type="ply", process=False)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ReconstructionError("screened Poisson meshing produced an empty surface")
    dist, _ = cKDTree(points.xyz_enu_m).query(mesh.triangles_center, workers=-1)
    keep = dist <= cfg.support_radius_m
    log.info(
        "poisson: %d faces, %d kept within %.2f m of a point",
        len(mesh.faces),
        int(keep.sum()),
        cfg.support_radius_m,
    )
    return faces_subset(mesh, keep)


def build_proxy(points: Points, kind: str, cfg: ReconConfig) -> trimesh.Trimesh:
    """The proxy surface of ``kind`` ("heightfield" or "poisson")."""
    if len(points) < MIN_POINTS:
        raise ReconstructionError(
            f"the reconstruction has {len(points)} points (fewer than {MIN_POINTS}); "
            "no proxy mesh can be built, fly with more overlap"
        )
    mesh = heightfield_mesh(points, cfg) if kind == "heightfield" else poisson_mesh(points, cfg)
    if len(mesh.faces) == 0:
        raise ReconstructionError(f"the {kind} proxy has no face left after trimming")
    return mesh


def _appended(mesh: trimesh.Trimesh, part: trimesh.Trimesh) -> trimesh.Trimesh:
    """``mesh`` with the faces of ``part`` after its own (face order kept, nothing merged)."""
    return trimesh.Trimesh(
        np.vstack([mesh.vertices, part.vertices]),
        np.vstack([mesh.faces, np.asarray(part.faces) + len(mesh.vertices)]),
        process=False,
    )


def with_earlier_faces(
    mesh: trimesh.Trimesh, earlier: trimesh.Trimesh, distance_m: float
) -> tuple[trimesh.Trimesh, int]:
    """``mesh`` plus the faces of ``earlier`` whose centre lies farther than ``distance_m``
    from it; (the merged surface, the number of faces carried). The earlier proxy's frontier
    (``unobserved`` faces) is not carried: the new reconstruction has its own."""
    if distance_m <= 0 or len(earlier.faces) == 0:
        return mesh, 0
    from avr_mission.raycast import SceneIndex

    dist, _ = SceneIndex(mesh).closest_faces(earlier.triangles_center)
    carry = (dist > distance_m) & ~unobserved_faces(earlier)
    if not carry.any():
        return mesh, 0
    merged = _appended(mesh, faces_subset(earlier, carry))
    log.info(
        "proxy: %d faces of the earlier proxy carried (no new surface within %.2f m)",
        int(carry.sum()),
        distance_m,
    )
    return merged, int(carry.sum())


def inside_area(mesh: trimesh.Trimesh, area_en: FloatArray) -> NDArray[np.bool_]:
    """(F,) bool: the faces of ``mesh`` whose centre lies inside the (east, north) polygon
    ``area_en``."""
    import shapely

    c = np.asarray(mesh.triangles_center)
    return np.asarray(shapely.contains_xy(shapely.Polygon(area_en), c[:, 0], c[:, 1]), bool)


def crop_to_area(mesh: trimesh.Trimesh, area_en: FloatArray) -> tuple[trimesh.Trimesh, int]:
    """The faces of ``mesh`` whose centre lies inside the (east, north) polygon ``area_en``
    (the site: the ground and neighbours the photos also saw are not planned for); (the
    cropped surface, the number of faces dropped)."""
    inside = inside_area(mesh, area_en)
    return faces_subset(mesh, inside), int((~inside).sum())


def _grouped_median(group: NDArray[np.int64], value: FloatArray, n_groups: int) -> FloatArray:
    out = np.zeros(n_groups)
    if len(group) == 0:
        return out
    order = np.lexsort((value, group))
    g, v = group[order], value[order]
    starts = np.flatnonzero(np.r_[True, g[1:] != g[:-1]])
    counts = np.diff(np.append(starts, len(g)))
    lo, hi = v[starts + (counts - 1) // 2], v[starts + counts // 2]
    out[g[starts]] = 0.5 * (lo + hi)
    return out


def face_evidence(mesh: trimesh.Trimesh, points: Points, radius_m: float) -> dict[str, FloatArray]:
    """What the points say about each face (:data:`EVIDENCE_PROPS`), 0 where none support it.

    A point supports a face when it lies within ``radius_m`` of the face centre and within
    ``radius_m / 2`` of the face's plane (so the far side of a thin wall does not count).
    Density is the supporting points per m^2 of the disc of radius ``radius_m``.
    """
    centres = np.asarray(mesh.triangles_center)
    normals = np.asarray(mesh.face_normals)
    lists = cKDTree(points.xyz_enu_m).query_ball_point(centres, radius_m, workers=-1)
    counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
    face = np.repeat(np.arange(len(centres)), counts)
    pidx = np.fromiter((i for x in lists for i in x), dtype=np.int64, count=int(counts.sum()))
    off = np.einsum("ni,ni->n", points.xyz_enu_m[pidx] - centres[face], normals[face])
    near = np.abs(off) <= 0.5 * radius_m
    face, pidx = face[near], pidx[near]
    n_faces = len(centres)
    support = np.bincount(face, minlength=n_faces).astype(np.float64)
    has = support > 0

    def mean(values: FloatArray) -> FloatArray:
        s = np.bincount(face, weights=values[pidx], minlength=n_faces)
        return np.divide(s, support, out=np.zeros(n_faces), where=has)

    return {
        "point_density_per_m2": support / (np.pi * radius_m**2),
        "track_length_mean": mean(points.track_length.astype(np.float64)),
        "tri_angle_deg_median": _grouped_median(face, points.tri_angle_deg[pidx], n_faces),
        "reproj_error_px_mean": mean(points.reproj_error_px),
    }


DENSE_PROPS = ("dense_views_mean", "dense_point_density_per_m2", "unobserved")
"""The per-face properties a proxy from the dense mesh adds: the mean number of photos whose
depth maps agreed on the fused points supporting the face (views that saw it and a depth that
agreed), and the fused points per m^2 (also in ``point_density_per_m2``); 0 where none; and
``unobserved``: 1 on the faces of the frontier (:mod:`avr_mission.recon.frontier`, where no
photo has looked yet), 0 on the reconstructed surface."""


def face_properties(mesh: trimesh.Trimesh) -> tuple[Any, set[str]]:
    """The PLY face properties of a mesh trimesh read (``metadata['_ply_raw']``) and their
    names: ASCII PLY comes back as a dict of columns, binary PLY as one structured array."""
    data = mesh.metadata.get("_ply_raw", {}).get("face", {}).get("data", {})
    return data, set(data.dtype.names or ()) if isinstance(data, np.ndarray) else set(data)


def unobserved_faces(mesh: trimesh.Trimesh) -> NDArray[np.bool_]:
    """(F,) bool: the faces a proxy read with trimesh marks ``unobserved`` (all False for a
    proxy without the property)."""
    data, names = face_properties(mesh)
    if "unobserved" not in names:
        return np.zeros(len(mesh.faces), bool)
    return np.asarray(data["unobserved"], dtype=np.float64).reshape(len(mesh.faces)) > 0.5


def with_frontier(
    surface: trimesh.Trimesh, frontier: trimesh.Trimesh, max_faces: int
) -> tuple[trimesh.Trimesh, NDArray[np.bool_]]:
    """``surface`` and the ``frontier`` faces (simplified to at most ``max_faces``) in one
    mesh; (mesh, (F,) bool: the frontier's faces)."""
    if len(frontier.faces) == 0:
        return surface, np.zeros(len(surface.faces), bool)
    if len(frontier.faces) > max_faces:
        frontier = frontier.simplify_quadric_decimation(face_count=max_faces)
    merged = _appended(surface, frontier)
    flag = np.zeros(len(merged.faces), bool)
    flag[len(surface.faces) :] = True
    return merged, flag


def dense_surface(mesh_path: Path, max_faces: int) -> trimesh.Trimesh:
    """The dense mesh, simplified (quadric decimation, fast-simplification through trimesh)
    to at most ``max_faces`` faces: the proxy the planner remeshes and ray casts."""
    surface = trimesh.load(str(mesh_path), file_type="ply", process=False)
    if not isinstance(surface, trimesh.Trimesh) or len(surface.faces) == 0:
        raise ReconstructionError(f"{mesh_path}: no surface to make a proxy of")
    surface = trimesh.Trimesh(surface.vertices, surface.faces, process=False)
    if len(surface.faces) > max_faces:
        surface = surface.simplify_quadric_decimation(face_count=max_faces)
    surface.remove_unreferenced_vertices()
    return surface


def dense_evidence(
    mesh: trimesh.Trimesh,
    sparse: Points,
    dense_xyz_enu_m: FloatArray,
    dense_views: NDArray[np.int64],
    radius_m: float,
) -> dict[str, FloatArray]:
    """:data:`EVIDENCE_PROPS` and :data:`DENSE_PROPS` of a proxy from the dense mesh: the
    density and the views (as track length) of the fused points, the triangulation angle
    and reprojection error of the SfM points (fusion has neither)."""
    ev = face_evidence(mesh, sparse, radius_m)
    n = len(dense_xyz_enu_m)
    fused = Points(
        xyz_enu_m=dense_xyz_enu_m,
        rgb=np.zeros((n, 3), np.uint8),
        track_length=dense_views,
        reproj_error_px=np.zeros(n),
        tri_angle_deg=np.zeros(n),
        view_dir=np.zeros((n, 3)),
    )
    dense = face_evidence(mesh, fused, radius_m)
    ev["point_density_per_m2"] = dense["point_density_per_m2"]
    ev["track_length_mean"] = dense["track_length_mean"]
    ev["dense_views_mean"] = dense["track_length_mean"]
    ev["dense_point_density_per_m2"] = dense["point_density_per_m2"]
    return ev


def write_proxy_ply(mesh: trimesh.Trimesh, evidence: dict[str, FloatArray], path: Path) -> Path:
    """``proxy.ply``: binary PLY, vertex x y z (double, ENU m), face vertex_indices and the
    :data:`EVIDENCE_PROPS` (float), and the :data:`DENSE_PROPS` where ``evidence`` has them."""
    props = [*EVIDENCE_PROPS, *(k for k in DENSE_PROPS if k in evidence)]
    v = np.empty(len(mesh.vertices), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8")])
    v["x"], v["y"], v["z"] = np.asarray(mesh.vertices).T
    f = np.empty(
        len(mesh.faces),
        dtype=[("vertex_indices", "i4", (3,))] + [(k, "f4") for k in props],
    )
    f["vertex_indices"] = mesh.faces
    for k in props:
        f[k] = evidence[k]
    ply = PlyData(
        [PlyElement.describe(v, "vertex"), PlyElement.describe(f, "face")],
        text=False,
        comments=["avr-mission proxy from the reconstruction; ENU metres, z up"],
    )
    with atomic_open(path, "wb", encoding=None) as fh:
        ply.write(fh)
    return path
