"""The mission config: every key documented, strict loading, one-line errors."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path

import pytest

from avr_mission.config import Config, config_from_dict, load_config, replace
from avr_mission.errors import ConfigError

EXAMPLE = Path(__file__).resolve().parents[1] / "missions" / "example.toml"


def test_example_config_loads_and_documents_every_key() -> None:
    cfg = load_config(EXAMPLE)
    text = EXAMPLE.read_text()
    for section in dataclasses.fields(Config):
        if section.name == "source":
            continue
        assert f"[{section.name}]" in text
        for f in dataclasses.fields(getattr(cfg, section.name)):
            assert re.search(rf"^#?\s*{f.name}\s*=.*#", text, re.M), f"{section.name}.{f.name}"


def test_defaults_are_the_papers() -> None:
    cfg = load_config(None)
    d = cfg.planning.resolved_distance_m(cfg.camera)
    assert cfg.planning.resolved_tolerance_m(d) == pytest.approx((math.sqrt(2) - 1) * d / 2)
    assert cfg.planning.resolved_resolution_m(d) == d
    assert (cfg.planning.triangulation_min_deg, cfg.planning.triangulation_max_deg) == (5, 20)
    assert cfg.planning.min_views_per_face >= 3


@pytest.mark.parametrize(
    ("raw", "needle"),
    [
        ({"planning": {"distnce_m": 3}}, "planning.distnce_m: unknown key"),
        ({"plannin": {}}, "[plannin]: unknown table"),
        ({"planning": {"distance_m": "far"}}, "planning.distance_m: expected a number"),
        ({"planning": {"distance_m": 0}}, "planning.distance_m = 0"),
        ({"planning": {"distance_m": -2.0}}, "must be > 0"),
        (
            {"planning": {"triangulation_min_deg": 20, "triangulation_max_deg": 5}},
            "triangulation_min_deg",
        ),
        ({"planning": {"min_views_per_face": 1}}, "min_views_per_face = 1"),
        ({"planning": {"view_budget": 2}}, "view_budget = 2"),
        ({"planning": {"distance_m": 10, "distance_tolerance_m": 5}}, "above the cap"),
        ({"planning": {"improve_tour": 1}}, "expected true or false"),
        ({"site": {"altitude_reference": "agl"}}, "is not one of"),
        ({"site": {"home_enu_m": [1, 2]}}, "expected 3 values"),
        ({"site": {"geofence_enu_m": [[0, 0], [1, 1]]}}, "at least 3 points"),
        ({"site": {"origin_latitude_deg": 95}}, "origin_latitude_deg"),
    ],
)
def test_bad_values_name_the_key(raw: dict, needle: str) -> None:
    with pytest.raises(ConfigError) as exc:
        config_from_dict(raw, source="m.toml")
    msg = str(exc.value)
    assert needle in msg
    assert msg.startswith("m.toml")
    assert "\n" not in msg


def test_unparsable_and_missing_files(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[planning\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "nope.toml")


def test_gsd_sets_distance_and_overrides_validate() -> None:
    cfg = config_from_dict({"planning": {"gsd_cm": 0.5}})
    d = cfg.planning.resolved_distance_m(cfg.camera)
    assert cfg.camera.gsd_m(d) == pytest.approx(0.005)
    with pytest.raises(ConfigError):
        replace(cfg, "planning", distance_m=-1.0, gsd_cm=None)
