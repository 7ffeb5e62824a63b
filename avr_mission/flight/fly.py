"""``fly``: one stage, a ``.plan`` in, a flight log (MCAP) out.

Order of work: read and validate the mission (nothing is connected when it fails), open the log
(an unwritable path fails before anything flies), start the simulated vehicle for
``sitl="builtin"``, then run the :class:`~avr_mission.flight.executor.Executor`. Missing photos
that were not re-flown go to ``<log>.retake.plan``; photos left by a return (low battery,
Ctrl-C, lost link) to ``<log>.remainder.plan``. Both follow the planned route from home.
"""

from __future__ import annotations

import asyncio
import contextlib
import ctypes
import dataclasses
import datetime as dt
import json
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from avr_mission import __version__
from avr_mission.config import Config, config_to_dict
from avr_mission.errors import FlightLogError, MissionValidationError, VehicleError
from avr_mission.fileio import atomic_write_text
from avr_mission.flight import retake
from avr_mission.flight.captures import PhotoTracker
from avr_mission.flight.executor import Executor
from avr_mission.flight.items import (
    MissionFile,
    PlannedPhoto,
    check_items,
    planned_photos,
    read_mission,
    write_mission,
)
from avr_mission.flight.log import FlightLogWriter, read_flight_log
from avr_mission.flight.mavitems import LegPlan
from avr_mission.flight.schemas import METADATA_NAME, RESULT_METADATA_NAME
from avr_mission.geo import LocalFrame, Origin

logger = logging.getLogger(__name__)

SIM_READY_TIMEOUT_S = 30.0
RENDER_DRAIN_TIMEOUT_S = 3600.0
"""How long the simulator may take after the flight to finish its queued photo renders."""
PR_SET_PDEATHSIG = 1


@dataclass
class FlightResult:
    """What a flight achieved."""

    status: str
    """"complete" (every planned photo confirmed), "incomplete", "interrupted", "low_battery",
    "link_lost"."""
    log_path: Path
    photos_planned: int
    photos_confirmed: int
    """Planned photos with a good photo, this flight and the ones it resumes."""
    missing_view_ids: list[int | None] = field(default_factory=list)
    retake_path: Path | None = None
    remainder_path: Path | None = None
    retake_rounds: int = 0
    link_outages_s: list[float] = field(default_factory=list)
    upload_s: list[float] = field(default_factory=list)
    duration_s: float = 0.0
    states: list[str] = field(default_factory=list)
    photos_manifest: Path | None = None
    """The visit folder's photos.json, when photos were rendered (``scene``)."""
    callback_drops: int = 0
    """Telemetry callbacks MAVSDK dropped ("Dropping subscription callbacks")."""
    parameters_set: dict[str, tuple[float, float]] = field(default_factory=dict)
    """Vehicle parameters the executor changed for the flight: name -> (before, flown with);
    each was restored afterwards (see the log's /events)."""
    home_amsl_m: float | None = None
    """The home altitude the vehicle flew relative altitudes against (HOME_POSITION)."""


def default_log_path(mission_path: str | Path) -> Path:
    """``<mission folder>/<mission stem>-flight-YYYYmmdd-HHMMSS.mcap``."""
    p = Path(mission_path)
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return p.with_name(f"{p.stem}-flight-{stamp}.mcap")


def mission_band(mission: MissionFile) -> dict[str, float] | None:
    """The mission file's ``avrMission.distanceBand`` (the d +- eps_d its views were planned
    in; None for a survey or a file another tool wrote), as the log records it for ``next``."""
    avr = mission.raw.get("avrMission")
    band = avr.get("distanceBand") if isinstance(avr, dict) else None
    return dict(band) if isinstance(band, dict) else None


