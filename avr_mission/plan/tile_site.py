"""The site plan of a tiled plan: ``OUT/plan.json`` (format ``avr-mission-tiled-plan``) from
the tiles' summaries, and the table a user sees after it (see :mod:`avr_mission.plan.tiles`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from avr_mission import __version__
from avr_mission.config import Config, config_to_dict
from avr_mission.geo import Origin
from avr_mission.plan import memory
from avr_mission.plan.tile_layout import Tile

TILED_FORMAT = "avr-mission-tiled-plan"
TILED_VERSION = 1
SHARE_KEYS = (
    "share_seen",
    "share_kappa_ge_t",
    "share_reconstructable",
    "share_q_ge_qstar",
    "share_open",
    "share_open_seen",
)


@dataclass
class TiledResult:
    """What a tiled plan wrote."""

    manifest: dict[str, Any]
    out: Path
    files: list[Path]


def manifest(
    tiles: list[Tile],
    summaries: list[dict[str, Any]],
    cfg: Config,
    info: dict[str, Any],
    tile_m: float,
    overlap: float,
    jobs: int,
) -> dict[str, Any]:
    by_id = {t.id: t for t in tiles}
    rows: list[dict[str, Any]] = []
    flights: list[dict[str, Any]] = []
    for s in summaries:
        t = by_id[s["id"]]
        rows.append(
            {
                "id": t.id,
                "ij": list(t.ij),
                "folder": f"tiles/{t.name}",
                "plan": f"tiles/{t.name}/plan.json",
                "core_enu_m": list(t.core),
                "planned_enu_m": list(t.planned),
                "fence_enu_m": list(t.fence),
                **{k: s[k] for k in s if k not in {"id"}},
            }
        )
        for name, secs in zip(s["missions"], s["flight_time_s"], strict=True):
            flights.append(
                {
                    "order": len(flights) + 1,
                    "tile": t.id,
                    "mission": f"tiles/{t.name}/{name}",
                    "home_enu_m": s["home_enu_m"],
                    "estimated_flight_time_s": secs,
                }
            )
    area = np.array([s["core_area_m2"] for s in summaries])
    total = float(area.sum())
    coverage = {
        k: float(sum(s["coverage"][k] * a for s, a in zip(summaries, area, strict=True)) / total)
        if total > 0
        else 0.0
        for k in SHARE_KEYS
    }
    # share_open_seen is a share of the open area, not of all the area
    open_area = np.array(
        [s["coverage"]["share_open"] * a for s, a in zip(summaries, area, strict=True)]
    )
    if open_area.sum() > 0:
        seen = [s["coverage"]["share_open_seen"] for s in summaries]
        coverage["share_open_seen"] = float(np.dot(seen, open_area) / open_area.sum())
    return {
        "format": TILED_FORMAT,
        "version": TILED_VERSION,
        "software": f"avr-mission {__version__}",
        "tile_m": tile_m,
        "overlap_m": overlap,
        "home": cfg.tiles.home,
        "jobs": jobs,
        "origin": Origin.from_site(cfg.site).to_json(),
        "mesh": info,
        "params": config_to_dict(cfg),
        "area_m2": total,
        "views": int(sum(s["views"] for s in summaries)),
        "coverage": coverage,
        "tiles": rows,
        "takeoff_spots": takeoff_spots(summaries),
        "flights": flights,
    }


def takeoff_spots(summaries: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The site's take-off spots and the tiles that fly from each (tiles share a spot when
    a core has no clear ground of its own, or with tiles.home = "site")."""
    spots: dict[tuple[float, ...], dict[str, Any]] = {}
    for s in summaries:
        t = s["takeoff"]
        key = tuple(round(float(v), 3) for v in t["spot_enu_m"])
        row = spots.setdefault(
            key,
            {"spot_enu_m": t["spot_enu_m"], "found_in": t["from_tile"], "tiles": []},
        )
        if t["source"] == "site":
            row["found_in"] = "site"
        row["tiles"].append(s["id"])
    return [{**row, "shared": len(row["tiles"]) > 1} for row in spots.values()]


def memory_report(
    summaries: list[dict[str, Any]], limit: float, holder: float, cut_peak: float, jobs: int
) -> dict[str, Any]:
    """Estimates against measured peaks: this process (``holder``: its estimate, the site
    held; ``cut_peak``: measured after the cut) and the tiles'."""
    gib = memory.GIB
    est = max(float(s["memory_estimate_gib"] or 0.0) for s in summaries)
    peak = max(float(s.get("memory_peak_gib") or 0.0) for s in summaries)
    return {
        "limit_gib": round(limit / gib, 3),
        "site_estimate_gib": round(holder / gib, 3),
        "site_peak_gib": round(cut_peak / gib, 3),
        "tile_estimate_max_gib": round(est, 3),
        "tile_peak_max_gib": round(peak, 3),
        "tiles_over_estimate": sum(
            1
            for s in summaries
            if (s.get("memory_peak_gib") or 0.0) > (s["memory_estimate_gib"] or 0.0)
        ),
        "machine_estimate_gib": round(holder / gib + jobs * est, 3),
    }


def print_tiled_summary(result: TiledResult, console: Any) -> None:
    """The table a user sees after a tiled ``avr-mission plan``: per tile and the site."""
    from rich.table import Table

    m = result.manifest
    t = Table(
        title=f"avr-mission plan: {len(m['tiles'])} tiles of {m['tile_m']:,.0f} m "
        f"(overlap {m['overlap_m']:.1f} m, homes {m['home']}, {m['jobs']} at a time)",
        title_justify="left",
    )
    for col in ("tile", "core E, N (m)", "views", "flights", "seen %", "recon %", "open seen %"):
        t.add_column(col, overflow="fold")
    t.add_column("s", justify="right")
    for row in m["tiles"]:
        c, cov = row["core_enu_m"], row["coverage"]
        t.add_row(
            row["folder"].removeprefix("tiles/"),
            f"{c[0]:,.0f}..{c[2]:,.0f}, {c[1]:,.0f}..{c[3]:,.0f}",
            str(row["views"]),
            str(len(row["missions"])),
            f"{100 * cov['share_seen']:.1f}",
            f"{100 * cov['share_reconstructable']:.1f}",
            f"{100 * cov['share_open_seen']:.1f}",
            f"{row['time_s']:.0f}",
        )
    cov = m["coverage"]
    t.add_row(
        "site",
        f"{m['area_m2']:,.0f} m²",
        str(m["views"]),
        str(len(m["flights"])),
        f"{100 * cov['share_seen']:.1f}",
        f"{100 * cov['share_reconstructable']:.1f}",
        f"{100 * cov['share_open_seen']:.1f}",
        f"{m['timings_s']['total']:.0f}",
        style="bold",
    )
    console.print(t)
    minutes = sum(f["estimated_flight_time_s"] for f in m["flights"]) / 60.0
    console.print(
        f"{len(m['flights'])} flights in battery-swap order (plan.json 'flights'), about "
        f"{minutes:.0f} min in the air; files in {result.out}"
    )
