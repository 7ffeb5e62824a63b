"""The view graph: which photos SIFT can match with which, so which register into one model.

The quality model (kappa, Theta, Q) is about triangulation geometry; it does not say whether
two photos share enough image content, at a similar enough viewpoint, for SIFT to match them.
Two photos are *linked* here when

- of what one of them images (faces weighted by the solid angle they fill; line of sight and
  frustum as :func:`quality.visibility` decides them, out to ``matching.range_factor`` x d),
  the other sees at least ``matching.min_shared_share``;
- the shared surface tilts between the two images by no more than ``matching.max_angle_deg``
  (its mean normal in the two camera frames: two nadir photos of flat ground differ by a shift
  only) and its depths differ by no more than ``matching.max_distance_ratio``;
- the surface both see within ``matching.max_incidence_deg`` of its normal (not grazing in
  either photo) fills at least ``matching.min_frame_share`` of each photo's frame (its solid
  angle over the frame's): SIFT needs matchable content in both images, not only a large share
  of the little surface a photo holds (a low view of a small structure sees it in a corner of
  the frame, the rest sky and grazing ground); each face counts by the share of a disc
  ``matching.patch_px`` across at d that the surface about it fills (a truss member a few
  pixels wide holds no SIFT patch: what lies behind it fills the rest, and moves);
- ``reconstruct`` tries the pair at all: one is among the other's ``recon.spatial_neighbors``
  nearest photos by position (spatial pairing).

The limits are measured on rendered photos with pycolmap (``tools/match_limits.py``,
:mod:`avr_mission.config_matching`, ``docs/matching.md``). The rule: every photo has at least
``matching.min_links`` (k) links and the whole plan is one connected component (with the
photos already taken, on a next visit). The predicted registration share is the share of the
planned photos in the component that holds the most photos already taken (else the largest).

All shared areas come from three sparse products of the visibility matrix (V^T diag(a) V and
its area-weighted centroids), so there is no loop over faces x pairs.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import ArrayLike, NDArray
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from avr_mission import quality
from avr_mission.config import CameraConfig, Config
from avr_mission.config_matching import MatchingConfig
from avr_mission.errors import AvrMissionError
from avr_mission.raycast import SceneIndex

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass
class ViewGraph:
    """The photos and their links. Nodes ``[0, n_planned)`` are the planned views (in the order
    given), the rest the photos already taken (fixed: never moved, never dropped)."""

    positions: FloatArray
    """(n, 3) float, ENU metres."""
    n_planned: int
    links: sp.csr_matrix
    """(n, n) bool, symmetric, no diagonal."""
    labels: IntArray
    """(n,) int, connected component of each node."""
    seen_sr: FloatArray
    """(n,) float, solid angle of (sampled) surface each photo sees, sr."""
    min_links: int
    limits: dict[str, float] = field(default_factory=dict)

    @property
    def degree(self) -> IntArray:
        """(n,) int, links of each node."""
        return np.asarray(self.links.sum(axis=1)).ravel().astype(np.int64)

    def main_component(self) -> int:
        """The label of the component the reconstruction registers: the one with the most
        photos already taken, else the one with the most planned photos."""
        n = len(self.labels)
        if n == 0:
            return -1
        if n > self.n_planned:
            counts = np.bincount(self.labels[self.n_planned :], minlength=self.labels.max() + 1)
            if counts.max() > 0:
                return int(np.argmax(counts))
        return int(np.argmax(np.bincount(self.labels[: self.n_planned])))

    def report(
        self, ids: list[int] | None = None, order: list[int] | None = None
    ) -> dict[str, Any]:
        """The predicted view-graph figures of plan.json's ``quality.view_graph``.

        ``ids``: the planned views' ids (node order); ``order``: the photo order of the tour
        (view ids), for the share of consecutive photos linked.
        """
        n = self.n_planned
        ids = list(range(n)) if ids is None else list(ids)
        deg = self.degree[:n]
        main = self.main_component()
        planned_labels = self.labels[:n]
        sizes = np.bincount(planned_labels) if n else np.zeros(0, np.int64)
        sizes = np.sort(sizes[sizes > 0])[::-1]
        in_main = planned_labels == main
        weak = np.flatnonzero(deg < self.min_links)
        out: dict[str, Any] = {
            "views": int(n),
            "earlier_photos": int(len(self.labels) - n),
            "links": int(self.links.nnz // 2),
            "links_per_view_median": float(np.median(deg)) if n else 0.0,
            "components": len(sizes),
            "component_sizes": [int(s) for s in sizes[:12]],
            "isolated_views": int((deg == 0).sum()),
            "weak_views": len(weak),
            "weak_view_ids": [int(ids[i]) for i in weak],
            "outside_main_view_ids": [int(ids[i]) for i in np.flatnonzero(~in_main)],
            "predicted_registered": int(in_main.sum()),
            "predicted_registered_share": float(in_main.mean()) if n else 0.0,
            "min_links": int(self.min_links),
            "limits": dict(self.limits),
        }
        if self.n_planned < len(self.labels):
            out["linked_to_earlier"] = int(
                (np.asarray(self.links[:n, n:].sum(axis=1)).ravel() > 0).sum()
            )
        if order is not None and len(order) > 1:
            at = {v: i for i, v in enumerate(ids)}
            a = np.array([at[v] for v in order[:-1]])
            b = np.array([at[v] for v in order[1:]])
            out["consecutive_linked_share"] = float(np.asarray(self.links[a, b]).ravel().mean())
        return out


def sample_faces(index: SceneIndex, mc: MatchingConfig) -> IntArray:
    """Every n-th face, so that at most ``matching.sample_faces`` make the view graph."""
    n = len(index.face_centers)
    step = max(1, math.ceil(n / mc.sample_faces))
    return np.arange(0, n, step, dtype=np.int64)


def surface_solidity(
    index: SceneIndex, faces: IntArray, radius_m: float, max_normal_deg: float = 30.0
) -> FloatArray:
    """(k,) float in [0, 1]: of a disc of ``radius_m`` about each sampled face's centre, the
    share the surface around it fills (the area of the faces within that radius whose normals
    lie within ``max_normal_deg`` of the face's, over the disc's). A wall or a roof fills its
    discs (1; half at an edge); a truss member 0.1 m wide fills about 0.2 of a 0.35 m disc: in a
    photo it is a few pixels across, and a SIFT patch about it holds mostly what lies behind it,
    which moves between two photos. 1 everywhere where ``radius_m`` is 0."""
    if radius_m <= 0.0 or len(faces) == 0:
        return np.ones(len(faces))
    centres, normals, areas = index.face_centers, index.face_normals, index.face_areas
    near = index.face_center_tree().query_ball_point(centres[faces], r=radius_m, workers=-1)
    cos_min = math.cos(math.radians(max_normal_deg))
    out = np.empty(len(faces))
    for k, (f, nb) in enumerate(zip(faces, near, strict=True)):
        nb = np.asarray(nb, dtype=np.int64)
        same = normals[nb] @ normals[f] >= cos_min
        out[k] = float(areas[nb[same]].sum())
    return np.minimum(out / (math.pi * radius_m**2), 1.0)


def patch_radius_m(cfg: Config) -> float:
    """Half of ``matching.patch_px`` at d, metres, in the pixels SIFT sees (the photo
    downscaled to ``recon.max_image_size_px``); 0 where the patch test is off."""
    px = cfg.matching.patch_px
    if px <= 0:
        return 0.0
    cam = cfg.camera
    sift_scale = min(
        1.0, cfg.recon.max_image_size_px / max(cam.image_width_px, cam.image_height_px)
    )
    return 0.5 * px * cfg.planning.resolved_distance_m(cam) / (cam.focal_px * sift_scale)


def frame_areas(index: SceneIndex, faces: IntArray, cfg: Config) -> FloatArray:
    """(k,) m^2: the sampled faces' areas as the frame share counts them, each times its
    :func:`surface_solidity` over :func:`patch_radius_m`."""
    return index.face_areas[faces] * surface_solidity(index, faces, patch_radius_m(cfg))


def seen_matrix(
    index: SceneIndex,
    positions: ArrayLike,
    looks: ArrayLike,
    camera: CameraConfig,
    range_m: float,
    faces: IntArray,
) -> sp.csr_matrix:
    """(k, m) bool: which sampled faces each photo sees out to ``range_m`` (line of sight,
    frustum, facing; no distance band)."""
    half = 0.5 * range_m
    return quality.visibility(index, positions, looks, camera, half, half, faces=faces)


def pair_limits(cfg: Config) -> dict[str, float]:
    """The limits a link must keep, as recorded in plan.json."""
    mc = cfg.matching
    return {
        "max_angle_deg": mc.max_angle_deg,
        "max_distance_ratio": mc.max_distance_ratio,
        "min_shared_share": mc.min_shared_share,
        "min_frame_share": mc.min_frame_share,
        "max_incidence_deg": mc.max_incidence_deg,
        "patch_px": mc.patch_px,
        "pairing_neighbors": float(pairing_neighbors(cfg)),
    }


def pairing_neighbors(cfg: Config) -> int:
    """How many nearest photos ``reconstruct`` tries each photo against."""
    return cfg.matching.pairing_neighbors or cfg.recon.spatial_neighbors


def image_weights(
    vis: sp.csr_matrix,
    areas: FloatArray,
    centers: FloatArray,
    normals: FloatArray,
    positions: FloatArray,
    max_incidence_deg: float = 90.0,
) -> sp.csc_matrix:
    """(k, n) float: the solid angle (sr) each seen face takes in each photo,
    a cos(angle to its normal) / distance^2: the share of a photo's image a face fills.
    ``max_incidence_deg`` < 90: only the faces seen within that angle of their normal (the
    others weigh 0)."""
    coo = vis.tocoo()
    ray = centers[coo.row] - positions[coo.col]
    dist2 = np.maximum(np.einsum("ij,ij->i", ray, ray), 1e-9)
    cos = np.abs(np.einsum("ij,ij->i", ray, normals[coo.row])) / np.sqrt(dist2)
    w = areas[coo.row] * cos / dist2
    if max_incidence_deg < 90.0:
        w = np.where(cos >= math.cos(math.radians(max_incidence_deg)) - 1e-12, w, 0.0)
    return sp.csc_matrix((w, (coo.row, coo.col)), shape=vis.shape)


def frame_solid_angle_sr(camera: CameraConfig) -> float:
    """The solid angle of the camera's rectangular frame, sr (4 asin(sin(h/2) sin(v/2)))."""
    h = math.radians(camera.hfov_deg) / 2.0
    v = math.radians(camera.vfov_deg) / 2.0
    return 4.0 * math.asin(math.sin(h) * math.sin(v))


