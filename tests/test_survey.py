"""The lawnmower survey: ground coverage with the requested overlap (image corners projected
independently), headings along the lines, GSD, cross-hatch, inputs, files and the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import shapely
import simplekml
import trimesh

from avr_mission.cli import main
from avr_mission.config import SiteConfig
from avr_mission.errors import MissionValidationError
from avr_mission.export import prepare_missions
from avr_mission.export.validate import validate_plan_file
from avr_mission.geo import LocalFrame, Origin
from avr_mission.model import Plan
from avr_mission.plan.survey import plan_survey, read_area_en, survey_to_dir
from tests.test_export_fixtures import make_config

AREA = np.array([[20.0, 10.0], [140.0, 10.0], [150.0, 90.0], [30.0, 100.0]])
EXAMPLE = Path(__file__).resolve().parents[1] / "missions" / "survey_area.geojson"


def footprints(plan: Plan, cfg, yaws: dict[int, float]) -> list[shapely.Polygon]:
    """Ground polygon of every photo: its four image-corner rays hit z = 0."""
    a = math.tan(math.radians(cfg.camera.hfov_deg) / 2)
    b = math.tan(math.radians(cfg.camera.vfov_deg) / 2)
    out = []
    for v in plan.views:
        h = math.radians(yaws[v.id])
        f = np.array(v.look_enu)
        right = np.array([math.cos(h), -math.sin(h), 0.0])
        up = np.cross(right, f)
        corners = []
        for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            ray = f + sx * a * right + sy * b * up
            t = -v.position_enu_m[2] / ray[2]
            corners.append(np.array(v.position_enu_m)[:2] + t * ray[:2])
        out.append(shapely.Polygon(corners))
    return out


def coverage(polys: list[shapely.Polygon], pts: np.ndarray) -> np.ndarray:
    count = np.zeros(len(pts), dtype=int)
    for poly in polys:
        count += shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
    return count


def sample_area(area: np.ndarray, step_m: float = 4.0) -> np.ndarray:
    poly = shapely.Polygon(area)
    x0, y0, x1, y1 = poly.bounds
    g = np.stack(np.meshgrid(np.arange(x0, x1, step_m), np.arange(y0, y1, step_m)), -1)
    g = g.reshape(-1, 2)
    return g[shapely.contains_xy(poly, g[:, 0], g[:, 1])]


def yaws_of(plan: Plan, cfg) -> dict[int, float]:
    missions, _ = prepare_missions(plan, cfg)
    return {p.view_id: p.yaw_deg for m in missions for p in m.photos}


def test_nadir_survey_covers_the_area_with_the_overlap() -> None:
    cfg = make_config(survey={"altitude_m": 30.0})
    plan = plan_survey(AREA, cfg)
    yaws = yaws_of(plan, cfg)
    count = coverage(footprints(plan, cfg, yaws), sample_area(AREA))
    # 80 % front overlap: 5 photos along, 70 %: 3+ lines across; half of that at the edges
    assert count.min() >= 4
    assert np.median(count) >= 15
    r = plan.params["survey_resolved"]
    assert r["photo_spacing_m"] == pytest.approx(
        0.2 * 2 * 30 * math.tan(math.radians(cfg.camera.vfov_deg / 2))
    )
    assert r["line_spacing_m"] == pytest.approx(0.3 * 2 * 30 * math.tan(math.radians(42.0)))


def test_headings_follow_the_lines_and_lines_follow_the_angle() -> None:
    cfg = make_config(survey={"altitude_m": 30.0, "line_angle_deg": 30.0})
    plan = plan_survey(AREA, cfg)
    yaws = yaws_of(plan, cfg)
    for y in yaws.values():
        assert min(abs((y - 30.0 + 180) % 360 - 180), abs((y - 210.0 + 180) % 360 - 180)) < 1e-6
    assert all(v.position_enu_m[2] == 30.0 for v in plan.views)
    assert {round(y, 6) % 360 for y in yaws.values()} == {30.0, 210.0}


def test_oblique_survey_looks_ahead_and_still_covers() -> None:
    cfg = make_config(survey={"altitude_m": 40.0, "pitch_deg": -60.0, "line_angle_deg": 90.0})
    plan = plan_survey(AREA, cfg)
    yaws = yaws_of(plan, cfg)
    for v in plan.views:
        assert v.pitch_deg == pytest.approx(-60.0)
        assert v.yaw_deg == pytest.approx(yaws[v.id], abs=1e-6)
    count = coverage(footprints(plan, cfg, yaws), sample_area(AREA))
    assert count.min() >= 2


def test_gsd_sets_the_flying_height() -> None:
    cfg = make_config(survey={"gsd_cm": 1.0})
    plan = plan_survey(AREA, cfg)
    r = plan.params["survey_resolved"]
    assert r["gsd_cm"] == pytest.approx(1.0)
    assert r["flying_height_m"] == pytest.approx(0.01 * cfg.camera.focal_px)


def test_cross_hatch_adds_a_pass_at_90_degrees() -> None:
    base = make_config(survey={"altitude_m": 30.0, "line_angle_deg": 0.0})
    hatch = make_config(survey={"altitude_m": 30.0, "line_angle_deg": 0.0, "cross_hatch": True})
    one, two = plan_survey(AREA, base), plan_survey(AREA, hatch)
    headings = {round(y) % 180 for y in yaws_of(two, hatch).values()}
    assert headings == {0, 90}
    assert len(two.views) > 1.5 * len(one.views)
    assert two.params["survey_resolved"]["passes"] == 2


def test_tour_report_and_plan_shape() -> None:
    cfg = make_config(survey={"altitude_m": 30.0})
    plan = plan_survey(AREA, cfg)
    assert plan.rectangles == [] and all(v.rect_id == -1 for v in plan.views)
    assert plan.waypoints[0].position_enu_m == plan.waypoints[-1].position_enu_m == (0, 0, 0)
    assert plan.photo_order == [v.id for v in plan.views]
    t = plan.tour
    assert (t.bound_factor, t.mst_weight_m, t.area_bound_m) == (1.0, 0.0, 0.0)
    assert t.paper_length_m == t.length_m > t.lower_bound_m > 0


def test_survey_to_dir_from_the_example_geojson(tmp_path: Path) -> None:
    cfg = make_config(survey={"altitude_m": 30.0})
    files = survey_to_dir(EXAMPLE, None, cfg, tmp_path)
    assert [f.name for f in files] == [
        "survey.json",
        "mission.plan",
        "mission.waypoints",
        "mission.kml",
        "mission.kmz",
    ]
    plan = Plan.read(files[0])
    q = validate_plan_file(files[1], cfg)
    assert q.photo_view_ids == plan.photo_order
    frame = LocalFrame(Origin.from_site(cfg.site))
    np.testing.assert_allclose(read_area_en(EXAMPLE, frame), AREA, atol=0.01)


def test_kml_area_reads_like_geojson(tmp_path: Path) -> None:
    frame = LocalFrame(Origin.from_site(SiteConfig()))
    g = frame.enu_to_geodetic(np.column_stack([AREA, np.zeros(4)]))
    k = simplekml.Kml()
    k.newpolygon(name="area", outerboundaryis=[(lon, lat) for lat, lon, _ in [*g, g[0]]])
    path = tmp_path / "area.kml"
    k.save(str(path))
    np.testing.assert_allclose(read_area_en(path, frame), AREA, atol=0.01)


def test_mesh_footprint_and_clearance(tmp_path: Path) -> None:
    box = trimesh.creation.box(extents=(20.0, 16.0, 15.0))
    box.apply_translation((60.0, 50.0, 7.5))
    mesh_path = tmp_path / "proxy.ply"
    box.export(mesh_path)
    low = make_config(survey={"altitude_m": 16.0})
    with pytest.raises(MissionValidationError, match=r"reaches 15\.0 m.* at least 17\.0"):
        survey_to_dir(None, mesh_path, low, tmp_path / "low")
    assert not (tmp_path / "low").exists()
    cfg = make_config(survey={"altitude_m": 25.0})
    files = survey_to_dir(None, mesh_path, cfg, tmp_path / "ok")
    plan = Plan.read(files[0])
    yaws = yaws_of(plan, cfg)
    count = coverage(
        footprints(plan, cfg, yaws),
        sample_area(np.array([[50, 42], [70, 42], [70, 58], [50, 58]]), 2.0),
    )
    assert count.min() >= 4


def test_cli_survey_and_export(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg_path = tmp_path / "c.toml"
    cfg_path.write_text("[survey]\naltitude_m = 30.0\n")
    rc = main(["survey", str(EXAMPLE), "--config", str(cfg_path), "--out", str(tmp_path / "s")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "mission.plan" in out and "photos" in out
    rc = main(
        [
            "export",
            str(tmp_path / "s" / "survey.json"),
            "--config",
            str(cfg_path),
            "--out",
            str(tmp_path / "e"),
        ]
    )
    assert rc == 0
    a = json.loads((tmp_path / "s" / "mission.plan").read_text())
    b = json.loads((tmp_path / "e" / "mission.plan").read_text())
    assert a == b
    # a failed check: exit code 2, one line, nothing written
    bad = tmp_path / "bad.toml"
    bad.write_text("[survey]\naltitude_m = 150.0\n")
    rc = main(["survey", str(EXAMPLE), "--config", str(bad), "--out", str(tmp_path / "b")])
    err = capsys.readouterr().err
    assert rc == 2
    assert "above max_altitude_m 120.0" in err and "item 3 (waypoint 1)" in err
    assert not (tmp_path / "b").exists()
