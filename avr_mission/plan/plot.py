"""Pictures of a plan: ``plan.png`` (top and 3D views) and ``quality.ply`` (proxy coloured by Q)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import trimesh
from numpy.typing import NDArray

from avr_mission.fileio import atomic_open
from avr_mission.model import Plan

if TYPE_CHECKING:
    from avr_mission.quality import FaceQuality

MAX_PLOT_FACES = 100_000
"""Faces drawn in plan.png; larger proxies are subsampled (largest faces first)."""

UNSEEN_RGBA = np.array([200, 40, 40, 255], dtype=np.uint8)
"""Colour of faces no view sees (|kappa| = 0)."""


def quality_colors(fq: FaceQuality, q_star: float) -> NDArray[np.uint8]:
    """(F, 4) uint8 face colours: Q / Q* on a colour ramp (viridis, 0..2), unseen faces red.

    Faces with Q >= Q* are in the upper (green-yellow) half of the ramp.
    """
    from matplotlib import colormaps

    cmap = colormaps["viridis"]
    x = np.clip(np.asarray(fq.quality, dtype=np.float64) / q_star / 2.0, 0.0, 1.0)
    rgba = (cmap(x) * 255).astype(np.uint8)
    rgba[np.asarray(fq.kappa) == 0] = UNSEEN_RGBA
    return rgba


def write_quality_ply(
    proxy: trimesh.Trimesh, fq: FaceQuality, q_star: float, path: str | Path
) -> Path:
    """Write the proxy with per-face colours by Q (binary PLY, opens in MeshLab/Blender).

    Vertices are unshared so face colours survive viewers that only read vertex colours.
    """
    colors = quality_colors(fq, q_star)
    tri = proxy.vertices[proxy.faces].reshape(-1, 3)
    faces = np.arange(len(tri)).reshape(-1, 3)
    visual = trimesh.visual.ColorVisuals(
        face_colors=colors, vertex_colors=np.repeat(colors, 3, axis=0)
    )
    out = trimesh.Trimesh(vertices=tri, faces=faces, visual=visual, process=False)
    data = out.export(file_type="ply", encoding="binary")
    if not isinstance(data, bytes):  # pragma: no cover - trimesh returns bytes for binary PLY
        raise TypeError("trimesh did not return binary PLY data")
    with atomic_open(path, "wb", encoding=None) as handle:
        handle.write(data)
    return Path(path)


def _subsample_faces(proxy: trimesh.Trimesh) -> NDArray[np.int64]:
    n = len(proxy.faces)
    if n <= MAX_PLOT_FACES:
        return np.arange(n)
    return np.sort(np.argsort(proxy.area_faces)[::-1][:MAX_PLOT_FACES])


def plot_plan(
    proxy: trimesh.Trimesh, plan: Plan, path: str | Path, face_quality: FaceQuality | None = None
) -> Path:
    """Top view and 3D view of mesh, rectangles, tour and views, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PolyCollection
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    sel = _subsample_faces(proxy)
    tris = proxy.vertices[proxy.faces[sel]]
    q_star = plan.params.get("resolved", {}).get("q_star", 1.0)
    if face_quality is not None:
        colors = quality_colors(face_quality, q_star)[sel] / 255.0
    else:
        colors = np.tile([0.75, 0.75, 0.75, 1.0], (len(sel), 1))
    wp = np.array([w.position_enu_m for w in plan.waypoints]).reshape(-1, 3)
    views = np.array([v.position_enu_m for v in plan.views]).reshape(-1, 3)
    looks = np.array([v.look_enu for v in plan.views]).reshape(-1, 3)
    home = np.asarray(plan.home_enu_m)

    fig = plt.figure(figsize=(16, 8), dpi=110)
    ax = fig.add_subplot(1, 2, 1)
    order = np.argsort(tris[:, :, 2].mean(axis=1))  # draw high faces last (painter's order)
    ax.add_collection(
        PolyCollection(
            tris[order][:, :, :2], facecolors=colors[order], edgecolors="none", alpha=0.9
        )
    )
    for rect in plan.rectangles:
        c = rect.corners_enu_m()
        ax.plot(*np.vstack([c, c[:1]])[:, :2].T, color="tab:orange", lw=0.8, alpha=0.8)
    ax.plot(wp[:, 0], wp[:, 1], color="tab:blue", lw=1.0, label=f"tour {plan.tour.length_m:.0f} m")
    if len(views):
        ax.scatter(
            views[:, 0], views[:, 1], s=8, color="black", zorder=3, label=f"{len(views)} views"
        )
        arrow = plan.params.get("resolved", {}).get("d_m", 5.0) * 0.3
        ax.quiver(
            views[:, 0],
            views[:, 1],
            looks[:, 0],
            looks[:, 1],
            angles="xy",
            scale_units="xy",
            scale=1.0 / arrow,
            width=0.002,
            color="black",
            alpha=0.6,
        )
    ax.scatter([home[0]], [home[1]], marker="*", s=150, color="red", zorder=4, label="home")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("top view (faces coloured by Q/Q*, red = unseen)")
    ax.legend(loc="upper right", fontsize=8)

    ax3 = fig.add_subplot(1, 2, 2, projection="3d")
    ax3.add_collection3d(Poly3DCollection(tris, facecolors=colors, edgecolors="none", alpha=0.6))
    rect_lines = []
    for rect in plan.rectangles:
        c = rect.corners_enu_m()
        rect_lines += [(c[i], c[(i + 1) % 4]) for i in range(4)]
    if rect_lines:
        ax3.add_collection3d(Line3DCollection(rect_lines, colors="tab:orange", linewidths=0.6))
    ax3.plot(wp[:, 0], wp[:, 1], wp[:, 2], color="tab:blue", lw=1.0)
    if len(views):
        ax3.scatter(views[:, 0], views[:, 1], views[:, 2], s=5, color="black")
    pts = np.vstack([proxy.bounds, wp])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    ax3.set_xlim(lo[0], hi[0])
    ax3.set_ylim(lo[1], hi[1])
    ax3.set_zlim(lo[2], hi[2])
    ax3.set_box_aspect(tuple(np.maximum(hi - lo, 1e-3)))  # metres equal on every axis
    ax3.set_xlabel("east (m)")
    ax3.set_ylabel("north (m)")
    ax3.set_zlabel("up (m)")
    ax3.view_init(elev=28, azim=-60)
    q = plan.quality
    ax3.set_title(
        f"{len(plan.rectangles)} rectangles, l_f/LB = {plan.tour.ratio:.2f}, "
        f"Q>=Q* on {100 * q.get('share_q_ge_qstar', 0):.0f} % of the area"
    )
    fig.tight_layout()
    with atomic_open(path, "wb", encoding=None) as handle:
        fig.savefig(handle, format="png")
    plt.close(fig)
    return Path(path)
