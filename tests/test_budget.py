"""budget.py: coarse-to-fine thinning to B keeps quality where it is lowest."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from avr_mission.config import CameraConfig
from avr_mission.errors import PlanError
from avr_mission.mesh import prepare_proxy
from avr_mission.model import Rectangle, View
from avr_mission.plan import budget
from avr_mission.quality import face_quality, quality_report, visibility
from avr_mission.raycast import SceneIndex

CAM = CameraConfig()
D = 8.0
EPS = (math.sqrt(2) - 1) / 2 * D
R = 2.0
T = 3
Q_STAR = math.sin(math.radians(5)) / (D + EPS) ** 2


@pytest.fixture(scope="module")
def site() -> tuple[SceneIndex, list[View], list[Rectangle]]:
    """A 40 x 40 m ground with a low block, two rectangles of dense nadir grids above it."""
    ground = trimesh.creation.box((40, 40, 0.2))
    ground.apply_translation((0, 0, -0.1))
    block = trimesh.creation.box((6, 6, 3))
    block.apply_translation((8, 8, 1.5))
    index = SceneIndex(prepare_proxy(trimesh.util.concatenate([ground, block]), 1.0))
    rects, views = [], []
    for rid, (cx, axis_u) in enumerate([(-10.0, (0.0, 1.0, 0.0)), (10.0, (0.0, -1.0, 0.0))]):
        rect = Rectangle(
            id=rid,
            center_enu_m=(cx, 0.0, D),
            axis_u=axis_u,
            axis_v=(1.0, 0.0, 0.0) if rid == 0 else (-1.0, 0.0, 0.0),
            normal=(0.0, 0.0, 1.0),
            size_m=(36.0, 18.0),
        )
        rects.append(rect)
        for u in np.arange(-18, 18.01, R):
            for v in np.arange(-9, 9.01, R):
                p = (
                    np.asarray(rect.center_enu_m)
                    + u * np.asarray(rect.axis_u)
                    + v * np.asarray(rect.axis_v)
                )
                views.append(View(len(views), rid, (p[0], p[1], p[2]), (0.0, 0.0, -1.0)))
    return index, views, rects


def _thin(
    site_: tuple[SceneIndex, list[View], list[Rectangle]], b: int, views: list[View] | None = None
) -> tuple[list[View], dict]:
    index, all_views, rects = site_
    return budget.thin_views(
        index,
        views if views is not None else all_views,
        rects,
        CAM,
        D,
        EPS,
        R,
        T,
        Q_STAR,
        5.0,
        20.0,
        b,
    )


def _share(index: SceneIndex, views: list[View]) -> dict:
    pos = np.array([v.position_enu_m for v in views])
    look = np.array([v.look_enu for v in views])
    vis = visibility(index, pos, look, CAM, D, EPS)
    return quality_report(face_quality(vis, index, pos), index.face_areas, T, Q_STAR, 5.0, 20.0)


def test_grid_coordinates_follow_each_rectangles_axes(site: tuple) -> None:
    _, views, rects = site
    coords = budget.grid_coordinates(views, rects, R)
    assert coords.min() == 0
    per_rect = {rid: coords[[v.rect_id == rid for v in views]] for rid in (0, 1)}
    for c in per_rect.values():
        assert c[:, 0].max() == 18 and c[:, 1].max() == 9
        assert len({tuple(x) for x in c}) == len(c)  # one view per grid point


def test_thinning_keeps_the_coarse_grid_and_fills_to_budget(site: tuple) -> None:
    index, views, rects = site
    kept, rep = _thin(site, 120)
    assert len(kept) == 120 and rep["views_after"] == 120 and rep["views_before"] == len(views)
    ids = [v.id for v in kept]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)
    assert all(v in views for v in kept)
    coords = budget.grid_coordinates(views, rects, R)
    stride = rep["coarse_stride"]
    coarse = {views[i].id for i in np.flatnonzero((coords % stride == 0).all(axis=1))}
    assert stride == 2 and rep["coarse_views"] == len(coarse) == 2 * 10 * 5
    assert coarse <= set(ids)
    assert rep["added_views"] == 120 - len(coarse)
    after = _share(index, kept)
    assert after["share_kappa_ge_t"] == pytest.approx(rep["quality_after"]["share_kappa_ge_t"])
    for key, cost in rep["cost"].items():
        assert cost == pytest.approx(rep["quality_before"][key] - rep["quality_after"][key])


def test_thinning_beats_random_subsets_where_quality_is_lowest(site: tuple) -> None:
    index, views, _ = site
    _, rep = _thin(site, 90)
    ours = rep["quality_after"]["share_kappa_ge_t"]
    rng = np.random.default_rng(7)
    for _ in range(5):
        pick = sorted(rng.choice(len(views), 90, replace=False))
        assert ours > _share(index, [views[i] for i in pick])["share_kappa_ge_t"]


def test_no_thinning_under_budget(site: tuple) -> None:
    _, views, _ = site
    kept, rep = _thin(site, len(views))
    assert kept == views and rep["thinned"] is False and rep["quality_before"] is None


def test_budget_below_t_is_a_plan_error(site: tuple) -> None:
    with pytest.raises(PlanError, match=r"view_budget = 2 is smaller than .*min_views_per_face"):
        _thin(site, 2)


def test_budget_that_covers_nothing_is_a_plan_error(site: tuple) -> None:
    far = [View(i, 0, (x, -15.0, D), (0.0, 0.0, -1.0)) for i, x in enumerate((-18, -6, 6, 18))]
    with pytest.raises(PlanError, match="no face is seen by t = 3 views; raise view_budget"):
        _thin(site, 3, far)
