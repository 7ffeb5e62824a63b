"""The demo report's dense part: the dense figures per visit, what is missing where and why
(``evaluate``'s ``dense`` object, docs/CONTRACTS.md 4), and ``meshes.png``: each visit's
dense mesh, rendered from one oblique viewpoint, coloured by its error against the true mesh
(the distance of each vertex to the true surface).

The mesh is rendered with the project's own ray caster (:mod:`avr_mission.render`): the same
camera model as the photos, plain shading (no detail texture, no shadows), so the colour is
the error alone. Visits without a dense mesh (``--sparse``) get a panel saying so.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission.config import CameraConfig, RenderConfig
from avr_mission.raycast import SceneIndex
from avr_mission.render.camera import CameraPose, Intrinsics, r_enu_from_cam_yaw_pitch_roll
from avr_mission.render.renderer import Renderer
from avr_mission.render.scene import SceneAppearance

ERROR_CAP_MM = 200.0
"""Errors at or above this are drawn in the colour map's last colour."""
BOX_MARGIN_M = 0.2
"""The truth's box grown by this much (evaluate's largest tau) is what the picture judges;
the rest of the mesh (the backdrop ground the photos also saw) is grey."""
MAX_FACES = 200_000
"""A larger dense mesh is decimated to this many faces before it is drawn."""
VIEW_YAW_DEG = 45.0
"""The picture looks north-east (from the south-west of the site), clockwise from north."""
VIEW_PITCH_DEG = -35.0
"""...and down at this angle."""
WIDTH_PX, HEIGHT_PX = 800, 600
CMAP = "RdYlGn_r"
"""Green where the mesh lies on the true surface, through yellow to red at the cap."""
PLAIN = RenderConfig(detail_amplitude=0.0, ambient=0.55, shadows=False, workers=1)


def vertex_error_mm(mesh: trimesh.Trimesh, truth: SceneIndex) -> NDArray[np.float64]:
    """(V,) distance of each vertex of ``mesh`` to the true surface, mm."""
    dist_m, _ = truth.closest_faces(np.asarray(mesh.vertices))
    return np.asarray(dist_m, dtype=np.float64) * 1000.0


OUTSIDE_RGB = (0.72, 0.72, 0.72)
"""Mesh outside the truth's box (the backdrop ground the camera also saw): grey, not judged."""


def _coloured(
    mesh: trimesh.Trimesh, err_mm: NDArray[np.float64], inside: NDArray[np.bool_]
) -> SceneAppearance:
    from matplotlib import colormaps

    rgb = colormaps[CMAP](np.clip(err_mm / ERROR_CAP_MM, 0.0, 1.0))[:, :3]
    rgb[~inside] = OUTSIDE_RGB
    n = len(mesh.faces)
    return SceneAppearance(
        mesh=mesh,
        corner_uv=np.zeros((n, 3, 2), np.float32),
        face_texture=np.full(n, -1, np.int32),
        textures=[],
        corner_rgb=rgb[np.asarray(mesh.faces)].astype(np.float32),
        source=Path("dense/mesh.ply"),
        sha256="",
    )


def site_bounds(true_mesh: trimesh.Trimesh, margin: float = 0.15) -> NDArray[np.float64]:
    """(2, 3) box of what stands on the ground (vertices more than 0.5 m above the lowest
    ones), grown by ``margin`` of its size each side: the picture frames the structures, not
    the ground patch the truth carries around them. The whole mesh's box where nothing
    stands."""
    v = np.asarray(true_mesh.vertices)
    ground = float(np.percentile(v[:, 2], 5))
    up = v[v[:, 2] > ground + 0.5]
    if len(up) < 3:
        return np.asarray(true_mesh.bounds, dtype=np.float64)
    lo, hi = up.min(axis=0), up.max(axis=0)
    lo[2] = ground
    pad = margin * (hi - lo)
    return np.array([lo - pad, hi + pad])


def oblique_pose(bounds: NDArray[np.float64], intr: Intrinsics) -> CameraPose:
    """A camera looking at the centre of ``bounds`` ((2, 3) ENU m) along
    (:data:`VIEW_YAW_DEG`, :data:`VIEW_PITCH_DEG`), as near as it can be with the box's eight
    corners inside the picture."""
    centre = bounds.mean(axis=0)
    r = r_enu_from_cam_yaw_pitch_roll(VIEW_YAW_DEG, VIEW_PITCH_DEG, 0.0)
    corners = np.array(
        [[x, y, z] for x in bounds[:, 0] for y in bounds[:, 1] for z in bounds[:, 2]]
    )
    cam = (corners - centre) @ r  # camera axes: x right, y down, z forward
    tan_x, tan_y = intr.cx_px / intr.fx_px, intr.cy_px / intr.fy_px
    back = float(
        np.max(np.maximum(np.abs(cam[:, 0]) / tan_x, np.abs(cam[:, 1]) / tan_y) - cam[:, 2])
    )
    return CameraPose.from_arrays(centre - back * r[:, 2], r)


def render_error(
    mesh: trimesh.Trimesh,
    truth: SceneIndex,
    pose: CameraPose,
    intr: Intrinsics,
    box: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.uint8], dict[str, Any]]:
    """The (h, w, 3) picture of ``mesh`` coloured by its error, and the error's figures, both
    inside ``box`` ((2, 3) ENU m, as ``evaluate`` crops: the truth's box; the rest grey)."""
    if len(mesh.faces) > MAX_FACES:
        mesh = mesh.simplify_quadric_decimation(face_count=MAX_FACES)
    v = np.asarray(mesh.vertices)
    inside = np.ones(len(v), bool) if box is None else np.all((v >= box[0]) & (v <= box[1]), axis=1)
    err = vertex_error_mm(mesh, truth)
    image = Renderer(_coloured(mesh, err, inside), PLAIN).render(pose, intr).rgb
    judged = err[inside]
    stats = {
        "faces": len(mesh.faces),
        "median_mm": float(np.median(judged)) if len(judged) else None,
        "p90_mm": float(np.percentile(judged, 90)) if len(judged) else None,
    }
    return image, stats