def taken_in_log(log_path: str | Path, mission: MissionFile) -> set[int]:
    """Original photo indices confirmed by a flight log (and the logs it resumed).

    Raises
    ------
    FlightLogError
        When the log belongs to another mission file.
    """
    log = read_flight_log(log_path)
    meta = log.metadata.get(METADATA_NAME)
    if meta is None:
        raise FlightLogError(
            f"{log_path}: no avr-mission flight metadata; --resume needs a log "
            "written by 'avr-mission fly'"
        )
    if meta.get("mission_sha256") != mission.sha256:
        raise FlightLogError(
            f"{log_path}: flown with another mission (sha256 "
            f"{str(meta.get('mission_sha256'))[:12]}..., this one "
            f"{mission.sha256[:12]}...); resume with the same .plan"
        )
    taken = {int(i) for i in meta.get("previously_taken", [])}
    for _, cap in log.topic("/camera/capture"):
        if cap.get("status") == "ok" and cap.get("planned_photo") is not None:
            taken.add(int(cap["planned_photo"]))
    return taken


def _faults_to_specs(faults: Any) -> list[str]:
    specs: list[str] = []
    if faults is None:
        return specs
    if faults.link_outage is not None:
        specs.append(f"outage={faults.link_outage[0]}:{faults.link_outage[1]}")
    if faults.packet_loss:
        specs.append(f"loss={faults.packet_loss}")
    if faults.drop_triggers:
        specs.append("drop=" + ",".join(str(i) for i in faults.drop_triggers))
    if faults.low_battery_at_s is not None:
        specs.append(f"low-battery={faults.low_battery_at_s}:{faults.low_battery_percent}")
    if faults.seed:
        specs.append(f"seed={faults.seed}")
    return specs


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _die_with_parent() -> None:  # pragma: no cover (runs in the child)
    """Linux: the simulator gets SIGTERM when the executor dies, even by SIGKILL."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def start_builtin_sim(
    mission: MissionFile,
    cfg: Config,
    faults: Any = None,
    output: Path | None = None,
    render_job: Path | None = None,
) -> tuple[subprocess.Popen[bytes], str]:
    """Start ``avr-mission sim`` at the mission's planned home on a free port.

    Its output goes to ``output`` (default a temporary file). ``render_job``: the simulated
    camera renders its photos (``avr_mission.render.sink``). Returns the process and the
    MAVSDK URL to connect to.

    Raises
    ------
    VehicleError
        When the simulator does not print "sim ready" in time.
    """
    port = _free_udp_port()
    home = f"{mission.home_lat_deg!r},{mission.home_lon_deg!r},{mission.home_alt_amsl_m!r}"
    cmd = [
        sys.executable,
        "-m",
        "avr_mission.cli",
        "sim",
        "--home",
        home,
        "--port",
        str(port),
        "--speed-factor",
        repr(cfg.sim.speed_factor),
    ]
    out = output if output is not None else Path(tempfile.mkstemp(suffix=".sim.log")[1])
    sim_toml = out.with_suffix(".toml")
    atomic_write_text(sim_toml, _sim_tables_toml(cfg))  # the config's [sim] and [camera]
    cmd += ["--config", str(sim_toml)]
    for spec in _faults_to_specs(faults):
        cmd += ["--fault", spec]
    if render_job is not None:
        cmd += ["--render-job", str(render_job)]
    logger.info("starting the simulated vehicle: %s", " ".join(cmd))
    with open(out, "wb") as sink:
        proc = subprocess.Popen(
            cmd,
            stdout=sink,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )
    deadline = time.monotonic() + SIM_READY_TIMEOUT_S
    while time.monotonic() < deadline:
        text = out.read_text(errors="replace")
        if "sim ready" in text:
            return proc, f"udpin://127.0.0.1:{port}"
        if proc.poll() is not None:
            lines = [ln for ln in text.strip().splitlines() if ln.strip()]
            last = lines[-1] if lines else f"exit code {proc.returncode}"
            raise VehicleError(f"the simulated vehicle did not start ({last})")
        time.sleep(0.05)
    stop_sim(proc)
    raise VehicleError(
        f"the simulated vehicle printed no 'sim ready' within {SIM_READY_TIMEOUT_S:g} s (see {out})"
    )


def _sim_tables_toml(cfg: Config) -> str:
    """The [sim] and [camera] tables of ``cfg`` as TOML (numbers, booleans, strings, lists)."""
    lines: list[str] = []
    for table in ("sim", "camera"):
        lines.append(f"[{table}]")
        for f in dataclasses.fields(getattr(cfg, table)):
            value = getattr(getattr(cfg, table), f.name)
            if value is not None:
                lines.append(f"{f.name} = {json.dumps(value)}")
    return "\n".join(lines) + "\n"


def stop_sim(proc: subprocess.Popen[Any], timeout_s: float = 10.0) -> None:
    """SIGTERM, then SIGKILL after ``timeout_s`` (longer while it finishes photo renders)."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


