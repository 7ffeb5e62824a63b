"""``avr-mission sim``: run the simulated PX4 vehicle in the foreground."""

from __future__ import annotations

import signal
import threading
from pathlib import Path
from typing import Annotated

import typer

from avr_mission.errors import ConfigError


def parse_home(text: str) -> tuple[float, float, float]:
    """``"LAT,LON,ALT"`` (degrees, degrees, metres AMSL) -> a tuple.

    Raises
    ------
    ConfigError
        When it is not three numbers or not a valid position.
    """
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ConfigError(
            f"--home {text!r}: expected LAT,LON,ALT (degrees, degrees, metres "
            "AMSL), e.g. 47.3977,8.5456,488"
        ) from None
    if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
        raise ConfigError(
            f"--home {text!r}: latitude must be in [-90, 90] and longitude in [-180, 180]"
        )
    return lat, lon, alt


def register(app: typer.Typer) -> None:
    """Add the ``sim`` command to the CLI."""

    @app.command()
    def sim(
        home: Annotated[
            str, typer.Option("--home", help="Home as LAT,LON,ALT (deg, deg, m AMSL).")
        ] = "47.3977419,8.5455938,488.0",
        port: Annotated[
            int,
            typer.Option(
                "--port",
                help="UDP port on 127.0.0.1 the vehicle streams to (MAVSDK: udpin://0.0.0.0:PORT).",
            ),
        ] = 14540,
        bind_port: Annotated[
            int, typer.Option("--bind-port", help="The vehicle's own UDP port (0 = any free one).")
        ] = 0,
        speed_factor: Annotated[
            float | None,
            typer.Option(
                "--speed-factor", help="Simulated seconds per wall second (sim.speed_factor)."
            ),
        ] = None,
        fault: Annotated[
            list[str] | None,
            typer.Option(
                "--fault",
                help="Inject a fault (repeatable): outage=START_S:DURATION_S, "
                "loss=FRACTION, drop=I[,J..], low-battery=AT_S[:PERCENT], seed=N.",
            ),
        ] = None,
        ekf_ready_s: Annotated[
            float,
            typer.Option("--ekf-ready", help="Sim seconds until position and home are valid."),
        ] = 20.0,
        trigger_latency_s: Annotated[
            float,
            typer.Option(
                "--trigger-latency",
                help="Sim seconds from a photo item to the trigger (PX4: 0.08-0.25).",
            ),
        ] = 0.15,
        config: Annotated[
            Path | None,
            typer.Option(
                "--config", "-c", help="Mission config TOML (its [sim] and [camera] tables)."
            ),
        ] = None,
        render_job: Annotated[
            Path | None,
            typer.Option(
                "--render-job",
                help="Render every photo of the camera from the true mesh (a job file written "
                "by 'fly --scene'); the renders finish before the simulator exits.",
            ),
        ] = None,
    ) -> None:
        """Run the simulated PX4 vehicle and camera until Ctrl-C or SIGTERM.

        Prints one line "sim ready ..." on stdout once it is listening.
        """
        from avr_mission import config as cfgmod
        from avr_mission.sim.faults import parse_faults
        from avr_mission.sim.vehicle import SimVehicle

        cfg = cfgmod.load_config(config)
        if speed_factor is not None:
            cfg = cfgmod.replace(cfg, "sim", speed_factor=speed_factor)
        lat, lon, alt = parse_home(home)
        if not 0 < port < 65536 or not 0 <= bind_port < 65536:
            raise ConfigError(f"--port {port} / --bind-port {bind_port}: not a UDP port")
        faults = parse_faults(fault or [])
        sinks = []
        if render_job is not None:
            from avr_mission.render.sink import sink_from_job

            sinks.append(sink_from_job(render_job))
        stop = threading.Event()
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
        vehicle = SimVehicle(
            cfg.sim,
            lat,
            lon,
            alt,
            target_port=port,
            bind_port=bind_port,
            faults=faults,
            ekf_ready_s=ekf_ready_s,
            trigger_latency_s=trigger_latency_s,
            camera=cfg.camera,
            capture_sinks=sinks,
        )
        try:
            vehicle.start()
            typer.echo(
                f"sim ready port={vehicle.port} target=127.0.0.1:{port} "
                f"home={lat!r},{lon!r},{alt!r} speed_factor={cfg.sim.speed_factor:g}"
            )
            while not stop.wait(0.2):
                if vehicle.error is not None:
                    break
        except KeyboardInterrupt:
            pass
        finally:
            vehicle.stop()
            for sink in sinks:
                typer.echo(f"sim: finishing {sink.pending} queued photo render(s)")
                sink.close()
            signal.signal(signal.SIGTERM, previous)
        if vehicle.error is not None:
            raise vehicle.error
