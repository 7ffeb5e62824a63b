"""`next` keeps one component with the photos already taken: a high nadir survey (4 times the
planning distance above the roof) and the next visit's close-ups of the walls share no link
across the scale gap; the bridging views step the distance down until they do.

The block stands on a ground patch in the reconstruction's proxy, as ``reconstruct``'s
heightfield proxy has one: the view graph counts only the proxy's surface in a photo's frame
(``matching.min_frame_share``), and the block's roof alone fills 4 % of a survey photo's.

The reconstruction folder is written in the contract's layout, as ``tests/test_nextvisit.py``
writes it (its helpers), from a block built in code.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import trimesh

from avr_mission import scenes
from avr_mission.cli import main
from avr_mission.config import load_config
from avr_mission.model import Plan, View
from tests.test_nextvisit import DENSE, _building, _config, _write_recon


def _survey(height_m: float) -> list[View]:
    """Nadir photos on a 3 x 3 grid, 8 m apart, ``height_m`` above the ground."""
    views = []
    for i, (x, y) in enumerate((x, y) for x in (-8.0, 0.0, 8.0) for y in (-8.0, 0.0, 8.0)):
        views.append(View(i, -1, (x, y, height_m), (0.0, 0.0, -1.0)))
    return views


def _building_on_ground() -> trimesh.Trimesh:
    """The 12 x 8 x 6 m block on a 40 x 40 m ground patch (its top face at z = 0)."""
    ground = scenes.grid_box(
        (40.0, 40.0, 0.2), 2.0, trimesh.transformations.translation_matrix((0, 0, -0.1))
    )
    ground.update_faces(ground.face_normals[:, 2] > 0.5)
    ground.remove_unreferenced_vertices()
    return trimesh.util.concatenate([ground, _building()])


def _next(tmp: Path, bridge: bool) -> tuple[Plan, list[View]]:
    tmp.mkdir(parents=True)
    mesh = _building_on_ground()
    cfg_path = _config(
        tmp, f"[next]\nview_budget = 60\n[matching]\nbridge = {str(bridge).lower()}\n"
    )
    cfg = load_config(cfg_path)
    o = cfg.site
    origin = {
        "lat_deg": o.origin_latitude_deg,
        "lon_deg": o.origin_longitude_deg,
        "alt_amsl_m": o.origin_height_m,
    }
    survey = _survey(6.0 + 4.0 * 8.0)
    recon = _write_recon(tmp, mesh, np.full(len(mesh.faces), DENSE), [survey], origin)
    out = tmp / "visit2"
    assert main(["next", str(recon), "--config", str(cfg_path), "--out", str(out)]) == 0
    return Plan.read(out / "plan.json"), survey


def test_next_visit_links_down_to_the_survey(tmp_path: Path) -> None:
    plan, _ = _next(tmp_path / "new", bridge=True)
    graph, bridged = plan.quality["view_graph"], plan.quality["bridges"]
    assert graph["earlier_photos"] == 9
    # before bridging the close-ups were on their own: no link to the survey
    assert bridged["before"]["predicted_registered_share"] == 0.0
    # after: the new photos in the survey's component (the 95 %), some linked to it
    # directly
    assert graph["predicted_registered_share"] >= 0.95 and graph["linked_to_earlier"] >= 1
    assert bridged["bridges"] >= 2 and len(plan.views) <= 60
    # the bridges are at intermediate scales: between the close-ups' 8 m and the survey's 32 m
    ids = set(bridged["bridge_view_ids"])
    heights = [v.position_enu_m[2] for v in plan.views if v.id in ids]
    assert max(heights) > 12.0
    doc = json.loads((tmp_path / "new" / "visit2" / "next.json").read_text())
    assert doc["status"] == "planned"


def test_without_bridges_the_next_visit_would_not_join(tmp_path: Path) -> None:
    plan, _ = _next(tmp_path / "old", bridge=False)
    graph = plan.quality["view_graph"]
    assert plan.quality["bridges"] == {}
    assert graph["linked_to_earlier"] == 0 and graph["predicted_registered_share"] == 0.0