def _validate(mission_path: Path, cfg: Config) -> None:
    """The exporter's checks (altitude limits, geofence, layout, home) when available."""
    try:
        from avr_mission.export.validate import validate_plan_file
    except ImportError:  # pragma: no cover (the exporter is part of the package)
        return
    validate_plan_file(mission_path, cfg)


class _Progress:
    """A rich progress bar for items, photos and the ETA."""

    def __init__(self) -> None:
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self.bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=False,
        )
        self.items = self.bar.add_task("items ", total=None)
        self.photos = self.bar.add_task("photos", total=None)

    def __call__(self, current: int, total: int, confirmed: int, planned: int) -> None:
        self.bar.update(self.items, completed=max(current, 0), total=total or None)
        self.bar.update(self.photos, completed=confirmed, total=planned)


EXIT_INCOMPLETE = 3
"""Exit status of ``fly`` when the flight ended with planned photos still missing (the retake
or remainder mission file is named on stdout and in the log's result metadata)."""


def config_for_plan(cfg: Config, mission: MissionFile) -> Config:
    """``cfg`` with its site taken from the mission file itself: origin ``avrMission.origin``
    (else the planned home) and home at ``plannedHomePosition``. For ``fly PLAN`` without
    ``--config``: the file is the truth about where it was planned."""
    import dataclasses as dc

    from avr_mission.config import validate

    o = mission.origin
    frame = LocalFrame(o)
    home = frame.latlon_amsl_to_enu(
        [mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_amsl_m]
    )[0]
    site = dc.replace(
        cfg.site,
        origin_latitude_deg=o.latitude_deg,
        origin_longitude_deg=o.longitude_deg,
        origin_height_m=o.height_ellipsoid_m,
        origin_height_datum="ellipsoid",
        geoid_separation_m=o.geoid_separation_m,
        home_enu_m=(float(home[0]), float(home[1]), float(home[2])),
    )
    return validate(dc.replace(cfg, site=site, source=f"{mission.path} (no --config)"))