def frame_shares(
    vis: sp.csr_matrix,
    areas: FloatArray,
    centers: FloatArray,
    normals: FloatArray,
    positions: FloatArray,
    r: IntArray,
    c: IntArray,
    cfg: Config,
    area_scale: float = 1.0,
) -> FloatArray:
    """(p,) float: of the pairs (r, c), the smaller of the two shares of a photo's frame that
    the surface both photos see within ``matching.max_incidence_deg`` of its normal fills
    (solid angle over the frame's; ``area_scale``: the proxy's area over the sampled faces')."""
    wi = image_weights(vis, areas, centers, normals, positions, cfg.matching.max_incidence_deg)
    vi = sp.csc_matrix((wi > 0).astype(np.float64))
    both = (wi.T @ vi).tocsr()  # [a, b]: solid angle in a of what both see well
    frame = frame_solid_angle_sr(cfg.camera) / area_scale
    return np.minimum(np.asarray(both[r, c]).ravel(), np.asarray(both[c, r]).ravel()) / frame


def pair_geometry(
    v: sp.csc_matrix,
    areas: FloatArray,
    centers: FloatArray,
    normals: FloatArray,
    positions: FloatArray,
    looks: FloatArray,
    r: IntArray,
    c: IntArray,
    shared_m2: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Viewpoint change of the photo pairs (r, c) on the surface they share, as SIFT sees it.

    angle: between the shared surface's mean normal expressed in the two camera frames (the
    change of the surface's tilt in the image; two nadir photos of flat ground differ by a
    shift only, whatever their baseline); ratio: of the two depths (along each optical axis)
    of the shared surface's area-weighted centre, the change of image scale; turn: between
    the two rays to that centre (how far the second photo has gone round what both see,
    ``tools/match_limits.py``'s angle step; the tilt alone misses a turn about the shared
    surface's normal: a truss's end seen from along the bridge and from its side, over the
    same ground). (p,) float each, degrees, >= 1 and degrees.
    """
    cen = np.zeros((len(r), 3))
    nrm = np.zeros((len(r), 3))
    for axis in range(3):
        m = (v.T @ (sp.diags(areas * centers[:, axis]) @ v)).tocsr()
        cen[:, axis] = np.asarray(m[r, c]).ravel() / shared_m2
        m = (v.T @ (sp.diags(areas * normals[:, axis]) @ v)).tocsr()
        nrm[:, axis] = np.asarray(m[r, c]).ravel()
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    look, right, up = quality.camera_axes(looks)

    def in_camera(i: IntArray) -> FloatArray:
        return np.column_stack(
            [
                np.einsum("ij,ij->i", nrm, right[i]),
                np.einsum("ij,ij->i", nrm, up[i]),
                np.einsum("ij,ij->i", nrm, look[i]),
            ]
        )

    cos = np.einsum("ij,ij->i", in_camera(r), in_camera(c))
    angle = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    za = np.einsum("ij,ij->i", cen - positions[r], look[r])
    zb = np.einsum("ij,ij->i", cen - positions[c], look[c])
    za, zb = np.maximum(za, 1e-3), np.maximum(zb, 1e-3)
    ra, rb = cen - positions[r], cen - positions[c]
    cos_turn = np.einsum("ij,ij->i", ra, rb) / np.maximum(
        np.linalg.norm(ra, axis=1) * np.linalg.norm(rb, axis=1), 1e-12
    )
    turn = np.degrees(np.arccos(np.clip(cos_turn, -1.0, 1.0)))
    return angle, np.maximum(za, zb) / np.minimum(za, zb), turn


def links_of(
    vis: sp.csr_matrix,
    areas: FloatArray,
    centers: FloatArray,
    normals: FloatArray,
    positions: FloatArray,
    looks: FloatArray,
    cfg: Config,
    area_scale: float = 1.0,
    counted_areas: FloatArray | None = None,
) -> tuple[sp.csr_matrix, FloatArray]:
    """The links between the photos whose visibility is ``vis`` (k faces x n photos).

    The shared share of a pair is the larger of the two shares "of what photo A images, the
    part photo B sees too" (each weighted by A's solid angle, so a close-up inside a far photo
    shares all of itself), as ``tools/match_limits.py`` measures it on rendered photos.

    ``area_scale``: the proxy's whole area over that of the sampled faces in ``vis`` (the
    frame share counts every face, sampled or not). ``counted_areas``: the faces' areas as
    the frame share counts them (:func:`frame_areas`; their plain areas where None).

    Returns
    -------
    links : (n, n) bool CSR, symmetric, no diagonal
    seen_sr : (n,) float, solid angle of surface each photo sees, sr
    """
    mc = cfg.matching
    n = vis.shape[1]
    v = sp.csc_matrix(vis, dtype=np.float64)
    w = image_weights(vis, areas, centers, normals, positions)
    seen = np.asarray(w.sum(axis=0)).ravel()
    of_a = (w.T @ v).tocsr()  # [a, b]: what of a's image b sees
    both = (v.T @ (sp.diags(areas) @ v)).tocoo()  # shared area, for the shared centroid
    keep = both.row < both.col
    r, c, area = both.row[keep], both.col[keep], both.data[keep]
    share = np.maximum(
        np.asarray(of_a[r, c]).ravel() / np.maximum(seen[r], 1e-12),
        np.asarray(of_a[c, r]).ravel() / np.maximum(seen[c], 1e-12),
    )
    ok = share >= mc.min_shared_share
    r, c, area = r[ok], c[ok], area[ok]
    if mc.min_frame_share > 0.0 and len(r):
        counted = areas if counted_areas is None else counted_areas
        ok = frame_shares(vis, counted, centers, normals, positions, r, c, cfg, area_scale)
        ok = ok >= mc.min_frame_share
        r, c, area = r[ok], c[ok], area[ok]
    if len(r):
        angle, ratio, _ = pair_geometry(v, areas, centers, normals, positions, looks, r, c, area)
        ok = (angle <= mc.max_angle_deg) & (ratio <= mc.max_distance_ratio)
        k = pairing_neighbors(cfg)
        if k and n > k + 1:
            _, nn = cKDTree(positions).query(positions, k=k + 1)
            near = sp.csr_matrix(
                (np.ones(n * (k + 1), dtype=bool), (np.repeat(np.arange(n), k + 1), nn.ravel())),
                shape=(n, n),
            )
            near = near + near.T
            ok &= np.asarray(near[r, c]).ravel() > 0
        r, c = r[ok], c[ok]
    links = sp.csr_matrix(
        (np.ones(2 * len(r), dtype=bool), (np.concatenate([r, c]), np.concatenate([c, r]))),
        shape=(n, n),
    )
    return links, seen


def seen_by_range(
    index: SceneIndex, positions: FloatArray, looks: FloatArray, cfg: Config, faces: IntArray
) -> sp.csr_matrix:
    """(k, n) bool: :func:`seen_matrix` with each photo's own range: ``range_factor`` x d for
    the photos near d from the surface, ``range_factor`` x the farthest axis distance for the
    others (two visibility calls at most)."""
    d = cfg.planning.resolved_distance_m(cfg.camera)
    factor = cfg.matching.range_factor
    face, dist = index.first_hit(positions, looks)
    dist = np.where((face >= 0) & np.isfinite(dist), dist, 0.0)
    far = dist > 1.25 * d
    out = sp.lil_matrix((len(faces), len(positions)), dtype=bool).tocsc()
    cols: list[sp.csc_matrix] = []
    order: list[IntArray] = []
    for group, rng in ((~far, factor * d), (far, factor * float(dist.max(initial=d)))):
        idx = np.flatnonzero(group)
        if len(idx):
            cols.append(seen_matrix(index, positions[idx], looks[idx], cfg.camera, rng, faces))
            order.append(idx)
    if not cols:
        return out.tocsr()
    stacked = sp.hstack(cols).tocsc()
    perm = np.argsort(np.concatenate(order))
    return stacked[:, perm].tocsr()


def _seen_cached(
    index: SceneIndex,
    positions: FloatArray,
    looks: FloatArray,
    cfg: Config,
    faces: IntArray,
    cache: dict[tuple[float, ...], sp.csc_matrix] | None,
) -> sp.csr_matrix:
    """:func:`seen_by_range`, each photo's column looked up in ``cache`` first."""
    if cache is None:
        return seen_by_range(index, positions, looks, cfg, faces)
    keys = [tuple(p) + tuple(q) for p, q in zip(positions.tolist(), looks.tolist(), strict=True)]
    todo = [i for i, k in enumerate(keys) if k not in cache]
    if todo:
        new = seen_by_range(index, positions[todo], looks[todo], cfg, faces).tocsc()
        for j, i in enumerate(todo):
            cache[keys[i]] = new[:, j]
    if not keys:
        return sp.csr_matrix((len(faces), 0), dtype=bool)
    return sp.hstack([cache[k] for k in keys]).tocsr()


