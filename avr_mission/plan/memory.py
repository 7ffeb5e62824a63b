"""Memory the planner will need, estimated before it is spent, and the limit it must keep.

The big allocations of a plan grow with three counts, each known before the work starts:

- the faces after remeshing (remesh rounds, the ray and distance index, k-means labels,
  per-face quality arrays, quality.ply): from every input face's area and longest edge and
  the remesh edge length (:func:`remeshed_faces`);
- the face-view pairs of the visibility matrices: the grid views (surface area over the
  grid cell r x photo spacing) times the faces in one photo's footprint at d;
- the k-means label assignment: chunks of 256 faces x k cluster distances per thread;
- the routing lattice's nodes: the free-space box over the site inside the altitude band at
  the clearance spacing, capped by ``RoutingTolerances.lattice_max_nodes``.

The bytes per face were measured as peak resident memory of whole ``plan`` runs
(tools/bench_plan.py; tools/bench_tiles.py prints the estimate against the measured peak);
the estimate is meant to err high. :func:`check_plan_memory` refuses a plan whose estimate is
above the limit, with one line that says how to bring it down.
"""

from __future__ import annotations

import logging
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh

from avr_mission.config import UNIT_TO_M, Config
from avr_mission.errors import PlanError
from avr_mission.plan.avr import MAX_AUTO_CLUSTERS
from avr_mission.plan.params import resolved_params
from avr_mission.plan.safety import TOLERANCES as ROUTING

log = logging.getLogger(__name__)

GIB = float(1 << 30)


class PlanMemoryError(PlanError):
    """The plan would need more memory than the limit (planning.memory_limit_gib)."""


@dataclass(frozen=True)
class MemoryModel:
    """Bytes per counted thing, measured on whole plan runs (peak RSS), with a margin."""

    base_bytes: float = 300e6
    """Interpreter, numpy/scipy/sklearn/embree and the loaded modules (measured ~240 MB)."""
    input_face_bytes: float = 400.0
    """Per face of the loaded (not yet remeshed) proxy, trimesh caches included."""
    face_bytes: float = 1300.0
    """Per face after remeshing: remesh rounds, index, distance samples, quality, outputs
    (measured 1,070 B from 215k to 1M faces: 0.44 and 1.22 GiB peaks, tools/bench_plan.py)."""
    pair_bytes: float = 40.0
    """Per face-view pair of a visibility matrix (COO build, CSR, ray batches)."""
    view_bytes: float = 2000.0
    """Per grid view (View objects, per-view arrays, tour and budget bookkeeping)."""
    node_bytes: float = 500.0
    """Per routing lattice node (points, distances, 13 edge arrays, Dijkstra graph)."""
    min_area_ratio: float = 0.1
    """Smallest mean remeshed face area, in units of edge^2 (measured 0.12 to 0.5)."""
    grid_view_factor: float = 2.0
    """Grid views per (surface area / (r x photo spacing)) (rectangles exceed the surface)."""


MODEL = MemoryModel()


@dataclass(frozen=True)
class MemoryEstimate:
    """What a plan on one proxy will hold at its peak."""

    faces_in: int
    faces: int
    """Faces after remeshing."""
    grid_views: int
    pairs: int
    """Face-view pairs of the grid views' visibility matrix."""
    lattice_nodes: int
    peak_bytes: float

    @property
    def peak_gib(self) -> float:
        """Peak in GiB."""
        return self.peak_bytes / GIB

    def describe(self) -> str:
        """One line: the counts and the peak."""
        return (
            f"{self.faces:,} faces after remeshing, {self.grid_views:,} grid views, "
            f"{self.pairs:,} face-view pairs, {self.lattice_nodes:,} lattice nodes: "
            f"about {self.peak_gib:.1f} GiB"
        )


def available_bytes() -> float:
    """Memory this process may still use: MemAvailable, or less under a cgroup limit."""
    avail = math.inf
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = float(line.split()[1]) * 1024.0
    except OSError:
        pass
    for limit_file, usage_file in (
        ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory.current"),
        (
            "/sys/fs/cgroup/memory/memory.limit_in_bytes",
            "/sys/fs/cgroup/memory/memory.usage_in_bytes",
        ),
    ):
        try:
            raw = Path(limit_file).read_text().strip()
            used = float(Path(usage_file).read_text().strip())
        except (OSError, ValueError):
            continue
        if raw != "max" and float(raw) < 1e18:
            avail = min(avail, float(raw) - used)
    if not math.isfinite(avail):
        pages = os.sysconf("SC_AVPHYS_PAGES") if hasattr(os, "sysconf") else 0
        avail = float(pages) * float(os.sysconf("SC_PAGE_SIZE")) if pages else 4 * GIB
    return max(avail, 0.0)


def _status_kib(key: str) -> float | None:
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return float(line.split()[1])
    except OSError:
        pass
    return None