def fly(
    mission_path: str | Path,
    cfg: Config,
    log_path: str | Path | None = None,
    connect_url: str | None = None,
    sitl: Literal["builtin", "px4"] | None = None,
    resume_log: str | Path | None = None,
    faults: Any = None,
    progress: bool = False,
    scene: str | Path | None = None,
) -> FlightResult:
    """Fly a ``.plan`` and write its flight log.

    Parameters
    ----------
    mission_path
        QGroundControl ``.plan`` in the layout of ``docs/ARCHITECTURE.md``.
    cfg
        The mission config the plan was made with (site, limits, flight, sim sections); the
        defaults (no ``--config``) take the site from the file (:func:`config_for_plan`).
    log_path
        The ``.mcap`` to write; default :func:`default_log_path`.
    connect_url
        MAVSDK URL; default ``cfg.flight.connect_url``. Ignored with ``sitl="builtin"``.
    sitl
        "builtin": start the simulated vehicle at the planned home (and stop it at the end);
        "px4": a PX4 SITL the user started (``sitl/``), on the default URL.
    resume_log
        A log of an earlier flight of the same mission: fly only the photos it lacks.
    faults
        :class:`avr_mission.sim.faults.Faults` for the builtin simulator (tests).
    progress
        Show a rich progress bar on stderr.
    scene
        The site's true mesh (simulation): photos are rendered into the log's folder, which
        becomes a visit folder (``avr_mission.render``). With ``sitl="builtin"`` the simulated
        camera renders each photo as it is taken; otherwise they are rendered from the log
        after the flight. Both give the same files.

    Raises
    ------
    MissionFormatError, MissionValidationError
        The mission cannot be read or breaks a rule (nothing was connected).
    FlightLogError
        The log cannot be written, or ``resume_log`` is not a log of this mission.
    VehicleError
        The vehicle is unreachable or refused something; it is left disarmed (or returning).
    """
    mission_path = Path(mission_path)
    mission = read_mission(mission_path)
    if cfg.source == "<defaults>":
        cfg = config_for_plan(cfg, mission)
    photos = planned_photos(mission.items, mission.view_ids, where=str(mission_path))
    check_items(mission.items, str(mission_path), cfg.mission.max_items)
    _validate(mission_path, cfg)
    if not photos:
        raise MissionValidationError(
            f"{mission_path}: the mission takes no photos; nothing to confirm"
        )
    origin = Origin.from_site(cfg.site)
    mission = dataclasses.replace(mission, origin=origin)
    taken = taken_in_log(resume_log, mission) if resume_log is not None else set()
    log_path = Path(log_path) if log_path is not None else default_log_path(mission_path)
    if resume_log is not None and log_path.resolve() == Path(resume_log).resolve():
        raise FlightLogError(
            f"{log_path}: --log must differ from --resume (the old log is "
            "read, a new one is written)"
        )
    remaining = [p for p in photos if p.index not in taken]
    if scene is not None:
        from avr_mission.render.scene import load_scene

        load_scene(scene, cfg.render.base_rgb)  # a bad scene fails before anything flies
        photos_dir = log_path.parent / "photos"
        if photos_dir.is_dir() and any(photos_dir.iterdir()):
            raise FlightLogError(
                f"{photos_dir}: already holds photos; with --scene the --log folder becomes "
                "the visit folder, so give each flight a folder of its own"
            )
    writer = FlightLogWriter(log_path)
    t0 = time.monotonic()
    try:
        writer.add_metadata(
            METADATA_NAME,
            {
                "software": f"avr-mission {__version__}",
                "format": "1",
                "mission_path": str(mission_path),
                "mission_sha256": mission.sha256,
                "origin": origin.to_json(),
                "planned_home": [
                    mission.home_lat_deg,
                    mission.home_lon_deg,
                    mission.home_alt_amsl_m,
                ],
                "planned_photos": [p.to_json() for p in photos],
                "distance_band": mission_band(mission),
                "config": config_to_dict(cfg),
                "config_source": cfg.source,
                "started_utc": dt.datetime.now(dt.UTC).isoformat(),
                "sitl": sitl or "",
                "speed_factor": cfg.sim.speed_factor if sitl == "builtin" else 1.0,
                "resumed_from": str(resume_log) if resume_log is not None else "",
                "previously_taken": sorted(taken),
            },
        )
        if not remaining:
            logger.info("every planned photo is already in %s; nothing to fly", resume_log)
            result = FlightResult("complete", log_path, len(photos), len(photos))
            writer.add_metadata(RESULT_METADATA_NAME, _result_meta(result))
            return result
        if taken:
            items, sub = retake.route(mission.items, photos, {p.index for p in remaining})
            first = LegPlan("resume", items, sub)
        else:
            first = LegPlan("mission", list(mission.items), photos, from_file=mission_path)
        result = _run(
            mission,
            photos,
            first,
            cfg,
            writer,
            connect_url,
            sitl,
            faults,
            taken,
            progress,
            Path(scene) if scene is not None else None,
        )
        result.duration_s = time.monotonic() - t0
        writer.add_metadata(RESULT_METADATA_NAME, _result_meta(result))
    finally:
        writer.close()
    if scene is not None:
        from avr_mission.render.visit import finish_visit

        try:
            result.photos_manifest = finish_visit(log_path, scene, cfg)
        except FlightLogError as exc:  # e.g. the flight ended before its first photo
            logger.warning("no photos rendered: %s", exc)
    return result


