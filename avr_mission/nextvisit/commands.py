"""``avr-mission next``: a thin typer command over :func:`stage.next_visit`."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from avr_mission.nextvisit.stage import SHARE_KEYS, NextResult


def visits_rich_table(result: NextResult) -> Table:
    """The per-visit table: photos, and the shares of the visible area after each visit."""
    table = Table(title="visits (shares of the visible area)", title_justify="left")
    heads = {
        "seen": "seen",
        "kappa_ge_t": "≥ t views",
        "q_ge_qstar": "Q ≥ Q*",
        "ok": "t views & Q*",
        "reconstructable": "reconstr.",
    }
    for col in ("visit", "photos", "registered", "so far", *heads.values(), "good"):
        table.add_column(col, justify="left" if col == "visit" else "right")
    for row in result.visits:
        good = row.get("share_good")
        table.add_row(
            f"{row['visit']} {row['name']}",
            str(row["photos"]),
            "-" if row["registered"] is None else str(row["registered"]),
            str(row["photos_so_far"]),
            *(f"{100 * row[f'share_{k}']:.1f} %" for k in SHARE_KEYS),
            "-" if good is None else f"{100 * good:.1f} %",
        )
    return table


def print_next(result: NextResult, console: Console) -> None:
    """What the user sees after ``avr-mission next``."""
    dist = result.quality_now.get("distance") or {}
    if dist and abs(dist["d_m"] - dist["asked_d_m"]) > 1e-6:
        console.print(
            f"distance band: d = {dist['d_m']:.2f} +- {dist['eps_d_m']:.2f} m (the config asks "
            f"{dist['asked_d_m']:.2f} m), from {dist['source']}; the photos are judged and the "
            "new views planned in it"
        )
    console.print(visits_rich_table(result))
    planned = [r for r in result.regions if r["planned"]]
    small = len(result.regions) - len(planned)
    reached = sum(1 for r in planned if r["new_views_seeing"] > 0)
    area = sum(r["area_m2"] for r in planned)
    console.print(
        f"low-quality regions: {len(planned)} of at least the minimum size "
        f"({area:.1f} m²), {small} smaller ones left alone"
        + (f"; {reached} of them seen by the new views" if result.plan_result else "")
    )
    if result.converged:
        console.print(f"[bold green]{result.status}[/]: {result.reason}")
    else:
        console.print(f"[bold]next visit[/]: {result.new_views} new views; {result.reason}")
        from avr_mission.plan.summary import mission_summaries

        if result.tiles is None:
            for line in mission_summaries(result.files):
                console.print(f"  {line}")
        else:
            out = result.files[0].parent if result.files else Path(".")
            for row in result.tiles:
                if not row["views"]:
                    continue
                console.print(
                    f"  tile {row['tile']}: {row['views']} views for {row['regions']} regions "
                    f"({row['area_m2']:.1f} m²), from "
                    + (
                        "its take-off spot"
                        if row["takeoff"]["source"] == "plan"
                        else "the site home"
                    )
                    + " E, N, U = "
                    + ", ".join(f"{v:.1f}" for v in row["home_enu_m"])
                    + " m"
                )
                files = [out / row["folder"] / m for m in row["missions"]]
                for line in mission_summaries(files):
                    console.print(f"    {line}")
            idle = sum(1 for r in result.tiles if not r["views"])
            if idle:
                console.print(f"  {idle} tiles need no new view (no mission)")
    console.print("files: " + ", ".join(str(f) for f in result.files))


def register(app: typer.Typer) -> None:
    @app.command(name="next")
    def next_(
        recon: Annotated[
            Path, typer.Argument(help="Reconstruction folder (the --out of reconstruct).")
        ],
        config: Annotated[
            Path | None,
            typer.Option("--config", "-c", help="Mission config TOML the visits were flown with."),
        ] = None,
        out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("out/next"),
        budget: Annotated[
            int | None, typer.Option("--budget", help="Override next.view_budget (most new views).")
        ] = None,
        no_plot: Annotated[bool, typer.Option("--no-plot", help="Skip plan.png.")] = False,
    ) -> None:
        """Plan the next visit from a reconstruction: new views for its low-quality regions only, or 'converged' and no mission."""  # noqa: E501
        from avr_mission.cli import console
        from avr_mission.config import load_config, replace
        from avr_mission.nextvisit.stage import next_visit

        cfg = load_config(config)
        if budget is not None:
            cfg = replace(cfg, "next", view_budget=budget)
        print_next(next_visit(recon, cfg, out, plot=not no_plot), console)
