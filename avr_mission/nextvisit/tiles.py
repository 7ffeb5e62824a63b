"""``next`` on a tiled site's merged reconstruction: the tile layout and the per-tile split.

A reconstruction made by ``reconstruct --tiles PLAN/plan.json`` records its layout in
``report.json`` ``tiles``: where the tiled plan was (``plan``) and each partition's tile core.
``next`` plans the next visit once over the merged proxy (one search, so the seams are handled
once) and then writes one mission per tile: each new view belongs to the tile whose core holds
its (east, north) position (a view outside every core to the nearest core's, as
:func:`avr_mission.recon.partition.nearest_core` places photos), and each tile's tour takes off
from the tile's take-off spot in the tiled plan (its row's ``home_enu_m``), or from the site
home when the plan is not where the report says.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from avr_mission import __version__
from avr_mission.errors import ReconstructionError
from avr_mission.recon.partition import nearest_core, read_layout

log = logging.getLogger(__name__)

TILED_FORMAT = "avr-mission-tiled-plan"
"""The site plan.json of a tiled next visit (as :data:`plan.tile_site.TILED_FORMAT`)."""


@dataclass
class NextTile:
    """One tile of the layout: its folder name, core and where its flights take off."""

    id: int
    name: str
    ij: tuple[int, int]
    core: tuple[float, float, float, float]
    home_enu_m: tuple[float, float, float]
    takeoff: dict[str, Any] = field(default_factory=dict)
    """``source`` ("plan": the tiled plan's spot for this tile; "site": the site home) and,
    from the plan, the tile whose core holds the spot (``from_tile``) and the plan's own
    ``takeoff.source`` (``plan_source``: "site" where the plan flew the tile from the site
    home)."""


@dataclass
class Tiling:
    """The layout of a tiled reconstruction, as ``next`` reads it."""

    tiles: list[NextTile]
    overlap_m: float
    plan: str | None
    """The tiled plan the take-off spots come from (None: the site home for every tile)."""
    origin: dict[str, Any] | None


def read_tiling(report: dict[str, Any], site_home: Any) -> Tiling | None:
    """The tiles of a tiled reconstruction's ``report.json``, None for an untiled one.

    The layout and take-off spots come from the tiled plan ``report['tiles']['plan']``; when
    that file is gone or unreadable, the layout from the report's partitions and the site home
    for every tile (logged)."""
    rt = report.get("tiles")
    if not isinstance(rt, dict):
        return None
    home = _t3(site_home)
    plan = rt.get("plan")
    if plan is not None and Path(plan).is_file():
        try:
            boxes, overlap, origin = read_layout(Path(plan))
            raw = json.loads(Path(plan).read_text(encoding="utf-8"))
        except (ReconstructionError, OSError, ValueError) as exc:
            log.warning("%s; the tiles take off from the site home", exc)
        else:
            rows = {
                str(r.get("folder", f"tiles/{int(r['id']):03d}")).removeprefix("tiles/"): r
                for r in raw["tiles"]
            }
            tiles = []
            for k, b in enumerate(boxes):
                row = rows.get(b.name, {})
                spot = row.get("home_enu_m")
                takeoff = dict(row.get("takeoff") or {})
                tiles.append(
                    NextTile(
                        int(row.get("id", k)),
                        b.name,
                        b.ij,
                        b.core,
                        _t3(spot) if spot is not None else home,
                        {
                            "source": "plan" if spot is not None else "site",
                            "from_tile": takeoff.get("from_tile"),
                            "plan_source": takeoff.get("source"),
                        },
                    )
                )
            return Tiling(tiles, overlap, str(plan), origin)
    else:
        log.warning(
            "the tiled plan %s (report.json tiles.plan) is not there; the tiles take off from "
            "the site home",
            plan,
        )
    try:
        tiles = [
            NextTile(
                int(p["tile"]) if str(p["tile"]).isdigit() else k,
                str(p["tile"]),
                (k, 0),
                (
                    float(p["core_enu_m"][0]),
                    float(p["core_enu_m"][1]),
                    float(p["core_enu_m"][2]),
                    float(p["core_enu_m"][3]),
                ),
                home,
                {"source": "site", "from_tile": None},
            )
            for k, p in enumerate(rt["partitions"])
        ]
        overlap = float(rt.get("overlap_m", 0.0))
    except (KeyError, TypeError, ValueError, IndexError):
        return None
    return Tiling(tiles, overlap, None, None) if tiles else None


def tile_of(xy: Any, tiling: Tiling) -> NDArray[np.int64]:
    """(n,) index into ``tiling.tiles`` of the tile whose core holds each (east, north) point
    (the nearest core for a point in none)."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return nearest_core(pts, [t.core for t in tiling.tiles])


def site_plan(
    tiling: Tiling,
    rows: list[dict[str, Any]],
    origin: dict[str, Any],
    params: dict[str, Any],
) -> dict[str, Any]:
    """The next visit's site ``plan.json`` (format ``avr-mission-tiled-plan``): the tiles with
    a mission, their take-off spots and the flights in tile order."""
    flights: list[dict[str, Any]] = []
    spots: dict[tuple[float, ...], dict[str, Any]] = {}
    for row in rows:
        for name, secs in zip(row["missions"], row["flight_time_s"], strict=True):
            flights.append(
                {
                    "order": len(flights) + 1,
                    "tile": row["id"],
                    "mission": f"{row['folder']}/{name}",
                    "home_enu_m": row["home_enu_m"],
                    "estimated_flight_time_s": secs,
                }
            )
        key = tuple(round(float(v), 3) for v in row["home_enu_m"])
        spot = spots.setdefault(
            key,
            {
                "spot_enu_m": row["home_enu_m"],
                "found_in": "site"
                if "site" in (row["takeoff"]["source"], row["takeoff"].get("plan_source"))
                else row["takeoff"].get("from_tile"),
                "tiles": [],
            },
        )
        spot["tiles"].append(row["id"])
    return {
        "format": TILED_FORMAT,
        "version": 1,
        "software": f"avr-mission {__version__}",
        "next_visit": True,
        "layout_from": tiling.plan,
        "overlap_m": tiling.overlap_m,
        "home": "plan" if tiling.plan is not None else "site",
        "origin": origin,
        "params": params,
        "views": int(sum(r["views"] for r in rows)),
        "tiles": rows,
        "takeoff_spots": [{**s, "shared": len(s["tiles"]) > 1} for s in spots.values()],
        "flights": flights,
    }


def _t3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
