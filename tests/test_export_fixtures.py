"""Shared builders for the export tests: small plans built in code (no test functions here)."""

from __future__ import annotations

import math

import numpy as np

from avr_mission.config import Config, config_from_dict, config_to_dict
from avr_mission.geo import Origin
from avr_mission.model import Plan, TourReport, View, Waypoint


def make_config(**sections: dict[str, object]) -> Config:
    """The default config with some section fields changed (validated)."""
    return config_from_dict({k: v for k, v in sections.items()}, source="<test>")


def look_at(position: np.ndarray, target: np.ndarray) -> tuple[float, float, float]:
    d = np.asarray(target, dtype=float) - np.asarray(position, dtype=float)
    d /= np.linalg.norm(d)
    return (float(d[0]), float(d[1]), float(d[2]))


def ring_plan(
    cfg: Config,
    n_views: int = 12,
    radius_m: float = 25.0,
    z_m: float = 12.0,
    center_en: tuple[float, float] = (40.0, 30.0),
    seed: int = 0,
    extra_views: list[View] | None = None,
) -> Plan:
    """Views on a ring around a point, all looking at it (oblique, pitched down), plus a
    nadir view above the centre; transits between some views; home -> ... -> home."""
    rng = np.random.default_rng(seed)
    cx, cy = center_en
    target = np.array([cx, cy, 2.0])
    views: list[View] = []
    for k in range(n_views):
        a = 2 * math.pi * k / n_views
        z = z_m + float(rng.uniform(-2, 2))
        pos = np.array([cx + radius_m * math.cos(a), cy + radius_m * math.sin(a), z])
        views.append(
            View(k, 0, (float(pos[0]), float(pos[1]), float(pos[2])), look_at(pos, target))
        )
    views.append(View(n_views, 0, (cx, cy, z_m + 10.0), (0.0, 0.0, -1.0)))
    views += extra_views or []
    home = cfg.site.home_enu_m
    wps = [Waypoint(home)]
    for k, v in enumerate(views):
        wps.append(Waypoint(v.position_enu_m, v.id))
        if k % 4 == 3:
            p = v.position_enu_m
            wps.append(Waypoint((p[0] + 1.0, p[1] + 1.0, p[2] + 3.0)))
    wps.append(Waypoint(home))
    pts = np.array([w.position_enu_m for w in wps])
    length = float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())
    tour = TourReport(
        length_m=length,
        lower_bound_m=length / 2,
        paper_length_m=length,
        bound_factor=18.0,
        mst_weight_m=length / 2,
        area_bound_m=0.0,
    )
    return Plan(
        rectangles=[],
        views=views,
        waypoints=wps,
        tour=tour,
        origin=Origin.from_site(cfg.site).to_json(),
        home_enu_m=home,
        params=config_to_dict(cfg),
    )
