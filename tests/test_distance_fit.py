"""planning.fit_distance_to_budget: a budget far below what the site needs at d raises d.

Thinned to B, a grid that needs several times B views keeps islands of views that share no
photo content (the benchmark's village: three models); planned again from a larger d, the
kept views cover the site and join up. Real planner, small synthetic site."""

from __future__ import annotations

import trimesh

from avr_mission.config import config_from_dict
from avr_mission.plan.avr_plan import BUDGET_FIT_SLACK, fitted_config, plan_views
from avr_mission.plan.params import resolved_params
from avr_mission.plan.summary import distance_fit_line


def _site() -> trimesh.Trimesh:
    ground = trimesh.creation.box(extents=(30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box(extents=(6.0, 6.0, 4.0))
    house.apply_translation((0.0, 0.0, 2.0))
    return trimesh.util.concatenate([ground, house])


def _config(budget: int, fit: bool) -> object:
    return config_from_dict(
        {
            "camera": {"image_width_px": 640, "image_height_px": 480, "hfov_deg": 84.0},
            "planning": {
                "distance_m": 6.0,
                "clearance_m": 1.0,
                "min_altitude_m": 0.5,
                "max_altitude_m": 30.0,
                "view_budget": budget,
                "fit_distance_to_budget": fit,
            },
            "site": {"home_enu_m": [-12.0, -12.0, 0.0]},
            "matching": {"bridge": False},
        },
        source="<test>",
    )


def test_a_budget_far_too_small_for_d_raises_d_until_the_views_fit() -> None:
    result = plan_views(_site(), _config(20, fit=True))
    q = result.plan.quality
    fit = q["distance_fit"]
    passes = fit["passes"]
    assert fit["asked_d_m"] == 6.0 and fit["d_m"] > 6.0
    assert passes[0]["d_m"] == 6.0 and passes[0]["safe_views"] > (1 + BUDGET_FIT_SLACK) * 20
    assert passes[-1]["d_m"] == round(fit["d_m"], 3)
    assert passes[-1]["safe_views"] <= (1 + BUDGET_FIT_SLACK) * 20 or len(passes) == 4
    assert len(result.plan.views) <= 20
    resolved = result.plan.params["resolved"]
    assert resolved["d_m"] == fit["d_m"]  # the plan's own parameters are the raised ones
    line = distance_fit_line(fit, resolved)
    assert "raised from d = 6.00 m" in line and "planning.view_budget" in line


def test_without_the_fit_d_stays_and_the_grid_is_thinned() -> None:
    result = plan_views(_site(), _config(20, fit=False))
    assert "distance_fit" not in result.plan.quality
    assert result.plan.params["resolved"]["d_m"] == 6.0
    assert len(result.plan.views) <= 20
    assert any("view budget" in d["reason"] for d in result.plan.dropped_views)


def test_a_budget_that_holds_the_grid_keeps_d() -> None:
    result = plan_views(_site(), _config(2000, fit=True))
    assert "distance_fit" not in result.plan.quality
    assert result.plan.params["resolved"]["d_m"] == 6.0


def test_fitted_config_is_the_d_plan_fits() -> None:
    """``next`` without a visit that says its band takes the d ``plan`` would fit."""
    cfg = _config(20, fit=True)
    fitted, fit = fitted_config(_site(), cfg)
    planned = plan_views(_site(), cfg).plan
    assert fit is not None and fit == planned.quality["distance_fit"]
    assert resolved_params(fitted)["d_m"] == planned.params["resolved"]["d_m"] > 6.0
    kept, none = fitted_config(_site(), _config(2000, fit=True))
    assert none is None and resolved_params(kept)["d_m"] == 6.0
