"""The grid-like baselines, planned by the survey planner (:mod:`avr_mission.plan.survey`).

- **zigzag**: the nadir lawnmower common flight planners (Pix4D, QGroundControl Survey) fly
  over the scene's footprint at one altitude: the paper's ZigZag.
- **oblique**: the photogrammetry double grid: cross-hatched lines with the camera tilted
  :data:`OBLIQUE_PITCH_DEG` below the horizon, every line flown out and back so each line is
  photographed facing forward and facing backward (four viewing directions in all).

Both fly at the survey altitude of the config (``survey.altitude_m`` or ``survey.gsd_cm``),
raised to clear the proxy's top by ``planning.clearance_m`` where it is lower ("a
predetermined height that fully covers the scene"). With a target count the front and side
overlaps are scaled (:func:`overlaps.match_overlaps`: both gaps between photos by one factor,
so the config's ratio of photo to line spacing stays) until the photo count of the safe views
is within 5 % of it; without one the config's overlaps are flown.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import shapely

from avr_mission import config as cfgmod
from avr_mission.config import Config
from avr_mission.errors import AvrMissionError
from avr_mission.model import Plan
from avr_mission.plan import survey
from avr_mission.plan.baselines.overlaps import count_safe, match_overlaps
from avr_mission.plan.method_base import Candidate, Site, StageTimer

log = logging.getLogger(__name__)

OBLIQUE_PITCH_DEG = -45.0
"""Camera pitch of the oblique double grid, degrees (negative = down)."""


def zigzag(site: Site, cfg: Config, target: int | None, timer: StageTimer) -> Candidate:
    """Nadir lawnmower over the proxy's footprint (see the module docstring)."""
    return _survey_baseline("zigzag", site, cfg, target, timer, -90.0, False, False)


def oblique(site: Site, cfg: Config, target: int | None, timer: StageTimer) -> Candidate:
    """Cross-hatched oblique double grid over the proxy's footprint."""
    return _survey_baseline("oblique", site, cfg, target, timer, OBLIQUE_PITCH_DEG, True, True)


def footprint_en(site: Site) -> np.ndarray:
    """(n, 2) float: the convex hull of the proxy's (east, north) projection."""
    hull = shapely.MultiPoint(np.asarray(site.proxy.vertices)[:, :2]).convex_hull
    return np.asarray(hull.exterior.coords)[:-1]


def _survey_baseline(
    name: str,
    site: Site,
    cfg: Config,
    target: int | None,
    timer: StageTimer,
    pitch_deg: float,
    cross_hatch: bool,
    both_ways: bool,
) -> Candidate:
    home_z = float(site.home_enu_m[2])
    top = float(np.asarray(site.proxy.vertices)[:, 2].max())
    height = survey.flying_height_m(cfg)
    floor = top + cfg.planning.clearance_m
    raised = height < floor
    height = max(height, floor)
    area = footprint_en(site)
    base = cfgmod.replace(
        cfg,
        "survey",
        altitude_m=height - home_z,
        gsd_cm=None,
        pitch_deg=pitch_deg,
        cross_hatch=cross_hatch,
    )

    def planned(front: float, side: float) -> Plan:
        c = cfgmod.replace(base, "survey", front_overlap=front, side_overlap=side)
        return survey.plan_survey(area, c, both_ways=both_ways)

    def count(front: float, side: float) -> int:
        views = planned(front, side).views
        return count_safe(site, np.array([v.position_enu_m for v in views]))

    front, side = cfg.survey.front_overlap, cfg.survey.side_overlap
    why_not = ""
    with timer.stage(f"{name} overlaps"):
        if target is not None:
            try:
                front, side, n, ok = match_overlaps(count, target, front, side)
            except AvrMissionError as exc:
                raise type(exc)(f"--method {name}: {exc}") from None
            if not ok:
                why_not = (
                    f"the closest a {name} grid at {height - home_z:.1f} m comes to "
                    f"{target} photos is {n} (overlaps {front:.2f} / {side:.2f} between 0 "
                    "and 0.95)"
                )
        plan = planned(front, side)
    info: dict[str, Any] = {
        "altitude_above_home_m": height - home_z,
        "altitude_raised_to_clear_proxy": raised,
        "front_overlap": front,
        "side_overlap": side,
        "pitch_deg": pitch_deg,
        "cross_hatch": cross_hatch,
        "both_ways": both_ways,
        "survey": plan.params["survey_resolved"],
    }
    log.info(
        "%s: %d photos at %.1f m, overlaps %.2f / %.2f",
        name,
        len(plan.views),
        height - home_z,
        front,
        side,
    )
    return Candidate(name, plan.views, "fixed", info, stops=plan.waypoints, why_not=why_not)