def reset_peak_rss() -> bool:
    """Start this process's peak resident memory afresh (Linux ``clear_refs`` 5), so that
    :func:`peak_rss_bytes` measures what follows; False where the kernel does not allow it."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        return False
    return True


def peak_rss_bytes() -> float:
    """This process's peak resident memory since it started or since :func:`reset_peak_rss`."""
    kib = _status_kib("VmHWM")
    if kib is None:
        import resource

        kib = float(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
    return kib * 1024.0


def memory_limit_bytes(cfg: Config) -> float:
    """planning.memory_limit_gib, or 80 % of the memory available now."""
    if cfg.planning.memory_limit_gib is not None:
        return cfg.planning.memory_limit_gib * GIB
    return 0.8 * available_bytes()


def remeshed_faces(mesh: trimesh.Trimesh, edge_m: float, model: MemoryModel = MODEL) -> int:
    """Faces :func:`avr_mission.mesh.prepare_proxy` will make (an upper estimate, +0-20 %).

    A face whose longest edge needs k halvings becomes at most 4^k and at least 2^k faces,
    and no more than its area over the smallest mean face area (``min_area_ratio`` edge^2).
    """
    tri = np.asarray(mesh.triangles, dtype=np.float64)
    longest = np.linalg.norm(tri - np.roll(tri, -1, axis=1), axis=2).max(axis=1)
    k = np.where(longest > edge_m, np.ceil(np.log2(np.maximum(longest, 1e-300) / edge_m)), 0.0)
    k = np.minimum(k, 200.0)  # 4^200 is already beyond any limit; keeps the floats finite
    area = np.asarray(mesh.area_faces, dtype=np.float64)
    n = np.minimum(4.0**k, np.maximum(2.0**k, area / (model.min_area_ratio * edge_m**2)))
    total = float(n.sum())
    return int(min(total, 1e18))


def estimate_plan(
    mesh: trimesh.Trimesh, cfg: Config, edge_m: float, model: MemoryModel = MODEL
) -> MemoryEstimate:
    """Peak memory of planning on ``mesh`` (metres) with ``cfg``, remeshed to ``edge_m``."""
    p = resolved_params(cfg)
    d, r, spacing = p["d_m"], p["r_m"], p["photo_spacing_m"]
    faces = remeshed_faces(mesh, edge_m, model)
    area = float(mesh.area)
    grid_views = int(min(model.grid_view_factor * area / (r * spacing), 1e18))
    views = max(grid_views, cfg.planning.view_budget)
    cam = cfg.camera
    footprint = (
        4.0
        * d
        * d
        * math.tan(math.radians(cam.hfov_deg) / 2.0)
        * math.tan(math.radians(cam.vfov_deg) / 2.0)
    )
    mean_face = area / max(faces, 1)
    per_view = min(float(faces), footprint / max(mean_face, 1e-12))
    pairs = int(min(views * per_view, 1e18))
    nodes = lattice_nodes(mesh, cfg)
    # k-means: sklearn assigns labels in chunks of 256 samples x k distances per thread
    k = min(cfg.planning.clusters or MAX_AUTO_CLUSTERS, faces)
    kmeans = 256.0 * k * 8.0 * (os.cpu_count() or 1) + 64.0 * k
    peak = (
        model.base_bytes
        + len(mesh.faces) * model.input_face_bytes
        + faces * model.face_bytes
        + pairs * model.pair_bytes
        + views * model.view_bytes
        + nodes * model.node_bytes
        + kmeans
    )
    return MemoryEstimate(
        faces_in=len(mesh.faces),
        faces=faces,
        grid_views=grid_views,
        pairs=pairs,
        lattice_nodes=nodes,
        peak_bytes=peak,
    )


def site_holder_bytes(faces_in: int, model: MemoryModel = MODEL) -> float:
    """Memory of the process that holds a whole site while its tiles are planned elsewhere:
    the interpreter and the loaded proxy."""
    return model.base_bytes + faces_in * model.input_face_bytes


def cut_bytes(faces_in: int, share: float, model: MemoryModel = MODEL) -> float:
    """Peak of cutting a site into tile tasks: the site's proxy and every tile's clipped proxy,
    held together until they are written; ``share`` is the tiles' faces over the site's (the
    tiles overlap, so above 1)."""
    return site_holder_bytes(faces_in, model) + faces_in * share * model.input_face_bytes


def lattice_nodes(mesh: trimesh.Trimesh, cfg: Config) -> int:
    """Nodes of the site routing lattice: the free-space box at the clearance spacing, capped."""
    pl, c = cfg.planning, cfg.planning.clearance_m
    lo, hi = np.asarray(mesh.bounds[0], float), np.asarray(mesh.bounds[1], float)
    margin = ROUTING.lattice_margin_m + 2.0 * c
    home_z = cfg.site.home_enu_m[2]
    z_lo = max(home_z + pl.min_altitude_m, lo[2] - margin)
    z_hi = min(home_z + pl.max_altitude_m, hi[2] + 3.0 * c + margin)
    size = np.array([hi[0] - lo[0] + 2 * margin, hi[1] - lo[1] + 2 * margin, max(z_hi - z_lo, 0)])
    volume = float(np.prod(np.maximum(size, 1e-6)))
    g = max(c, (volume / ROUTING.lattice_max_nodes) ** (1.0 / 3.0), 1e-3)
    return int(min(volume / g**3, ROUTING.lattice_max_nodes) * 1.1)


def check_plan_memory(
    mesh: trimesh.Trimesh,
    cfg: Config,
    edge_m: float,
    limit_bytes: float | None = None,
    name: str = "the proxy",
) -> MemoryEstimate:
    """Estimate a plan's peak memory; raise :class:`PlanMemoryError` above the limit.

    The message gives the estimate, the limit and the ways out: the proxy's unit
    (``plan --scale``), a coarser ``planning.remesh_edge_m`` and a tile size that fits.
    """
    est = estimate_plan(mesh, cfg, edge_m)
    limit = memory_limit_bytes(cfg) if limit_bytes is None else limit_bytes
    log.info("memory estimate for %s: %s (limit %.1f GiB)", name, est.describe(), limit / GIB)
    if est.peak_bytes <= limit:
        return est
    ext = np.asarray(mesh.extents, dtype=np.float64)
    footprint = float(max(ext[0], ext[1]))
    # edge length at which the faces alone would fit: faces scale with 1 / edge^2
    room = max(limit - MODEL.base_bytes - est.pairs * MODEL.pair_bytes, 0.1 * limit)
    per_face = MODEL.face_bytes + MODEL.input_face_bytes
    edge_fit = edge_m * math.sqrt(max(est.faces * per_face / room, 1.0))
    tile = suggest_tile_m(est, footprint, limit)
    raise PlanMemoryError(
        f"{name}: planning a {ext[0]:,.0f} m x {ext[1]:,.0f} m x {ext[2]:,.0f} m site at "
        f"{edge_m:.3g} m edges needs {est.describe()}, above the limit of "
        f"{limit / GIB:.1f} GiB (planning.memory_limit_gib); if the mesh is not in metres "
        f"scale it (plan --scale, mesh.unit), or remesh coarser (planning.remesh_edge_m = "
        f"{edge_fit:.2g}), or plan in tiles (plan --tile-m {tile:,.0f})"
    )


def suggest_tile_m(est: MemoryEstimate, footprint_m: float, limit_bytes: float) -> float:
    """A tile side (metres) whose plan fits ``limit_bytes``, from the whole site's estimate.

    Everything but the base scales with the tile's share of the area; tiles carry an overlap,
    so the share is halved again for margin. At least 50 m.
    """
    variable = max(est.peak_bytes - MODEL.base_bytes, 1.0)
    room = max(limit_bytes - MODEL.base_bytes, 0.05 * limit_bytes)
    share = min(1.0, 0.5 * room / variable)
    return float(max(50.0, round(footprint_m * math.sqrt(share) / 10.0) * 10.0))


def load_estimate_bytes(path: str | Path) -> float:
    """Memory to load a mesh file: about 12 times its size (arrays, merging, caches)."""
    try:
        return 12.0 * float(Path(path).stat().st_size)
    except OSError:
        return 0.0


def load_proxy(path: str | Path, cfg: Config) -> tuple[trimesh.Trimesh, dict[str, object]]:
    """Load the proxy in metres (mesh.unit / mesh.scale applied, else the unit judged) and its
    facts for plan.json; refuse a file too large to load within the memory limit."""
    from avr_mission import mesh as meshmod

    need, limit = load_estimate_bytes(path) + MODEL.base_bytes, memory_limit_bytes(cfg)
    if need > limit:
        raise PlanMemoryError(
            f"{path}: loading this {Path(path).stat().st_size / GIB:.1f} GiB mesh file needs "
            f"about {need / GIB:.1f} GiB, above the limit of {limit / GIB:.1f} GiB "
            "(planning.memory_limit_gib); decimate the mesh or cut it into parts"
        )
    scale = cfg.mesh.scale_to_m()
    proxy = meshmod.load_mesh(path, scale=scale, georeferenced=bool(cfg.site.crs))
    unit = "m" if scale is None else "custom"
    for name, factor in UNIT_TO_M.items():
        if scale is not None and math.isclose(scale, factor, rel_tol=1e-9):
            unit = name
    info = meshmod.mesh_facts(proxy, path, unit=unit, scale_to_m=1.0 if scale is None else scale)
    return proxy, info
