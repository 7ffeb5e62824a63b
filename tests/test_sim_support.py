"""Helpers for the simulator tests: a pymavlink ground station and a mission builder.

No tests live here; the test_sim_* modules import it.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from avr_mission.config import SimConfig
from avr_mission.geo import LocalFrame, Origin
from avr_mission.sim.faults import Faults
from avr_mission.sim.vehicle import SimVehicle

HOME = (47.3977419, 8.5455938, 488.0)
NAN = float("nan")


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Gcs:
    """A minimal ground station on 127.0.0.1 (sysid 245, compid 190, like MAVSDK)."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = int(self.sock.getsockname()[1])
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.vehicle_addr: tuple[str, int] | None = None
        self.received: list[tuple[float, mavlink.MAVLink_message]] = []

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: mavlink.MAVLink_message) -> None:
        assert self.vehicle_addr is not None, "no datagram from the vehicle yet"
        data = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        self.sock.sendto(data, self.vehicle_addr)

    def pump(self, duration_s: float) -> list[mavlink.MAVLink_message]:
        """Receive for ``duration_s`` wall seconds; return what arrived."""
        out: list[mavlink.MAVLink_message] = []
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            self.vehicle_addr = addr
            for m in self.parser.parse_buffer(data) or []:
                out.append(m)
                self.received.append((time.monotonic(), m))
        return out

    def pump_until(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        """Keep receiving until ``predicate()`` holds (True) or the timeout (False)."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            self.pump(0.05)
            if predicate():
                return True
        return False

    def wait(
        self,
        name: str,
        pred: Callable[[mavlink.MAVLink_message], bool] = lambda m: True,
        timeout_s: float = 5.0,
    ) -> mavlink.MAVLink_message | None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data, addr = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            self.vehicle_addr = addr
            for m in self.parser.parse_buffer(data) or []:
                self.received.append((time.monotonic(), m))
                if m.get_type() == name and pred(m):
                    return m
        return None

    def command(
        self, cmd: int, *params: float, target_comp: int = 1, timeout_s: float = 3.0
    ) -> mavlink.MAVLink_message | None:
        p = list(params) + [NAN] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(1, target_comp, cmd, 0, *p))
        return self.wait("COMMAND_ACK", lambda m: m.command == cmd, timeout_s)

    def upload(self, items: list[MissionItemSpec], timeout_s: float = 10.0) -> int | None:
        """Upload with MISSION_ITEM_INT as MAVSDK does; the final MISSION_ACK type."""
        self.send(mavlink.MAVLink_mission_count_message(1, 1, len(items), 0))
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data, _ = self.sock.recvfrom(65535)
            except TimeoutError:
                continue
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() == "MISSION_REQUEST_INT":
                    self.send(items[m.seq].to_mavlink(m.seq))
                elif m.get_type() == "MISSION_ACK":
                    return int(m.type)
        return None


@dataclass(frozen=True)
class MissionItemSpec:
    """One raw mission item (MISSION_ITEM_INT fields)."""

    frame: int
    command: int
    p1: float = 0.0
    p2: float = 0.0
    p3: float = 0.0
    p4: float = 0.0
    x: int = 0
    y: int = 0
    z: float = 0.0

    def to_mavlink(self, seq: int) -> mavlink.MAVLink_message:
        return mavlink.MAVLink_mission_item_int_message(
            1,
            1,
            seq,
            self.frame,
            self.command,
            1 if seq == 0 else 0,
            1,
            self.p1,
            self.p2,
            self.p3,
            self.p4,
            self.x,
            self.y,
            self.z,
            0,
        )


@dataclass(frozen=True)
class View:
    enu_m: tuple[float, float, float]
    pitch_deg: float
    yaw_deg: float


def layout_mission(
    views: list[View],
    transit: list[tuple[float, float, float]] | None = None,
    home: tuple[float, float, float] = HOME,
    hold_s: float = 1.0,
    acceptance_m: float = 0.5,
    takeoff_m: float = 10.0,
    rtl_delay_s: float = 1.0,
    settle_delay_s: float = 0.0,
) -> list[MissionItemSpec]:
    """The docs/ARCHITECTURE.md item layout (frame 3), built by hand.

    ``transit`` points are flown (hold 0, yaw NaN) after the first view; ``settle_delay_s``
    > 0 adds a NAV_DELAY after each photo.
    """
    frame = LocalFrame(Origin(*home))

    def latlon(enu: tuple[float, float, float]) -> tuple[int, int]:
        lat, lon, _ = frame.enu_to_latlon_amsl([enu])[0]
        return round(lat * 1e7), round(lon * 1e7)

    hx, hy = round(home[0] * 1e7), round(home[1] * 1e7)
    items = [
        MissionItemSpec(3, 22, 0, 0, 0, NAN, hx, hy, takeoff_m),
        MissionItemSpec(2, 178, 1, 5, -1, 0),
        MissionItemSpec(2, 1001, -2, -2, -1, -1, 0, 0, 0),
    ]
    for i, v in enumerate(views):
        x, y = latlon(v.enu_m)
        items.append(MissionItemSpec(2, 1000, v.pitch_deg, 0.0, NAN, NAN, 12, 0, 0))
        items.append(MissionItemSpec(3, 16, hold_s, acceptance_m, 0, v.yaw_deg, x, y, v.enu_m[2]))
        items.append(MissionItemSpec(2, 2000, 0, 0, 1, 0, 0, 0, NAN))
        if settle_delay_s > 0:
            items.append(MissionItemSpec(2, 93, settle_delay_s, -1, -1, -1))
        if i == 0:
            for t in transit or []:
                tx, ty = latlon(t)
                items.append(MissionItemSpec(3, 16, 0, acceptance_m, 0, NAN, tx, ty, t[2]))
    items += [
        MissionItemSpec(2, 93, rtl_delay_s, -1, -1, -1),
        MissionItemSpec(2, 1001, -3, -3, -1, -1),
        MissionItemSpec(2, 20),
    ]
    return items


VIEWS = [
    View((15.0, 0.0, 10.0), -45.0, 0.0),
    View((15.0, 15.0, 12.0), -90.0, 90.0),
    View((0.0, 15.0, 10.0), -30.0, 180.0),
]


def make_vehicle(
    gcs_port: int, speed: float = 20.0, faults: Faults | None = None, **kwargs: object
) -> SimVehicle:
    kwargs.setdefault("ekf_ready_s", 2.0)
    return SimVehicle(
        SimConfig(speed_factor=speed), *HOME, target_port=gcs_port, faults=faults, **kwargs
    )  # type: ignore[arg-type]


def autopilot_ready(m: mavlink.MAVLink_message) -> bool:
    """A HEARTBEAT of the autopilot in STANDBY: estimator ready, armable."""
    return m.get_srcComponent() == 1 and m.system_status == mavlink.MAV_STATE_STANDBY


def arm_and_start(gcs: Gcs) -> None:
    """Wait until armable, arm, switch to AUTO.MISSION (what MAVSDK's start_mission does)."""
    assert gcs.wait("HEARTBEAT", autopilot_ready) is not None
    ack = gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED
    ack = gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 4, 4)
    assert ack is not None and ack.result == mavlink.MAV_RESULT_ACCEPTED


def angle_diff_deg(a: float, b: float) -> float:
    return abs((a - b + 180.0) % 360.0 - 180.0)


def dist(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return math.dist(a, b)
