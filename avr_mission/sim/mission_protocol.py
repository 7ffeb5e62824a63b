"""The MAVLink mission protocol, vehicle side, as PX4 speaks it.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT for each seq (re-requested after a timeout) ->
MISSION_ITEM_INT (or legacy MISSION_ITEM) -> MISSION_ACK. Download: MISSION_REQUEST_LIST ->
MISSION_COUNT -> MISSION_REQUEST_INT / MISSION_ITEM_INT -> the client's MISSION_ACK. Plus
MISSION_CLEAR_ALL and MISSION_SET_CURRENT. Items are stored as PX4 stores them: frames 3 and 0
(GLOBAL_RELATIVE_ALT, GLOBAL) come back as their ``_INT`` twins 6 and 5, NaN params stay NaN.
A new mission replaces the old one only once every item has arrived.

pymavlink 2.4.50's dialect lacks the ``opaque_id`` extension of MISSION_COUNT / MISSION_ACK,
so those go out without it (receivers read 0).
"""

from __future__ import annotations

import logging
import math
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, replace

from pymavlink.dialects.v20 import development as mavlink

log = logging.getLogger(__name__)

MISSION_TYPE_MISSION = 0
RETRY_TIMEOUT_S = 0.25
"""Wall seconds before an unanswered MISSION_REQUEST_INT is sent again."""
TRANSFER_TIMEOUT_S = 5.0
"""Wall seconds without progress after which a transfer is abandoned (PX4's 5 s)."""

GLOBAL_FRAMES = {0: 5, 3: 6, 5: 5, 6: 6, 10: 11, 11: 11}
"""Frame as uploaded -> frame as stored and downloaded (PX4 keeps the _INT variants)."""
SUPPORTED_FRAMES = set(GLOBAL_FRAMES) | {2}
NAV_COMMANDS = {16, 17, 18, 19, 20, 21, 22, 93}
"""Commands that carry a position (or a wait) and are flown as mission legs."""
SUPPORTED_COMMANDS = NAV_COMMANDS | {
    80,
    84,
    85,
    177,
    178,
    179,
    189,
    195,
    196,
    197,
    201,
    203,
    204,
    205,
    206,
    214,
    530,
    531,
    532,
    1000,
    1001,
    2000,
    2001,
    2003,
    2004,
    2500,
    2501,
    3000,
}
"""Mission commands accepted on upload; anything else is refused as MAV_MISSION_UNSUPPORTED."""


