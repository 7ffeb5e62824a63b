"""The search until closure (plan/repair.py): upward views under canopies, safety of every
chosen view, the reach report and budget advice, and the real shared scenes."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from avr_mission import quality
from avr_mission.config import config_from_dict
from avr_mission.export.qgc import read_plan
from avr_mission.mesh import load_mesh
from avr_mission.plan import repair, safety
from avr_mission.plan.avr_plan import plan_views
from avr_mission.plan.pipeline import plan_to_dir
from avr_mission.raycast import SceneIndex

ROOT = Path(__file__).resolve().parents[1]
SHARED_SCENES = ROOT.parent / "shared" / "scenes"


def _canopy() -> trimesh.Trimesh:
    """A 12 m x 12 m canopy slab over open ground, its underside 6 m up (no pillars)."""
    slab = trimesh.creation.box((12.0, 12.0, 0.4))
    slab.apply_translation((0.0, 0.0, 6.2))
    return slab


def _cfg(**planning: object) -> object:
    return config_from_dict(
        {
            "planning": {
                "distance_m": 4.0,
                "clearance_m": 1.0,
                "min_altitude_m": 1.0,
                "view_budget": 400,
                **planning,
            },
            "site": {"home_enu_m": [-20.0, -20.0, 0.0]},
            "mission": {"flight_time_budget_s": 3000.0},
        }
    )


def test_canopy_underside_gets_upward_views(tmp_path: Path) -> None:
    mesh_path = tmp_path / "canopy.ply"
    _canopy().export(mesh_path)
    cfg = _cfg()
    result = plan_to_dir(mesh_path, cfg, tmp_path / "out", plot=False)
    plan, fq, index = result.plan, result.face_quality, result.index
    up = [v for v in plan.views if v.pitch_deg > 5.0]
    assert up, "no view looks up at the underside"
    assert all(v.pitch_deg <= cfg.gimbal.pitch_max_deg + 1e-6 for v in plan.views)
    under = index.face_normals[:, 2] < -0.9
    area = index.face_areas
    t, q_star = cfg.planning.min_views_per_face, plan.quality["q_star"]
    done = (fq.kappa >= t) & (fq.quality >= q_star)
    assert area[under & done].sum() >= 0.9 * area[under].sum()
    # the mission files carry the upward pitch to the gimbal items
    pitches = [
        p.gimbal_pitch_deg for f in result.files if f.suffix == ".plan" for p in read_plan(f).photos
    ]
    assert max(pitches) > 5.0
    reach = plan.quality["reach"]
    assert reach["done_of_reachable"] >= 0.95
    assert not reach["budget_binds"]


def test_budget_advice_when_the_budget_binds(tmp_path: Path) -> None:
    proxy = _canopy()
    result = plan_views(proxy, _cfg(view_budget=12))
    reach = result.plan.quality["reach"]
    assert len(result.plan.views) <= 12
    assert reach["budget_binds"]
    assert reach["views_for_closure"] is None or reach["views_for_closure"] > 12
    assert reach["share_open_done_at_closure"] >= reach["share_open_done"]


def _scene() -> trimesh.Trimesh:
    """A building with a canopy beside it: walls, a roof, an underside."""
    house = trimesh.creation.box((8.0, 6.0, 7.0))
    house.apply_translation((0.0, 0.0, 3.5))
    canopy = trimesh.creation.box((8.0, 6.0, 0.3))
    canopy.apply_translation((0.0, 7.0, 5.15))
    return trimesh.util.concatenate([house, canopy])


@pytest.fixture(scope="module")
def scene_index() -> SceneIndex:
    from avr_mission.mesh import prepare_proxy

    return SceneIndex(prepare_proxy(_scene(), 1.0))


@pytest.mark.slow
@settings(
    max_examples=3, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    clearance_m=st.floats(0.5, 2.5),
    min_alt_m=st.floats(0.5, 4.0),
    fence_half_m=st.floats(9.0, 30.0),
    seed=st.integers(0, 3),
)
def test_chosen_views_keep_every_rule(
    scene_index: SceneIndex, clearance_m: float, min_alt_m: float, fence_half_m: float, seed: int
) -> None:
    h = fence_half_m
    limits = safety.SafetyLimits(
        clearance_m=clearance_m,
        min_alt_m=min_alt_m,
        max_alt_m=40.0,
        geofence_en=np.array([[-h, -h + 3.0], [h, -h + 3.0], [h, h + 3.0], [-h, h + 3.0]]),
    )
    cfg = _cfg()
    d, eps_d = 4.0, 0.8
    empty = np.zeros((0, 3))
    fq = quality.face_quality(
        quality.visibility(scene_index, empty, empty, cfg.camera, d, eps_d), scene_index, empty
    )
    found = repair.repair_views(
        scene_index,
        [],
        fq,
        cfg.camera,
        d,
        eps_d,
        3,
        0.0007,
        limits,
        repair.open_faces(scene_index),
        max_new=30,
        first_id=0,
        first_rect_id=0,
        seed=seed,
    )
    assert found.views, "nothing chosen: the property would hold vacuously"
    pos = np.array([v.position_enu_m for v in found.views])
    assert safety.point_violations(scene_index, pos, limits) == [[] for _ in found.views]
    assert (pos[:, 2] >= min_alt_m).all()
    assert (np.abs(pos[:, 0]) <= h).all() and (np.abs(pos[:, 1] - 3.0) <= h).all()
    assert all(-90.0 <= v.pitch_deg <= 30.0 + 1e-9 for v in found.views)
    assert 0.0 < found.reachable.mean() <= 1.0


def test_next_visit_repairs_only_the_faces_it_is_given(scene_index: SceneIndex) -> None:
    cfg = _cfg()
    d, eps_d = 4.0, 0.8
    limits = safety.SafetyLimits(clearance_m=1.0, min_alt_m=1.0, max_alt_m=40.0)
    empty = np.zeros((0, 3))
    fq = quality.face_quality(
        quality.visibility(scene_index, empty, empty, cfg.camera, d, eps_d), scene_index, empty
    )
    wanted = scene_index.face_normals[:, 0] > 0.9  # the east wall only
    found = repair.repair_views(
        scene_index,
        [],
        fq,
        cfg.camera,
        d,
        eps_d,
        3,
        0.0007,
        limits,
        repair.open_faces(scene_index),
        max_new=100,
        first_id=500,
        first_rect_id=50,
        deficient=wanted,
    )
    assert found.views and all(v.id >= 500 for v in found.views)
    pos = np.array([v.position_enu_m for v in found.views])
    look = np.array([v.look_enu for v in found.views])
    vis = quality.visibility(scene_index, pos, look, cfg.camera, d, eps_d)
    sees_wanted = np.asarray(vis[wanted].sum(axis=0)).ravel() > 0
    assert sees_wanted.all()


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["gz_truss_bridge", "gz_gas_station"])
def test_shared_scenes_reach_what_can_be_reached(scene: str) -> None:
    mesh_path = SHARED_SCENES / scene / "scene.ply"
    if not mesh_path.exists():
        pytest.skip("../shared/scenes not present")
    raw = tomllib.loads((ROOT / "missions" / "example.toml").read_text())
    raw["site"]["home_enu_m"] = [-30.0, -40.0, 0.0]  # outside both footprints
    result = plan_views(load_mesh(mesh_path), config_from_dict(raw))
    plan = result.plan
    reach = plan.quality["reach"]
    assert not reach["budget_binds"]
    assert reach["share_open_done"] >= 0.9 * reach["share_open_reachable"]
    assert reach["share_open_reachable"] > 0.5
    # (these real proxies are also the planner's end-to-end case: the CLI itself is run on
    # the synthetic village in test_plan_cli.py)
    q = plan.quality
    assert q["share_q_ge_qstar"] >= 0.8 * q["share_seen"]
    assert plan.tour.length_m <= plan.tour.bound_factor * plan.tour.lower_bound_m
