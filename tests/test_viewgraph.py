"""The view graph (which photos SIFT can match), its rule and the bridging views, on scenes
built in code: a long textured wall on a ground, seen by groups of photos."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh

from avr_mission import mesh as meshmod
from avr_mission.config import config_from_dict, replace
from avr_mission.errors import ConfigError
from avr_mission.model import View
from avr_mission.plan import bridges, routing, safety, viewgraph
from avr_mission.raycast import SceneIndex


def _wall_site() -> SceneIndex:
    """A wall 40 m long (x), 4 m high, facing -y at y = 0, on a ground 60 x 40 m."""
    ground = trimesh.creation.box(extents=(60.0, 40.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    wall = trimesh.creation.box(extents=(40.0, 1.0, 4.0))
    wall.apply_translation((0.0, 0.5, 2.0))
    proxy = meshmod.prepare_proxy(trimesh.util.concatenate([ground, wall]), 1.0)
    return SceneIndex(proxy)


def _cfg(**matching: object):
    return config_from_dict(
        {
            "camera": {"image_width_px": 640, "image_height_px": 480, "hfov_deg": 84.0},
            "planning": {"distance_m": 6.0, "clearance_m": 1.0, "min_altitude_m": 0.5},
            "recon": {"spatial_neighbors": 10},
            "matching": dict(matching),
        },
        source="<test>",
    )


def _facing_wall(x: float, dist: float = 6.0, turn_deg: float = 0.0, vid: int = 0) -> View:
    """A photo 2 m up looking at the wall point (x, 0, 2) from ``dist``, turned ``turn_deg``
    about the vertical through that point."""
    a = math.radians(turn_deg)
    target = np.array([x, 0.0, 2.0])
    pos = target + dist * np.array([math.sin(a), -math.cos(a), 0.0])
    look = (target - pos) / np.linalg.norm(target - pos)
    return View(vid, 0, tuple(float(v) for v in pos), tuple(float(v) for v in look))


def _graph(index: SceneIndex, views: list[View], cfg) -> viewgraph.ViewGraph:
    return viewgraph.build_for_views(index, views, cfg)


@pytest.fixture(scope="module")
def wall() -> SceneIndex:
    return _wall_site()


def test_neighbours_link_and_the_measured_limits_cut_links(wall: SceneIndex) -> None:
    cfg = _cfg()
    near = [_facing_wall(0.0, vid=0), _facing_wall(1.5, vid=1)]
    g = _graph(wall, near, cfg)
    assert g.links[0, 1] and g.links[1, 0] and g.degree.tolist() == [1, 1]
    # the same wall point from 60 degrees apart: past max_angle_deg = 30
    turned = [_facing_wall(0.0, vid=0), _facing_wall(0.0, turn_deg=60.0, vid=1)]
    assert not _graph(wall, turned, cfg).links[0, 1]
    # ... and from 25 degrees apart it links
    assert _graph(wall, [turned[0], _facing_wall(0.0, turn_deg=25.0, vid=1)], cfg).links[0, 1]
    # three times as far: past max_distance_ratio = 2; 1.5 times links
    assert not _graph(wall, [near[0], _facing_wall(0.0, dist=13.0, vid=1)], cfg).links[0, 1]
    assert _graph(wall, [near[0], _facing_wall(0.0, dist=8.0, vid=1)], cfg).links[0, 1]
    # shifted sideways past the footprint (10.8 m wide at 6 m): nothing shared
    assert not _graph(wall, [near[0], _facing_wall(14.0, vid=1)], cfg).links[0, 1]


def test_pairing_neighbours_bound_the_links(wall: SceneIndex) -> None:
    """Only pairs ``reconstruct`` tries (spatial pairing) can link: with 1 neighbour, a row of
    photos links only to the next ones."""
    views = [_facing_wall(0.5 * i, vid=i) for i in range(8)]
    full = _graph(wall, views, _cfg(pairing_neighbors=20))
    one = _graph(wall, views, _cfg(pairing_neighbors=1))
    assert one.links.nnz < full.links.nnz
    assert full.links[0, 7] and not one.links[0, 7]


def test_two_groups_make_two_components_and_weak_views(wall: SceneIndex) -> None:
    left = [_facing_wall(x, vid=i) for i, x in enumerate((-16.0, -15.0, -14.0))]
    right = [_facing_wall(x, vid=10 + i) for i, x in enumerate((14.0, 15.0))]
    lone = [_facing_wall(0.0, vid=20)]
    views = left + right + lone
    rep = _graph(wall, views, _cfg()).report([v.id for v in views], [v.id for v in views])
    assert rep["components"] == 3 and rep["component_sizes"] == [3, 2, 1]
    assert rep["isolated_views"] == 1 and rep["predicted_registered"] == 3
    assert rep["predicted_registered_share"] == pytest.approx(0.5)
    # the pair on the right has one link each (k = 2), the lone photo none
    assert set(rep["weak_view_ids"]) == {10, 11, 20}
    assert set(rep["outside_main_view_ids"]) == {10, 11, 20}
    assert rep["consecutive_linked_share"] == pytest.approx(3 / 5)


def test_bridges_join_the_groups_within_the_budget(wall: SceneIndex) -> None:
    cfg = _cfg(max_bridges=30)
    left = [_facing_wall(x, vid=i) for i, x in enumerate((-12.0, -11.0, -10.0, -9.0))]
    right = [_facing_wall(x, vid=10 + i) for i, x in enumerate((9.0, 10.0, 11.0, 12.0))]
    views = left + right
    limits = safety.SafetyLimits(clearance_m=1.0, min_alt_m=0.5, max_alt_m=30.0)
    before = _graph(wall, views, cfg).report()
    assert before["components"] == 2
    res = bridges.bridge_views(wall, views, cfg, limits, first_id=100, budget=100)
    after = _graph(wall, res.views, cfg).report()
    assert res.added and not res.displaced
    assert after["components"] == 1 and after["predicted_registered_share"] == 1.0
    assert all(v.id >= 100 for v in res.added)
    safe, dropped = routing.check_views(wall, res.added, limits)
    assert len(safe) == len(res.added) and not dropped
    # at a budget of the plan's own count, each bridge displaces a view and B holds
    capped = bridges.bridge_views(wall, views, cfg, limits, first_id=100, budget=len(views))
    assert len(capped.views) == len(views)
    assert len(capped.displaced) == len(capped.added) > 0
    assert {v.id for v in capped.displaced} <= {v.id for v in views}


def test_a_far_survey_links_down_through_intermediate_views(wall: SceneIndex) -> None:
    """Photos already taken at 4 times d (a survey) and close-ups: no link across the scale
    gap; the bridges step the distance down geometrically until the plan joins them."""
    cfg = _cfg(max_bridges=30)
    survey = [_facing_wall(x, dist=24.0, vid=i) for i, x in enumerate((-6.0, 0.0, 6.0))]
    e_pos = np.array([v.position_enu_m for v in survey])
    e_look = np.array([v.look_enu for v in survey])
    close = [_facing_wall(x, vid=10 + i) for i, x in enumerate((-1.0, 0.0, 1.0))]
    g = viewgraph.build_for_views(wall, close, cfg, (e_pos, e_look))
    assert g.report()["linked_to_earlier"] == 0
    limits = safety.SafetyLimits(clearance_m=1.0, min_alt_m=0.5, max_alt_m=40.0)
    res = bridges.bridge_views(wall, close, cfg, limits, 100, 100, earlier=(e_pos, e_look))
    g2 = viewgraph.build_for_views(wall, res.views, cfg, (e_pos, e_look))
    rep = g2.report()
    assert rep["predicted_registered_share"] == 1.0 and rep["linked_to_earlier"] >= 1
    dist = [np.linalg.norm(np.array(v.position_enu_m) - (0.0, 0.0, 2.0)) for v in res.added]
    assert any(8.0 < x < 20.0 for x in dist)  # an intermediate scale


def test_matching_config_is_checked() -> None:
    with pytest.raises(ConfigError, match=r"matching\.max_distance_ratio = 0\.5"):
        _cfg(max_distance_ratio=0.5)
    with pytest.raises(ConfigError, match=r"matching\.min_links"):
        replace(_cfg(), "matching", min_links=0)


def test_prediction_is_compared_with_a_reconstruction_report(tmp_path: Path) -> None:
    plan = {
        "views": [{"id": i} for i in range(5)],
        "quality": {
            "view_graph": {
                "predicted_registered_share": 0.6,
                "components": 2,
                "weak_view_ids": [2],
                "outside_main_view_ids": [3, 4],
            }
        },
    }
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    visit = tmp_path / "visit"
    visit.mkdir()
    photos = [{"name": f"IMG_{i:05d}.jpg", "view_id": i} for i in range(5)]
    (visit / "photos.json").write_text(json.dumps({"photos": photos}))
    registered = [True, True, False, False, True]
    report = {
        "visits": [str(visit)],
        "models": [{"images": 3, "kept": True}, {"images": 2, "kept": False}],
        "images": [
            {"name": f"visit/IMG_{i:05d}.jpg", "visit": 0, "registered": ok}
            for i, ok in enumerate(registered)
        ],
    }
    (tmp_path / "report.json").write_text(json.dumps(report))
    cmp = viewgraph.compare_with_reconstruction(tmp_path / "plan.json", tmp_path / "report.json")
    assert cmp["actual_registered_share"] == pytest.approx(0.6)
    assert cmp["predicted_registered_share"] == 0.6 and cmp["models"] == 2
    assert cmp["weak_failed"] == [2] and cmp["outside_failed"] == [3]
    assert cmp["outside_registered"] == [4] and cmp["failed_not_predicted"] == []
    with pytest.raises(viewgraph.MatchReportError, match=r"quality\.view_graph"):
        (tmp_path / "old.json").write_text(json.dumps({"views": [], "quality": {}}))
        viewgraph.compare_with_reconstruction(tmp_path / "old.json", tmp_path / "report.json")


def test_every_method_reports_its_view_graph_and_the_summary_shows_it() -> None:
    """plan.json's quality.view_graph for ours and a baseline, and the summary's line."""
    from rich.console import Console

    from avr_mission.plan import pipeline, summary

    ground = trimesh.creation.box(extents=(30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box(extents=(6.0, 6.0, 4.0))
    house.apply_translation((0.0, 0.0, 2.0))
    site = trimesh.util.concatenate([ground, house])
    cfg = replace(_cfg(), "planning", view_budget=24, max_altitude_m=30.0)
    cfg = replace(replace(cfg, "site", home_enu_m=(-12.0, -12.0, 0.0)), "survey", altitude_m=15.0)
    for method in ("avr", "zigzag"):
        res = pipeline.plan_method(site, cfg, method, 24)
        g = res.plan.quality["view_graph"]
        assert g["views"] == len(res.plan.views)
        assert sum(g["component_sizes"]) == g["views"] or g["components"] > 12
        assert g["predicted_registered"] == g["component_sizes"][0]
        assert 0.0 < g["predicted_registered_share"] <= 1.0
        console = Console(record=True, width=200)
        summary.print_summary(res, console)
        text = console.export_text()
        assert "view graph" in text and "predicted registration" in text


def test_a_small_object_in_a_corner_of_the_frame_does_not_link() -> None:
    """Two photos that both see all of a 1 m cube from 10 m share all of what they image
    (co-observed share 1) but it fills under 1 % of their frames: no link at the measured
    ``matching.min_frame_share``; the wall filling the frame from 6 m links."""
    cube = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    cube.apply_translation((0.0, 0.0, 0.5))
    index = SceneIndex(meshmod.prepare_proxy(cube, 0.25))
    target = np.array([0.0, 0.0, 0.5])
    views = []
    for k, a in enumerate((0.0, 5.0)):
        r = math.radians(a)
        pos = target + 10.0 * np.array([math.sin(r), -math.cos(r), 0.0])
        look = (target - pos) / np.linalg.norm(target - pos)
        views.append(View(k, 0, tuple(float(v) for v in pos), tuple(float(v) for v in look)))
    assert _graph(index, views, _cfg(min_frame_share=0.0)).links.nnz == 2
    assert _graph(index, views, _cfg()).links.nnz == 0
    close = [_facing_wall(0.0, vid=0), _facing_wall(0.5, vid=1)]
    assert _graph(_wall_site(), close, _cfg()).links.nnz == 2


def test_turn_about_the_surface_normal_is_not_a_tilt() -> None:
    """Two photos of the same ground patch at the same pitch, a quarter turn apart about it:
    the ground tilts alike in both images (tilt 0), but the second photo has gone 90 deg round
    what both see (turn), what tools/match_limits.py's plan-run table sets beside the tilt."""
    import scipy.sparse as sp

    centres = np.zeros((1, 3))
    normals = np.array([[0.0, 0.0, 1.0]])
    pos = np.array([[10.0, 0.0, 5.0], [0.0, 10.0, 5.0]])
    looks = -pos / np.linalg.norm(pos, axis=1, keepdims=True)
    v = sp.csc_matrix(np.ones((1, 2)))
    tilt, ratio, turn = viewgraph.pair_geometry(
        v, np.ones(1), centres, normals, pos, looks, np.array([0]), np.array([1]), np.ones(1)
    )
    assert tilt[0] == pytest.approx(0.0, abs=1e-6)
    assert ratio[0] == pytest.approx(1.0)
    assert turn[0] == pytest.approx(math.degrees(math.acos(25.0 / 125.0)), abs=1e-6)


