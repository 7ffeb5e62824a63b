"""Mission execution of the simulated autopilot (the Mission mode of PX4's navigator).

A NAV item is current (MISSION_CURRENT) until it is reached: position within the acceptance
radius (param2, else NAV_ACC_RAD) and NAV_MC_ALT_RAD, then the heading, then the hold time
(param1) counted from the moment the position was reached, as PX4 v1.15 does
(``mission_block.cpp``, ``MissionBlock::is_mission_item_reached_or_completed``; the recorded
flight's ``navigator_mission_item`` and ``vehicle_attitude``: after a long turn the photo fires
as the heading comes within 12 deg). The heading of a param4 yaw is checked only while
MIS_YAW_TMT is off (<= 0): it must be within MIS_YAW_ERR when the hold is over. (PX4 latches
the heading once accepted; its navigator checks it a cycle after an item starts, when a fast
turn has left the band again, so it waits for the swing back: the recording's photos are at
most 14 deg off with MIS_YAW_ERR 12, where a latch at this vehicle's step gave 29 deg.) With
MIS_YAW_TMT > 0 PX4 "ignores not forced headings": the yaw is
accepted at once, and only a forced heading (the one PX4 adds itself when it resumes a
mission, below) is waited for, the mission failing after MIS_YAW_TMT. The DO items after it
then run at once and MISSION_ITEM_REACHED reports the last of them; MISSION_CURRENT jumps to
the next NAV item.

A mission paused (Hold) and continued resumes as PX4's ``MissionBase::on_activation`` does
(``mission_base.cpp``): where the last camera trigger item before the item it was paused at is
an IMAGE_START_CAPTURE (``cameraWasTriggering``), it goes back to the position item before the
pause, reaches it twice (``_align_heading_necessary``: reached, then reset and reached again,
its hold run again; a waypoint without a yaw is given the bearing to the next one as a forced
heading), and once past it replays the cached trigger item beside the capture item after it:
two photos of that view, 48 ms apart in the recorded flight (triggers 343 and 344 at 2612.8 s,
after the resume at 2609.3 s). The cached gimbal and speed items are replayed at the resume.
A photo item commands the trigger, which fires ``trigger_latency_s`` later. A waypoint with
no hold is flown through at PX4's corner speed (the arc within its acceptance radius), even with
DO items before the next waypoint. When the last item is done
PX4 says "Mission finished, loitering", levels and releases the gimbal and switches to Hold.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import development as mavlink

from avr_mission.geo import LocalFrame
from avr_mission.sim import modes
from avr_mission.sim.dynamics import Multicopter, Setpoint, braking_speed_m_s, wrap_180
from avr_mission.sim.gimbal import Gimbal
from avr_mission.sim.mission_protocol import StoredItem
from avr_mission.sim.params import Params

log = logging.getLogger(__name__)

_CMD_IMAGE_STOP, _CMD_TRIGGER_CONTROL, _CMD_CAM_TRIGG_DIST = 2001, 2003, 206
_POSITION_COMMANDS = (16, 17, 19, 21, 22, 31)
"""PX4's ``MissionBlock::item_contains_position`` (waypoint, loiters, land, take-off)."""


def _is_position(it: StoredItem) -> bool:
    return it.command in _POSITION_COMMANDS


def _was_triggering(trigger: StoredItem | None) -> bool:
    """PX4's ``MissionBase::cameraWasTriggering`` of the cached trigger item."""
    if trigger is None:
        return False
    if trigger.command == _CMD_TRIGGER_CONTROL:
        return int(trigger.param1 + 0.5) == 1
    if trigger.command == _CMD_CAM_TRIGG_DIST:
        return trigger.param1 > 0.0
    return trigger.command == modes.CMD_IMAGE_START


