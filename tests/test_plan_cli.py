"""`avr-mission plan` end to end: real scenes in, plan.json and mission files out; bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import trimesh

from avr_mission import scenes
from avr_mission.cli import main
from avr_mission.config import load_config
from avr_mission.model import Plan
from avr_mission.plan.method_base import evaluate_quality
from avr_mission.plan.safety import safety_limits
from avr_mission.raycast import SceneIndex
from tests.test_mesh import ascii_ply

EXPECTED = {"plan.json", "quality.ply", "plan.png"}
MISSION_FILES = (".plan", ".waypoints", ".kml", ".kmz")


def _write_config(tmp: Path, body: str = "") -> Path:
    path = tmp / "m.toml"
    path.write_text(
        "[planning]\ndistance_m = 8.0\nview_budget = 1500\n"
        "[site]\nhome_enu_m = [-25.0, -25.0, 0.0]\n"
        "[mission]\nflight_time_budget_s = 5000.0\n" + body
    )
    return path


@pytest.fixture(scope="module")
def village_plan(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("village")
    mesh_path = tmp / "village.ply"
    scenes.build_scene("village", seed=1, edge_m=1.5).export(mesh_path)
    out = tmp / "out"
    assert (
        main(["plan", str(mesh_path), "--config", str(_write_config(tmp)), "--out", str(out)]) == 0
    )
    return mesh_path, out


def test_plan_writes_every_artefact(village_plan: tuple[Path, Path]) -> None:
    _, out = village_plan
    names = {p.name for p in out.iterdir()}
    assert names >= EXPECTED
    missions = sorted(n[: -len(".plan")] for n in names if n.endswith(".plan"))
    assert missions in (["mission"], [f"mission_{i}" for i in range(1, len(missions) + 1)])
    assert all(m + ext in names for m in missions for ext in MISSION_FILES)
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
    raw = json.loads((out / "plan.json").read_text())
    for key in ("rectangles", "views", "tour", "quality", "params", "origin", "dropped_views"):
        assert key in raw
    assert raw["params"]["resolved"]["d_m"] == 8.0
    ply = trimesh.load(out / "quality.ply", force="mesh")
    assert len(ply.faces) > 0


def test_tour_visits_every_view_once_home_to_home_within_bound(
    village_plan: tuple[Path, Path],
) -> None:
    _, out = village_plan
    plan = Plan.read(out / "plan.json")
    order = plan.photo_order
    assert sorted(order) == sorted(v.id for v in plan.views)
    assert len(order) == len(set(order))
    climb = plan.params["mission"]["takeoff_altitude_m"]
    home_air = np.asarray(plan.home_enu_m) + np.array([0.0, 0.0, climb])
    assert np.allclose(plan.waypoints[0].position_enu_m, home_air)
    assert np.allclose(plan.waypoints[-1].position_enu_m, home_air)
    tr = plan.tour
    assert tr.length_m <= tr.paper_length_m + 1e-6
    assert tr.length_m <= tr.bound_factor * tr.lower_bound_m


def test_every_view_sees_faces_and_path_is_safe(village_plan: tuple[Path, Path]) -> None:
    mesh_path, out = village_plan
    plan = Plan.read(out / "plan.json")
    cfg = load_config(None)
    from avr_mission import config as cfgmod
    from avr_mission import mesh
    from avr_mission.geo import LocalFrame, Origin
    from avr_mission.plan import safety

    cfg = cfgmod.config_from_dict(
        {
            "planning": {"distance_m": 8.0, "view_budget": 1500},
            "site": {"home_enu_m": [-25.0, -25.0, 0.0]},
        }
    )
    proxy = mesh.prepare_proxy(mesh.load_mesh(mesh_path), 1.5)
    index = SceneIndex(proxy)
    from avr_mission import quality

    pos = np.array([v.position_enu_m for v in plan.views])
    look = np.array([v.look_enu for v in plan.views])
    vis = quality.visibility(
        index, pos, look, cfg.camera, 8.0, cfg.planning.resolved_tolerance_m(8.0)
    )
    assert (np.asarray(vis.sum(axis=0)).ravel() > 0).all(), "a view sees no face"
    limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)))
    assert safety.check_path(index, plan.waypoints, limits) == []
    _, rep = evaluate_quality(index, plan.views, cfg)
    assert rep["share_seen"] > 0.9


# ----------------------------------------------------------------------------- bad input


def _bad_mesh_cases(tmp: Path) -> dict[str, tuple[Path, str]]:
    box = trimesh.creation.box((10, 10, 10))
    nan = box.copy()
    nan.vertices[0] = [np.nan, 0, 0]
    nan_path = tmp / "nan.ply"
    nan_path.write_text(ascii_ply(nan.vertices, nan.faces))
    mm = trimesh.creation.box((20_000, 30_000, 9_000))
    mm_path = tmp / "mm.ply"
    mm.export(mm_path)
    empty = tmp / "empty.ply"
    empty.write_text(
        "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y"
        "\nproperty float z\nelement face 0\nproperty list uchar int vertex_indices"
        "\nend_header\n"
    )
    garbage = tmp / "garbage.stl"
    garbage.write_bytes(b"\x00\x01 this is not a mesh")
    return {
        "missing": (tmp / "nope.ply", "nope.ply"),
        "nan": (nan_path, "nan.ply"),
        "mm": (mm_path, "millimetres"),
        "empty": (empty, "empty.ply"),
        "garbage": (garbage, "garbage.stl"),
    }


@pytest.mark.parametrize("case", ["missing", "nan", "mm", "empty", "garbage"])
def test_bad_meshes_fail_in_one_line_and_write_nothing(
    case: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path, needle = _bad_mesh_cases(tmp_path)[case]
    out = tmp_path / "out"
    assert main(["plan", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.parametrize(
    ("body", "extra", "needle"),
    [
        ("[planning]\ndistance = 5\n", [], "planning.distance: unknown key"),
        ("[planning]\nmin_views_per_face = 1\n", [], "min_views_per_face"),
        ("", ["--distance", "-3"], "distance_m = -3.0"),
        ("[planning]\ntriangulation_min_deg = 30.0\n", [], "triangulation_min_deg"),
    ],
)
def test_bad_configs_fail_in_one_line(
    body: str, extra: list[str], needle: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mesh_path = tmp_path / "box.ply"
    trimesh.creation.box((10, 10, 10)).export(mesh_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text(body)
    out = tmp_path / "out"
    assert main(["plan", str(mesh_path), "--config", str(cfg), "--out", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1, err
    assert not out.exists() or not any(out.iterdir())


def test_home_under_a_roof_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ground = trimesh.creation.box((40.0, 40.0, 0.2))
    canopy = trimesh.creation.box((10.0, 10.0, 0.3))
    canopy.apply_translation((0.0, 0.0, 4.0))
    mesh_path = tmp_path / "canopy.ply"
    trimesh.util.concatenate([ground, canopy]).export(mesh_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text("[site]\nhome_enu_m = [0.0, 0.0, 0.1]\n")
    out = tmp_path / "out"
    assert main(["plan", str(mesh_path), "--config", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "site.home_enu_m" in err and "move home to open ground" in err, err
    assert len(err.splitlines()) == 1
    assert not out.exists() or not any(out.iterdir())


def test_the_summary_names_each_rule_a_view_was_dropped_for() -> None:
    from avr_mission.plan.summary import dropped_by_rule

    reasons = [
        {"reason": "view budget B = 150: displaced by a bridging view (view graph)"},
        {"reason": "view budget B = 150"},
        {"reason": "below min altitude (z = 1.20 < 2.00 m); clearance 0.8 m < 2.0 m"},
    ]
    assert dropped_by_rule(reasons) == {
        "view budget: displaced by a bridging view": 1,
        "view budget": 1,
        "below min altitude": 1,
        "clearance": 1,
    }
