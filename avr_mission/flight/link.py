"""The MAVSDK link: connection, plugins, and telemetry streams folded into one vehicle state.

Uses the mavsdk 4 native asyncio binding (``mavsdk.asyncio``; no ``mavsdk_server``). Every
stream is an ``async for`` over a ``subscribe_*`` generator, run as a task of the executor's
``asyncio.TaskGroup``; each update refreshes :class:`VehicleState`, is written to the flight log
and wakes the executor (``VehicleState.changed``).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import math
import re
import time
from collections import deque
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mavsdk.asyncio import (
    ComponentType,
    Configuration,
    Mavsdk,
    MavsdkConnectionError,
    MavsdkError,
)
from mavsdk.asyncio.plugins.action import ActionAsync
from mavsdk.asyncio.plugins.camera import CameraAsync
from mavsdk.asyncio.plugins.gimbal import GimbalAsync
from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectAsync
from mavsdk.asyncio.plugins.mission_raw import MissionRawAsync
from mavsdk.asyncio.plugins.param import ParamAsync
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

from avr_mission.errors import VehicleError
from avr_mission.flight.log import FlightLogWriter
from avr_mission.geo import LocalFrame

logger = logging.getLogger(__name__)

POSE_LOG_MAX_HZ = 50.0
"""Poses are logged as they arrive, at most this often (wall clock)."""
HEADING_HISTORY_LEN = 400
HEADING_WAIT_S = 0.5
"""How long a capture waits (wall clock) for the first attitude sample after its own time."""
TELEMETRY_STALE_S = 1.0
"""No position for this long (wall clock) counts as a lost link, like MAVSDK's heartbeat."""

# NED/FRD (MAVLink) -> ENU/FLU (our log): v_enu = R_ENU_NED v_ned, body FLU = R_FRD_FLU body
R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_FRD_FLU = np.diag([1.0, -1.0, -1.0])


def quat_to_matrix(w: float, x: float, y: float, z: float) -> np.ndarray:
    """(3, 3) rotation matrix of a unit quaternion (Hamilton, w first)."""
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(r: np.ndarray) -> tuple[float, float, float, float]:
    """Unit quaternion (w, x, y, z) of a (3, 3) rotation matrix."""
    tr = float(np.trace(r))
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = (0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s)
    else:
        i = int(np.argmax(np.diag(r)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + r[i, i] - r[j, j] - r[k, k]) * 2
        v = [0.0, 0.0, 0.0]
        v[i] = 0.25 * s
        v[j] = (r[j, i] + r[i, j]) / s
        v[k] = (r[k, i] + r[i, k]) / s
        q = ((r[k, j] - r[j, k]) / s, v[0], v[1], v[2])
    return tuple(float(c) for c in q)  # type: ignore[return-value]


def camera_matrix_enu(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """(3, 3) camera body (x forward along the optical axis, y left, z up) in ENU, from the
    camera heading (clockwise from north) and pitch (negative down), zero roll."""
    yaw_enu = math.radians(90.0 - yaw_deg)
    p = math.radians(pitch_deg)
    cz, sz, cp, sp = math.cos(yaw_enu), math.sin(yaw_enu), math.cos(p), math.sin(p)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]])  # pitch up = +
    return rz @ ry


