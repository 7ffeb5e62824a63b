"""``avr-mission survey`` and ``avr-mission export``: thin typer commands over the stages."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table

from avr_mission.config import Config
from avr_mission.export.qgc import QgcMission, read_plan
from avr_mission.export.validate import PathCheck, flown_path
from avr_mission.geo import LocalFrame, Origin


def summary_table(title: str, files: list[Path]) -> Table:
    """Photos, items, length and estimated time of each written mission, and the files."""
    table = Table(title=title)
    for col in ("mission", "photos", "items", "length m", "est. time s"):
        table.add_column(col, justify="right" if col != "mission" else "left")
    total_photos, total_t = 0, 0.0
    for p in files:
        if p.suffix != ".plan":
            continue
        q = read_plan(p)
        length = _length_m(q)
        t = float(q.meta.get("estimatedFlightTime_s", float("nan")))
        total_photos += len(q.photos)
        total_t += t
        table.add_row(p.name, str(len(q.photos)), str(len(q.items)), f"{length:.0f}", f"{t:.0f}")
    table.add_row("all", str(total_photos), "", "", f"{total_t:.0f}", style="bold")
    table.caption = "files: " + ", ".join(p.name for p in files)
    return table


def _length_m(q: QgcMission) -> float:
    """3D length of a mission's flown path (take-off point to the last waypoint), metres."""
    home = q.home_lat_lon_amsl
    frame = LocalFrame(Origin(home[0], home[1], home[2]))
    path, _ = flown_path(q.items, home, frame)
    return float(np.linalg.norm(np.diff(path.enu_m, axis=0), axis=1).sum())


def proxy_path_check(mesh_path: Path, cfg: Config) -> PathCheck:
    """The planner's clearance check (safety.check_path) on a proxy mesh, as a path check."""
    from avr_mission import mesh
    from avr_mission.model import Waypoint
    from avr_mission.plan import safety
    from avr_mission.plan.safety import safety_limits
    from avr_mission.raycast import SceneIndex

    index = SceneIndex(mesh.load_mesh(mesh_path))
    limits = safety_limits(cfg, LocalFrame(Origin.from_site(cfg.site)))

    def check(enu: NDArray[np.float64]) -> list[tuple[int, str]]:
        wps = [Waypoint((float(p[0]), float(p[1]), float(p[2]))) for p in enu]
        return safety.check_path(index, wps, limits)

    return check


def register(app: typer.Typer) -> None:
    """Add ``survey`` and ``export`` to the CLI."""

    @app.command()
    def survey(
        area: Annotated[
            Path | None,
            typer.Argument(
                help="Survey polygon: GeoJSON or KML in WGS84 lon/lat (omit with --mesh)."
            ),
        ] = None,
        mesh: Annotated[
            Path | None,
            typer.Option(
                "--mesh",
                help="Proxy mesh: its footprint is the area (unless AREA is given) and "
                "the survey must clear its top by planning.clearance_m.",
            ),
        ] = None,
        config: Annotated[
            Path | None,
            typer.Option("--config", "-c", help="Mission config TOML (missions/*.toml)."),
        ] = None,
        out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path(
            "out/survey"
        ),
        altitude_m: Annotated[
            float | None,
            typer.Option("--altitude", help="Override survey.altitude_m (metres above home)."),
        ] = None,
        cross_hatch: Annotated[
            bool | None,
            typer.Option("--cross-hatch/--no-cross-hatch", help="Override survey.cross_hatch."),
        ] = None,
    ) -> None:
        """Plan the first visit, a lawnmower survey; write survey.json and the mission files (.plan, .waypoints, .kml, .kmz)."""  # noqa: E501
        from avr_mission.cli import console
        from avr_mission.config import load_config, replace
        from avr_mission.plan.survey import survey_to_dir

        cfg = load_config(config)
        changes: dict[str, object] = {}
        if altitude_m is not None:
            changes.update(altitude_m=altitude_m, gsd_cm=None)
        if cross_hatch is not None:
            changes["cross_hatch"] = cross_hatch
        if changes:
            cfg = replace(cfg, "survey", **changes)
        files = survey_to_dir(area, mesh, cfg, out)
        _print(console, "survey", files)

    @app.command("export")
    def export_cmd(
        plan_json: Annotated[Path, typer.Argument(help="plan.json (or survey.json) to export.")],
        config: Annotated[
            Path | None,
            typer.Option("--config", "-c", help="Mission config TOML the plan was made with."),
        ] = None,
        out: Annotated[
            Path | None, typer.Option("--out", "-o", help="Output folder; default beside the plan.")
        ] = None,
        mesh: Annotated[
            Path | None,
            typer.Option(
                "--mesh",
                help="Proxy mesh the plan was made on: checks clearance of every leg "
                "(recommended; without it only altitude, geofence, items and "
                "time are checked).",
            ),
        ] = None,
    ) -> None:
        """Re-write the mission files of a plan (validated first; nothing written on failure)."""
        from avr_mission.cli import console
        from avr_mission.config import load_config
        from avr_mission.export import write_missions
        from avr_mission.model import Plan

        cfg = load_config(config)
        plan = Plan.read(plan_json)
        check = proxy_path_check(mesh, cfg) if mesh is not None else None
        if check is None:
            console.print("[yellow]no --mesh: clearance to the proxy is not checked[/]")
        files = write_missions(
            plan, cfg, out if out is not None else plan_json.parent, path_check=check
        )
        _print(console, "export", files)


def _print(console: Console, title: str, files: list[Path]) -> None:
    console.print(summary_table(title, files))
