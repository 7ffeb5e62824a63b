"""The tour: visits every view once from home to home, obeys the paper's bound, improves."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avr_mission import scenes
from avr_mission.config import CameraConfig
from avr_mission.errors import PlanError
from avr_mission.model import Rectangle, View
from avr_mission.plan import avr, grid, tour


def _random_rects(seed: int, n_rect: int, d: float, r: float):
    """Random rectangles (random orientation, sides >= r) and their full grids."""
    rng = np.random.default_rng(seed)
    rects, views = [], []
    for i in range(n_rect):
        normal = rng.normal(size=3)
        normal /= np.linalg.norm(normal)
        u = np.cross(normal, rng.normal(size=3))
        u /= np.linalg.norm(u)
        v = np.cross(normal, u)
        a, b = sorted(rng.uniform(r, 5 * r, 2), reverse=True)
        c = rng.uniform(-12 * d, 12 * d, 3)
        rect = Rectangle(i, tuple(c), tuple(u), tuple(v), tuple(normal), (float(a), float(b)))
        rects.append(rect)
        for p in grid.grid_points(rect, r):
            views.append(View(len(views), i, tuple(p), tuple(-normal)))
    return rects, views


def _check(views, rects, home, d, r, order, report):
    ids = [v.id for v in views]
    assert sorted(order) == sorted(ids)  # every view exactly once
    by_id = {v.id: v for v in views}
    path = np.array([home] + [by_id[i].position_enu_m for i in order] + [home])
    assert report.length_m == pytest.approx(tour.path_length(path), rel=1e-9)
    assert report.length_m <= report.paper_length_m + 1e-9
    assert report.bound_factor == pytest.approx(12 * d / r + 6)
    assert report.lower_bound_m == pytest.approx(max(report.mst_weight_m, report.area_bound_m))
    assert report.paper_length_m <= report.bound_factor * report.lower_bound_m + 1e-6
    assert report.improved_by in ("", "2-opt", "or-opt", "lkh")
    if report.improved_by == "":
        assert report.length_m == report.paper_length_m


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    seed=st.integers(0, 10_000),
    n_rect=st.integers(1, 25),
    d=st.floats(2.0, 20.0),
    r_over_d=st.floats(0.5, 1.5),
    home=st.tuples(*[st.floats(-50.0, 50.0)] * 3),
    improve=st.booleans(),
)
def test_paper_bound_on_random_rectangles(seed, n_rect, d, r_over_d, home, improve):
    r = d * r_over_d
    rects, views = _random_rects(seed, n_rect, d, r)
    order, report = tour.plan_tour(views, rects, home, d, r, improve=improve)
    _check(views, rects, home, d, r, order, report)


@settings(
    max_examples=15, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(seed=st.integers(0, 10_000), n_objects=st.integers(1, 8), d=st.floats(3.0, 10.0))
def test_paper_bound_on_random_scenes(seed, n_objects, d):
    mesh = scenes.random_scene(seed, n_objects=n_objects, extent_m=40.0)
    c, n, a = mesh.triangles_center, mesh.face_normals, mesh.area_faces
    lab0 = avr.cluster_faces(c, a, avr.auto_cluster_count(mesh.area, d), seed=seed)
    rects, lab = avr.build_rectangles(c, n, a, lab0, d, d)
    views = grid.build_views(rects, lab, c, n, a, CameraConfig(), d, (math.sqrt(2) - 1) / 2 * d, d)
    home = (0.0, -25.0, 0.0)
    order, report = tour.plan_tour(views, rects, home, d, d)
    _check(views, rects, home, d, d, order, report)


def test_tour_keeps_consecutive_photos_linked():
    """With the view graph's links, the tour trades length for linked consecutive photos at
    the given price per pair, never beyond it, and keeps the paper's bound; at price 0 (or
    without links) it is the shortest tour found, unchanged."""
    import scipy.sparse as sp

    d = r = 5.0
    rects, views = _random_rects(3, 12, d, r)
    home = (0.0, 0.0, 0.0)
    pos = np.array([v.position_enu_m for v in views])
    near = np.linalg.norm(pos[:, None] - pos[None], axis=2) <= 2.5 * r
    i, j = np.nonzero(near & ~np.eye(len(views), dtype=bool))
    keep = (i + j) % 3 != 0  # links that the shortest tour does not follow by itself
    links = sp.csr_matrix((np.ones(keep.sum(), bool), (i[keep], j[keep])), shape=near.shape)
    plain, plain_report = tour.plan_tour(views, rects, home, d, r)
    same, same_report = tour.plan_tour(views, rects, home, d, r, links=links, link_weight_m=0.0)
    assert same == plain and same_report.length_m == plain_report.length_m
    assert same_report.link_weight_m == 0.0
    weight = 0.25 * d
    order, report = tour.plan_tour(views, rects, home, d, r, links=links, link_weight_m=weight)
    _check(views, rects, home, d, r, order, report)
    at = {v.id: k for k, v in enumerate(views)}
    idx = np.array([at[v] for v in order])

    def share(ix):
        return float(np.asarray(links[ix[:-1], ix[1:]]).ravel().mean())

    assert report.link_weight_m == weight
    assert report.shortest_length_m == pytest.approx(plain_report.length_m)
    assert report.shortest_linked_share == pytest.approx(share(np.array([at[v] for v in plain])))
    assert report.linked_share == pytest.approx(share(idx))
    assert report.linked_share > report.shortest_linked_share
    pairs = len(order) - 1
    fixed = (report.linked_share - report.shortest_linked_share) * pairs
    assert report.length_m - report.shortest_length_m <= weight * fixed + 1e-6


def test_sweep_is_back_and_forth():
    rect = Rectangle(
        0, (0.0, 0.0, 5.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (16.0, 12.0)
    )
    pts = grid.grid_points(rect, 4.0)
    seq = pts[tour.sweep_order(pts, rect, 4.0)]
    steps = np.linalg.norm(np.diff(seq, axis=0), axis=1)
    assert steps == pytest.approx(np.full(len(pts) - 1, 4.0))  # every step one cell
    assert tour.path_length(seq) == pytest.approx(4.0 * (len(pts) - 1))


def test_single_view_tour_goes_there_and_back():
    rect = Rectangle(
        0, (3.0, 4.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0)
    )
    views = [View(7, 0, (3.0, 4.0, 0.0), (0.0, 0.0, -1.0))]
    order, report = tour.plan_tour(views, [rect], (0.0, 0.0, 0.0), 8.0, 8.0)
    assert order == [7]
    assert report.length_m == pytest.approx(10.0)
    assert report.mst_weight_m == pytest.approx(5.0)


def test_improvement_is_real_on_a_large_scene():
    rects, views = _random_rects(5, 120, 8.0, 8.0)
    _, report = tour.plan_tour(views, rects, (0.0, 0.0, 0.0), 8.0, 8.0)
    assert len(views) > tour.LKH_MAX_NODES  # the local search alone, without LKH
    assert report.improved_by in ("2-opt", "or-opt")
    assert report.length_m < 0.95 * report.paper_length_m


def test_unknown_rectangle_and_empty_views_raise():
    with pytest.raises(PlanError, match="no views"):
        tour.plan_tour([], [], (0.0, 0.0, 0.0), 8.0, 8.0)
    views = [View(0, 3, (1.0, 0.0, 0.0), (0.0, 0.0, -1.0))]
    with pytest.raises(PlanError, match="rect_id 3"):
        tour.plan_tour(views, [], (0.0, 0.0, 0.0), 8.0, 8.0)


def test_path_length():
    assert tour.path_length(np.zeros((0, 3))) == 0.0
    assert tour.path_length(np.array([[0, 0, 0], [3, 4, 0], [3, 4, 12]])) == pytest.approx(17.0)


@pytest.mark.parametrize("name", ["gz_gas_station", "gz_truss_bridge"])
def test_whole_chain_on_real_proxies(name):
    path = Path(__file__).resolve().parents[2] / "shared" / "scenes" / name / "scene.ply"
    if not path.exists():
        pytest.skip(f"{path} is not on this machine")
    mesh = trimesh.load(path, force="mesh")
    v, f = scenes.split_long_edges(mesh.vertices, mesh.faces, 0.5)  # coarse: remesh first
    mesh = trimesh.Trimesh(v, f)
    d = 6.0
    c, n, a = mesh.triangles_center, mesh.face_normals, mesh.area_faces
    lab0 = avr.cluster_faces(c, a, avr.auto_cluster_count(mesh.area, d))
    rects, lab = avr.build_rectangles(c, n, a, lab0, d, d)
    views = grid.build_views(rects, lab, c, n, a, CameraConfig(), d, (math.sqrt(2) - 1) / 2 * d, d)
    home = (0.0, 0.0, 0.0)
    order, report = tour.plan_tour(views, rects, home, d, d)
    assert len(views) >= 20
    assert any(r.normal[2] < -0.5 for r in rects)  # canopy / deck undersides
    _check(views, rects, home, d, d, order, report)
    assert report.improved_by != ""