def build(
    index: SceneIndex,
    positions: ArrayLike,
    looks: ArrayLike,
    cfg: Config,
    earlier_positions: ArrayLike | None = None,
    earlier_looks: ArrayLike | None = None,
    faces: IntArray | None = None,
    cache: dict[tuple[float, ...], sp.csc_matrix] | None = None,
) -> ViewGraph:
    """The view graph of planned photos (and the photos already taken, when given).

    Parameters
    ----------
    positions, looks
        (m, 3) float, the planned views, ENU metres and unit optical axes.
    earlier_positions, earlier_looks
        (e, 3) float, photos already taken (their poses from the reconstruction or the visit's
        photos.json).

    Each photo sees out to ``matching.range_factor`` times d, or times its own distance to the
    surface along its axis where that is farther (a survey photo, an intermediate bridge).
    ``cache``: what each photo sees, by pose, kept between calls (the bridging rounds see
    the same photos again).
    """
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    look = np.asarray(looks, dtype=np.float64).reshape(-1, 3)
    faces = sample_faces(index, cfg.matching) if faces is None else faces
    all_pos, all_look = pos, look
    if earlier_positions is not None and len(np.asarray(earlier_positions)):
        epos = np.asarray(earlier_positions, dtype=np.float64).reshape(-1, 3)
        elook = np.asarray(earlier_looks, dtype=np.float64).reshape(-1, 3)
        all_pos, all_look = np.vstack([pos, epos]), np.vstack([look, elook])
    vis = _seen_cached(index, all_pos, all_look, cfg, faces, cache)
    areas = index.face_areas[faces]
    centers, normals = index.face_centers[faces], index.face_normals[faces]
    scale = float(index.face_areas.sum() / max(float(areas.sum()), 1e-12))
    counted = frame_areas(index, faces, cfg)
    links, seen = links_of(vis, areas, centers, normals, all_pos, all_look, cfg, scale, counted)
    _, labels = connected_components(links, directed=False)
    return ViewGraph(
        positions=all_pos,
        n_planned=len(pos),
        links=links,
        labels=labels.astype(np.int64),
        seen_sr=seen,
        min_links=cfg.matching.min_links,
        limits=pair_limits(cfg),
    )