@dataclass(frozen=True)
class StoredItem:
    """One mission item as stored (MISSION_ITEM_INT fields; x/y degE7 in global frames)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float

    @property
    def is_nav(self) -> bool:
        return self.command in NAV_COMMANDS

    @property
    def lat_deg(self) -> float:
        return self.x * 1e-7

    @property
    def lon_deg(self) -> float:
        return self.y * 1e-7

    @property
    def params5_7(self) -> tuple[float, float, float]:
        """param5..7 of a non-positional item (x and y carry them as integers)."""
        return float(self.x), float(self.y), self.z

    @property
    def relative_alt(self) -> bool:
        """z is metres above home (frames 3 / 6); otherwise AMSL (0 / 5)."""
        return self.frame in (3, 6)


def mission_checksum(items: list[StoredItem]) -> int:
    """CRC32 over the stored items (what PX4 reports as the mission's opaque id)."""
    crc = 0
    for it in items:
        crc = zlib.crc32(
            struct.pack(
                "<HHHfffffiif",
                it.seq,
                it.frame,
                it.command,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                0.0,
                it.x,
                it.y,
                it.z,
            ),
            crc,
        )
    return crc


def _check_item(item: StoredItem) -> int:
    """MAV_MISSION_RESULT for one uploaded item (0 = accepted)."""
    if item.frame not in SUPPORTED_FRAMES:
        return mavlink.MAV_MISSION_UNSUPPORTED_FRAME
    if item.command not in SUPPORTED_COMMANDS:
        return mavlink.MAV_MISSION_UNSUPPORTED
    if item.is_nav and item.command not in (20, 93) and item.frame != 2:
        if not (-90.0 <= item.lat_deg <= 90.0):
            return mavlink.MAV_MISSION_INVALID_PARAM5_X
        if not (-180.0 <= item.lon_deg <= 180.0):
            return mavlink.MAV_MISSION_INVALID_PARAM6_Y
        if not math.isfinite(item.z):
            return mavlink.MAV_MISSION_INVALID_PARAM7
    return mavlink.MAV_MISSION_ACCEPTED


class MissionServer:
    """Vehicle side of the mission protocol for one autopilot.

    Parameters
    ----------
    send
        Sends one MAVLink message from the autopilot.
    on_new_mission
        Called with the complete item list after every accepted upload or clear.
    max_items
        Largest mission accepted; PX4 SITL holds 65534 items (dataman grows on POSIX), a
        Pixhawk-class board 500-2000: larger uploads get MAV_MISSION_NO_SPACE.
    """

    def __init__(
        self,
        send: Callable[[mavlink.MAVLink_message], None],
        on_new_mission: Callable[[list[StoredItem]], None],
        max_items: int = 65534,
    ) -> None:
        self._send = send
        self._on_new_mission = on_new_mission
        self.max_items = max_items
        self.items: list[StoredItem] = []
        """The mission in use."""
        self._partner: tuple[int, int] = (0, 0)
        self._incoming: list[StoredItem] | None = None
        self._count = 0
        self._last_request_wall = 0.0
        self._last_progress_wall = 0.0
        self.uploads_accepted = 0

    @property
    def checksum(self) -> int:
        return mission_checksum(self.items)

    # ---------------------------------------------------------------- dispatch
    def handle(self, msg: mavlink.MAVLink_message) -> bool:
        """Process one received message; True if it belonged to the mission protocol."""
        name = msg.get_type()
        if name not in (
            "MISSION_COUNT",
            "MISSION_ITEM_INT",
            "MISSION_ITEM",
            "MISSION_REQUEST_LIST",
            "MISSION_REQUEST_INT",
            "MISSION_REQUEST",
            "MISSION_CLEAR_ALL",
            "MISSION_ACK",
        ):
            return False
        if getattr(msg, "target_system", 1) not in (0, 1):
            return True
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        mission_type = getattr(msg, "mission_type", 0)
        if name == "MISSION_ACK":
            return True  # the client's ack of a download: nothing to do
        if mission_type != MISSION_TYPE_MISSION and name != "MISSION_REQUEST_LIST":
            # Geofence and rally points are not simulated; answer as an empty store.
            if name == "MISSION_COUNT":
                result = (
                    mavlink.MAV_MISSION_ACCEPTED
                    if msg.count == 0
                    else mavlink.MAV_MISSION_UNSUPPORTED
                )
                self._ack(src, result, mission_type)
            elif name == "MISSION_CLEAR_ALL":
                self._ack(src, mavlink.MAV_MISSION_ACCEPTED, mission_type)
            return True
        if name == "MISSION_COUNT":
            self._start_upload(src, msg.count)
        elif name in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._receive_item(src, msg, legacy=name == "MISSION_ITEM")
        elif name == "MISSION_REQUEST_LIST":
            count = len(self.items) if mission_type == MISSION_TYPE_MISSION else 0
            self._send(mavlink.MAVLink_mission_count_message(src[0], src[1], count, mission_type))
        elif name in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._send_item(src, msg.seq, legacy=name == "MISSION_REQUEST")
        elif name == "MISSION_CLEAR_ALL":
            self._incoming = None
            self.items = []
            self._on_new_mission([])
            self._ack(src, mavlink.MAV_MISSION_ACCEPTED)
        return True

    def poll(self) -> None:
        """Re-request a missing item or give up on a stalled upload (call often)."""
        if self._incoming is None:
            return
        now = time.monotonic()
        if now - self._last_progress_wall > TRANSFER_TIMEOUT_S:
            log.info(
                "mission upload from %s timed out at item %d of %d",
                self._partner,
                len(self._incoming),
                self._count,
            )
            self._ack(self._partner, mavlink.MAV_MISSION_OPERATION_CANCELLED)
            self._incoming = None
        elif now - self._last_request_wall > RETRY_TIMEOUT_S:
            self._request(len(self._incoming))

    # ---------------------------------------------------------------- upload
    def _start_upload(self, src: tuple[int, int], count: int) -> None:
        self._incoming = None
        if count == 0:
            self.items = []
            self._on_new_mission([])
            self._ack(src, mavlink.MAV_MISSION_ACCEPTED)
            return
        if count > self.max_items:
            self._ack(src, mavlink.MAV_MISSION_NO_SPACE)
            return
        self._partner = src
        self._count = count
        self._incoming = []
        self._last_progress_wall = time.monotonic()
        self._request(0)

    def _request(self, seq: int) -> None:
        self._last_request_wall = time.monotonic()
        self._send(
            mavlink.MAVLink_mission_request_int_message(
                self._partner[0], self._partner[1], seq, MISSION_TYPE_MISSION
            )
        )

    def _receive_item(
        self, src: tuple[int, int], msg: mavlink.MAVLink_message, legacy: bool
    ) -> None:
        if self._incoming is None or src != self._partner:
            if self._incoming is None:
                self._ack(src, mavlink.MAV_MISSION_DENIED)  # item without a MISSION_COUNT
            return
        expected = len(self._incoming)
        if msg.seq == expected - 1:
            return  # a re-sent duplicate of the item we already have
        if msg.seq != expected:
            log.info("mission item seq %d out of sequence (expected %d)", msg.seq, expected)
            self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            self._incoming = None
            return
        frame = msg.frame
        if legacy and frame in GLOBAL_FRAMES:
            x, y = round(msg.x * 1e7), round(msg.y * 1e7)
        elif legacy:
            x, y = round(msg.x), round(msg.y)
        else:
            x, y = int(msg.x), int(msg.y)
        item = StoredItem(
            seq=msg.seq,
            frame=GLOBAL_FRAMES.get(frame, frame),
            command=msg.command,
            current=1 if msg.seq == 0 else 0,
            autocontinue=msg.autocontinue,
            param1=msg.param1,
            param2=msg.param2,
            param3=msg.param3,
            param4=msg.param4,
            x=x,
            y=y,
            z=msg.z,
        )
        result = _check_item(replace(item, frame=frame))
        if result != mavlink.MAV_MISSION_ACCEPTED:
            log.info("mission item %d refused (MAV_MISSION_RESULT %d)", msg.seq, result)
            self._ack(src, result)
            self._incoming = None
            return
        self._incoming.append(item)
        self._last_progress_wall = time.monotonic()
        if len(self._incoming) < self._count:
            self._request(len(self._incoming))
            return
        self.items = self._incoming
        self._incoming = None
        self.uploads_accepted += 1
        self._ack(src, mavlink.MAV_MISSION_ACCEPTED)
        self._on_new_mission(self.items)

    # ---------------------------------------------------------------- download
    def _send_item(self, src: tuple[int, int], seq: int, legacy: bool) -> None:
        if not 0 <= seq < len(self.items):
            self._ack(src, mavlink.MAV_MISSION_INVALID_SEQUENCE)
            return
        it = self.items[seq]
        if legacy:
            scale = 1e-7 if it.frame in GLOBAL_FRAMES else 1.0
            self._send(
                mavlink.MAVLink_mission_item_message(
                    src[0],
                    src[1],
                    it.seq,
                    it.frame,
                    it.command,
                    it.current,
                    it.autocontinue,
                    it.param1,
                    it.param2,
                    it.param3,
                    it.param4,
                    it.x * scale,
                    it.y * scale,
                    it.z,
                    MISSION_TYPE_MISSION,
                )
            )
            return
        self._send(
            mavlink.MAVLink_mission_item_int_message(
                src[0],
                src[1],
                it.seq,
                it.frame,
                it.command,
                it.current,
                it.autocontinue,
                it.param1,
                it.param2,
                it.param3,
                it.param4,
                it.x,
                it.y,
                it.z,
                MISSION_TYPE_MISSION,
            )
        )

    def _ack(
        self, dst: tuple[int, int], result: int, mission_type: int = MISSION_TYPE_MISSION
    ) -> None:
        self._send(mavlink.MAVLink_mission_ack_message(dst[0], dst[1], result, mission_type))
