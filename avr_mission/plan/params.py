"""The paper's parameters after the config's defaults: d, eps_d, r, Q*, theta range, t, B.

Every method, the memory estimate and the reports read them from here.
"""

from __future__ import annotations

from avr_mission.config import Config


def resolved_params(cfg: Config) -> dict[str, float]:
    """The paper's parameters after defaults: d, eps_d, r, Q*, theta range, t, B."""
    pl = cfg.planning
    d = pl.resolved_distance_m(cfg.camera)
    return {
        "d_m": d,
        "eps_d_m": pl.resolved_tolerance_m(d),
        "r_m": pl.resolved_resolution_m(d),
        "photo_spacing_m": pl.resolved_photo_spacing_m(d),
        "q_star": pl.resolved_quality_threshold(d),
        "theta_min_deg": pl.triangulation_min_deg,
        "theta_max_deg": pl.triangulation_max_deg,
        "t": pl.min_views_per_face,
        "budget": pl.view_budget,
        "gsd_cm": 100.0 * cfg.camera.gsd_m(d),
    }