def _run(
    mission: MissionFile,
    photos: list[PlannedPhoto],
    first: LegPlan,
    cfg: Config,
    writer: FlightLogWriter,
    connect_url: str | None,
    sitl: str | None,
    faults: Any,
    taken: set[int],
    progress: bool,
    scene: Path | None = None,
) -> FlightResult:
    sim_proc: subprocess.Popen[Any] | None = None
    url = connect_url or cfg.flight.connect_url
    speed = 1.0
    sim_stop_s = 10.0
    if sitl == "builtin":
        job = None
        if scene is not None:
            from avr_mission.render.sink import write_render_job

            job = write_render_job(
                writer.path.with_suffix(".render-job.json"),
                scene,
                writer.path.parent,
                mission.origin,
                cfg,
            )
            sim_stop_s = RENDER_DRAIN_TIMEOUT_S
        sim_proc, url = start_builtin_sim(
            mission, cfg, faults, output=writer.path.with_suffix(".sim.log"), render_job=job
        )
        speed = cfg.sim.speed_factor
    elif sitl == "px4" and os.environ.get("PX4_DIR"):
        # a PX4 SITL build: start it at the planned home (else connect to one already running)
        from avr_mission.sim.px4 import start_px4_sitl

        home = (mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_amsl_m)
        sim_proc = start_px4_sitl(
            home, cfg.sim.speed_factor, log_path=writer.path.with_suffix(".px4.log")
        )
        speed = cfg.sim.speed_factor
    frame = LocalFrame(mission.origin)
    tracker = PhotoTracker(
        photos, frame, mission.home_alt_amsl_m, cfg.flight.capture_tolerance_m, already_taken=taken
    )
    bar = _Progress() if progress else None
    executor = Executor(
        mission, photos, first, cfg, writer, tracker, url, speed_factor=speed, progress=bar
    )
    try:
        if bar is not None:
            bar.bar.start()
        report = asyncio.run(_with_signals(executor))
    finally:
        if bar is not None:
            bar.bar.stop()
        if sim_proc is not None:
            if scene is not None:
                logger.info("the simulated camera finishes its queued photo renders ...")
            stop_sim(sim_proc, sim_stop_s)
        if sitl == "builtin" and scene is not None:
            writer.path.with_suffix(".render-job.json").unlink(missing_ok=True)
    missing = tracker.missing
    status = report.outcome
    if status in ("photos_done", "landed"):
        status = "complete" if not missing else "incomplete"
    result = FlightResult(
        status=status,
        log_path=writer.path,
        photos_planned=len(photos),
        photos_confirmed=len(tracker.confirmed),
        missing_view_ids=[photos[i].view_id for i in missing],
        retake_rounds=report.retake_rounds,
        link_outages_s=report.link_outages,
        upload_s=[u[2] for u in report.uploads],
        states=report.states,
        callback_drops=report.callback_drops,
        parameters_set=dict(report.parameters_set),
        home_amsl_m=tracker.home_amsl_m,
    )
    if missing:
        items, sub = retake.route(mission.items, photos, set(missing))
        kind = "retake" if status == "incomplete" else "remainder"
        out = writer.path.with_suffix(f".{kind}.plan")
        write_mission(out, mission, items, sub, kind=kind)
        logger.warning("%d photo(s) missing: wrote %s", len(missing), out)
        if kind == "retake":
            result.retake_path = out
        else:
            result.remainder_path = out
    return result


async def _with_signals(executor: Executor) -> Any:
    loop = asyncio.get_running_loop()
    count = [0]

    def on_signal(signame: str) -> None:
        count[0] += 1
        executor.second_interrupt = count[0] > 1
        executor.interrupt.set()
        logger.warning("%s: returning to launch (again to stop waiting)", signame)

    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        # no handler where the loop cannot take one: Windows' event loops raise
        # NotImplementedError, a loop outside the main thread RuntimeError
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, on_signal, sig.name)
            installed.append(sig)
    try:
        return await executor.run()
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)


def _result_meta(r: FlightResult) -> dict[str, Any]:
    return {
        "status": r.status,
        "photos_planned": r.photos_planned,
        "photos_confirmed": r.photos_confirmed,
        "missing_view_ids": r.missing_view_ids,
        "retake_path": str(r.retake_path or ""),
        "remainder_path": str(r.remainder_path or ""),
        "retake_rounds": r.retake_rounds,
        "link_outages_s": r.link_outages_s,
        "duration_s": r.duration_s,
        "states": r.states,
        "callback_drops": r.callback_drops,
        "parameters_set": {k: list(v) for k, v in r.parameters_set.items()},
        "home_amsl_m": r.home_amsl_m,
    }
