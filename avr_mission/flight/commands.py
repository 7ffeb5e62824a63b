"""``avr-mission fly`` and ``avr-mission replay``: thin typer commands over the stages."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def register(app: typer.Typer) -> None:
    """Add ``fly`` and ``replay`` to the CLI."""

    @app.command()
    def fly(
        mission: Annotated[Path, typer.Argument(help="QGroundControl .plan to fly.")],
        sitl: Annotated[
            str | None,
            typer.Option(
                "--sitl",
                help="Fly a simulated vehicle: '--sitl' alone or 'builtin' starts ours at the "
                "planned home; 'px4' starts PX4 SITL from $PX4_DIR (sitl/px4_sitl.sh), or "
                "connects to a running one.",
            ),
        ] = None,
        connect: Annotated[
            str | None,
            typer.Option(
                "--connect",
                help="MAVSDK URL (default flight.connect_url, "
                "udpin://0.0.0.0:14540; serial:///dev/ttyACM0:921600).",
            ),
        ] = None,
        log: Annotated[
            Path | None,
            typer.Option("--log", help="Flight log to write (.mcap); default beside the mission."),
        ] = None,
        config: Annotated[
            Path | None,
            typer.Option("--config", "-c", help="Mission config TOML the plan was made with."),
        ] = None,
        resume: Annotated[
            Path | None,
            typer.Option(
                "--resume",
                help="Flight log of an earlier flight of this mission: fly only the "
                "photos it lacks.",
            ),
        ] = None,
        speed_factor: Annotated[
            float | None,
            typer.Option("--speed-factor", help="Override sim.speed_factor (builtin simulator)."),
        ] = None,
        progress: Annotated[
            bool, typer.Option("--progress/--no-progress", help="Show the progress bar.")
        ] = True,
        scene: Annotated[
            Path | None,
            typer.Option(
                "--scene",
                help="Simulation: the site's true mesh; photos are rendered into the --log "
                "folder (photos/, truth/, photos.json), by the simulated camera with --sitl.",
            ),
        ] = None,
    ) -> None:
        """Fly a mission through MAVSDK, confirm every photo, log everything to MCAP.

        Without --config the site (origin, home) comes from the .plan itself.

        Exit status:
        0 every planned photo confirmed;
        3 photos still missing (the retake or remainder .plan to fly next is printed);
        130 interrupted (Ctrl-C);
        2 bad input or a refusal (one line on stderr);
        1 an unexpected error.
        """
        from avr_mission.cli import console
        from avr_mission.config import load_config, replace
        from avr_mission.errors import ConfigError
        from avr_mission.flight.fly import EXIT_INCOMPLETE
        from avr_mission.flight.fly import fly as fly_stage

        if sitl not in (None, "builtin", "px4"):
            raise ConfigError(f"--sitl {sitl!r}: use 'builtin' or 'px4'")
        cfg = load_config(config)
        if speed_factor is not None:
            cfg = replace(cfg, "sim", speed_factor=speed_factor)
        result = fly_stage(
            mission,
            cfg,
            log_path=log,
            connect_url=connect,
            sitl=sitl,  # type: ignore[arg-type]
            resume_log=resume,
            progress=progress,
            scene=scene,
        )
        console.print(
            f"flight {result.status}: {result.photos_confirmed} of "
            f"{result.photos_planned} photos confirmed; log {result.log_path}"
        )
        for label, path in (
            ("retake mission", result.retake_path),
            ("remainder mission", result.remainder_path),
        ):
            if path is not None:
                console.print(f"{label}: {path}")
        if result.photos_manifest is not None:
            console.print(f"photos: {result.photos_manifest}")
        for name, (before, value) in result.parameters_set.items():
            console.print(
                f"vehicle parameter {name}: {before:g} -> {value:g} for the flight (restored)"
            )
        if result.callback_drops:
            console.print(f"MAVSDK dropped {result.callback_drops} telemetry callbacks")
        if result.status == "interrupted":
            raise typer.Exit(130)
        if result.photos_confirmed < result.photos_planned:
            missing = result.photos_planned - result.photos_confirmed
            where = result.retake_path or result.remainder_path
            console.print(
                f"{missing} photo(s) missing: fly {where} to take them (exit {EXIT_INCOMPLETE})"
            )
            raise typer.Exit(EXIT_INCOMPLETE)

    @app.command()
    def replay(
        log: Annotated[Path, typer.Argument(help="Flight log (.mcap) written by fly.")],
        out: Annotated[
            Path | None,
            typer.Option(
                "--out", "-o", help="Output folder (default <log stem>-replay beside the log)."
            ),
        ] = None,
        plot: Annotated[bool, typer.Option("--plot/--no-plot", help="Write flight.png.")] = True,
    ) -> None:
        """Summarise a flight log against its plan; export the track (GeoJSON, KML, CSV)."""
        from avr_mission.cli import console
        from avr_mission.flight.replay import replay as replay_stage

        out_dir = out if out is not None else log.with_name(f"{log.stem}-replay")
        s = replay_stage(log, out_dir, plot=plot)
        err = "-" if s.max_position_error_m is None else f"{s.max_position_error_m:.2f} m"
        gim = "-" if s.max_gimbal_error_deg is None else f"{s.max_gimbal_error_deg:.2f} deg"
        air = "" if s.airborne_s is None else f" ({s.airborne_s / 60:.1f} min in the air)"
        console.print(
            f"{log}: {'complete' if s.complete_log else 'truncated'} log, "
            f"{s.duration_s:.1f} s{air}, {s.distance_m:.0f} m flown, photos "
            f"{s.photos_taken}/{s.photos_planned} ({s.duplicates} duplicates), max "
            f"error {err}, gimbal {gim}, poses {s.pose_rate_hz:.1f} Hz (max gap "
            f"{s.max_pose_gap_s:.2f} s); wrote {out_dir}"
        )