def plot_meshes(
    recons: list[tuple[str, Path]], true_mesh: trimesh.Trimesh, camera: CameraConfig, path: Path
) -> Path:
    """``path``: one panel per (title, reconstruction folder), its ``dense/mesh.ply`` coloured
    by the error against ``true_mesh``, all from the same viewpoint, with one colour bar."""
    import matplotlib.pyplot as plt
    from matplotlib import cm, colors

    intr = Intrinsics.from_fov(camera, WIDTH_PX, HEIGHT_PX)
    pose = oblique_pose(site_bounds(true_mesh), intr)
    truth = SceneIndex(true_mesh)
    box = np.asarray(true_mesh.bounds) + np.array([[-BOX_MARGIN_M], [BOX_MARGIN_M]])
    fig, axes = plt.subplots(1, len(recons), figsize=(5.2 * len(recons), 4.4), squeeze=False)
    for ax, (title, recon) in zip(axes[0], recons, strict=True):
        ax.set_axis_off()
        mesh_path = recon / "dense" / "mesh.ply"
        if not mesh_path.is_file():
            ax.set_title(f"{title}\nno dense mesh (sparse model)")
            continue
        mesh = trimesh.load_mesh(mesh_path, process=False)
        image, s = render_error(mesh, truth, pose, intr, box)
        ax.imshow(image)
        figures = (
            "nothing inside the truth's box"
            if s["median_mm"] is None
            else f"error median {s['median_mm']:.0f} mm, p90 {s['p90_mm']:.0f} mm"
        )
        ax.set_title(f"{title}: {s['faces']:,} faces\n{figures}", fontsize=10)
    norm = colors.Normalize(0.0, ERROR_CAP_MM)
    fig.colorbar(
        cm.ScalarMappable(norm=norm, cmap=CMAP),
        ax=axes[0].tolist(),
        label="to the true surface, mm (grey: not judged)",
        shrink=0.8,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _mm(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}"


def dense_section(visits: list[dict[str, Any]]) -> list[str]:
    """report.md's lines for the dense model: a row per visit whose ``evaluate`` measured one
    (dense points, completeness and F-score at each tau, accuracy, the paper's depth error and
    pixel completeness), then the last dense visit's missing surface per region of the truth.
    No lines where no visit is dense."""
    dense = [(v["visit"], v["metrics"]["dense"]) for v in visits if v["metrics"].get("dense")]
    if not dense:
        return []
    taus = [t["tau_m"] for t in dense[-1][1]["at_tau"]]
    at = " / ".join(f"{1000 * t:.0f}" for t in taus)
    lines = [
        "## The dense model",
        "",
        "Depth maps on the CPU (semi-global matching, left-right and multi-view consistency), "
        "fused by COLMAP's stereo fusion and meshed by its Poisson meshing (`reconstruct`; "
        "`--sparse` turns it off). Completeness is of the whole true site, as above, and of "
        "the part of it a camera somewhere could see (the ground under a closed building is "
        "not). Depth error and pixel completeness are the paper's: the dense point cloud rendered "
        "into every photo of the visit through its true pose, against the rendered true depth; "
        "a pixel counts as complete where the cloud's depth is within the first tau of the "
        "truth (in brackets: with any depth, the paper's count, which includes the cloud seen "
        "through a hole and stray points in front of the surface). The last columns are the "
        "depth maps themselves, what each photo's own matching kept.",
        "",
        f"| visit | dense points | completeness at {at} mm | of the surface a camera can see "
        f"| F-score at {at} mm | accuracy median / p90 mm | depth error mean / median mm | "
        "pixel completeness (any depth) | depth maps: pixel completeness | photos without a "
        "depth map |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for k, d in dense:
        comp = " / ".join(_pct(t["completeness"]) for t in d["at_tau"])
        vis = " / ".join(_pct(t.get("completeness_visible")) for t in d["at_tau"])
        f = " / ".join(_pct(t["f_score"]) for t in d["at_tau"])
        acc, dep = d["accuracy_mm"], d["depth_error_mm"]
        none = d.get("images_without_partner")
        lines.append(
            f"| {k} | {d['points']:,} | {comp} | {vis} | {f} | {_mm(acc['median'])} / "
            f"{_mm(acc['p90'])} | {_mm(dep['mean'])} / {_mm(dep['median'])} | "
            f"{_pct(d['pixel_completeness'])} ({_pct(d.get('pixel_coverage'))}) | "
            f"{_pct(d.get('depth_map_pixel_completeness'))} | {'-' if none is None else none} |"
        )
    k, d = dense[-1]
    reg = d["regions"]
    lines += [
        "",
        f"What visit {k}'s dense model misses at {1000 * reg['tau_m']:.0f} mm, per region of "
        "the truth, and why (share of the region's area):",
        "",
        "| region | share of the site | no camera can see it | missing | not seen by any photo | "
        "seen by one | seen by two or more, no dense match |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, r in reg.items():
        if not isinstance(r, dict):
            continue
        lines.append(
            f"| {name.replace('_', ' ')} | {_pct(r['area_share'])} | "
            f"{_pct(r.get('enclosed'))} | {_pct(r['missing'])} | "
            f"{_pct(r['missing_not_seen'])} | {_pct(r['missing_seen_once'])} | "
            f"{_pct(r['missing_seen_twice_no_dense_match'])} |"
        )
    return [*lines, ""]