def test_surface_solidity_tells_a_wall_from_a_thin_member() -> None:
    """A disc about a face in the middle of a wall is filled by the wall; about a face of a
    bar 0.1 m across, by the bar's side alone (about 0.1 x 2r of pi r^2)."""
    wall = trimesh.creation.box(extents=(8.0, 0.2, 4.0))
    bar = trimesh.creation.box(extents=(0.1, 0.1, 4.0))
    bar.apply_translation((20.0, 0.0, 0.0))
    proxy = meshmod.prepare_proxy(trimesh.util.concatenate([wall, bar]), 0.1)
    index = SceneIndex(proxy)
    c, n = index.face_centers, index.face_normals
    on_wall = np.flatnonzero((np.abs(c[:, 0]) < 1.0) & (np.abs(c[:, 2]) < 1.0) & (n[:, 1] < -0.9))
    on_bar = np.flatnonzero((c[:, 0] > 19.0) & (np.abs(c[:, 2]) < 1.0) & (n[:, 1] < -0.9))
    r = 0.35
    solid = viewgraph.surface_solidity(index, np.concatenate([on_wall, on_bar]), r)
    assert np.all(solid[: len(on_wall)] > 0.95)
    assert np.all(solid[len(on_wall) :] < 0.1 * 2 * r / (math.pi * r * r) + 0.05)
    assert np.all(viewgraph.surface_solidity(index, on_bar, 0.0) == 1.0)