class MissionRunner:
    """Mission-mode behaviour, mixed into :class:`avr_mission.sim.navigator.Navigator`.

    The attributes below are set up by the navigator's constructor.
    """

    body: Multicopter
    gimbal: Gimbal
    params: Params
    frame: LocalFrame
    items: list[StoredItem]
    targets_enu_m: list[tuple[float, float, float] | None]
    current_seq: int
    mission_finished: bool
    mode: int
    armed: bool
    landed_state: int
    cruise_m_s: float
    home_enu_m: tuple[float, float, float]
    reached_seq: int | None
    reached_repeats_left: int
    t_s: float
    trigger_latency_s: float | None
    trigger_delays_s: Callable[[], list[float]]
    _emit: Callable[[mavlink.MAVLink_message], None]
    _say: Callable[[str, int], None]
    _photo: Callable[[int | None], None]
    _hold_target: tuple[float, float, float]
    _item_reached_t: float | None
    _item_started_t: float
    _item_start_enu_m: tuple[float, float, float]
    _mission_takeoff_target: tuple[float, float, float]
    _pending_triggers: list[tuple[float, int | None]]
    _forced_yaw_deg: float | None
    _inactivation_seq: int | None
    _align_heading_seq: int | None
    _replay_trigger: tuple[int, StoredItem] | None

    @property
    def home_alt_amsl_m(self) -> float:
        return self.frame.origin.height_amsl_m + self.home_enu_m[2]

    def alt_rel_m(self) -> float:
        """Estimated height above home, metres."""
        return self.body.est_pos_enu_m[2] - self.home_enu_m[2]

    # Behaviour the navigator provides (its modes and setpoints).
    start_rtl: Callable[[], None]
    mission_current: Callable[[], mavlink.MAVLink_message]
    _cancel_triggers: Callable[[], None]
    _enter_hold: Callable[[], None]
    _guarded: Callable[[Setpoint], Setpoint]
    _land_setpoint: Callable[[float, float], Setpoint]
    _takeoff_setpoint: Callable[[tuple[float, float, float]], Setpoint]

    def set_mission(self, items: list[StoredItem]) -> None:
        """A new mission arrived (or was cleared): convert its positions once."""
        self.items = list(items)
        self._convert_targets()
        self.current_seq = 0
        self.mission_finished = False
        self._inactivation_seq = None  # a new mission starts afresh: nothing to resume
        self._align_heading_seq = None
        self._replay_trigger = None
        if self.mode == modes.MISSION_MODE and self.armed:
            self._start_mission_at(0)

    def _convert_targets(self) -> None:
        """ENU targets of the positional items (relative altitudes above the current home)."""
        items = self.items
        self.targets_enu_m = [None] * len(items)
        positional = [
            i
            for i, it in enumerate(items)
            if it.is_nav and it.frame != 2 and it.command not in (20, 93) and (it.x, it.y) != (0, 0)
        ]  # lat/lon 0/0 = "where the vehicle is"
        if not positional:
            return
        lla = np.array(
            [
                [
                    items[i].lat_deg,
                    items[i].lon_deg,
                    items[i].z + (self.home_alt_amsl_m if items[i].relative_alt else 0.0),
                ]
                for i in positional
            ]
        )
        enu = self.frame.latlon_amsl_to_enu(lla)
        for row, i in enumerate(positional):
            self.targets_enu_m[i] = (float(enu[row, 0]), float(enu[row, 1]), float(enu[row, 2]))

    def mission_problem(self) -> str | None:
        """Why the mission cannot be flown (PX4's feasibility checks), or None."""
        if not self.items:
            return "Mission rejected: no mission available"
        first = next((t for t in self.targets_enu_m if t is not None), None)
        if first is not None:
            dist = math.hypot(first[0] - self.home_enu_m[0], first[1] - self.home_enu_m[1])
            if dist > self.params["MIS_DIST_1WP"] > 0:
                return (
                    f"Mission rejected: first waypoint too far away: {dist:.0f} m > "
                    f"{self.params['MIS_DIST_1WP']:.0f} m"
                )
        return None

    def set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT."""
        if not 0 <= seq < len(self.items):
            return False
        self.mission_finished = False
        if self.mode == modes.MISSION_MODE and self.armed:
            self._start_mission_at(seq)
        else:
            self.current_seq = seq
        return True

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
        self._forced_yaw_deg = None
        self._item_started_t = self.t_s
        self._item_start_enu_m = self.body.est_pos_enu_m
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
                self.landed_state = modes.IN_AIR
                self._complete_item(seq)
            return self._takeoff_setpoint(target)
        target = self.targets_enu_m[seq] or self._hold_target
        if it.command == 21:  # NAV_LAND: go there, then land
            if (
                self.landed_state == modes.LANDING
                or math.hypot(target[0] - est[0], target[1] - est[1]) <= p["NAV_ACC_RAD"]
            ):
                if self.landed_state != modes.LANDING:
                    self.landed_state = modes.LANDING
                    self._cancel_triggers()
                return self._land_setpoint(target[0], target[1])
            return Setpoint((target[0], target[1], est[2]), self.cruise_m_s, **base)
        yaw = it.param4 if it.command in (16, 17, 19) and math.isfinite(it.param4) else None
        forced = self._forced_yaw_deg is not None
        if forced:
            yaw = self._forced_yaw_deg
        arrive = self._pass_through_speed(seq) if it.command == 16 else 0.0
        sp = self._guarded(
            Setpoint(target, self.cruise_m_s, arrive_speed_m_s=arrive, yaw_deg=yaw, **base)
        )
        # PX4 v1.15 (MissionBlock::is_mission_item_reached_or_completed): the hold time runs
        # from the moment the position is reached; the heading must have been accepted too
        # (_yaw_reached). A long turn thus eats the hold, and the item completes as soon as the
        # heading comes within 12 deg, still turning: the recording's photos up to 14 deg off.
        if self._item_reached_t is None and self._position_reached(it, target):
            self._item_reached_t = self.t_s
        if self._item_reached_t is not None and self._yaw_reached(yaw, forced):
            wait = it.param1 if it.command in (16, 19, 93) and math.isfinite(it.param1) else 0.0
            if it.command == 17:
                wait = math.inf
            if self.t_s - self._item_reached_t >= max(wait, 0.0):
                if self._align_heading_seq == seq:
                    self._align_heading(seq)
                else:
                    self._complete_item(seq)
        return sp

    def _yaw_reached(self, yaw: float | None, forced: bool) -> bool:
        """Whether PX4 accepts the heading now: within MIS_YAW_ERR, or at once where MIS_YAW_TMT
        > 0 and the heading is not forced ("accept yaw if reached or if timeout is set in which
        case we ignore not forced headings"). A forced heading not reached within MIS_YAW_TMT
        fails the mission ("unable to reach heading within timeout"): the vehicle holds."""
        if yaw is None:
            return True
        if abs(wrap_180(yaw - self.body.yaw_deg)) < self.params["MIS_YAW_ERR"]:
            return True
        timeout = self.params["MIS_YAW_TMT"]
        if timeout > 0 and not forced:
            return True
        if (
            forced
            and timeout > 0
            and self._item_reached_t is not None
            and self.t_s - self._item_reached_t >= timeout
        ):
            self._say(
                "Mission failed: unable to reach heading within timeout",
                mavlink.MAV_SEVERITY_CRITICAL,
            )
            self.mode = modes.HOLD_MODE
            self._enter_hold()
        return False

    # ------------------------------------------------------------------ pause and resume
    def _leave_mission(self) -> None:
        """The Mission mode is left (Hold, RTL, Land, a reposition): PX4's ``on_inactivation``
        keeps the item it was at, ``_inactivation_index``."""
        if self.mode == modes.MISSION_MODE and not self.mission_finished and self.items:
            self._inactivation_seq = self.current_seq

    def _cached(self, end: int) -> dict[str, StoredItem]:
        """PX4's item cache (``MissionBase::cacheItem``) of the items before ``end``: the last
        gimbal configure, gimbal pitch/yaw, speed change and camera trigger item."""
        kinds = {
            modes.CMD_CONFIGURE: "configure",
            modes.CMD_PITCHYAW: "pitchyaw",
            modes.CMD_CHANGE_SPEED: "speed",
            modes.CMD_IMAGE_START: "trigger",
            _CMD_IMAGE_STOP: "trigger",
            _CMD_TRIGGER_CONTROL: "trigger",
            _CMD_CAM_TRIGG_DIST: "trigger",
        }
        out: dict[str, StoredItem] = {}
        for it in self.items[: max(end, 0)]:
            kind = kinds.get(it.command)
            if kind is not None:
                out[kind] = it
        return out

    def _resume_mission(self) -> None:
        """Mission mode entered again, armed, the mission not finished (see the module)."""
        seq = self.current_seq
        inactivated, self._inactivation_seq = self._inactivation_seq, None
        cache = self._cached(seq)
        for kind in ("configure", "pitchyaw", "speed"):  # replayed at once (the recording)
            if kind in cache:
                self._do_item(cache[kind])
        trigger = cache.get("trigger")
        if inactivated is not None and inactivated > 0 and _was_triggering(trigger):
            back = next(
                (i for i in range(inactivated - 1, -1, -1) if _is_position(self.items[i])), None
            )
            if back is not None and trigger is not None:
                self._align_heading_seq = back
                self._replay_trigger = (back, trigger)
                self._begin_item(back)
                return
        self._start_mission_at(seq)

    def _align_heading(self, seq: int) -> None:
        """The resume item is reached the first time (``_align_heading_necessary``): without a
        yaw of its own it gets the bearing to the next position item, forced; either way it must
        be reached again, its hold run again."""
        self._align_heading_seq = None
        it = self.items[seq]
        nxt = next(
            (i for i in range(seq + 1, len(self.items)) if _is_position(self.items[i])), None
        )
        here = self.targets_enu_m[seq]
        there = None if nxt is None else self.targets_enu_m[nxt]
        own_yaw = it.command in (16, 17, 19) and math.isfinite(it.param4)
        if not own_yaw and here is not None and there is not None:
            self._forced_yaw_deg = (
                math.degrees(math.atan2(there[0] - here[0], there[1] - here[1])) % 360.0
            )
        self._item_reached_t = None

    def _position_reached(self, it: StoredItem, target: tuple[float, float, float]) -> bool:
        if it.command == 93:
            return True
        est = self.body.est_pos_enu_m
        if math.hypot(target[0] - est[0], target[1] - est[1]) > self._acceptance_m(it):
            return False
        return abs(target[2] - est[2]) <= self.params["NAV_MC_ALT_RAD"]

    def _acceptance_m(self, it: StoredItem) -> float:
        """A waypoint's horizontal acceptance radius: param2, else NAV_ACC_RAD."""
        if it.command == 16 and math.isfinite(it.param2) and it.param2 > 0:
            return float(it.param2)
        return float(self.params["NAV_ACC_RAD"])

    def _pass_through_speed(self, seq: int) -> float:
        """Speed allowed at a waypoint with no hold, as PX4's mission flight task sets it
        (``computeXYSpeedFromWaypoints``): the arc tangent to both legs within the acceptance
        radius flown at MPC_ACC_HOR x MPC_XY_TRAJ_P, and no faster than the vehicle can still
        stop within the next leg. The corner's angle is that of the legs (from the previous
        waypoint, PX4's triplet), not of the vehicle's wandering estimate. The recorded flight
        shows the triplet's next setpoint valid across a gimbal item (seq 108), so DO items
        between the two waypoints do not make it a stop."""
        it = self.items[seq]
        if math.isfinite(it.param1) and it.param1 > 0:
            return 0.0
        nxt = next((i for i in range(seq + 1, len(self.items)) if self.items[i].is_nav), None)
        if nxt is None or self.items[nxt].command != 16:
            return 0.0  # the DO items in between do not stop it: PX4's triplet skips them
        here, there = self.targets_enu_m[seq], self.targets_enu_m[nxt]
        if here is None or there is None:
            return 0.0
        came = self._item_start_enu_m
        for i in range(seq - 1, -1, -1):
            if (prev := self.targets_enu_m[i]) is not None:
                came = prev
                break
        a = (here[0] - came[0], here[1] - came[1])
        b = (there[0] - here[0], there[1] - here[1])
        na, nb = math.hypot(*a), math.hypot(*b)
        if na < 1e-6 or nb < 1e-6:
            return 0.0
        cos_turn = max(-1.0, min(1.0, (a[0] * b[0] + a[1] * b[1]) / (na * nb)))
        opening = math.pi - math.acos(cos_turn)  # between the legs: pi = straight on
        p = self.params
        accel = self.body.accel_limit_m_s2
        v_turn = (
            math.sqrt(accel * p["MPC_XY_TRAJ_P"] * self._acceptance_m(it) * math.tan(opening / 2.0))
            if opening < math.pi - 1e-6
            else math.inf
        )
        v_exit = braking_speed_m_s(p["MPC_JERK_AUTO"], accel, nb, 0.0)
        return min(self.cruise_m_s, v_turn, v_exit)

    def _complete_item(self, seq: int) -> None:
        """A NAV item is done: run the DO items after it, then go to the next NAV item."""
        last = seq
        i = seq + 1
        while i < len(self.items) and not self.items[i].is_nav:
            self._do_item(self.items[i])
            last = i
            i += 1
        if self._replay_trigger is not None and self._replay_trigger[0] == seq:
            # past the resume item: PX4 replays the cached trigger item (on_active,
            # replayCachedTriggerItems), beside the capture item just run
            self._do_item(self._replay_trigger[1])
            self._replay_trigger = None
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
        self.mode = modes.HOLD_MODE
        self._enter_hold()

    def _report_reached(self, seq: int) -> None:
        self.reached_seq = seq
        self.reached_repeats_left = modes.REACHED_REPEATS - 1
        self._emit(mavlink.MAVLink_mission_item_reached_message(seq))

    def _do_item(self, it: StoredItem) -> None:
        p5, p6, p7 = it.params5_7
        me = (1, 1)
        if it.command == modes.CMD_CHANGE_SPEED:
            if math.isfinite(it.param2) and it.param2 > 0:
                self.cruise_m_s = min(it.param2, self.params["MPC_XY_VEL_MAX"])
            elif it.param2 == -2 or it.param2 == -1:
                self.cruise_m_s = self.params["MPC_XY_CRUISE"]
        elif it.command == modes.CMD_CONFIGURE:
            if self.params["MNT_MODE_IN"] == 4:
                self.gimbal.configure(it.param1, it.param2, me)
        elif it.command == modes.CMD_PITCHYAW:
            if self.params["MNT_MODE_IN"] == 4:
                self.gimbal.pitch_yaw(it.param1, it.param2, p5, me)
        elif it.command in (modes.CMD_IMAGE_START, modes.CMD_DIGICAM):
            shoot = it.command == modes.CMD_IMAGE_START or p5 == 1
            if shoot and self.params["TRIG_MODE"] != 0:
                self._emit(
                    mavlink.MAVLink_command_long_message(
                        1, 100, modes.CMD_DIGICAM, 0, 0, 0, 0, 0, 1, 0, 0
                    )
                )
                for delay in self.trigger_delays_s():
                    if delay <= 0.0:
                        self._photo(it.seq)  # an ideal trigger: this very instant
                    else:
                        self._pending_triggers.append((self.t_s + delay, it.seq))
                self._pending_triggers.sort(key=lambda p: p[0])
        else:
            log.debug("mission item %d: DO command %d not simulated", it.seq, it.command)
        if it.command in (modes.CMD_CHANGE_SPEED, modes.CMD_CONFIGURE, modes.CMD_PITCHYAW):
            # PX4 passes these on to the other components of system 1.
            self._emit(
                mavlink.MAVLink_command_long_message(
                    1, 0, it.command, 0, it.param1, it.param2, it.param3, it.param4, p5, p6, p7
                )
            )
