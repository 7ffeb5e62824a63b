"""The MAVSDK executor: an explicit state machine that flies a ``.plan`` and logs it to MCAP.

States (each transition is logged and written to ``/events``)::

    CONNECT -> WAIT_HEALTH -> UPLOAD -> ARM -> START -> MISSION
            -> [PAUSE -> RETAKE_UPLOAD -> RETAKE] -> RETURN -> LANDED -> DONE
    any in-flight fault (Ctrl-C/SIGTERM, low battery, link lost too long, timeout) -> RETURN
    any failure -> FAILED (the vehicle is left disarmed on the ground, or returning)

Every wait is bounded by ``asyncio.timeout`` with a message naming what did not happen; the
telemetry streams run as tasks of one ``asyncio.TaskGroup``.
"""

from __future__ import annotations

import asyncio
import contextlib
import enum
import logging
import time
from collections.abc import Awaitable, Callable
from typing import Any, TypeVar

from mavsdk.asyncio import MavsdkError

from avr_mission.config import Config
from avr_mission.errors import VehicleError
from avr_mission.flight import retake
from avr_mission.flight.captures import Leg, PhotoTracker, camera_report_fields
from avr_mission.flight.items import NAV_RETURN_TO_LAUNCH, MissionFile, PlannedPhoto
from avr_mission.flight.link import MAVSDK_DROPS, Link, VehicleState
from avr_mission.flight.log import FlightLogWriter
from avr_mission.flight.mavitems import (
    ExecutorReport,
    LegPlan,
    first_error,
    leg_flight_time_s,
    result_name,
)
from avr_mission.flight.preflight import check_ready, heading_warning
from avr_mission.flight.upload import COMMAND_TIMEOUT_S, restore_params, set_params, upload_leg
from avr_mission.geo import LocalFrame

logger = logging.getLogger(__name__)
T = TypeVar("T")

CAPTURE_GRACE_S = 2.0
"""After a leg's last capture item, wait this long (wall clock) for late reports of its photos
still missing, unreported or off (PX4 can take a view again)."""
HOLD_RTL_S = 30.0
"""Vehicle seconds hovering in Hold after the mission before the executor commands RTL."""
FLUSH_INTERVAL_S = 0.5
CAMERA_COMPIDS = (100, 105)
"""MAVLink camera components (MAV_COMP_ID_CAMERA .. CAMERA6): their q is earth-frame."""


class State(enum.Enum):
    CONNECT = "connect"
    WAIT_HEALTH = "wait_health"
    UPLOAD = "upload"
    ARM = "arm"
    START = "start"
    MISSION = "mission"
    PAUSE = "pause"
    RETAKE_UPLOAD = "retake_upload"
    RETAKE = "retake"
    RETURN = "return"
    LANDED = "landed"
    DONE = "done"
    FAILED = "failed"


class Outcome(enum.Enum):
    """Why a leg ended."""

    PHOTOS_DONE = "photos_done"
    LANDED = "landed"
    INTERRUPTED = "interrupted"
    LOW_BATTERY = "low_battery"
    LINK_LOST = "link_lost"


