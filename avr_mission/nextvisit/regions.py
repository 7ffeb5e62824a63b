"""Low-quality faces of a reconstruction's proxy and the connected regions they form.

A visible face is *deficient* when the photos taken so far leave it short of the paper's
targets (|kappa(f)| < t or Q(f) < Q*) or when the reconstruction says its point support is
thin (fewer than ``next.min_point_density_per_m2`` points per m^2), however many photos saw
it, or when it is the frontier of the observed space (the proxy's ``unobserved`` faces: no
photo has seen into the space behind them). Deficient faces are grouped into regions
connected across shared edges; regions smaller than ``next.min_region_area_m2`` are left
alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
import trimesh
from numpy.typing import NDArray
from scipy.sparse.csgraph import connected_components

from avr_mission import quality

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]


@dataclass(frozen=True)
class Deficiency:
    """Why each face falls short, (F,) bool each; only visible (open) faces are flagged."""

    few_views: BoolArray
    """|kappa(f)| < t."""
    low_quality: BoolArray
    """Q(f) < Q* (with at least t views: fewer views already count as ``few_views``)."""
    thin_support: BoolArray
    """The reconstruction's point density below the threshold."""
    unobserved: BoolArray
    """The frontier of the observed space (the proxy's ``unobserved`` faces): no photo has
    seen into the space behind it yet."""

    @property
    def any(self) -> BoolArray:
        return self.few_views | self.low_quality | self.thin_support | self.unobserved


def deficiency(
    fq: quality.FaceQuality,
    density_per_m2: FloatArray,
    open_mask: BoolArray,
    t: int,
    q_star: float,
    min_density_per_m2: float,
    unobserved: BoolArray | None = None,
) -> Deficiency:
    """Classify every face under the photos taken so far (``fq``) and the evidence
    (``unobserved``: the proxy's frontier faces, none when None)."""
    kappa = np.asarray(fq.kappa)
    few = open_mask & (kappa < t)
    low = open_mask & ~few & (np.asarray(fq.quality) < q_star)
    thin = open_mask & (np.asarray(density_per_m2) < min_density_per_m2)
    front = open_mask & (np.zeros(len(kappa), bool) if unobserved is None else unobserved)
    return Deficiency(few_views=few, low_quality=low, thin_support=thin, unobserved=front)


def density_threshold(
    evidence: dict[str, FloatArray], min_density_per_m2: float, dense_share: float
) -> float:
    """The point density (per m^2) below which a face has thin support: the fixed
    ``min_density_per_m2``, or with a dense proxy ``dense_share`` of the median fused density
    over its reconstructed faces when that is higher."""
    dense = evidence.get("dense_point_density_per_m2")
    if dense is None or dense_share <= 0:
        return min_density_per_m2
    seen = (dense > 0) & (evidence.get("unobserved", np.zeros(len(dense))) < 0.5)
    if not seen.any():
        return min_density_per_m2
    return max(min_density_per_m2, dense_share * float(np.median(dense[seen])))


def connected_regions(proxy: trimesh.Trimesh, mask: BoolArray) -> NDArray[np.int64]:
    """(F,) int: region label of every masked face (connected across shared edges), -1 else.

    Labels are ordered by decreasing region area (0 = the largest).
    """
    faces = np.flatnonzero(mask)
    labels = np.full(len(mask), -1, dtype=np.int64)
    if len(faces) == 0:
        return labels
    adj = np.asarray(proxy.face_adjacency, dtype=np.int64).reshape(-1, 2)
    both = mask[adj[:, 0]] & mask[adj[:, 1]]
    local = np.full(len(mask), -1, dtype=np.int64)
    local[faces] = np.arange(len(faces))
    a, b = local[adj[both, 0]], local[adj[both, 1]]
    graph = sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(len(faces), len(faces)))
    n, comp = connected_components(graph, directed=False)
    area = np.bincount(comp, weights=proxy.area_faces[faces], minlength=n)
    rank = np.empty(n, dtype=np.int64)
    rank[np.argsort(-area, kind="stable")] = np.arange(n)
    labels[faces] = rank[comp]
    return labels


def region_table(
    proxy: trimesh.Trimesh,
    labels: NDArray[np.int64],
    why: Deficiency,
    evidence: dict[str, FloatArray],
    min_area_m2: float,
    new_vis: sp.csr_matrix | None = None,
) -> list[dict[str, Any]]:
    """One row per region: size, where it is, why its faces fall short, the evidence there
    and how many of the new views see it.

    Parameters
    ----------
    new_vis
        (F, k) bool visibility of the new views, or None before planning.
    """
    areas = proxy.area_faces
    centers = proxy.triangles_center
    normals = proxy.face_normals
    seen_by = (
        np.asarray(new_vis.astype(np.int64).sum(axis=1)).ravel()
        if new_vis is not None and new_vis.shape[1]
        else np.zeros(len(areas), dtype=np.int64)
    )
    rows = []
    for lab in range(int(labels.max()) + 1 if len(labels) else 0):
        f = np.flatnonzero(labels == lab)
        w = areas[f]
        area = float(w.sum())
        n = (normals[f] * w[:, None]).sum(axis=0)
        n = n / max(float(np.linalg.norm(n)), 1e-12)
        views = (
            int(np.count_nonzero(new_vis[f].getnnz(axis=0)))
            if new_vis is not None and new_vis.shape[1]
            else 0
        )
        row: dict[str, Any] = {
            "id": lab,
            "faces": len(f),
            "area_m2": area,
            "centroid_enu_m": ((centers[f] * w[:, None]).sum(axis=0) / max(area, 1e-12)).tolist(),
            "mean_normal_enu": n.tolist(),
            "area_few_views_m2": float(w[why.few_views[f]].sum()),
            "area_low_quality_m2": float(w[why.low_quality[f]].sum()),
            "area_thin_support_m2": float(w[why.thin_support[f]].sum()),
            "area_unobserved_m2": float(w[why.unobserved[f]].sum()),
            "planned": area >= min_area_m2,
            "new_views_seeing": views,
            "area_seen_by_new_views_m2": float(w[seen_by[f] > 0].sum()),
        }
        for key, vals in evidence.items():
            row[f"{key}_mean"] = float((vals[f] * w).sum() / max(area, 1e-12))
        rows.append(row)
    return rows