def look_enu(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """(3,) unit optical axis in ENU from heading and pitch."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    return np.array([math.sin(y) * math.cos(p), math.cos(y) * math.cos(p), math.sin(p)])


@dataclass
class GimbalSample:
    t_ns: int
    roll_deg: float
    pitch_deg: float
    yaw_deg: float
    """Relative to the vehicle nose."""
    yaw_absolute_deg: float | None
    source: str


@dataclass
class VehicleState:
    """The latest telemetry; ``changed`` is set on every update."""

    frame: LocalFrame
    changed: asyncio.Event = field(default_factory=asyncio.Event)
    position: tuple[float, float, float, float] | None = None
    """(latitude_deg, longitude_deg, alt_amsl_m, alt_rel_m)."""
    position_mono: float = 0.0
    q_ned: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    heading_deg: float | None = None
    home: tuple[float, float, float] | None = None
    """(latitude_deg, longitude_deg, alt_amsl_m) of the vehicle's home."""
    armed: bool | None = None
    in_air: bool | None = None
    flight_mode: str = "UNKNOWN"
    battery_percent: float | None = None
    global_ok: bool = False
    home_ok: bool = False
    armable: bool = False
    mission_current: int = -1
    mission_total: int = 0
    connected: bool = True
    gimbal: list[GimbalSample] = field(default_factory=list)
    status_texts: list[str] = field(default_factory=list)
    heading_history: deque[tuple[int, float]] = field(
        default_factory=lambda: deque(maxlen=HEADING_HISTORY_LEN)
    )
    """(vehicle time_boot_ms, heading_deg) of recent attitude messages."""
    heading_in: asyncio.Event = field(default_factory=asyncio.Event)
    """Set on every attitude sample; not ``changed``, whose waiters would wake at its rate."""

    def add_heading(self, time_boot_ms: int, heading_deg: float) -> None:
        """Record an attitude sample's heading and wake :meth:`heading_at_capture`."""
        self.heading_deg = heading_deg
        self.heading_history.append((time_boot_ms, heading_deg))
        self.heading_in.set()

    def heading_at(self, time_boot_ms: int | None) -> float | None:
        """Vehicle heading at the vehicle's ``time_boot_ms`` (interpolated), else the latest.

        A capture's time is the autopilot's; using the attitude at that instant keeps the link
        latency (large at a high simulation speed factor) out of the camera heading.
        """
        h = self.heading_history
        if time_boot_ms is None or len(h) < 2 or not h[0][0] <= time_boot_ms <= h[-1][0] + 50:
            return self.heading_deg
        for (t0, a0), (t1, a1) in zip(list(h)[:-1], list(h)[1:], strict=True):
            if t0 <= time_boot_ms <= t1:
                if t1 == t0:
                    return a1
                d = (a1 - a0 + 180.0) % 360.0 - 180.0
                return (a0 + d * (time_boot_ms - t0) / (t1 - t0)) % 360.0
        return h[-1][1]

    async def heading_at_capture(
        self, time_boot_ms: int | None, wait_s: float = HEADING_WAIT_S
    ) -> float | None:
        """:meth:`heading_at` once an attitude sample at or after ``time_boot_ms`` is in.

        A capture report can arrive before the attitude that follows it; the latest heading
        is then older than the photo, by a second of vehicle time or more on a loaded machine
        at a high speed factor, and a vehicle still swinging about its waypoint yaw would be
        judged by where it pointed before. Waits at most ``wait_s``, then takes what is there.
        """
        h = self.heading_history
        if time_boot_ms is not None:
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(wait_s):
                    while not h or h[-1][0] < time_boot_ms:
                        self.heading_in.clear()
                        await self.heading_in.wait()
        return self.heading_at(time_boot_ms)

    def touch(self) -> None:
        self.changed.set()

    @property
    def telemetry_fresh(self) -> bool:
        return time.monotonic() - self.position_mono < TELEMETRY_STALE_S

    @property
    def link_up(self) -> bool:
        return self.connected and self.telemetry_fresh

    def gimbal_at(self, t_ns: int, max_age_s: float = 1.0) -> GimbalSample | None:
        """The gimbal sample nearest ``t_ns`` within ``max_age_s``, preferring one with the
        absolute camera yaw (MOUNT_ORIENTATION)."""
        best: GimbalSample | None = None
        for g in reversed(self.gimbal[-200:]):
            dt = abs(g.t_ns - t_ns) / 1e9
            if dt > max_age_s:
                if g.t_ns < t_ns:
                    break
                continue
            if (
                best is None
                or (g.yaw_absolute_deg is not None) > (best.yaw_absolute_deg is not None)
                or (
                    ((g.yaw_absolute_deg is None) == (best.yaw_absolute_deg is None))
                    and dt < abs(best.t_ns - t_ns) / 1e9
                )
            ):
                best = g
        return best


_MAVSDK_LEVELS = {0: logging.DEBUG, 1: logging.DEBUG, 2: logging.INFO, 3: logging.WARNING}
_mavsdk_logger = logging.getLogger("mavsdk")
_DROP_RE = re.compile(r"Dropping subscription callbacks \((\d+) so far\)")


@dataclass
class DropCounter:
    """Callbacks MAVSDK dropped because a subscriber did not keep up, from its log lines
    ("Dropping subscription callbacks (N so far): a subscriber is not keeping up")."""

    total: int = 0
    """The latest running total MAVSDK reported."""
    warnings: int = 0

    def feed(self, message: str) -> None:
        m = _DROP_RE.search(message)
        if m is not None:
            self.warnings += 1
            self.total = max(self.total, int(m.group(1)))
        elif "Dropping subscription callbacks" in message:
            self.warnings += 1
            self.total += 1


MAVSDK_DROPS = DropCounter()
"""Process-wide: MAVSDK's log callback is global (one native library per process)."""


def route_mavsdk_logs() -> None:
    """Send the native MAVSDK library's log lines to Python logging (logger ``mavsdk``)
    instead of stderr, so the CLI's output stays ours (``--debug`` shows them), and count the
    callbacks it drops (:data:`MAVSDK_DROPS`)."""
    from mavsdk.logging import log_subscribe

    def handler(level: Any, message: str, file: str | None, line: int) -> bool:
        MAVSDK_DROPS.feed(message)
        _mavsdk_logger.log(_MAVSDK_LEVELS.get(int(level), logging.INFO), "%s", message.strip())
        return True

    log_subscribe(handler)


class Link:
    """A connected autopilot and its plugins."""

    def __init__(self, mavsdk: Mavsdk, system: Any, url: str) -> None:
        self.mavsdk = mavsdk
        self.system = system
        self.url = url
        self.telemetry = TelemetryAsync(system)
        self.action = ActionAsync(system)
        self.mission_raw = MissionRawAsync(system)
        self.gimbal = GimbalAsync(system)
        self.camera = CameraAsync(system)
        self.direct = MavlinkDirectAsync(system)
        self.param = ParamAsync(system)

    @classmethod
    async def connect(cls, url: str, timeout_s: float) -> Link:
        """Open ``url`` and wait for the first autopilot heartbeat.

        Raises
        ------
        VehicleError
            When the URL cannot be opened or no autopilot answers within ``timeout_s``.
        """
        route_mavsdk_logs()
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        mavsdk = Mavsdk(cfg)
        try:
            await mavsdk.add_any_connection(url)
        except MavsdkConnectionError as exc:
            mavsdk.destroy()
            raise VehicleError(
                f"cannot open connection {url!r} ({exc}); check --connect "
                "(udpin://0.0.0.0:14540, serial:///dev/ttyACM0:921600)"
            ) from None
        system = await mavsdk.first_autopilot(timeout_s=timeout_s)
        if system is None:
            mavsdk.destroy()
            raise VehicleError(
                f"no autopilot heartbeat on {url} within {timeout_s:g} s; check "
                "that the vehicle is powered and the --connect URL and port"
            )
        logger.info("autopilot found on %s", url)
        return cls(mavsdk, system, url)

    def close(self) -> None:
        for plugin in (
            self.telemetry,
            self.action,
            self.mission_raw,
            self.gimbal,
            self.camera,
            self.direct,
            self.param,
        ):
            try:
                plugin.destroy()
            except Exception as exc:
                logger.debug("destroying %s: %s", type(plugin).__name__, exc)
        self.mavsdk.destroy()

    # ------------------------------------------------------------ streams

    async def set_rates(self, pose_rate_hz: float, event: Callable[[str, str], None]) -> None:
        """Ask for the telemetry streams at the rates the executor uses (vehicle time), so
        MAVSDK does not queue callbacks nobody needs: position and attitude at ``pose_rate_hz``
        (at least 10 Hz: the heading at a capture is interpolated between attitude samples),
        battery and home at 1 Hz. A refusal is logged, not fatal (the defaults still work)."""
        rate = max(10.0, pose_rate_hz)
        tel = self.telemetry
        for name, setter, hz in (
            ("position", tel.set_rate_position, rate),
            ("attitude", tel.set_rate_attitude_quaternion, rate),
            ("battery", tel.set_rate_battery, 1.0),
            ("home", tel.set_rate_home, 1.0),
        ):
            try:
                async with asyncio.timeout(5.0):
                    await setter(hz)
                event("command", f"telemetry {name} at {hz:g} Hz")
            except (TimeoutError, MavsdkError) as exc:
                event("warning", f"could not set the {name} rate to {hz:g} Hz ({exc!r})")

    def stream_coroutines(
        self,
        state: VehicleState,
        log: FlightLogWriter,
        on_capture: Callable[[int, int, dict[str, Any]], Awaitable[None]],
    ) -> list[Coroutine[Any, Any, None]]:
        """One coroutine per telemetry stream, to run as TaskGroup tasks until cancelled."""
        tel = self.telemetry
        last_pose = [0.0]

        async def position() -> None:
            async for p in tel.subscribe_position():
                if not (
                    math.isfinite(p.latitude_deg)
                    and math.isfinite(p.longitude_deg)
                    and math.isfinite(p.absolute_altitude_m)
                ):
                    continue  # no fix yet
                state.position = (
                    p.latitude_deg,
                    p.longitude_deg,
                    p.absolute_altitude_m,
                    p.relative_altitude_m,
                )
                state.position_mono = time.monotonic()
                state.touch()
                now = time.monotonic()
                if now - last_pose[0] < 1.0 / POSE_LOG_MAX_HZ:
                    continue
                last_pose[0] = now
                t = time.time_ns()
                enu = state.frame.latlon_amsl_to_enu(
                    [p.latitude_deg, p.longitude_deg, p.absolute_altitude_m]
                )[0]
                r = R_ENU_NED @ quat_to_matrix(*state.q_ned) @ R_FRD_FLU
                w, x, y, z = matrix_to_quat(r)
                log.write(
                    "/vehicle/pose",
                    {
                        "frame_id": "enu",
                        "pose": {
                            "position": {
                                "x": float(enu[0]),
                                "y": float(enu[1]),
                                "z": float(enu[2]),
                            },
                            "orientation": {"x": x, "y": y, "z": z, "w": w},
                        },
                    },
                    t,
                )
                log.write(
                    "/vehicle/fix",
                    {
                        "frame_id": "wgs84",
                        "latitude": p.latitude_deg,
                        "longitude": p.longitude_deg,
                        "altitude": p.absolute_altitude_m,
                        "position_covariance": [0.0] * 9,
                        "position_covariance_type": 0,
                    },
                    t,
                )

        async def attitude() -> None:
            async for q in tel.subscribe_attitude_quaternion():
                state.q_ned = (q.w, q.x, q.y, q.z)
                r = quat_to_matrix(q.w, q.x, q.y, q.z)
                heading = math.degrees(math.atan2(r[1, 0], r[0, 0])) % 360.0
                if q.timestamp_us:
                    state.add_heading(int(q.timestamp_us) // 1000, heading)
                else:
                    state.heading_deg = heading

        async def home() -> None:
            async for h in tel.subscribe_home():
                new = (h.latitude_deg, h.longitude_deg, h.absolute_altitude_m)
                if state.home != new:
                    logger.info("home: %.7f, %.7f, %.2f m AMSL", *new)
                state.home = new
                state.touch()

        async def armed() -> None:
            async for a in tel.subscribe_armed():
                if a != state.armed:
                    state.armed = a
                    self._log_mode(state, log)
                state.touch()

        async def in_air() -> None:
            async for a in tel.subscribe_in_air():
                if a != state.in_air:
                    state.in_air = a
                    self._log_mode(state, log)
                state.touch()

        async def flight_mode() -> None:
            async for m in tel.subscribe_flight_mode():
                if m.name != state.flight_mode:
                    state.flight_mode = m.name
                    self._log_mode(state, log)
                state.touch()

        async def battery() -> None:
            last = [0.0]
            async for b in tel.subscribe_battery():
                pct = b.remaining_percent
                state.battery_percent = None if pct is None or math.isnan(pct) else float(pct)
                state.touch()
                if time.monotonic() - last[0] >= 1.0:
                    last[0] = time.monotonic()
                    volt = b.voltage_v
                    log.write(
                        "/vehicle/battery",
                        {
                            "remaining_percent": state.battery_percent,
                            "voltage_v": None if volt is None or math.isnan(volt) else volt,
                        },
                    )

        async def health() -> None:
            async for h in tel.subscribe_health():
                state.global_ok = bool(h.is_global_position_ok)
                state.home_ok = bool(h.is_home_position_ok)
                state.armable = bool(h.is_armable)
                state.touch()

        async def progress() -> None:
            async for pr in self.mission_raw.subscribe_mission_progress():
                state.mission_current, state.mission_total = pr.current, pr.total
                state.touch()

        async def status_text() -> None:
            async for st in tel.subscribe_status_text():
                text = (st.text or "").strip()
                state.status_texts.append(text)
                log.write("/events", {"kind": "status_text", "text": text, "state": None})
                logger.info("vehicle: %s", text)

        async def gimbal() -> None:
            async for a in self.gimbal.subscribe_attitude():
                fwd = a.euler_angle_forward
                self._gimbal(
                    state,
                    log,
                    GimbalSample(
                        time.time_ns(),
                        fwd.roll_deg,
                        fwd.pitch_deg,
                        fwd.yaw_deg,
                        None,
                        "GIMBAL_DEVICE_ATTITUDE_STATUS",
                    ),
                )

        async def mount() -> None:
            async for m in self.direct.subscribe_message("MOUNT_ORIENTATION"):
                f = json.loads(m.fields_json)
                ya = f.get("yaw_absolute")
                self._gimbal(
                    state,
                    log,
                    GimbalSample(
                        time.time_ns(),
                        float(f.get("roll", 0.0)),
                        float(f.get("pitch", 0.0)),
                        float(f.get("yaw", 0.0)),
                        None if ya is None else float(ya) % 360.0,
                        "MOUNT_ORIENTATION",
                    ),
                )

        async def captures() -> None:
            async for m in self.direct.subscribe_message("CAMERA_IMAGE_CAPTURED"):
                await on_capture(int(m.system_id), int(m.component_id), json.loads(m.fields_json))

        async def connection() -> None:
            async for c in self.system.is_connected_state():
                state.connected = bool(c)
                state.touch()

        async def watchdog() -> None:
            # wakes the executor while nothing arrives, so a silent link is noticed
            while True:
                await asyncio.sleep(0.25)
                state.touch()

        return [
            position(),
            attitude(),
            home(),
            armed(),
            in_air(),
            flight_mode(),
            battery(),
            health(),
            progress(),
            status_text(),
            gimbal(),
            mount(),
            captures(),
            connection(),
            watchdog(),
        ]

    @staticmethod
    def _log_mode(state: VehicleState, log: FlightLogWriter) -> None:
        log.write(
            "/vehicle/flight_mode",
            {"flight_mode": state.flight_mode, "armed": state.armed, "in_air": state.in_air},
        )
        logger.info(
            "vehicle: mode %s, armed %s, in air %s", state.flight_mode, state.armed, state.in_air
        )

    @staticmethod
    def _gimbal(state: VehicleState, log: FlightLogWriter, g: GimbalSample) -> None:
        last = state.gimbal[-1] if state.gimbal else None
        state.gimbal.append(g)
        if len(state.gimbal) > 4000:
            del state.gimbal[:2000]
        if last is not None and last.source == g.source and g.t_ns - last.t_ns < 50_000_000:
            return
        log.write(
            "/gimbal/attitude",
            {
                "roll_deg": g.roll_deg,
                "pitch_deg": g.pitch_deg,
                "yaw_deg": g.yaw_deg,
                "yaw_absolute_deg": g.yaw_absolute_deg,
                "source": g.source,
            },
            g.t_ns,
        )
