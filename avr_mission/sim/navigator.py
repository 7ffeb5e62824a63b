"""Flight modes and mission execution of the simulated autopilot, after PX4's navigator.

Modes use PX4's custom_mode encoding (main << 16 | sub << 24). Hold keeps the position,
Takeoff climbs and then holds, Mission flies the uploaded items, RTL climbs to the return
altitude, flies home and lands, Land descends where it is; a landed vehicle disarms itself
after COM_DISARM_LAND and the mode returns to Hold, as PX4 does.

Mission execution lives in :mod:`avr_mission.sim.mission_runner`. A photo item commands
the trigger, which fires ``trigger_latency_s`` later, or by default after a latency drawn from
the recorded flight (4-52 ms, rarely 0.36 s; one item in 345 fires twice, see
:mod:`avr_mission.sim.recorded`); a trigger still pending when the mission ends or RTL / Land
starts is lost, which is why PX4 drops a photo directly before an RTL item. Home is set from
the estimate plus PX4's GPS noise continually while disarmed, at arming and at take-off.
"""

from __future__ import annotations

import logging
import math
import random
from collections.abc import Callable

from pymavlink.dialects.v20 import development as mavlink

from avr_mission.geo import LocalFrame
from avr_mission.sim import modes, recorded
from avr_mission.sim.battery import CRITICAL, EMERGENCY, LOW, WARNINGS, battery_level
from avr_mission.sim.dynamics import Multicopter, Setpoint
from avr_mission.sim.gimbal import Gimbal
from avr_mission.sim.mission_protocol import StoredItem
from avr_mission.sim.mission_runner import MissionRunner
from avr_mission.sim.params import Params

log = logging.getLogger(__name__)


