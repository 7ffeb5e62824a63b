"""The ``avr-mission`` command line: a thin layer over the stage functions.

Every command loads its inputs, calls one stage, and prints a summary. Errors derived from
:class:`AvrMissionError` become one line on stderr and exit code 2 (``--debug`` shows the
traceback); anything else is a bug and exits 1.
"""

from __future__ import annotations

import importlib
import importlib.util
import logging
import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from avr_mission import __version__
from avr_mission.errors import AvrMissionError

app = typer.Typer(
    name="avr-mission",
    help="Plan, fly and close the loop on drone photo missions for 3D reconstruction "
    "(adaptive viewing rectangles, PX4 through MAVSDK).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
# soft_wrap: a line longer than the terminal is left whole for the terminal to wrap, never
# broken by rich, so a path in it ("fly .../f.retake.plan") can be copied as it is
console = Console(stderr=False, soft_wrap=True)
err_console = Console(stderr=True, soft_wrap=True)

_DEBUG = {"on": False}

# Modules that add their commands to the app (each has ``register(app)``).
COMMAND_MODULES = (
    "avr_mission.export.commands",
    "avr_mission.flight.commands",
    "avr_mission.sim.commands",
    "avr_mission.render.commands",
    "avr_mission.recon.commands",
    "avr_mission.nextvisit.commands",
    "avr_mission.demo.commands",
)


def _version(value: bool) -> None:
    if value:
        console.print(f"avr-mission {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks and debug logs.")] = False,
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Show info logs.")] = False,
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    _DEBUG["on"] = debug
    level = logging.DEBUG if debug else logging.INFO if verbose else logging.WARNING
    from rich.logging import RichHandler

    from avr_mission.logs import SayOnce

    handler = RichHandler(console=err_console, show_path=debug)
    handler.addFilter(SayOnce())  # a worker process loading the same file warns again

    logging.basicConfig(
        level=level,
        format="%(message)s",
        datefmt="[%X]",
        handlers=[handler],
    )


@app.command()
def plan(
    mesh: Annotated[
        Path,
        typer.Argument(
            help="Proxy mesh: PLY, OBJ, STL, GLB in local ENU metres, z up; or a COLLADA DAE "
            "in its own <unit> and <up_axis>."
        ),
    ],
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Mission config TOML (missions/*.toml).")
    ] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output folder.")] = Path("out/plan"),
    distance_m: Annotated[
        float | None, typer.Option("--distance", help="Override planning.distance_m (d, metres).")
    ] = None,
    budget: Annotated[
        int | None, typer.Option("--budget", help="Override planning.view_budget (B).")
    ] = None,
    no_plot: Annotated[bool, typer.Option("--no-plot", help="Skip plan.png.")] = False,
    scale: Annotated[
        float | None,
        typer.Option(
            "--scale",
            help="Metres per mesh unit (0.001 for mm, 0.0254 for inches); sets mesh.scale.",
        ),
    ] = None,
    tile_m: Annotated[
        float | None,
        typer.Option("--tile-m", help="Plan the site in square tiles of this side (metres)."),
    ] = None,
    jobs: Annotated[
        int | None, typer.Option("--jobs", "-j", help="Tiles planned in parallel (tiles.jobs).")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="Plan the tiles on the running Dask cluster at this address "
            "(tcp://HOST:8786; cluster.scheduler); default: an embedded local cluster.",
        ),
    ] = None,
    method: Annotated[
        str,
        typer.Option(
            "--method",
            help="Planner: avr (ours, adaptive viewing rectangles), or a baseline: zigzag, "
            "oblique, structure-scan, uniform-grid, gvs.",
        ),
    ] = "avr",
    views: Annotated[
        int | None,
        typer.Option("--views", help="Target photo count (equal photo count, within 5 %)."),
    ] = None,
    match: Annotated[
        Path | None,
        typer.Option("--match", help="Take the target photo count from this plan.json."),
    ] = None,
) -> None:
    """Plan views and a safe tour on a proxy mesh; write plan.json, quality.ply, plan.png and the mission files (.plan, .waypoints, .kml, .kmz); large sites in tiles (tiles/NN/)."""  # noqa: E501
    from avr_mission import config as cfgmod
    from avr_mission.errors import ConfigError
    from avr_mission.plan import tiles
    from avr_mission.plan.pipeline import METHODS, target_from_plan
    from avr_mission.plan.summary import print_summary
    from avr_mission.plan.tile_site import print_tiled_summary

    if method not in METHODS:
        raise ConfigError(f"--method {method!r}: choose one of {', '.join(METHODS)}")
    if views is not None and match is not None:
        raise ConfigError("give --views or --match, not both")
    target = target_from_plan(match) if match is not None else views

    cfg = cfgmod.load_config(config)
    if scale is not None:
        cfg = cfgmod.replace(cfg, "mesh", scale=scale)
    if jobs is not None:
        cfg = cfgmod.replace(cfg, "tiles", jobs=jobs)
    if scheduler is not None:
        cfg = cfgmod.replace(cfg, "cluster", scheduler=scheduler)
    changes: dict[str, object] = {}
    if distance_m is not None:
        changes["distance_m"] = distance_m
        changes["gsd_cm"] = None
    if budget is not None:
        changes["view_budget"] = budget
    if changes:
        cfg = cfgmod.replace(cfg, "planning", **changes)
    result = tiles.plan_site(
        mesh,
        cfg,
        out,
        tile_m=tile_m,
        plot=not no_plot,
        console=err_console,
        method=method,
        target_views=target,
    )
    if isinstance(result, tiles.TiledResult):
        print_tiled_summary(result, console)
    else:
        print_summary(result, console)


def _register_commands() -> None:
    for name in COMMAND_MODULES:
        if importlib.util.find_spec(name) is None:  # module still being written
            continue
        importlib.import_module(name).register(app)


_register_commands()


SITL_KINDS = ("builtin", "px4")


def _bare_sitl(argv: list[str]) -> list[str]:
    """``fly ... --sitl`` without a kind means ``--sitl builtin`` (typer has no optional values)."""
    out: list[str] = []
    for i, arg in enumerate(argv):
        out.append(arg)
        if arg == "--sitl" and (i + 1 == len(argv) or argv[i + 1] not in SITL_KINDS):
            out.append("builtin")
    return out


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    argv = _bare_sitl(list(sys.argv[1:] if argv is None else argv))
    try:
        # standalone mode: typer prints usage errors itself and exits 2
        app(args=argv, prog_name="avr-mission")
    except SystemExit as exc:
        code = exc.code
        return code if isinstance(code, int) else (0 if code is None else 1)
    except AvrMissionError as exc:
        if _DEBUG["on"]:
            raise
        err_console.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
        return 2
    except KeyboardInterrupt:
        err_console.print("interrupted")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