def build_for_views(
    index: SceneIndex,
    views: list[Any],
    cfg: Config,
    earlier: tuple[FloatArray, FloatArray] | None = None,
) -> ViewGraph:
    """:func:`build` for :class:`avr_mission.model.View` objects (``earlier``: positions and
    looks of the photos already taken)."""
    pos = np.array([v.position_enu_m for v in views], dtype=np.float64).reshape(-1, 3)
    look = np.array([v.look_enu for v in views], dtype=np.float64).reshape(-1, 3)
    e_pos, e_look = earlier if earlier is not None else (None, None)
    return build(index, pos, look, cfg, e_pos, e_look)


# ------------------------------------------------------------------ predicted against actual


class MatchReportError(AvrMissionError):
    """A plan and a reconstruction cannot be compared (missing or malformed files)."""


def compare_with_reconstruction(plan_json: str | Path, report_json: str | Path) -> dict[str, Any]:
    """A plan's predicted view graph against what a reconstruction of its photos registered.

    Reads ``plan.json`` (``quality.view_graph``, written by ``plan``) and the reconstruction's
    ``report.json`` with the ``photos.json`` of each of its visits (to map photos to planned
    view ids). Returns the predicted and the actual registered share, the models the mapper
    made, and which predicted weak or outside views registered or failed:
    ``{"predicted_registered_share", "actual_registered_share", "models", "models_kept",
    "weak_failed", "weak_registered", "outside_registered", "outside_failed",
    "failed_not_predicted"}`` (the id lists are planned view ids; shares of the plan's photos
    that were taken).
    """
    try:
        plan = json.loads(Path(plan_json).read_text(encoding="utf-8"))
        report = json.loads(Path(report_json).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise MatchReportError(f"cannot read {exc}; give a plan.json and a report.json") from None
    graph = plan.get("quality", {}).get("view_graph")
    if not isinstance(graph, dict):
        raise MatchReportError(
            f"{plan_json}: no quality.view_graph; plan it again with this version"
        )
    planned = {int(v["id"]) for v in plan.get("views", [])}
    registered: dict[int, bool] = {}
    for vi, visit in enumerate(report.get("visits", [])):
        photos_path = _visit_dir(Path(visit), Path(report_json).parent) / "photos.json"
        try:
            photos = json.loads(photos_path.read_text(encoding="utf-8"))["photos"]
        except (OSError, json.JSONDecodeError, KeyError):
            continue
        by_name = {p["name"]: p.get("view_id") for p in photos}
        for img in report.get("images", []):
            if int(img.get("visit", -1)) != vi:
                continue
            vid = by_name.get(str(img["name"]).split("/", 1)[-1])
            if vid is not None and int(vid) in planned:
                registered[int(vid)] = registered.get(int(vid), False) or bool(img["registered"])
    if not registered:
        raise MatchReportError(
            f"{report_json}: none of its photos is a view of {plan_json}; compare a plan with "
            "the reconstruction of its own flight"
        )
    weak = set(graph.get("weak_view_ids", [])) & set(registered)
    outside = set(graph.get("outside_main_view_ids", [])) & set(registered)
    failed = {v for v, ok in registered.items() if not ok}
    models = report.get("models", [])
    return {
        "views_taken": len(registered),
        "predicted_registered_share": float(graph.get("predicted_registered_share", 0.0)),
        "predicted_components": int(graph.get("components", 0)),
        "actual_registered_share": 1.0 - len(failed) / len(registered),
        "models": len(models),
        "models_kept": sum(1 for m in models if m.get("kept")),
        "weak_failed": sorted(weak & failed),
        "weak_registered": sorted(weak - failed),
        "outside_failed": sorted(outside & failed),
        "outside_registered": sorted(outside - failed),
        "failed_not_predicted": sorted(failed - weak - outside),
    }


def _visit_dir(visit: Path, recon: Path) -> Path:
    if visit.is_absolute() or visit.exists():
        return visit
    for base in (recon, recon.parent):
        if (base / visit).exists():
            return base / visit
    return visit


def plan_report(
    index: SceneIndex,
    views: list[Any],
    cfg: Config,
    order: list[int] | None = None,
    earlier: tuple[FloatArray, FloatArray] | None = None,
) -> dict[str, Any]:
    """plan.json's ``quality.view_graph`` for a plan's views (photo order ``order``, view
    ids): components, weakly linked views, predicted registration share."""
    if not views:
        return {"views": 0, "components": 0, "predicted_registered_share": 0.0}
    graph = build_for_views(index, views, cfg, earlier)
    return graph.report([v.id for v in views], order)
