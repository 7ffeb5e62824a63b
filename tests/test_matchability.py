"""Photos that register: the plan's view graph against a real pycolmap reconstruction.

A site built in code: a ground patch with a house (5 m cube) and, 11 m from it, a low wall
(1 m high). The planner without the view graph gives the wall low, level views that share
too little of the scene with the nadir views over the ground and the roof (the issue's
"isolated low grid"); with it, bridging views join them. The photos of both plans are rendered
at the planned poses (a flight log written as the executor writes it, then ``render``) and
reconstructed with pycolmap as ``reconstruct`` does: the new plan registers more of its
photos into the mapper's largest model than the old one (at least 90 %).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import trimesh

from avr_mission.config import Config, config_from_dict
from avr_mission.model import View
from avr_mission.plan import viewgraph
from avr_mission.plan.avr_plan import plan_views
from avr_mission.recon.reconstruct import reconstruct
from avr_mission.render.visit import render_visit
from tests.test_render_log import write_log

pytestmark = pytest.mark.slow


def _site(path: Path) -> trimesh.Trimesh:
    ground = trimesh.creation.box(extents=(24.0, 16.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box(extents=(5.0, 5.0, 5.0))
    house.apply_translation((-5.0, 0.0, 2.5))
    wall = trimesh.creation.box(extents=(0.5, 6.0, 1.0))
    wall.apply_translation((6.0, 0.0, 0.5))
    site = trimesh.util.concatenate([ground, house, wall])
    site.export(path)
    return site


def _config(bridge: bool) -> Config:
    return config_from_dict(
        {
            "camera": {"image_width_px": 640, "image_height_px": 480, "hfov_deg": 84.0},
            "planning": {
                "distance_m": 5.0,
                "view_budget": 30,
                "clearance_m": 1.0,
                "min_altitude_m": 0.8,
                "max_altitude_m": 30.0,
            },
            "site": {"home_enu_m": [0.0, -6.0, 0.0]},
            "mission": {"takeoff_altitude_m": 10.0},
            "render": {"width_px": 640, "height_px": 480},
            "recon": {
                "max_num_features": 2048,
                "spatial_neighbors": 10,
                "sift_first_octave": -1,
                "poisson_depth": 8,
                "dense": False,  # registration is what is judged here
            },
            "matching": {"bridge": bridge},
        },
        source="<test>",
    )


def _photos(views: list[View], log: Path, truth: Path, visit: Path, cfg: Config) -> dict:
    """Render the views at their planned poses and reconstruct them; the report."""
    poses = [(v.position_enu_m, v.yaw_deg, v.pitch_deg) for v in views]
    render_visit(write_log(log, poses, view_ids=[v.id for v in views]), truth, visit, cfg)
    rec = reconstruct([visit], visit.parent / f"{visit.name}-recon", cfg).out
    return json.loads((rec / "report.json").read_text())


def test_the_bridged_plan_registers_into_one_model(tmp_path: Path) -> None:
    truth = tmp_path / "site.ply"
    site = _site(truth)
    cfg = _config(bridge=True)
    result = plan_views(site, cfg)
    new = result.plan
    graph, bridged = new.quality["view_graph"], new.quality["bridges"]
    # the plan before bridging: the rule failed (the isolated low group)
    assert bridged["before"]["components"] >= 2
    assert bridged["before"]["predicted_registered_share"] < 1.0
    # after: one component, every view linked at least k times, within the budget
    assert graph["components"] == 1 and graph["weak_views"] == 0
    assert graph["predicted_registered_share"] == 1.0
    assert len(new.views) <= cfg.planning.view_budget
    added = set(bridged["bridge_view_ids"])
    assert added and added <= {v.id for v in new.views}
    displaced = [x for x in new.dropped_views if x["id"] in set(bridged["displaced_view_ids"])]
    old_views = [v for v in new.views if v.id not in added] + [
        View(x["id"], 0, tuple(x["position_enu_m"]), tuple(x["look_enu"])) for x in displaced
    ]
    old = viewgraph.plan_report(result.index, old_views, cfg)
    assert old["components"] == bridged["before"]["components"]

    new_report = _photos(new.views, tmp_path / "logs/new/flight.mcap", truth, tmp_path / "new", cfg)
    old_report = _photos(old_views, tmp_path / "logs/old/flight.mcap", truth, tmp_path / "old", cfg)
    # the new plan: more of its photos in the mapper's largest model than the old one, at
    # least 90 % (measured 28 and 29 of 30 as the bridging rule was tuned; the old plan 25)
    assert new_report["images_total"] == len(new.views)
    new_share = new_report["models"][0]["images"] / new_report["images_total"]
    old_share = old_report["models"][0]["images"] / old_report["images_total"]
    assert new_share >= 0.9 and old_share < new_share
    # predicted against actual, through the comparison the lead wires into reconstruct
    new.write(tmp_path / "plan.json")
    cmp = viewgraph.compare_with_reconstruction(
        tmp_path / "plan.json", tmp_path / "new-recon" / "report.json"
    )
    assert cmp["predicted_registered_share"] == 1.0 and cmp["views_taken"] == len(new.views)
    assert cmp["actual_registered_share"] == new_report["images_registered"] / len(new.views)