class Navigator(MissionRunner):
    """Mode logic, mission execution and landing/arming state of the simulated autopilot.

    Parameters
    ----------
    body, gimbal, params
        The vehicle's kinematics, gimbal and parameters (shared with the vehicle).
    frame
        ENU <-> WGS84 at the simulation origin (the first home).
    emit
        Sends one MAVLink message from the autopilot (compid 1).
    say
        Sends a STATUSTEXT (text, MAV_SEVERITY).
    photo
        Fires one camera trigger for the given mission seq (None outside a mission).
    trigger_latency_s
        Sim seconds from a photo item to its trigger; None: PX4's recorded latencies and its
        occasional double trigger (:mod:`avr_mission.sim.recorded`).
    """

    def __init__(
        self,
        body: Multicopter,
        gimbal: Gimbal,
        params: Params,
        frame: LocalFrame,
        emit: Callable[[mavlink.MAVLink_message], None],
        say: Callable[[str, int], None],
        photo: Callable[[int | None], None],
        trigger_latency_s: float | None,
    ) -> None:
        self.body, self.gimbal, self.params, self.frame = body, gimbal, params, frame
        self._emit, self._say, self._photo = emit, say, photo
        self.trigger_latency_s = trigger_latency_s
        self.mode = modes.HOLD_MODE
        self.armed = False
        self.landed_state = modes.ON_GROUND
        self.home_enu_m = (0.0, 0.0, 0.0)
        self.items: list[StoredItem] = []
        self.targets_enu_m: list[tuple[float, float, float] | None] = []
        self.current_seq = 0
        self.mission_finished = False
        self.cruise_m_s = params["MPC_XY_CRUISE"]
        self.reached_seq: int | None = None
        self.reached_repeats_left = 0
        self.t_s = 0.0
        self._hold_target: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._hold_yaw_deg: float | None = None
        self._hold_speed_m_s = self.cruise_m_s
        self._item_reached_t: float | None = None
        self._item_started_t = 0.0
        self._item_start_enu_m = (0.0, 0.0, 0.0)
        self._phase = ""
        self._takeoff_alt_rel_m = params["MIS_TAKEOFF_ALT"]
        self._armed_t = 0.0
        self._took_off = False
        self._landed_t: float | None = None
        self._pending_triggers: list[tuple[float, int | None]] = []
        self._forced_yaw_deg: float | None = None
        self._inactivation_seq: int | None = None
        self._align_heading_seq: int | None = None
        self._replay_trigger: tuple[int, StoredItem] | None = None
        self._battery_level = 0  # battery.OK
        self._rtl_alt_rel_m = 0.0
        self._rtl_start_xy = (0.0, 0.0)
        self._mission_takeoff_target = (0.0, 0.0, 0.0)
        self.setpoint: Setpoint | None = None
        """The position controller's current setpoint (None = idle)."""
        self.home_updates: list[tuple[float, str, float]] = []
        """(sim time s, why, home altitude AMSL m) of every home set at arming or take-off."""
        self._rng = random.Random(body.cfg.seed + 7919)
        self._next_home_t = 0.0

    # ------------------------------------------------------------------ queries
    @property
    def mode_name(self) -> str:
        return modes.MODE_NAMES.get(self.mode, hex(self.mode))

    # ------------------------------------------------------------------ arming and modes
    def arm(self, ready: bool, force: bool) -> tuple[int, str]:
        """COMPONENT_ARM_DISARM(1): (MAV_RESULT, statustext)."""
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if not ready and not force:
            return (
                mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                "Arming denied: Resolve system health failures first",
            )
        if self.landed_state != modes.ON_GROUND and not force:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: not landed"
        self._set_home("arming")  # PX4 sets home where it arms (and again at take-off)
        self.armed = True
        self._armed_t = self.t_s
        self._took_off = False
        self._landed_t = None
        if self.mode == modes.MISSION_MODE:
            self._start_mission_at(0 if self.mission_finished else self.current_seq)
        elif self.mode == modes.TAKEOFF_MODE:
            self._start_takeoff(self._takeoff_alt_rel_m)
        return mavlink.MAV_RESULT_ACCEPTED, "Armed by external command"

    def disarm(self, force: bool, reason: str = "Disarmed by external command") -> tuple[int, str]:
        """COMPONENT_ARM_DISARM(0) or an automatic disarm."""
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if self.landed_state != modes.ON_GROUND and not force:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Disarming denied: not landed"
        self.armed = False
        self._pending_triggers.clear()
        if self.mode in (modes.RTL_MODE, modes.LAND_MODE, modes.TAKEOFF_MODE) or (
            self.mode == modes.MISSION_MODE and self.mission_finished
        ):
            self.mode = modes.HOLD_MODE
        return mavlink.MAV_RESULT_ACCEPTED, reason

    def request_mode(self, mode: int) -> int:
        """DO_SET_MODE to a PX4 custom mode: MAV_RESULT."""
        if mode not in modes.MODE_NAMES:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if mode == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if mode == modes.MISSION_MODE:
            problem = self.mission_problem()
            if problem:
                self._say(problem, mavlink.MAV_SEVERITY_CRITICAL)
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self.mode = mode
            if self.armed:
                self._say("Executing Mission", mavlink.MAV_SEVERITY_INFO)
                if self.mission_finished:
                    self.current_seq = 0
                    self.mission_finished = False
                    self._inactivation_seq = None
                    self._start_mission_at(0)
                else:
                    self._resume_mission()
            return mavlink.MAV_RESULT_ACCEPTED
        self._leave_mission()
        if mode in (modes.HOLD_MODE, modes.POSCTL_MODE):
            self.mode = mode
            self._enter_hold()
        elif mode == modes.RTL_MODE:
            self.start_rtl()
        elif mode == modes.LAND_MODE:
            self.start_land()
        elif mode == modes.TAKEOFF_MODE:
            self.mode = mode
            if self.armed:
                self._start_takeoff(self._takeoff_alt_rel_m)
        return mavlink.MAV_RESULT_ACCEPTED

    def takeoff(self, alt_rel_m: float | None) -> int:
        """NAV_TAKEOFF command (alt None = MIS_TAKEOFF_ALT)."""
        alt = self.params["MIS_TAKEOFF_ALT"] if alt_rel_m is None else alt_rel_m
        self._takeoff_alt_rel_m = alt
        self.mode = modes.TAKEOFF_MODE
        if alt_rel_m is None:
            self._say(f"Using default takeoff altitude: {alt:.1f} m", mavlink.MAV_SEVERITY_INFO)
        if self.armed:
            self._start_takeoff(alt)
        return mavlink.MAV_RESULT_ACCEPTED

    def reposition(
        self,
        target_enu_m: tuple[float, float, float],
        yaw_deg: float | None,
        speed_m_s: float | None,
    ) -> int:
        """DO_REPOSITION: fly to a point and hold there (mode Hold)."""
        self._leave_mission()
        self.mode = modes.HOLD_MODE
        self._hold_target = target_enu_m
        self._hold_yaw_deg = yaw_deg
        self._hold_speed_m_s = speed_m_s if speed_m_s and speed_m_s > 0 else self.cruise_m_s
        return mavlink.MAV_RESULT_ACCEPTED

    def start_rtl(self) -> None:
        """Return to launch: climb, fly home, land."""
        self._leave_mission()
        self.mode = modes.RTL_MODE
        self._cancel_triggers()
        self.gimbal.neutral()
        if not self.armed or self.landed_state == modes.ON_GROUND:
            self._phase = "rtl_done"
            return
        est = self.body.est_pos_enu_m
        dist = math.hypot(est[0] - self.home_enu_m[0], est[1] - self.home_enu_m[1])
        rel = self.alt_rel_m()
        ret = max(rel, self.params["RTL_RETURN_ALT"]) if dist > self.params["RTL_MIN_DIST"] else rel
        self._rtl_alt_rel_m = ret
        self._rtl_start_xy = (est[0], est[1])
        self._phase = "rtl_climb"
        self._say(
            f"RTL: start return at {self.home_alt_amsl_m + ret:.0f} m ({ret:.0f} m above "
            "destination)",
            mavlink.MAV_SEVERITY_INFO,
        )

    def start_land(self) -> None:
        """Land where the vehicle is."""
        self._leave_mission()
        self.mode = modes.LAND_MODE
        self._cancel_triggers()
        self.gimbal.neutral()
        est = self.body.est_pos_enu_m
        self._hold_target = (est[0], est[1], est[2])
        self._phase = "land"
        if self.armed and self.landed_state != modes.ON_GROUND:
            self.landed_state = modes.LANDING
            self._say("Landing at current position", mavlink.MAV_SEVERITY_INFO)

    # ------------------------------------------------------------------ home
    def _set_home(self, why: str) -> None:
        """Home from the current estimate plus PX4's GPS noise (``home_position``: 0.5 m in
        altitude while disarmed; set at arming and again at take-off, update_count 2953/2954
        in the recording). Mission targets in relative altitude follow the new home."""
        cfg = self.body.cfg
        est = self.body.est_pos_enu_m
        g = self._rng.gauss
        self.home_enu_m = (
            est[0] + g(0.0, cfg.home_horizontal_noise_m),
            est[1] + g(0.0, cfg.home_horizontal_noise_m),
            est[2] + g(0.0, cfg.home_alt_noise_m),
        )
        if why:  # the wander while disarmed converts nothing; arming does
            self.home_updates.append((self.t_s, why, self.home_alt_amsl_m))
            log.info("home set at %s: %.2f m AMSL", why, self.home_alt_amsl_m)
            self._convert_targets()

    def trigger_delays_s(self) -> list[float]:
        """Delays of the trigger(s) of one photo item (see :mod:`avr_mission.sim.recorded`)."""
        if self.trigger_latency_s is None:
            return recorded.trigger_delays_s(self._rng)
        return [self.trigger_latency_s]

    # ------------------------------------------------------------------ stepping
    def step(self, t_s: float, dt_s: float) -> None:
        """Advance navigation, kinematics and the gimbal by ``dt_s`` to sim time ``t_s``."""
        self.t_s = t_s
        if not self.armed and self.landed_state == modes.ON_GROUND and t_s >= self._next_home_t:
            self._next_home_t = t_s + recorded.HOME_UPDATE_S  # PX4 re-sets home while disarmed
            self._set_home("")
        self._fire_due_triggers()
        sp = self._setpoint() if self.armed else None
        self.setpoint = sp
        was_on_ground = self.body.on_ground
        self.body.step(dt_s, sp, self.armed)
        self.gimbal.step(dt_s)
        self._update_landed(was_on_ground)
        self._check_battery()

    def _setpoint(self) -> Setpoint | None:
        p = self.params
        base = {"climb_m_s": p["MPC_Z_VEL_MAX_UP"], "descend_m_s": p["MPC_Z_VEL_MAX_DN"]}
        if self.mode == modes.MISSION_MODE and not self.mission_finished:
            return self._mission_setpoint(base)
        if self.mode == modes.TAKEOFF_MODE:
            return self._takeoff_setpoint(self._hold_target)
        if self.mode == modes.RTL_MODE:
            return self._rtl_setpoint(base)
        if self.mode == modes.LAND_MODE:
            return self._land_setpoint(self._hold_target[0], self._hold_target[1])
        if (
            self.landed_state == modes.ON_GROUND
            and not self._took_off
            and self._hold_target[2] <= self.body.est_pos_enu_m[2] + 0.05
        ):
            return None  # armed on the ground in Hold: stay there
        return self._guarded(
            Setpoint(self._hold_target, self._hold_speed_m_s, yaw_deg=self._hold_yaw_deg, **base)
        )

    def _guarded(self, sp: Setpoint) -> Setpoint:
        """On the ground, climb vertically before flying anywhere (PX4 takes off first)."""
        est = self.body.est_pos_enu_m
        far = math.hypot(sp.pos_enu_m[0] - est[0], sp.pos_enu_m[1] - est[1]) > 1.0
        low = est[2] - self.home_enu_m[2] < 0.8 * self.params["MIS_TAKEOFF_ALT"]
        if far and low and self.landed_state in (modes.ON_GROUND, modes.TAKEOFF):
            alt = max(sp.pos_enu_m[2], self.home_enu_m[2] + self.params["MIS_TAKEOFF_ALT"])
            return self._takeoff_setpoint((est[0], est[1], alt))
        return sp

    def _takeoff_setpoint(self, target: tuple[float, float, float]) -> Setpoint:
        return Setpoint(
            target,
            self.cruise_m_s,
            yaw_deg=self.body.yaw_deg,
            climb_m_s=self.params["MPC_TKO_SPEED"],
            descend_m_s=self.params["MPC_Z_VEL_MAX_DN"],
        )

    def _land_setpoint(self, x: float, y: float) -> Setpoint:
        p = self.params
        h = self.alt_rel_m()
        fast, slow = p["MPC_Z_VEL_MAX_DN"], p["MPC_LAND_SPEED"]
        alt1, alt2 = p["MPC_LAND_ALT1"], p["MPC_LAND_ALT2"]
        if h > alt1:
            v = fast
        elif h > alt2:
            v = slow + (fast - slow) * (h - alt2) / max(alt1 - alt2, 1e-6)
        else:
            v = slow
        return Setpoint(
            (x, y, self.home_enu_m[2] - 5.0),
            1.0,
            yaw_deg=self.body.yaw_deg,
            climb_m_s=0.0,
            descend_m_s=v,
        )

    def _rtl_setpoint(self, base: dict[str, float]) -> Setpoint | None:
        home = self.home_enu_m
        est = self.body.est_pos_enu_m
        if self._phase == "rtl_climb":
            target = (self._rtl_start_xy[0], self._rtl_start_xy[1], home[2] + self._rtl_alt_rel_m)
            if abs(target[2] - est[2]) <= self.params["NAV_MC_ALT_RAD"]:
                self._phase = "rtl_return"
            return Setpoint(target, self.cruise_m_s, yaw_deg=self.body.yaw_deg, **base)
        if self._phase == "rtl_return":
            target = (home[0], home[1], home[2] + self._rtl_alt_rel_m)
            if (
                math.hypot(est[0] - home[0], est[1] - home[1]) <= self.params["NAV_ACC_RAD"]
                and self.body.ground_speed_m_s < 0.5
            ):
                self._phase = "rtl_land"
                self.landed_state = modes.LANDING
                self._say("RTL: land at destination", mavlink.MAV_SEVERITY_INFO)
            return Setpoint(target, self.params["MPC_XY_CRUISE"], **base)
        if self._phase == "rtl_land":
            return self._land_setpoint(home[0], home[1])
        return None

    # ------------------------------------------------------------------ triggers
    def _fire_due_triggers(self) -> None:
        while self._pending_triggers and self._pending_triggers[0][0] <= self.t_s:
            _, seq = self._pending_triggers.pop(0)
            self._photo(seq)

    def _cancel_triggers(self) -> None:
        if self._pending_triggers:
            log.info("trigger paused with %d photo(s) pending: lost", len(self._pending_triggers))
        self._pending_triggers.clear()

    # ------------------------------------------------------------------ helpers
    def _enter_hold(self) -> None:
        est = self.body.est_pos_enu_m
        self._hold_target = (est[0], est[1], est[2])
        self._hold_yaw_deg = self.body.yaw_deg
        self._hold_speed_m_s = self.cruise_m_s

    def _start_takeoff(self, alt_rel_m: float) -> None:
        est = self.body.est_pos_enu_m
        self._hold_target = (est[0], est[1], self.home_enu_m[2] + alt_rel_m)
        self._hold_yaw_deg = self.body.yaw_deg

    def _update_landed(self, was_on_ground: bool) -> None:
        body = self.body
        if self.armed and was_on_ground and not body.on_ground:
            self._took_off = True
            self._set_home("take-off")
            if self.landed_state == modes.ON_GROUND:
                self.landed_state = modes.TAKEOFF
                self._say("Takeoff detected", mavlink.MAV_SEVERITY_INFO)
        if (
            self.mode == modes.TAKEOFF_MODE
            and self.armed
            and not body.on_ground
            and body.est_pos_enu_m[2] >= self._hold_target[2] - self.params["NAV_MC_ALT_RAD"]
        ):
            self.landed_state = modes.IN_AIR
            self.mode = modes.HOLD_MODE
            self._enter_hold()
        if (
            self.landed_state == modes.TAKEOFF
            and self.mode != modes.MISSION_MODE
            and not body.on_ground
            and self.alt_rel_m() > self.params["NAV_MC_ALT_RAD"]
            and self.mode != modes.TAKEOFF_MODE
        ):
            self.landed_state = modes.IN_AIR
        if self.armed and not was_on_ground and body.on_ground and self._took_off:
            self.landed_state = modes.ON_GROUND
            self._landed_t = self.t_s
            self._say("Landing detected", mavlink.MAV_SEVERITY_INFO)
            if (
                self.mode == modes.MISSION_MODE
                and self.items
                and self.items[self.current_seq].command == 21
            ):
                self._complete_item(self.current_seq)
        if not self.armed:
            return
        if (
            self._landed_t is not None
            and self.t_s - self._landed_t >= self.params["COM_DISARM_LAND"]
        ):
            _, text = self.disarm(force=False, reason="Disarmed by landing")
            self._say(text, mavlink.MAV_SEVERITY_INFO)
        elif not self._took_off and self.t_s - self._armed_t >= self.params["COM_DISARM_PRFLT"] > 0:
            _, text = self.disarm(force=False, reason="Disarmed by auto preflight disarming")
            self._say(text, mavlink.MAV_SEVERITY_INFO)

    def _check_battery(self) -> None:
        """Warn once per level; COM_LOW_BAT_ACT 2 lands, 3 returns (lands at emergency)."""
        level = battery_level(self.body.battery_fraction, self.params)
        if level <= self._battery_level:
            return
        self._battery_level = level
        self._say(
            WARNINGS[level],
            mavlink.MAV_SEVERITY_WARNING if level == LOW else mavlink.MAV_SEVERITY_CRITICAL,
        )
        if not self.armed or self.landed_state == modes.ON_GROUND or level < CRITICAL:
            return
        action = int(self.params["COM_LOW_BAT_ACT"])
        if (action == 2 or (action == 3 and level == EMERGENCY)) and self.mode != modes.LAND_MODE:
            self.start_land()
        elif (
            action == 3 and level == CRITICAL and self.mode not in (modes.RTL_MODE, modes.LAND_MODE)
        ):
            self.start_rtl()

    def mission_current(self) -> mavlink.MAVLink_message:
        total = len(self.items) if self.items else 65535
        return mavlink.MAVLink_mission_current_message(
            self.current_seq if self.items else 0, total, 0, 0
        )