class Executor:
    """Flies one mission (plus retakes) over one MAVSDK link; see the module docstring."""

    def __init__(
        self,
        mission: MissionFile,
        photos: list[PlannedPhoto],
        first_leg: LegPlan,
        cfg: Config,
        log: FlightLogWriter,
        tracker: PhotoTracker,
        connect_url: str,
        speed_factor: float = 1.0,
        progress: Any = None,
    ) -> None:
        self.mission = mission
        self.photos = photos
        self.first_leg = first_leg
        self.cfg = cfg
        self.log = log
        self.tracker = tracker
        self.url = connect_url
        self.speed_factor = speed_factor
        self.progress = progress
        self.frame = LocalFrame(mission.origin)
        self.report = ExecutorReport()
        self.state = State.CONNECT
        self.interrupt = asyncio.Event()
        self.second_interrupt = False
        """Set by a second Ctrl-C/SIGTERM: stop waiting for the landing."""
        self.vs = VehicleState(frame=self.frame)
        self._link: Link | None = None
        self._link_down_since: float | None = None
        self._rtl_when_link_returns = False
        self._paused = False

    # ------------------------------------------------------------ helpers

    def _goto(self, state: State, why: str = "") -> None:
        old, self.state = self.state, state
        self.report.states.append(state.value)
        text = f"{old.value} -> {state.value}" + (f": {why}" if why else "")
        logger.info("executor: %s", text)
        self.log.write("/events", {"kind": "state", "text": text, "state": state.value})

    def _event(self, kind: str, text: str) -> None:
        logger.warning("%s", text) if kind == "warning" else logger.info("%s", text)
        self.log.write("/events", {"kind": kind, "text": text, "state": self.state.value})

    def _scaled(self, seconds: float) -> float:
        return seconds / max(self.speed_factor, 1e-9)

    async def _bounded(self, what: str, timeout_s: float, coro: Awaitable[T]) -> T:
        try:
            async with asyncio.timeout(timeout_s):
                return await coro
        except TimeoutError:
            raise VehicleError(
                f"{what}: no answer within {timeout_s:g} s; check the link "
                f"({self.url}) and the vehicle's status texts"
            ) from None

    async def _wait_for(
        self, what: str, timeout_s: float, cond: Callable[[], bool], hint: str
    ) -> None:
        """Wait until ``cond()`` holds, re-checked on every telemetry update."""
        try:
            async with asyncio.timeout(timeout_s):
                while not cond():
                    self.vs.changed.clear()
                    await self.vs.changed.wait()
        except TimeoutError:
            raise VehicleError(f"{what} did not happen within {timeout_s:g} s; {hint}") from None

    def _status_hint(self) -> str:
        texts = [t for t in self.vs.status_texts[-3:] if t]
        return f" (vehicle says: {' | '.join(texts)})" if texts else ""

    # ------------------------------------------------------------ captures

    def _follow_home(self) -> None:
        """Judge photos against the home the vehicle reports (PX4 sets it at arming and again
        at take-off, from GPS: it wanders from the planned home by +-0.5 m)."""
        home = self.vs.home
        if home is None or home[2] == self.tracker.home_amsl_m:
            return
        old = self.tracker.home_amsl_m
        self.tracker.home_amsl_m = home[2]
        self._event(
            "home",
            f"relative altitudes are judged against the vehicle's home at {home[2]:.2f} m AMSL "
            f"(was {old:.2f} m; planned {self.mission.home_alt_amsl_m:.2f} m)",
        )

    async def on_capture(self, system_id: int, component_id: int, fields: dict[str, Any]) -> None:
        report = camera_report_fields(system_id, component_id, fields)
        if report is not None:
            self.log.write("/camera/image_captured", report)
        if self.tracker.is_duplicate(component_id, int(fields.get("image_index", -1))):
            return
        self._follow_home()
        g = self.vs.gimbal_at(time.time_ns())
        boot = fields.get("time_boot_ms")
        heading = await self.vs.heading_at_capture(
            int(boot) if isinstance(boot, int | float) else None
        )
        cap = self.tracker.add(
            time.time_ns(),
            component_id,
            fields,
            self.vs.mission_current,
            heading,
            None if g is None else (g.pitch_deg, g.yaw_deg),
            q_is_earth=CAMERA_COMPIDS[0] <= component_id <= CAMERA_COMPIDS[1],
        )
        self.log.write("/camera/capture", cap.to_json(), cap.t_ns)
        if cap.status == "ok" and self.state not in (State.MISSION, State.RETAKE):
            self._event("capture", f"view {cap.view_id}: good photo during {self.state.value}")
        err = "-" if cap.position_error_m is None else f"{cap.position_error_m:.2f} m"
        logger.info(
            "photo %d (image %d) -> view %s, %s, %s",
            cap.capture_index,
            cap.image_index,
            cap.view_id,
            err,
            cap.status,
        )
        self.vs.touch()

    # ------------------------------------------------------------ the machine

    async def run(self) -> ExecutorReport:
        """Connect and fly; raises :class:`AvrMissionError` subclasses on refusals."""
        self._goto(State.CONNECT, self.url)
        link = await Link.connect(self.url, self.cfg.flight.connect_timeout_s)
        self._link = link
        drops0 = MAVSDK_DROPS.total
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [
                    tg.create_task(c)
                    for c in link.stream_coroutines(self.vs, self.log, self.on_capture)
                ]
                tasks.append(tg.create_task(self._flusher()))
                await link.set_rates(self.cfg.flight.pose_log_rate_hz, self._event)
                try:
                    await self._fly(link)
                finally:
                    if self.report.parameters_set and self.vs.link_up:
                        await restore_params(
                            link, self.report.parameters_set, self._bounded, self._event
                        )
                    for t in tasks:
                        t.cancel()
        except BaseExceptionGroup as group:
            raise first_error(group) from None
        finally:
            self.report.callback_drops = MAVSDK_DROPS.total - drops0
            self.log.write(
                "/events",
                {
                    "kind": "client",
                    "text": f"MAVSDK dropped {self.report.callback_drops} telemetry callbacks",
                    "state": self.state.value,
                },
            )
            link.close()
        return self.report

    async def _flusher(self) -> None:
        while True:
            await asyncio.sleep(FLUSH_INTERVAL_S)
            self.log.flush()

    async def _fly(self, link: Link) -> None:
        fcfg = self.cfg.flight
        try:
            self._goto(State.WAIT_HEALTH)
            await self._wait_for(
                "global position and home",
                fcfg.health_timeout_s,
                lambda: (
                    self.vs.global_ok
                    and self.vs.home_ok
                    and self.vs.home is not None
                    and self.vs.position is not None
                ),
                "wait for a GPS fix and home, check the estimator" + self._status_hint(),
            )
            self.tracker.home_amsl_m = check_ready(self.vs, self.mission, self.frame, self.cfg)
            await set_params(
                link,
                self.cfg.flight.vehicle_params,
                self.report.parameters_set,
                self._bounded,
                self._event,
            )
            if (warning := heading_warning(self.cfg)) is not None:
                self._event("warning", warning)
            await self._upload(link, self.first_leg)
            self._goto(State.ARM)
            try:
                await self._bounded("arm", COMMAND_TIMEOUT_S, link.action.arm())
            except MavsdkError as exc:
                raise VehicleError(
                    f"arming denied ({result_name(exc)}); check the pre-arm checks"
                    + self._status_hint()
                ) from None
            await self._wait_for(
                "arming",
                COMMAND_TIMEOUT_S,
                lambda: bool(self.vs.armed),
                "the vehicle accepted arming but never reported armed",
            )
            self._goto(State.START)
            try:
                await self._bounded(
                    "mission start", COMMAND_TIMEOUT_S, link.mission_raw.start_mission()
                )
            except MavsdkError as exc:
                await self._disarm_if_on_ground(link)
                raise VehicleError(
                    f"vehicle refused to start the mission ({result_name(exc)})"
                    + self._status_hint()
                ) from None
        except BaseException:
            await self._disarm_if_on_ground(link)
            self._goto(State.FAILED)
            raise
        try:
            await self._fly_legs(link)
        except BaseException as exc:
            if not isinstance(exc, asyncio.CancelledError):
                await self._return(link, f"executor error: {exc}")
            self._goto(State.FAILED, str(exc))
            raise

    async def _upload(self, link: Link, leg: LegPlan) -> None:
        self._goto(
            State.UPLOAD if leg.name in ("mission", "resume") else State.RETAKE_UPLOAD,
            f"{leg.name}: {len(leg.items)} items, {len(leg.photos)} photos",
        )
        # the progress so far is the last mission's: a retake leg must not be taken as past
        # its photos because the main mission was (see _follow)
        self.vs.mission_current = -1
        n, dt = await upload_leg(
            link, leg, self._bounded, self.cfg.flight.upload_timeout_s, self._status_hint
        )
        self.report.uploads.append((leg.name, n, dt))
        self._event("command", f"uploaded {n} items in {dt:.2f} s ({leg.name})")
        self.tracker.start_leg(Leg(leg.name, leg.photos))
        self._leg = leg

    async def _disarm_if_on_ground(self, link: Link) -> None:
        if self.vs.armed and not self.vs.in_air:
            try:
                await self._bounded("disarm", COMMAND_TIMEOUT_S, link.action.disarm())
                self._event("command", "disarmed on the ground")
            except (MavsdkError, VehicleError) as exc:
                self._event("warning", f"disarm failed ({exc}); disarm the vehicle by hand")

    async def _fly_legs(self, link: Link) -> None:
        self._goto(State.MISSION, f"{len(self._leg.photos)} photos")
        outcome = await self._follow(link)
        if outcome is Outcome.PHOTOS_DONE:
            if self.tracker.leg_missing():
                outcome = await self._maybe_retake(link)
            await self._leave_leg(link)
        if outcome in (Outcome.INTERRUPTED, Outcome.LOW_BATTERY, Outcome.LINK_LOST):
            await self._return(link, outcome.value)
        self.report.outcome = outcome.value
        await self._wait_landed(link)
        self._goto(State.LANDED)
        await self._disarm_if_on_ground(link)
        self._goto(
            State.DONE, f"{len(self.tracker.confirmed)} of {len(self.photos)} photos confirmed"
        )

    async def _follow(self, link: Link) -> Outcome:
        """Follow the current leg until its photos are done, the vehicle landed, or a fault."""
        leg = self._leg
        last_capture_item = max((p.item_index for p in leg.photos), default=-1)
        rtl_item = next(
            (it.seq for it in leg.items if it.command == NAV_RETURN_TO_LAUNCH), len(leg.items)
        )
        estimate = leg_flight_time_s(leg, self.mission, self.cfg, self.frame)
        budget = self._scaled(estimate) * 2.0 + 120.0
        deadline = time.monotonic() + budget
        end_seen: float | None = None
        self._paused = paused = False
        was_in_air = False
        vs = self.vs
        while True:
            vs.changed.clear()
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(0.5):
                    await vs.changed.wait()
            now = time.monotonic()
            self._update_progress()
            if self.interrupt.is_set():
                return Outcome.INTERRUPTED
            if not vs.link_up:
                if self._link_down_since is None:
                    # the link went down when its last telemetry arrived
                    self._link_down_since = min(now, vs.position_mono or now)
                    self.log.write(
                        "/link/state",
                        {
                            "connected": False,
                            "reason": "no telemetry / heartbeat",
                            "down_for_s": None,
                        },
                    )
                    self._event(
                        "warning",
                        "link lost; the vehicle keeps flying its mission, waiting for the link",
                    )
                down = now - self._link_down_since
                if down > self.cfg.flight.link_loss_timeout_s and not (self._rtl_when_link_returns):
                    self._rtl_when_link_returns = True
                    self._event(
                        "warning",
                        f"link down for {down:.0f} s > "
                        "flight.link_loss_timeout_s: RTL when it returns",
                    )
                continue
            if self._link_down_since is not None:
                down = now - self._link_down_since
                self.report.link_outages.append(down)
                self.log.write(
                    "/link/state", {"connected": True, "reason": "link back", "down_for_s": down}
                )
                self._event("warning", f"link back after {down:.1f} s")
                self._link_down_since = None
                if self._rtl_when_link_returns:
                    return Outcome.LINK_LOST
            if (
                vs.battery_percent is not None
                and vs.battery_percent <= self.cfg.flight.low_battery_percent
            ):
                self._event("warning", f"battery at {vs.battery_percent:.0f} %: returning")
                return Outcome.LOW_BATTERY
            was_in_air = was_in_air or bool(vs.in_air)
            if was_in_air and not vs.in_air and not vs.armed:
                return Outcome.LANDED
            if now > deadline:
                raise VehicleError(
                    f"leg {leg.name!r} did not finish within {budget:.0f} s "
                    f"(at item {vs.mission_current} of {vs.mission_total}); "
                    "the vehicle was commanded to return"
                )
            past_photos = vs.mission_current > last_capture_item or (
                vs.mission_current >= 0
                and vs.flight_mode in ("RETURN_TO_LAUNCH", "LAND")
                and was_in_air
            )
            if not past_photos:
                if paused and vs.flight_mode == "HOLD" and vs.mission_current >= 0:
                    # paused on a late progress report (of the mission before, held up on a
                    # loaded link): the vehicle has not flown these photos yet. The CI run that
                    # showed it held a retake leg until the battery ran low.
                    self._paused = paused = False
                    end_seen = None
                    again = State.RETAKE if leg.name.startswith("retake") else State.MISSION
                    await self._resume_mission(link, "the photos are still ahead", again)
                continue
            missing = self.tracker.leg_missing()
            if not missing:
                return Outcome.PHOTOS_DONE
            if (
                self.cfg.flight.retake
                and not paused
                and vs.mission_current < rtl_item
                and vs.flight_mode == "MISSION"
            ):
                self._paused = paused = True
                ids = [p.view_id for p in missing]
                try:
                    await self._bounded(
                        "pause", COMMAND_TIMEOUT_S, link.mission_raw.pause_mission()
                    )
                    self._goto(State.PAUSE, f"views {ids} not confirmed yet")
                except (MavsdkError, VehicleError) as exc:
                    self._event("warning", f"could not pause for a retake ({exc})")
                continue
            if end_seen is None:
                end_seen = now
            if now - end_seen >= CAPTURE_GRACE_S:  # still missing: bounded, as every leg
                return Outcome.PHOTOS_DONE

    async def _resume_mission(
        self,
        link: Link,
        why: str = "continuing the mission to its return",
        state: State = State.MISSION,
    ) -> None:
        try:
            await self._bounded(
                "mission continue", COMMAND_TIMEOUT_S, link.mission_raw.start_mission()
            )
            self._goto(state, why)
        except (MavsdkError, VehicleError) as exc:
            await self._return(link, f"could not continue the mission ({exc})")

    async def _maybe_retake(self, link: Link) -> Outcome:
        """Re-fly the leg's missing photos along the route, or leave them to a retake file."""
        missing = self.tracker.leg_missing()
        ids = [p.view_id for p in missing]
        vs = self.vs
        if self._paused:
            with contextlib.suppress(VehicleError):
                await self._wait_for(
                    "hold", COMMAND_TIMEOUT_S, lambda: vs.flight_mode == "HOLD", ""
                )
        pos = vs.position
        can = (
            self.cfg.flight.retake
            and self.report.retake_rounds == 0
            and vs.flight_mode == "HOLD"
            and bool(vs.in_air)
            and pos is not None
        )
        if can and pos is not None:
            dist = retake.off_route_m(
                self.frame, pos, self._leg.photos[-1], self.tracker.home_amsl_m
            )
            if dist > retake.RETAKE_START_LIMIT_M:
                self._event(
                    "warning",
                    f"holding {dist:.1f} m from the last view: no retake in "
                    "the air (the way back is not on the planned route)",
                )
                can = False
        if not can:
            self._event(
                "warning", f"photos of views {ids} missing; they go to the retake mission file"
            )
            return Outcome.PHOTOS_DONE
        self.report.retake_rounds += 1
        leg = retake.air_leg(self._leg, missing, self.report.retake_rounds)
        self._event(
            "command", f"retake of views {ids}: {len(leg.items)} items back along the route"
        )
        try:
            await self._upload(link, leg)
            await self._bounded("retake start", COMMAND_TIMEOUT_S, link.mission_raw.start_mission())
        except (MavsdkError, VehicleError) as exc:
            await self._return(link, f"retake upload/start failed ({exc})")
            return Outcome.PHOTOS_DONE
        self._goto(State.RETAKE, f"{len(leg.photos)} photo(s)")
        self._paused = False
        return await self._follow(link)

    async def _leave_leg(self, link: Link) -> None:
        """Let the uploaded mission go on to its own return, if the executor paused it."""
        if not self._paused:
            return
        self._paused = False
        vs = self.vs
        with contextlib.suppress(VehicleError):
            await self._wait_for("hold", COMMAND_TIMEOUT_S, lambda: vs.flight_mode == "HOLD", "")
        if vs.flight_mode == "HOLD" and vs.in_air:
            await self._resume_mission(link)

    async def _return(self, link: Link, why: str) -> None:
        """Command return to launch (best effort, logged)."""
        self._goto(State.RETURN, why)
        if not self.vs.in_air:
            return
        try:
            await self._bounded(
                "return to launch", COMMAND_TIMEOUT_S, link.action.return_to_launch()
            )
            self._event("command", "return to launch")
        except (MavsdkError, VehicleError) as exc:
            self._event(
                "warning",
                f"RTL command failed ({exc}); the autopilot's failsafe must bring the vehicle back",
            )

    async def _wait_landed(self, link: Link) -> None:
        if self.state is not State.RETURN:
            self._goto(State.RETURN, "mission finished")
        vs = self.vs
        timeout = self._scaled(900.0) + 120.0
        hold_since: float | None = None
        try:
            async with asyncio.timeout(timeout):
                while vs.in_air or vs.armed:
                    if vs.in_air and vs.flight_mode == "HOLD":
                        hold_since = hold_since or time.monotonic()
                        if time.monotonic() - hold_since > self._scaled(HOLD_RTL_S):
                            hold_since = None
                            await self._return(link, "hovering in hold after the mission")
                    else:
                        hold_since = None
                    if self.second_interrupt:
                        raise VehicleError(
                            "stopped waiting for the landing (second interrupt); "
                            "the vehicle is returning on its own"
                        )
                    vs.changed.clear()
                    with contextlib.suppress(TimeoutError):
                        async with asyncio.timeout(0.5):
                            await vs.changed.wait()
                    self._update_progress()
        except TimeoutError:
            raise VehicleError(
                f"the vehicle did not land within {timeout:.0f} s; watch it and land it by hand"
            ) from None

    def _update_progress(self) -> None:
        if self.progress is not None:
            vs, n_ok = self.vs, len(self.tracker.confirmed)
            self.progress(vs.mission_current, vs.mission_total, n_ok, len(self.photos))
