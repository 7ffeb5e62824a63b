"""``avr-mission demo``: the whole loop in simulation, one command."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from avr_mission.demo.pipeline import DEMO_AREA, DEMO_CONFIG, DEMO_SCENE


def register(app: typer.Typer) -> None:
    @app.command()
    def demo(
        out: Annotated[Path, typer.Option("--out", "-o", help="Demo folder.")] = Path("out/demo"),
        config: Annotated[
            Path, typer.Option("--config", "-c", help="Mission config of the demo.")
        ] = DEMO_CONFIG,
        scene: Annotated[
            Path,
            typer.Option("--scene", help="The site's true mesh (scene.json, DAE, PLY, GLB)."),
        ] = DEMO_SCENE,
        area: Annotated[
            Path, typer.Option("--area", help="Survey area of visit 1 (GeoJSON or KML).")
        ] = DEMO_AREA,
    ) -> None:
        """The whole loop in simulation on the bundled gas station: survey, fly, reconstruct; AVR plan on the proxy, fly, reconstruct; next visit, fly, reconstruct; evaluate; report.md."""  # noqa: E501
        from avr_mission.cli import console
        from avr_mission.demo.pipeline import run_demo

        run = run_demo(out, config, scene, area, console)
        comp = [v["metrics"]["completeness"] for v in run.visits]
        total = sum(s["seconds"] for s in run.stages)
        console.rule("[bold]demo done")
        console.print(
            f"completeness per visit: {' -> '.join(f'{100 * c:.1f} %' for c in comp)}; "
            f"{total / 60:.1f} min in all"
        )
        console.print(
            f"report: {out / 'report.md'} (plots beside it); every stage's folder is under {out}/"
        )
