"""Flight modes and mission execution of the simulated autopilot, after PX4's navigator.

Modes use PX4's custom_mode encoding (main << 16 | sub << 24). Hold keeps the position,
Takeoff climbs and then holds, Mission flies the uploaded items, RTL climbs to the return
altitude, flies home and lands, Land descends where it is; a landed vehicle disarms itself
after COM_DISARM_LAND and the mode returns to Hold, as PX4 does.

Mission execution: a NAV item is current (MISSION_CURRENT) until it is reached (position
within the acceptance radius and NAV_MC_ALT_RAD, heading within MIS_YAW_ERR when one is
given, then the hold time); the DO items after it then run at once and MISSION_ITEM_REACHED
reports the last of them. A photo item commands the trigger, which fires
``trigger_latency_s`` later (PX4 fires at its trigger module's next cycle, 0.08-0.25 s in the
recorded flight); a trigger still pending when the mission ends or RTL / Land starts is lost,
which is why PX4 drops a photo directly before an RTL item.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from avr_mission.geo import LocalFrame
from avr_mission.sim.dynamics import Multicopter, Setpoint, wrap_180
from avr_mission.sim.gimbal import Gimbal
from avr_mission.sim.mission_protocol import StoredItem
from avr_mission.sim.params import Params

log = logging.getLogger(__name__)

TAKEOFF_MODE = 0x02040000
HOLD_MODE = 0x03040000
MISSION_MODE = 0x04040000
RTL_MODE = 0x05040000
LAND_MODE = 0x06040000
POSCTL_MODE = 0x00030000
MODE_NAMES = {TAKEOFF_MODE: "TAKEOFF", HOLD_MODE: "HOLD", MISSION_MODE: "MISSION",
              RTL_MODE: "RTL", LAND_MODE: "LAND", POSCTL_MODE: "POSCTL"}
STANDARD_MODES = {TAKEOFF_MODE: 9, MISSION_MODE: 7, RTL_MODE: 5, LAND_MODE: 8}
"""custom_mode -> MAV_STANDARD_MODE, as CURRENT_MODE reports it (others 0)."""

ON_GROUND, IN_AIR, TAKEOFF, LANDING = 1, 2, 3, 4
"""MAV_LANDED_STATE values."""
REACHED_REPEATS = 11
"""PX4 sends each MISSION_ITEM_REACHED 11 times, once a second."""
CMD_CHANGE_SPEED, CMD_CONFIGURE, CMD_PITCHYAW = 178, 1001, 1000
CMD_IMAGE_START, CMD_DIGICAM = 2000, 203


def custom_mode(main: int, sub: int) -> int:
    """PX4 custom_mode from main and sub mode."""
    return (int(main) << 16) | (int(sub) << 24)


class Navigator:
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
        Sim seconds from a photo item to its trigger.
    """

    def __init__(self, body: Multicopter, gimbal: Gimbal, params: Params, frame: LocalFrame,
                 emit: Callable[[mavlink.MAVLink_message], None],
                 say: Callable[[str, int], None], photo: Callable[[int | None], None],
                 trigger_latency_s: float) -> None:
        self.body, self.gimbal, self.params, self.frame = body, gimbal, params, frame
        self._emit, self._say, self._photo = emit, say, photo
        self.trigger_latency_s = trigger_latency_s
        self.mode = HOLD_MODE
        self.armed = False
        self.landed_state = ON_GROUND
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
        self._phase = ""
        self._takeoff_alt_rel_m = params["MIS_TAKEOFF_ALT"]
        self._armed_t = 0.0
        self._took_off = False
        self._landed_t: float | None = None
        self._pending_triggers: list[tuple[float, int | None]] = []
        self._battery_level = 0  # 0 ok, 1 low, 2 critical, 3 emergency
        self._rtl_alt_rel_m = 0.0
        self._rtl_start_xy = (0.0, 0.0)
        self._mission_takeoff_target = (0.0, 0.0, 0.0)
        self.setpoint: Setpoint | None = None
        """The position controller's current setpoint (None = idle)."""

    # ------------------------------------------------------------------ queries
    @property
    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, hex(self.mode))

    @property
    def home_alt_amsl_m(self) -> float:
        return self.frame.origin.height_amsl_m + self.home_enu_m[2]

    def alt_rel_m(self) -> float:
        """Estimated height above home, metres."""
        return self.body.est_pos_enu_m[2] - self.home_enu_m[2]

    # ------------------------------------------------------------------ mission store
    def set_mission(self, items: list[StoredItem]) -> None:
        """A new mission arrived (or was cleared): convert its positions once."""
        self.items = list(items)
        self._convert_targets()
        self.current_seq = 0
        self.mission_finished = False
        if self.mode == MISSION_MODE and self.armed:
            self._start_mission_at(0)

    def _convert_targets(self) -> None:
        """ENU targets of the positional items (relative altitudes above the current home)."""
        items = self.items
        self.targets_enu_m = [None] * len(items)
        positional = [i for i, it in enumerate(items)
                      if it.is_nav and it.frame != 2 and it.command not in (20, 93)
                      and (it.x, it.y) != (0, 0)]  # lat/lon 0/0 = "where the vehicle is"
        if not positional:
            return
        lla = np.array([[items[i].lat_deg, items[i].lon_deg,
                         items[i].z + (self.home_alt_amsl_m if items[i].relative_alt else 0.0)]
                        for i in positional])
        enu = self.frame.latlon_amsl_to_enu(lla)
        for row, i in enumerate(positional):
            self.targets_enu_m[i] = (float(enu[row, 0]), float(enu[row, 1]),
                                     float(enu[row, 2]))

    def mission_problem(self) -> str | None:
        """Why the mission cannot be flown (PX4's feasibility checks), or None."""
        if not self.items:
            return "Mission rejected: no mission available"
        first = next((t for t in self.targets_enu_m if t is not None), None)
        if first is not None:
            dist = math.hypot(first[0] - self.home_enu_m[0], first[1] - self.home_enu_m[1])
            if dist > self.params["MIS_DIST_1WP"] > 0:
                return (f"Mission rejected: first waypoint too far away: {dist:.0f} m > "
                        f"{self.params['MIS_DIST_1WP']:.0f} m")
        return None

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT."""
        if not 0 <= seq < len(self.items):
            return False
        self.mission_finished = False
        if self.mode == MISSION_MODE and self.armed:
            self._start_mission_at(seq)
        else:
            self.current_seq = seq
        return True

    # ------------------------------------------------------------------ arming and modes
    def arm(self, ready: bool, force: bool) -> tuple[int, str]:
        """COMPONENT_ARM_DISARM(1): (MAV_RESULT, statustext)."""
        if self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if not ready and not force:
            return (mavlink.MAV_RESULT_TEMPORARILY_REJECTED,
                    "Arming denied: Resolve system health failures first")
        if self.landed_state != ON_GROUND and not force:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Arming denied: not landed"
        self.home_enu_m = self.body.est_pos_enu_m  # PX4 sets home where it arms
        self._convert_targets()
        self.armed = True
        self._armed_t = self.t_s
        self._took_off = False
        self._landed_t = None
        if self.mode == MISSION_MODE:
            self._start_mission_at(0 if self.mission_finished else self.current_seq)
        elif self.mode == TAKEOFF_MODE:
            self._start_takeoff(self._takeoff_alt_rel_m)
        return mavlink.MAV_RESULT_ACCEPTED, "Armed by external command"

    def disarm(self, force: bool, reason: str = "Disarmed by external command"
               ) -> tuple[int, str]:
        """COMPONENT_ARM_DISARM(0) or an automatic disarm."""
        if not self.armed:
            return mavlink.MAV_RESULT_ACCEPTED, ""
        if self.landed_state != ON_GROUND and not force:
            return mavlink.MAV_RESULT_TEMPORARILY_REJECTED, "Disarming denied: not landed"
        self.armed = False
        self._pending_triggers.clear()
        if self.mode in (RTL_MODE, LAND_MODE, TAKEOFF_MODE) or (
                self.mode == MISSION_MODE and self.mission_finished):
            self.mode = HOLD_MODE
        return mavlink.MAV_RESULT_ACCEPTED, reason

    def request_mode(self, mode: int) -> int:
        """DO_SET_MODE to a PX4 custom mode: MAV_RESULT."""
        if mode not in MODE_NAMES:
            return mavlink.MAV_RESULT_UNSUPPORTED
        if mode == self.mode:
            return mavlink.MAV_RESULT_ACCEPTED
        if mode == MISSION_MODE:
            problem = self.mission_problem()
            if problem:
                self._say(problem, mavlink.MAV_SEVERITY_CRITICAL)
                return mavlink.MAV_RESULT_TEMPORARILY_REJECTED
            self.mode = mode
            if self.armed:
                if self.mission_finished:
                    self.current_seq = 0
                    self.mission_finished = False
                self._say("Executing Mission", mavlink.MAV_SEVERITY_INFO)
                self._start_mission_at(self.current_seq)
            return mavlink.MAV_RESULT_ACCEPTED
        if mode in (HOLD_MODE, POSCTL_MODE):
            self.mode = mode
            self._enter_hold()
        elif mode == RTL_MODE:
            self.start_rtl()
        elif mode == LAND_MODE:
            self.start_land()
        elif mode == TAKEOFF_MODE:
            self.mode = mode
            if self.armed:
                self._start_takeoff(self._takeoff_alt_rel_m)
        return mavlink.MAV_RESULT_ACCEPTED

    def takeoff(self, alt_rel_m: float | None) -> int:
        """NAV_TAKEOFF command (alt None = MIS_TAKEOFF_ALT)."""
        alt = self.params["MIS_TAKEOFF_ALT"] if alt_rel_m is None else alt_rel_m
        self._takeoff_alt_rel_m = alt
        self.mode = TAKEOFF_MODE
        if alt_rel_m is None:
            self._say(f"Using default takeoff altitude: {alt:.1f} m", mavlink.MAV_SEVERITY_INFO)
        if self.armed:
            self._start_takeoff(alt)
        return mavlink.MAV_RESULT_ACCEPTED

    def reposition(self, target_enu_m: tuple[float, float, float], yaw_deg: float | None,
                   speed_m_s: float | None) -> int:
        """DO_REPOSITION: fly to a point and hold there (mode Hold)."""
        self.mode = HOLD_MODE
        self._hold_target = target_enu_m
        self._hold_yaw_deg = yaw_deg
        self._hold_speed_m_s = speed_m_s if speed_m_s and speed_m_s > 0 else self.cruise_m_s
        return mavlink.MAV_RESULT_ACCEPTED

    def start_rtl(self) -> None:
        """Return to launch: climb, fly home, land."""
        self.mode = RTL_MODE
        self._cancel_triggers()
        self.gimbal.neutral()
        if not self.armed or self.landed_state == ON_GROUND:
            self._phase = "rtl_done"
            return
        est = self.body.est_pos_enu_m
        dist = math.hypot(est[0] - self.home_enu_m[0], est[1] - self.home_enu_m[1])
        rel = self.alt_rel_m()
        ret = max(rel, self.params["RTL_RETURN_ALT"]) if dist > self.params["RTL_MIN_DIST"] \
            else rel
        self._rtl_alt_rel_m = ret
        self._rtl_start_xy = (est[0], est[1])
        self._phase = "rtl_climb"
        self._say(f"RTL: start return at {self.home_alt_amsl_m + ret:.0f} m ({ret:.0f} m above "
                  "destination)", mavlink.MAV_SEVERITY_INFO)

    def start_land(self) -> None:
        """Land where the vehicle is."""
        self.mode = LAND_MODE
        self._cancel_triggers()
        self.gimbal.neutral()
        est = self.body.est_pos_enu_m
        self._hold_target = (est[0], est[1], est[2])
        self._phase = "land"
        if self.armed and self.landed_state != ON_GROUND:
            self.landed_state = LANDING
            self._say("Landing at current position", mavlink.MAV_SEVERITY_INFO)

    # ------------------------------------------------------------------ stepping
    def step(self, t_s: float, dt_s: float) -> None:
        """Advance navigation, kinematics and the gimbal by ``dt_s`` to sim time ``t_s``."""
        self.t_s = t_s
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
        if self.mode == MISSION_MODE and not self.mission_finished:
            return self._mission_setpoint(base)
        if self.mode == TAKEOFF_MODE:
            return self._takeoff_setpoint(self._hold_target)
        if self.mode == RTL_MODE:
            return self._rtl_setpoint(base)
        if self.mode == LAND_MODE:
            return self._land_setpoint(self._hold_target[0], self._hold_target[1])
        if self.landed_state == ON_GROUND and not self._took_off and \
                self._hold_target[2] <= self.body.est_pos_enu_m[2] + 0.05:
            return None  # armed on the ground in Hold: stay there
        return self._guarded(Setpoint(self._hold_target, self._hold_speed_m_s,
                                      yaw_deg=self._hold_yaw_deg, **base))

    def _guarded(self, sp: Setpoint) -> Setpoint:
        """On the ground, climb vertically before flying anywhere (PX4 takes off first)."""
        est = self.body.est_pos_enu_m
        far = math.hypot(sp.pos_enu_m[0] - est[0], sp.pos_enu_m[1] - est[1]) > 1.0
        low = est[2] - self.home_enu_m[2] < 0.8 * self.params["MIS_TAKEOFF_ALT"]
        if far and low and self.landed_state in (ON_GROUND, TAKEOFF):
            alt = max(sp.pos_enu_m[2], self.home_enu_m[2] + self.params["MIS_TAKEOFF_ALT"])
            return self._takeoff_setpoint((est[0], est[1], alt))
        return sp

    def _takeoff_setpoint(self, target: tuple[float, float, float]) -> Setpoint:
        return Setpoint(target, self.cruise_m_s, yaw_deg=self.body.yaw_deg,
                        climb_m_s=self.params["MPC_TKO_SPEED"],
                        descend_m_s=self.params["MPC_Z_VEL_MAX_DN"])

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
        return Setpoint((x, y, self.home_enu_m[2] - 5.0), 1.0, yaw_deg=self.body.yaw_deg,
                        climb_m_s=0.0, descend_m_s=v)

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
            if math.hypot(est[0] - home[0], est[1] - home[1]) <= self.params["NAV_ACC_RAD"] \
                    and self.body.ground_speed_m_s < 0.5:
                self._phase = "rtl_land"
                self.landed_state = LANDING
                self._say("RTL: land at destination", mavlink.MAV_SEVERITY_INFO)
            return Setpoint(target, self.params["MPC_XY_CRUISE"], **base)
        if self._phase == "rtl_land":
            return self._land_setpoint(home[0], home[1])
        return None

    # ------------------------------------------------------------------ mission
    def _start_mission_at(self, seq: int) -> None:
        self.mission_finished = False
        seq = min(max(seq, 0), max(len(self.items) - 1, 0))
        # DO items before the first NAV item run at once.
        while seq < len(self.items) and not self.items[seq].is_nav:
            self._do_item(self.items[seq])
            seq += 1
        if seq >= len(self.items):
            self._finish_mission(len(self.items) - 1)
            return
        self._begin_item(seq)

    def _begin_item(self, seq: int) -> None:
        self.current_seq = seq
        self._item_reached_t = None
        self._item_started_t = self.t_s
        it = self.items[seq]
        self._emit(self.mission_current())
        if it.command == 22:
            alt = it.z if it.relative_alt else it.z - self.home_alt_amsl_m
            est = self.body.est_pos_enu_m
            self._mission_takeoff_target = (est[0], est[1], self.home_enu_m[2] + alt)
            self._say(f"Climb to {alt:.1f} meters above home", mavlink.MAV_SEVERITY_INFO)
        elif it.command == 20:
            self._report_reached(seq)
            self.start_rtl()
        elif it.command in (93,) or self.targets_enu_m[seq] is None:
            est = self.body.est_pos_enu_m
            self._hold_target = (est[0], est[1], est[2])

    def _mission_setpoint(self, base: dict[str, float]) -> Setpoint | None:
        if not self.items:
            return None
        seq = self.current_seq
        it = self.items[seq]
        est = self.body.est_pos_enu_m
        p = self.params
        if it.command == 22:
            target = self._mission_takeoff_target
            if est[2] >= target[2] - p["NAV_MC_ALT_RAD"]:
                self.landed_state = IN_AIR
                self._complete_item(seq)
            return self._takeoff_setpoint(target)
        target = self.targets_enu_m[seq] or self._hold_target
        if it.command == 21:  # NAV_LAND: go there, then land
            if self.landed_state == LANDING or math.hypot(
                    target[0] - est[0], target[1] - est[1]) <= p["NAV_ACC_RAD"]:
                if self.landed_state != LANDING:
                    self.landed_state = LANDING
                    self._cancel_triggers()
                return self._land_setpoint(target[0], target[1])
            return Setpoint((target[0], target[1], est[2]), self.cruise_m_s, **base)
        yaw = it.param4 if it.command in (16, 17, 19) and math.isfinite(it.param4) else None
        arrive = self._pass_through_speed(seq) if it.command == 16 else 0.0
        sp = self._guarded(Setpoint(target, self.cruise_m_s, arrive_speed_m_s=arrive,
                                    yaw_deg=yaw, **base))
        if self._item_reached_t is None and self._position_reached(it, target, yaw):
            self._item_reached_t = self.t_s
        if self._item_reached_t is not None:
            wait = it.param1 if it.command in (16, 19, 93) and math.isfinite(it.param1) else 0.0
            if it.command == 17:
                wait = math.inf
            if self.t_s - self._item_reached_t >= max(wait, 0.0):
                self._complete_item(seq)
        return sp

    def _position_reached(self, it: StoredItem, target: tuple[float, float, float],
                          yaw: float | None) -> bool:
        if it.command == 93:
            return True
        est = self.body.est_pos_enu_m
        acc = it.param2 if it.command == 16 and math.isfinite(it.param2) and it.param2 > 0 \
            else self.params["NAV_ACC_RAD"]
        if math.hypot(target[0] - est[0], target[1] - est[1]) > acc:
            return False
        if abs(target[2] - est[2]) > self.params["NAV_MC_ALT_RAD"]:
            return False
        if yaw is not None:
            return abs(wrap_180(yaw - self.body.yaw_deg)) < self.params["MIS_YAW_ERR"]
        return True

    def _pass_through_speed(self, seq: int) -> float:
        """Speed allowed at a waypoint with no hold: slower the sharper the turn after it."""
        it = self.items[seq]
        if math.isfinite(it.param1) and it.param1 > 0:
            return 0.0
        nxt = next((i for i in range(seq + 1, len(self.items)) if self.items[i].is_nav), None)
        if nxt is None or self.items[nxt].command != 16 or any(
                not self.items[i].is_nav for i in range(seq + 1, nxt)):
            return 0.0
        here, there = self.targets_enu_m[seq], self.targets_enu_m[nxt]
        if here is None or there is None:
            return 0.0
        est = self.body.est_pos_enu_m
        a = (here[0] - est[0], here[1] - est[1])
        b = (there[0] - here[0], there[1] - here[1])
        na, nb = math.hypot(*a), math.hypot(*b)
        if na < 1e-6 or nb < 1e-6:
            return 0.0
        cos_turn = (a[0] * b[0] + a[1] * b[1]) / (na * nb)
        return self.cruise_m_s * max(0.0, cos_turn) ** 2

    def _complete_item(self, seq: int) -> None:
        """A NAV item is done: run the DO items after it, then go to the next NAV item."""
        last = seq
        i = seq + 1
        while i < len(self.items) and not self.items[i].is_nav:
            self._do_item(self.items[i])
            last = i
            i += 1
        self._report_reached(last)
        if i >= len(self.items):
            self._finish_mission(last)
        else:
            self._begin_item(i)

    def _finish_mission(self, last: int) -> None:
        self.mission_finished = True
        self.current_seq = max(last, 0)
        self._emit(self.mission_current())
        self._say("Mission finished, loitering", mavlink.MAV_SEVERITY_INFO)
        self._cancel_triggers()
        self.gimbal.neutral()
        self.mode = HOLD_MODE
        self._enter_hold()

    def _report_reached(self, seq: int) -> None:
        self.reached_seq = seq
        self.reached_repeats_left = REACHED_REPEATS - 1
        self._emit(mavlink.MAVLink_mission_item_reached_message(seq))

    def _do_item(self, it: StoredItem) -> None:
        p5, p6, p7 = it.params5_7
        me = (1, 1)
        if it.command == CMD_CHANGE_SPEED:
            if math.isfinite(it.param2) and it.param2 > 0:
                self.cruise_m_s = min(it.param2, self.params["MPC_XY_VEL_MAX"])
            elif it.param2 == -2 or it.param2 == -1:
                self.cruise_m_s = self.params["MPC_XY_CRUISE"]
        elif it.command == CMD_CONFIGURE:
            if self.params["MNT_MODE_IN"] == 4:
                self.gimbal.configure(it.param1, it.param2, me)
        elif it.command == CMD_PITCHYAW:
            if self.params["MNT_MODE_IN"] == 4:
                self.gimbal.pitch_yaw(it.param1, it.param2, p5, me)
        elif it.command in (CMD_IMAGE_START, CMD_DIGICAM):
            shoot = it.command == CMD_IMAGE_START or p5 == 1
            if shoot and self.params["TRIG_MODE"] != 0:
                self._emit(mavlink.MAVLink_command_long_message(
                    1, 100, CMD_DIGICAM, 0, 0, 0, 0, 0, 1, 0, 0))
                if self.trigger_latency_s <= 0.0:
                    self._photo(it.seq)  # an ideal trigger: this very instant
                else:
                    self._pending_triggers.append((self.t_s + self.trigger_latency_s, it.seq))
        else:
            log.debug("mission item %d: DO command %d not simulated", it.seq, it.command)
        if it.command in (CMD_CHANGE_SPEED, CMD_CONFIGURE, CMD_PITCHYAW):
            # PX4 passes these on to the other components of system 1.
            self._emit(mavlink.MAVLink_command_long_message(
                1, 0, it.command, 0, it.param1, it.param2, it.param3, it.param4, p5, p6, p7))

    # ------------------------------------------------------------------ triggers
    def _fire_due_triggers(self) -> None:
        while self._pending_triggers and self._pending_triggers[0][0] <= self.t_s:
            _, seq = self._pending_triggers.pop(0)
            self._photo(seq)

    def _cancel_triggers(self) -> None:
        if self._pending_triggers:
            log.info("trigger paused with %d photo(s) pending: lost",
                     len(self._pending_triggers))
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
            if self.landed_state == ON_GROUND:
                self.landed_state = TAKEOFF
                self._say("Takeoff detected", mavlink.MAV_SEVERITY_INFO)
        if self.mode == TAKEOFF_MODE and self.armed and not body.on_ground and \
                body.est_pos_enu_m[2] >= self._hold_target[2] - self.params["NAV_MC_ALT_RAD"]:
            self.landed_state = IN_AIR
            self.mode = HOLD_MODE
            self._enter_hold()
        if self.landed_state == TAKEOFF and self.mode != MISSION_MODE and not body.on_ground \
                and self.alt_rel_m() > self.params["NAV_MC_ALT_RAD"] and self.mode != TAKEOFF_MODE:
            self.landed_state = IN_AIR
        if self.armed and not was_on_ground and body.on_ground and self._took_off:
            self.landed_state = ON_GROUND
            self._landed_t = self.t_s
            self._say("Landing detected", mavlink.MAV_SEVERITY_INFO)
            if self.mode == MISSION_MODE and self.items and \
                    self.items[self.current_seq].command == 21:
                self._complete_item(self.current_seq)
        if not self.armed:
            return
        if self._landed_t is not None and self.t_s - self._landed_t >= \
                self.params["COM_DISARM_LAND"]:
            _, text = self.disarm(force=False, reason="Disarmed by landing")
            self._say(text, mavlink.MAV_SEVERITY_INFO)
        elif not self._took_off and self.t_s - self._armed_t >= self.params["COM_DISARM_PRFLT"] \
                > 0:
            _, text = self.disarm(force=False, reason="Disarmed by auto preflight disarming")
            self._say(text, mavlink.MAV_SEVERITY_INFO)

    def _check_battery(self) -> None:
        frac = self.body.battery_fraction
        p = self.params
        level = 3 if frac <= p["BAT_EMERGEN_THR"] else 2 if frac <= p["BAT_CRIT_THR"] else \
            1 if frac <= p["BAT_LOW_THR"] else 0
        if level <= self._battery_level:
            return
        self._battery_level = level
        texts = {1: "Low battery level! Return advised",
                 2: "Critical battery level! Land now", 3: "Dangerous battery level! Landing"}
        self._say(texts[level], mavlink.MAV_SEVERITY_WARNING if level == 1
                  else mavlink.MAV_SEVERITY_CRITICAL)
        if not self.armed or self.landed_state == ON_GROUND:
            return
        action = int(p["COM_LOW_BAT_ACT"])
        if level >= 2 and (action == 2 or (action == 3 and level == 3)):
            if self.mode != LAND_MODE:
                self.start_land()
        elif level == 2 and action == 3 and self.mode not in (RTL_MODE, LAND_MODE):
            self.start_rtl()

    def mission_current(self) -> mavlink.MAVLink_message:
        total = len(self.items) if self.items else 65535
        return mavlink.MAVLink_mission_current_message(self.current_seq if self.items else 0,
                                                       total, 0, 0)
