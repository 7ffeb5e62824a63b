"""``avr-mission render``: photos of a flown mission, rendered from the site's true mesh."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add ``render`` to the CLI."""

    @app.command()
    def render(
        log: Annotated[Path, typer.Argument(help="Flight log (.mcap) written by fly.")],
        scene: Annotated[
            Path,
            typer.Option(
                "--scene",
                help="The site's true mesh in metres (PLY, OBJ, GLB, STL, Gazebo DAE, or a "
                "scene.json naming the model and its transform).",
            ),
        ],
        out: Annotated[
            Path | None,
            typer.Option("--out", "-o", help="Visit folder (default: the log's folder)."),
        ] = None,
        config: Annotated[
            Path | None,
            typer.Option(
                "--config",
                "-c",
                help="Mission config TOML for [camera] and [render] (default: the config "
                "recorded in the log).",
            ),
        ] = None,
        width: Annotated[
            int | None, typer.Option("--width", help="Override render.width_px.")
        ] = None,
        height: Annotated[
            int | None, typer.Option("--height", help="Override render.height_px.")
        ] = None,
        progress: Annotated[
            bool, typer.Option("--progress/--no-progress", help="Show the progress bar.")
        ] = True,
    ) -> None:
        """Render every photo of a flight: JPEGs with EXIF/XMP, truth depth and face ids."""
        import json

        from avr_mission.cli import console
        from avr_mission.config import Config, load_config, replace
        from avr_mission.render.visit import read_captures, render_visit

        caps = read_captures(log)
        cfg: Config = (
            load_config(config) if config is not None else caps.config or load_config(None)
        )
        if width is not None or height is not None:
            cfg = replace(
                cfg,
                "render",
                width_px=width or cfg.render.width_px,
                height_px=height or cfg.render.height_px,
            )
        visit = out if out is not None else log.parent
        manifest = render_visit(log, scene, visit, cfg, progress=progress)
        n = len(json.loads(manifest.read_text())["photos"])
        console.print(
            f"rendered {n} photos at {cfg.render.width_px}x{cfg.render.height_px} into "
            f"{visit / 'photos'}; truth maps in {visit / 'truth'}; manifest {manifest}"
        )
