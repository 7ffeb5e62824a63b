"""SimVehicle: a simulated PX4 quadrotor with a MAVLink camera, on UDP at 127.0.0.1.

It speaks PX4 v1.15's dialect as recorded in ``px4-reference/``: system 1, autopilot
compid 1 (HEARTBEAT QUADROTOR / PX4, PX4 custom modes, base_mode 29 or 157), camera compid
100; the mission, command, parameter, gimbal v2 and camera protocols; and per mission photo
CAMERA_TRIGGER, IMAGE_START_CAPTURE forwarded to the camera, and CAMERA_IMAGE_CAPTURED from
the autopilot (position, commanded gimbal quaternion, ``image_index`` from 0 since boot).

Simulated time runs ``SimConfig.speed_factor`` times faster than the wall clock (like
``PX4_SIM_SPEED_FACTOR``); every time field (``time_boot_ms``...) is simulated time. The
vehicle runs in one background thread with a sleep-based loop (select on the socket until
the next stream is due), so it uses little CPU.

Example
-------
>>> with SimVehicle(SimConfig(), 47.3977, 8.5456, 488.0) as sim:  # doctest: +SKIP
...     # MAVSDK: await mavsdk.add_any_connection("udpin://0.0.0.0:14540")
...     sim.wait_for(lambda s: s.health_ok, timeout_s=5)
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from collections.abc import Callable, Sequence

from pymavlink.dialects.v20 import development as mavlink

from avr_mission.config import CameraConfig, SimConfig
from avr_mission.errors import VehicleError
from avr_mission.geo import LocalFrame, Origin
from avr_mission.sim import telemetry
from avr_mission.sim.camera import (
    CAMERA_COMPID,
    Capture,
    CaptureSink,
    Pose,
    SimCamera,
    autopilot_captured_message,
)
from avr_mission.sim.dynamics import Multicopter
from avr_mission.sim.faults import Faults, LateReports, LinkGate
from avr_mission.sim.gimbal import Gimbal, euler_to_quaternion
from avr_mission.sim.link import MavlinkEndpoint, StreamScheduler
from avr_mission.sim.mission_protocol import MissionServer, StoredItem
from avr_mission.sim.modes import custom_mode
from avr_mission.sim.navigator import Navigator
from avr_mission.sim.params import Params

log = logging.getLogger(__name__)

STEP_S = 0.02
"""Integration step in simulated seconds."""
MAX_WAIT_WALL_S = 0.01
FORCE_MAGIC = 21196
"""COMPONENT_ARM_DISARM param2 that forces arming / disarming."""


class SimVehicle:
    """A simulated PX4 vehicle (autopilot + gimbal + camera) on a UDP MAVLink link.

    Parameters
    ----------
    cfg
        Kinematic limits, speed factor, wind, noise, battery.
    home_lat_deg, home_lon_deg, home_alt_amsl_m
        Where the vehicle boots (home, and the origin of :attr:`position_enu_m`).
    target_port
        Peer port on 127.0.0.1 it streams to (MAVSDK's ``udpin://0.0.0.0:PORT``).
    bind_port
        Its own port (0 = a free one; see :attr:`port`).
    faults
        Faults to inject (none by default).
    ekf_ready_s
        Sim seconds until attitude/position are valid and home is set (health all OK);
        real PX4 SIH takes about 34 s.
    trigger_latency_s
        Sim seconds from a mission photo item to the trigger; None (default): PX4's recorded
        latencies (4-52 ms, rarely 0.36 s) and its rare double trigger, seeded by
        ``cfg.seed``.
    camera
        The camera model reported by component 100.
    capture_sinks
        Called with every capture of the camera component (e.g. a renderer).
    params
        PX4 parameter overrides, e.g. ``{"MIS_TAKEOFF_ALT": 5.0}``.
    max_mission_items
        Largest mission accepted (PX4 SITL: 65534).
    """

    def __init__(
        self,
        cfg: SimConfig,
        home_lat_deg: float,
        home_lon_deg: float,
        home_alt_amsl_m: float,
        target_port: int = 14540,
        bind_port: int = 0,
        faults: Faults | None = None,
        *,
        ekf_ready_s: float = 20.0,
        trigger_latency_s: float | None = None,
        camera: CameraConfig | None = None,
        capture_sinks: Sequence[CaptureSink] = (),
        params: dict[str, float] | None = None,
        max_mission_items: int = 65534,
    ) -> None:
        if not (-90.0 <= home_lat_deg <= 90.0 and -180.0 <= home_lon_deg <= 180.0):
            raise VehicleError(
                f"simulated vehicle home ({home_lat_deg}, {home_lon_deg}) is not "
                "a valid latitude, longitude; pass --home LAT,LON,ALT"
            )
        if cfg.speed_factor <= 0:
            raise VehicleError(f"sim.speed_factor = {cfg.speed_factor}: must be > 0")
        self.cfg = cfg
        self.faults = faults or Faults()
        self.ekf_ready_s = ekf_ready_s
        self.frame = LocalFrame(Origin(home_lat_deg, home_lon_deg, home_alt_amsl_m))
        try:
            self.params = Params(params)
        except KeyError as exc:
            raise VehicleError(
                f"simulated vehicle has no parameter {exc}; known: see avr_mission/sim/params.py"
            ) from None
        self.body = Multicopter(cfg, self.params)
        self.gimbal = Gimbal(cfg.gimbal_slew_deg_s)
        self.nav = Navigator(
            self.body,
            self.gimbal,
            self.params,
            self.frame,
            self._emit,
            self._say,
            self._trigger_photo,
            trigger_latency_s,
        )
        self.link = MavlinkEndpoint(target_port, bind_port, LinkGate(self.faults))
        self.mission = MissionServer(self._emit, self._on_new_mission, max_mission_items)
        self.camera = SimCamera(
            camera or CameraConfig(), self._emit_camera, self._pose, capture_sinks
        )
        self.streams = StreamScheduler(cfg.speed_factor)
        telemetry.register_streams(self)
        self.t_s = 0.0
        """Simulated seconds since boot."""
        self.ping_seq = 0
        self.captures_log: list[Capture] = []
        self.statustexts_log: list[tuple[float, int, str]] = []
        self._late = LateReports(self.faults)
        self._photo_requests = 0
        self._statustext_id = 0
        self._battery_fault_done = False
        self._origin_sent = False
        self._geo_cache: tuple[float, float, float] | None = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wall0 = 0.0
        self.error: BaseException | None = None
        """The exception that stopped the simulation thread, if any."""

    # ------------------------------------------------------------------ lifecycle
    @property
    def port(self) -> int:
        """The UDP port the vehicle is bound to on 127.0.0.1."""
        return self.link.port

    def start(self) -> SimVehicle:
        """Start the simulation thread (returns at once)."""
        if self._thread is not None:
            return self
        self._wall0 = time.monotonic()
        self._thread = threading.Thread(
            target=self._run, name=f"sim-vehicle-{self.port}", daemon=True
        )
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread and close the socket."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self.link.close()

    def __enter__(self) -> SimVehicle:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def wait_for(
        self, predicate: Callable[[SimVehicle], bool], timeout_s: float, poll_s: float = 0.02
    ) -> bool:
        """Wait up to ``timeout_s`` wall seconds for ``predicate(self)``; its last value."""
        deadline = time.monotonic() + timeout_s
        while True:
            with self._lock:
                if predicate(self):
                    return True
            if time.monotonic() >= deadline or self.error is not None:
                return False
            time.sleep(poll_s)

    # ------------------------------------------------------------------ introspection
    @property
    def time_boot_ms(self) -> int:
        return int(self.t_s * 1000.0)

    def ekf_ready(self) -> bool:
        return self.t_s >= self.ekf_ready_s

    @property
    def health_ok(self) -> bool:
        """Global position and home valid (what MAVSDK's health_all_ok waits for)."""
        return self.ekf_ready()

    @property
    def mode(self) -> str:
        """PX4 mode name: HOLD, MISSION, RTL, LAND, TAKEOFF, POSCTL."""
        return self.nav.mode_name

    @property
    def custom_mode(self) -> int:
        return self.nav.mode

    @property
    def armed(self) -> bool:
        return self.nav.armed

    @property
    def landed_state(self) -> int:
        """MAV_LANDED_STATE: 1 on ground, 2 in air, 3 taking off, 4 landing."""
        return self.nav.landed_state

    @property
    def position_enu_m(self) -> tuple[float, float, float]:
        """Estimated (reported) position, ENU metres from the boot home."""
        with self._lock:
            return self.body.est_pos_enu_m

    @property
    def true_position_enu_m(self) -> tuple[float, float, float]:
        with self._lock:
            p = self.body.pos_enu_m
            return (p[0], p[1], p[2])

    @property
    def yaw_deg(self) -> float:
        return self.body.yaw_deg

    @property
    def battery_percent(self) -> float:
        return self.body.battery_fraction * 100.0

    @property
    def gimbal_pitch_deg(self) -> float:
        return self.gimbal.pitch_deg

    @property
    def captures(self) -> list[Capture]:
        """Captures reported by the autopilot (CAMERA_IMAGE_CAPTURED from compid 1)."""
        with self._lock:
            return list(self.captures_log)

    @property
    def camera_captures(self) -> list[Capture]:
        """Captures taken by the camera component (compid 100)."""
        with self._lock:
            return list(self.camera.captures)

    @property
    def mission_items(self) -> list[StoredItem]:
        with self._lock:
            return list(self.mission.items)

    @property
    def current_seq(self) -> int:
        return self.nav.current_seq

    @property
    def statustexts(self) -> list[tuple[float, int, str]]:
        """(sim time s, severity, text) of every STATUSTEXT sent."""
        with self._lock:
            return list(self.statustexts_log)

    # ------------------------------------------------------------------ loop
    def _now_s(self) -> float:
        return (time.monotonic() - self._wall0) * self.cfg.speed_factor

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                now = self._now_s()
                incoming = self.link.receive(now)
                with self._lock:
                    for msg in incoming:
                        self._dispatch(msg)
                    self._advance(now)
                    self.mission.poll()
                    for msg, compid in self.streams.due(self.t_s):
                        if not self._late.holds(msg, self.t_s):
                            self.link.send(msg, self.t_s, compid)
                    wait = (self.streams.next_due_s() - self.t_s) / self.cfg.speed_factor
                wait = min(max(wait, 0.0005), MAX_WAIT_WALL_S)
                try:
                    select.select([self.link.sock], [], [], wait)
                except (OSError, ValueError):
                    break
        except Exception as exc:  # keep the reason for tests and the CLI
            log.exception("simulated vehicle stopped")
            self.error = exc

    def _advance(self, now_s: float) -> None:
        """Step the vehicle in fixed steps of ``STEP_S`` up to ``now_s`` (as PX4's own loops
        run at fixed rates): the dynamics then do not depend on how the wall clock happened
        to slice the time, and a seeded flight repeats on a loaded machine."""
        while self.t_s + STEP_S <= now_s:
            dt = STEP_S
            self.t_s += dt
            f = self.faults
            if (
                f.low_battery_at_s is not None
                and not self._battery_fault_done
                and self.t_s >= f.low_battery_at_s
            ):
                self._battery_fault_done = True
                self.body.battery_fraction = min(
                    self.body.battery_fraction, f.low_battery_percent / 100.0
                )
            if not self._origin_sent and self.ekf_ready():
                self._origin_sent = True
                lat, lon, amsl = self.frame.enu_to_latlon_amsl((0.0, 0.0, 0.0))[0]
                self._emit(
                    mavlink.MAVLink_gps_global_origin_message(
                        round(lat * 1e7), round(lon * 1e7), round(amsl * 1000), int(self.t_s * 1e6)
                    )
                )
            self.nav.step(self.t_s, dt)
            if (late := self._late.due(self.t_s)) is not None:
                self._emit(late)
        self._geo_cache = None

    def geodetic(self) -> tuple[float, float, float]:
        """(latitude_deg, longitude_deg, alt_amsl_m) of the estimated position (cached)."""
        if self._geo_cache is None:
            lat, lon, amsl = self.frame.enu_to_latlon_amsl(self.body.est_pos_enu_m)[0]
            self._geo_cache = (float(lat), float(lon), float(amsl))
        return self._geo_cache

    # ------------------------------------------------------------------ sending
    def _emit(self, msg: mavlink.MAVLink_message) -> None:
        self.link.send(msg, self.t_s, 1)

    def _emit_camera(self, msg: mavlink.MAVLink_message) -> None:
        self.link.send(msg, self.t_s, CAMERA_COMPID)

    def _say(self, text: str, severity: int) -> None:
        """STATUSTEXT as PX4 sends it: INFO texts end with a TAB; > 50 chars in chunks."""
        self.statustexts_log.append((self.t_s, severity, text))
        log.info("sim statustext: %s", text)
        wire = (text + "\t") if severity == mavlink.MAV_SEVERITY_INFO else text
        data = wire.encode()
        chunks = [data[i : i + 50] for i in range(0, len(data), 50)] or [b""]
        for n, chunk in enumerate(chunks):
            self._emit(mavlink.MAVLink_statustext_message(severity, chunk, self._statustext_id, n))
        self._statustext_id = (self._statustext_id + 1) % 65536

    def _ack(self, command: int, result: int, dst: tuple[int, int]) -> None:
        self._emit(mavlink.MAVLink_command_ack_message(command, result, 0, 0, dst[0], dst[1]))

    # ------------------------------------------------------------------ photos
    def _pose(self, mission_seq: int | None = None) -> Pose:
        lat, lon, amsl = self.geodetic()
        b, g = self.body, self.gimbal
        t = b.pos_enu_m
        tlat, tlon, tamsl = self.frame.enu_to_latlon_amsl((t[0], t[1], t[2]))[0]
        return Pose(
            self.t_s,
            self.time_boot_ms,
            lat,
            lon,
            amsl,
            self.nav.alt_rel_m(),
            b.est_pos_enu_m,
            (t[0], t[1], t[2]),
            b.roll_deg,
            b.pitch_deg,
            b.yaw_deg,
            g.pitch_deg,
            g.yaw_deg,
            g.commanded_pitch_deg,
            g.commanded_yaw_deg,
            mission_seq,
            (float(tlat), float(tlon), float(tamsl)),
        )

    def _trigger_photo(self, mission_seq: int | None) -> None:
        """One camera trigger: what PX4's camera_trigger + camera_feedback send."""
        request = self._photo_requests
        self._photo_requests += 1
        if request in self.faults.drop_triggers:
            log.info(
                "photo request %d (mission item %s) dropped by fault injection",
                request,
                mission_seq,
            )
            return
        self._geo_cache = None
        pose = self._pose(mission_seq)
        index = len(self.captures_log)
        self._emit(mavlink.MAVLink_camera_trigger_message(pose.time_boot_ms * 1000, index))
        nan = float("nan")
        forward = mavlink.MAVLink_command_long_message(
            1,
            CAMERA_COMPID,
            mavlink.MAV_CMD_IMAGE_START_CAPTURE,
            0,
            0,
            0,
            1,
            index + 1,
            nan,
            nan,
            nan,
        )
        self._emit(forward)
        q = euler_to_quaternion(0.0, pose.commanded_pitch_deg, pose.commanded_yaw_deg)
        self.captures_log.append(Capture(index, 1, pose, q))
        self._emit(autopilot_captured_message(pose, index))
        # PX4 routes the forwarded command to the camera's link; here it is in-process.
        self.camera.handle_command(forward, (1, 1), ack=False)

    # ------------------------------------------------------------------ receiving
    def _on_new_mission(self, items: list[StoredItem]) -> None:
        self._late.new_mission([it.command for it in items], bool(self.nav.items), self.t_s)
        self.nav.set_mission(items)

    def _dispatch(self, msg: mavlink.MAVLink_message) -> None:
        name = msg.get_type()
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src[0] == 1:
            return  # our own system (a looped-back datagram)
        if self.mission.handle(msg) or self.params.handle(msg, self._emit):
            return
        if name == "COMMAND_LONG" or name == "COMMAND_INT":
            if msg.target_system not in (0, 1):
                return
            if msg.target_component == CAMERA_COMPID:
                self.camera.handle_command(msg, src)
            elif msg.target_component in (0, 1):
                self._command(msg, src, is_int=name == "COMMAND_INT")
        elif name == "PING":
            if msg.target_system == 0 and msg.target_component == 0:
                self._emit(mavlink.MAVLink_ping_message(msg.time_usec, msg.seq, src[0], src[1]))
        elif name == "TIMESYNC":
            if msg.tc1 == 0:
                self._emit(
                    mavlink.MAVLink_timesync_message(int(self.t_s * 1e9), msg.ts1, src[0], src[1])
                )
        elif name == "SET_MODE":
            if msg.target_system == 1:
                self.nav.request_mode(msg.custom_mode)
        elif name == "MISSION_SET_CURRENT" and self.nav.set_current(msg.seq):
            self._emit(self.nav.mission_current())

    def _command(self, msg: mavlink.MAVLink_message, src: tuple[int, int], is_int: bool) -> None:
        cmd = msg.command
        p = [msg.param1, msg.param2, msg.param3, msg.param4]
        if is_int:
            lat, lon, alt = msg.x * 1e-7, msg.y * 1e-7, msg.z
        else:
            lat, lon, alt = msg.param5, msg.param6, msg.param7
        result = self._command_result(cmd, p, lat, lon, alt, src)
        if result is not None:
            self._ack(cmd, result, src)

    def _command_result(
        self, cmd: int, p: list[float], lat: float, lon: float, alt: float, src: tuple[int, int]
    ) -> int | None:
        """Carry out one command; the MAV_RESULT to ack with (None = no ack, as PX4)."""
        m = mavlink
        nav = self.nav
        if cmd == m.MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(int(p[0]))
        if cmd == m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._emit(telemetry.autopilot_version())
            return m.MAV_RESULT_ACCEPTED
        if cmd == m.MAV_CMD_SET_MESSAGE_INTERVAL:
            msg_class = m.mavlink_map.get(int(p[0]))
            if msg_class is not None:
                interval_us = p[1]
                rate = 0.0 if interval_us < 0 else (1e6 / interval_us if interval_us > 0 else -1.0)
                if rate >= 0:
                    self.streams.set_rate(msg_class.msgname, rate)
            return m.MAV_RESULT_ACCEPTED
        if cmd == m.MAV_CMD_COMPONENT_ARM_DISARM:
            force = int(p[1]) == FORCE_MAGIC if math.isfinite(p[1]) else False
            if p[0] >= 0.5:
                result, text = nav.arm(self.ekf_ready(), force)
            else:
                result, text = nav.disarm(force)
            if text:
                ok = result == m.MAV_RESULT_ACCEPTED
                self._say(text, m.MAV_SEVERITY_INFO if ok else m.MAV_SEVERITY_CRITICAL)
            return result
        if cmd == m.MAV_CMD_DO_SET_MODE:
            if not int(p[0]) & m.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
                return m.MAV_RESULT_UNSUPPORTED
            sub = int(p[2]) if math.isfinite(p[2]) else 0
            return nav.request_mode(custom_mode(int(p[1]), sub))
        if cmd == m.MAV_CMD_MISSION_START:
            if math.isfinite(p[0]) and p[0] > 0:
                nav.set_current(int(p[0]))
            return nav.request_mode(custom_mode(4, 4))
        if cmd == m.MAV_CMD_DO_SET_MISSION_CURRENT:
            ok = nav.set_current(int(p[0])) if math.isfinite(p[0]) else False
            if ok:
                self._emit(nav.mission_current())
            return m.MAV_RESULT_ACCEPTED if ok else m.MAV_RESULT_DENIED
        if cmd == m.MAV_CMD_NAV_TAKEOFF:
            rel = None if not math.isfinite(alt) else alt - nav.home_alt_amsl_m
            return nav.takeoff(rel)
        if cmd == m.MAV_CMD_NAV_LAND:
            nav.start_land()
            return m.MAV_RESULT_ACCEPTED
        if cmd == m.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            nav.start_rtl()
            return m.MAV_RESULT_ACCEPTED
        if cmd == m.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, lat, lon, alt)
        if cmd == m.MAV_CMD_DO_CHANGE_SPEED:
            if math.isfinite(p[1]) and p[1] > 0:
                nav.cruise_m_s = min(p[1], self.params["MPC_XY_VEL_MAX"])
            return m.MAV_RESULT_ACCEPTED
        if cmd == m.MAV_CMD_DO_GIMBAL_MANAGER_CONFIGURE:
            self.gimbal.configure(p[0], p[1], src)
            return m.MAV_RESULT_ACCEPTED
        if cmd == m.MAV_CMD_DO_GIMBAL_MANAGER_PITCHYAW:
            flags = lat if math.isfinite(lat) else 0.0  # param5 = flags
            ok = self.gimbal.pitch_yaw(p[0], p[1], flags, src)
            return m.MAV_RESULT_ACCEPTED if ok else m.MAV_RESULT_DENIED
        if cmd == m.MAV_CMD_DO_SET_HOME:
            return self._set_home(p[0], lat, lon, alt)
        if cmd == m.MAV_CMD_REQUEST_CAMERA_INFORMATION:
            return None  # PX4 leaves it unanswered
        if cmd == m.MAV_CMD_REQUEST_STORAGE_INFORMATION:
            self._emit(self.camera.storage_information())
            return m.MAV_RESULT_ACCEPTED
        return m.MAV_RESULT_UNSUPPORTED

    def _request_message(self, msg_id: int) -> int:
        m = mavlink
        builders: dict[int, Callable[[], mavlink.MAVLink_message]] = {
            m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: telemetry.autopilot_version,
            m.MAVLINK_MSG_ID_GIMBAL_MANAGER_INFORMATION: lambda: self.gimbal.manager_information(
                self.time_boot_ms
            ),
            m.MAVLINK_MSG_ID_CURRENT_MODE: lambda: telemetry.current_mode(self),
            m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: lambda: m.MAVLink_extended_sys_state_message(
                0, self.nav.landed_state
            ),
            m.MAVLINK_MSG_ID_MISSION_CURRENT: self.nav.mission_current,
        }
        if self.ekf_ready():
            builders[m.MAVLINK_MSG_ID_HOME_POSITION] = lambda: telemetry.home_position(self)
        build = builders.get(msg_id)
        if build is None:
            return m.MAV_RESULT_DENIED
        self._emit(build())
        return m.MAV_RESULT_ACCEPTED

    def _reposition(self, p: list[float], lat: float, lon: float, alt: float) -> int:
        est = self.body.est_pos_enu_m
        lat_lon_given = math.isfinite(lat) and math.isfinite(lon) and (lat, lon) != (0.0, 0.0)
        if lat_lon_given and not (-90 <= lat <= 90 and -180 <= lon <= 180):
            return mavlink.MAV_RESULT_DENIED
        amsl = alt if math.isfinite(alt) else self.geodetic()[2]
        if lat_lon_given:
            enu = self.frame.latlon_amsl_to_enu((lat, lon, amsl))[0]
            target = (float(enu[0]), float(enu[1]), float(enu[2]))
        else:
            target = (est[0], est[1], amsl - self.frame.origin.height_amsl_m)
        yaw = p[3] if math.isfinite(p[3]) else None
        speed = p[0] if math.isfinite(p[0]) and p[0] > 0 else None
        return self.nav.reposition(target, yaw, speed)

    def _set_home(self, use_current: float, lat: float, lon: float, alt: float) -> int:
        if use_current >= 0.5:
            self.nav.home_enu_m = self.body.est_pos_enu_m
        elif math.isfinite(lat) and math.isfinite(lon) and math.isfinite(alt):
            enu = self.frame.latlon_amsl_to_enu((lat, lon, alt))[0]
            self.nav.home_enu_m = (float(enu[0]), float(enu[1]), float(enu[2]))
        else:
            return mavlink.MAV_RESULT_DENIED
        return mavlink.MAV_RESULT_ACCEPTED
