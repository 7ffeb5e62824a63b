"""The proxy after a later visit keeps what the earlier proxy had and the new one lacks."""

from __future__ import annotations

import numpy as np
import trimesh

from avr_mission.recon.points import Points
from avr_mission.recon.proxy import face_evidence, with_earlier_faces


def _grid(x0: float, x1: float, y0: float, y1: float, z: float, n: int) -> trimesh.Trimesh:
    xs, ys = np.linspace(x0, x1, n + 1), np.linspace(y0, y1, n + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    v = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    a = (i * (n + 1) + j).ravel()
    f = np.vstack(
        [np.column_stack([a, a + n + 1, a + n + 2]), np.column_stack([a, a + n + 2, a + 1])]
    )
    return trimesh.Trimesh(v, f, process=False)


def test_earlier_faces_without_a_new_surface_near_them_are_carried() -> None:
    # the new surface covers x in [0, 10]; the earlier proxy spans x in [0, 20] and a roof
    # 3 m above the new surface: its faces over x > 11 and the roof are carried, the rest not
    new = _grid(0.0, 10.0, 0.0, 10.0, 0.0, 10)
    earlier = trimesh.util.concatenate(
        [_grid(0.0, 20.0, 0.0, 10.0, 0.05, 20), _grid(2.0, 6.0, 2.0, 6.0, 3.0, 4)]
    )
    merged, carried = with_earlier_faces(new, earlier, distance_m=1.0)
    centres = earlier.triangles_center
    far_x = centres[:, 0] > 11.0
    roof = centres[:, 2] > 2.0
    # faces whose centre is farther than 1 m: beyond x = 11, and the roof; between 10 and 11
    # the centres are within 1 m of the new surface's edge
    assert carried == int((far_x | roof).sum())
    assert len(merged.faces) == len(new.faces) + carried
    assert np.allclose(merged.vertices[: len(new.vertices)], new.vertices)
    assert np.array_equal(merged.faces[: len(new.faces)], new.faces)
    # none carried when the earlier proxy lies on the new surface, or when carrying is off
    assert with_earlier_faces(new, new.copy(), 1.0)[1] == 0
    assert with_earlier_faces(new, earlier, 0.0)[1] == 0
    # the carried faces have no point support: the next visit sees them as thin support
    xyz = new.triangles_center
    n = len(xyz)
    pts = Points(
        xyz,
        np.zeros((n, 3), np.uint8),
        np.full(n, 3),
        np.full(n, 0.5),
        np.full(n, 10.0),
        np.tile([0.0, 0.0, 1.0], (n, 1)),
    )
    density = face_evidence(merged, pts, 0.5)["point_density_per_m2"]
    assert (density[len(new.faces) :] == 0).all() and (density[: len(new.faces)] > 0).all()
