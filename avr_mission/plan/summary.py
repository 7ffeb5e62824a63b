"""The summary a user sees after ``avr-mission plan`` (and ``next``): one rich table."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

from avr_mission.plan import reach
from avr_mission.plan.method_base import PlanResult


def print_summary(result: PlanResult, console: Console) -> None:
    """The summary table a user sees after ``avr-mission plan``."""
    plan, q = result.plan, result.plan.quality
    t = Table(title="avr-mission plan", show_header=False, title_justify="left")
    t.add_column("what", style="bold")
    t.add_column("value")
    prm = plan.params["resolved"]
    t.add_row("method", method_line(plan.method))
    t.add_row(
        "proxy",
        f"{plan.mesh.get('faces', 0):,} faces, {plan.mesh.get('area_m2', 0):,.0f} "
        f"m², remeshed to {len(result.proxy.faces):,} faces",
    )
    t.add_row(
        "parameters",
        f"d = {prm['d_m']:.2f} m (GSD {prm['gsd_cm']:.2f} cm/px), "
        f"eps_d = {prm['eps_d_m']:.2f} m, r = {prm['r_m']:.2f} m, t = {prm['t']}, "
        f"Q* = {prm['q_star']:.4g}, B = {prm['budget']}",
    )
    if q.get("distance_fit"):
        t.add_row("distance", distance_fit_line(q["distance_fit"], prm))
    t.add_row(
        "rectangles", f"{len(plan.rectangles)} (from {plan.params['clusters_used']} clusters)"
    )
    t.add_row(
        "views",
        f"{len(plan.views)}: {len(plan.views) - q['repair_views']} of "
        f"{q['grid_views']} grid views ({len(plan.dropped_views)} dropped) + "
        f"{q['repair_views']} for under-covered faces",
    )
    tr = plan.tour
    t.add_row(
        "tour",
        f"{tr.length_m:,.1f} m (paper construction {tr.paper_length_m:,.1f} m"
        f"{', improved by ' + tr.improved_by if tr.improved_by else ''})",
    )
    t.add_row(
        "l_f / LB", f"{tr.ratio:.2f}  (LB = {tr.lower_bound_m:,.1f} m, bound {tr.bound_factor:.1f})"
    )
    t.add_row(
        "flown path",
        f"{q['flown_path_length_m']:,.1f} m with {q['transit_waypoints']} safety transit points",
    )
    t.add_row(
        "coverage",
        f"seen {100 * q['share_seen']:.1f} %, |kappa| >= t "
        f"{100 * q['share_kappa_ge_t']:.1f} %, Theta in range "
        f"{100 * q['share_theta_in_range']:.1f} % (a pair in range "
        f"{100 * q['share_pair_in_range']:.1f} %), Q >= Q* "
        f"{100 * q['share_q_ge_qstar']:.1f} %, all of these "
        f"{100 * q['share_reconstructable']:.1f} % (area-weighted)",
    )
    t.add_row(
        "visible at all",
        f"{100 * q['share_open']:.1f} % of the area can be seen from "
        f"outside; the plan sees {100 * q['share_open_seen']:.1f} % of that",
    )
    for label, text in reach.summary_rows(q):
        t.add_row(label, text)
    if "view_graph" in q:
        t.add_row("view graph", view_graph_line(q["view_graph"], q.get("bridges") or {}))
    stages = ", ".join(f"{k} {v:.2f}" for k, v in plan.timings_s.items())
    t.add_row("time (s)", stages)
    missions = mission_summaries(result.files)
    if missions:
        t.add_row("missions", "\n".join(missions))
    t.add_row("files", "\n".join(str(f) for f in result.files))
    console.print(t)
    for rule, n in sorted(dropped_by_rule(plan.dropped_views).items()):
        console.print(f"[yellow]dropped[/] {n} view(s): {rule}")


def distance_fit_line(fit: dict[str, Any], resolved: dict[str, Any]) -> str:
    """What ``planning.fit_distance_to_budget`` did: the d asked for, and why it was raised."""
    first = fit["passes"][0]
    return (
        f"raised from d = {fit['asked_d_m']:.2f} m, where {first['safe_views']} safe views "
        f"cover the site, to {fit['d_m']:.2f} m (GSD {resolved['gsd_cm']:.2f} cm/px), where "
        f"{fit['passes'][-1]['safe_views']} do, for B = {resolved['budget']} "
        "(planning.fit_distance_to_budget; raise planning.view_budget to keep d)"
    )


def view_graph_line(graph: dict[str, Any], bridges: dict[str, Any]) -> str:
    """The predicted view-graph figures (which photos SIFT can match) in one line."""
    line = (
        f"{graph.get('components', 0)} component(s) (largest {graph.get('predicted_registered', 0)}"
        f" of {graph.get('views', 0)}), {graph.get('weak_views', 0)} weakly linked view(s) "
        f"(< {graph.get('min_links', 2)} links): predicted registration "
        f"{100 * graph.get('predicted_registered_share', 0.0):.0f} %"
    )
    if graph.get("earlier_photos"):
        line += (
            f"; with {graph['earlier_photos']} photos taken, "
            f"{graph.get('linked_to_earlier', 0)} new photo(s) linked to them"
        )
    if bridges.get("bridges"):
        before = bridges.get("before", {})
        line += (
            f"; {bridges['bridges']} bridging view(s) ({len(bridges.get('displaced_view_ids', []))}"
            f" displaced), before them {before.get('components', '?')} component(s), "
            f"{100 * before.get('predicted_registered_share', 0.0):.0f} %"
        )
    return line


def method_line(method: dict[str, Any]) -> str:
    """The planner and the equal photo count rule, in one line of the summary."""
    name = str(method.get("name", "avr"))
    line = "avr (ours: adaptive viewing rectangles)" if name == "avr" else f"{name} (baseline)"
    target = method.get("target_views")
    if target is not None:
        ok = method.get("count_within_tolerance")
        line += f"; {method.get('views')} views for a target of {target}: " + (
            "within 5 %" if ok else f"NOT within 5 %: {method.get('count_note', '')}"
        )
    return line


def mission_summaries(files: list[Path]) -> list[str]:
    """One line per written mission file: name, photos, items, estimated flight time."""
    from avr_mission.export.qgc import read_plan

    out = []
    for path in files:
        if path.suffix != ".plan":
            continue
        m = read_plan(path)
        minutes = float(m.meta.get("estimatedFlightTime_s", 0.0)) / 60.0
        out.append(
            f"{path.name}: {len(m.photos)} photos, {len(m.items)} items, about {minutes:.1f} min"
        )
    return out


def dropped_by_rule(dropped: list[dict[str, Any]]) -> dict[str, int]:
    """How many dropped views broke each rule ("clearance", "below min altitude", ...).

    A view breaking several rules counts once under each; the full reasons are in plan.json.
    """
    counts: dict[str, int] = {}
    for dv in dropped:
        for part in str(dv["reason"]).split(";"):
            rule = re.sub(r"\(.*?\)|[-+]?\d[\d.]*|[<>=]", " ", part)
            rule = " ".join(w for w in rule.split() if w not in {"m", "z", "B"})
            rule = rule.replace(" :", ":")  # "view budget B = 150: ..." -> "view budget: ..."
            counts[rule] = counts.get(rule, 0) + 1
    return counts
