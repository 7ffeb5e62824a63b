"""The simulated autopilot's MAVLink UDP endpoint and its stream scheduler.

Like PX4's API link (local 14580 -> peer 14540), the endpoint binds 127.0.0.1 and sends every
datagram to a fixed peer port; whoever else sends to it is answered too. Each MAVLink message
is one datagram, as PX4 sends them. Faults (outage, loss) act on whole datagrams.
"""

from __future__ import annotations

import logging
import socket
from collections.abc import Callable
from dataclasses import dataclass

from pymavlink.dialects.v20 import development as mavlink

from avr_mission.sim.faults import LinkGate

log = logging.getLogger(__name__)

MAX_PEERS = 8
"""Largest number of distinct peers answered (the fixed one plus senders)."""


class MavlinkEndpoint:
    """A UDP socket speaking MAVLink 2 as system 1 (several components).

    Parameters
    ----------
    target_port
        Fixed peer port on 127.0.0.1 (MAVSDK listens there with ``udpin://0.0.0.0:PORT``).
    bind_port
        Local port; 0 picks a free one (see :attr:`port`).
    gate
        Decides per datagram whether the link carries it.
    """

    def __init__(self, target_port: int, bind_port: int, gate: LinkGate) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(("127.0.0.1", bind_port))
        except OSError as exc:
            self.sock.close()
            from avr_mission.errors import VehicleError

            raise VehicleError(
                f"simulated vehicle cannot bind UDP 127.0.0.1:{bind_port} "
                f"({exc.strerror}); choose a free port"
            ) from None
        self.sock.setblocking(False)
        self.port: int = self.sock.getsockname()[1]
        self.peers: list[tuple[str, int]] = [("127.0.0.1", target_port)]
        self.gate = gate
        self._encoders: dict[int, mavlink.MAVLink] = {}
        self._parser = mavlink.MAVLink(None, srcSystem=0, srcComponent=0)
        self._parser.robust_parsing = True
        self.sent = 0
        self.received = 0

    def _encoder(self, compid: int) -> mavlink.MAVLink:
        enc = self._encoders.get(compid)
        if enc is None:
            enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=compid)
            self._encoders[compid] = enc
        return enc

    def send(self, msg: mavlink.MAVLink_message, t_s: float, compid: int = 1) -> None:
        """Send ``msg`` from component ``compid`` to every peer (subject to faults)."""
        enc = self._encoder(compid)
        data = msg.pack(enc)
        enc.seq = (enc.seq + 1) % 256
        for peer in self.peers:
            if not self.gate.passes(t_s):
                continue
            try:
                self.sock.sendto(data, peer)
                self.sent += 1
            except OSError as exc:  # e.g. ICMP port unreachable reported on a later send
                log.debug("send to %s failed: %s", peer, exc)

    def receive(self, t_s: float) -> list[mavlink.MAVLink_message]:
        """Every message waiting on the socket (those a fault drops are discarded)."""
        out: list[mavlink.MAVLink_message] = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                break
            except ConnectionRefusedError:
                continue  # an earlier datagram hit a closed port
            except OSError:
                break
            if not self.gate.passes(t_s):
                continue
            if addr not in self.peers and len(self.peers) < MAX_PEERS:
                log.info("new MAVLink peer %s:%d", *addr)
                self.peers.append(addr)
            msgs = self._parser.parse_buffer(data) or []
            self.received += len(msgs)
            out.extend(m for m in msgs if m.get_type() != "BAD_DATA")
        return out

    def close(self) -> None:
        self.sock.close()


@dataclass
class Stream:
    """One periodic message: PX4's rate in sim time, capped in wall time."""

    name: str
    rate_hz: float
    """Nominal rate in simulated time (PX4's)."""
    build: Callable[[], list[mavlink.MAVLink_message]]
    wall_cap_hz: float
    """Highest rate in wall-clock time (keeps CPU low at large speed factors)."""
    compid: int = 1
    """Sending component."""
    next_t_s: float = 0.0

    def period_s(self, speed_factor: float) -> float:
        """Sim seconds between two messages at this speed factor."""
        if self.rate_hz <= 0:
            return float("inf")
        return max(1.0 / self.rate_hz, speed_factor / self.wall_cap_hz)


class StreamScheduler:
    """Sends the due streams; message intervals can be changed (SET_MESSAGE_INTERVAL)."""

    def __init__(self, speed_factor: float) -> None:
        self.speed_factor = speed_factor
        self.streams: dict[str, Stream] = {}

    def add(
        self,
        name: str,
        rate_hz: float,
        build: Callable[[], list[mavlink.MAVLink_message]],
        wall_cap_hz: float,
        compid: int = 1,
    ) -> None:
        self.streams[name] = Stream(name, rate_hz, build, wall_cap_hz, compid)

    def set_rate(self, name: str, rate_hz: float) -> bool:
        """Change a stream's sim-time rate; False when there is no such stream."""
        stream = self.streams.get(name)
        if stream is None:
            return False
        stream.rate_hz = rate_hz
        return True

    def due(self, t_s: float) -> list[tuple[mavlink.MAVLink_message, int]]:
        """(message, compid) of every stream due at sim time ``t_s``."""
        out: list[tuple[mavlink.MAVLink_message, int]] = []
        for stream in self.streams.values():
            if t_s < stream.next_t_s:
                continue
            period = stream.period_s(self.speed_factor)
            stream.next_t_s += period
            if stream.next_t_s <= t_s:  # fell behind (e.g. a slow machine): skip, no burst
                stream.next_t_s = t_s + period
            out.extend((msg, stream.compid) for msg in stream.build())
        return out

    def next_due_s(self) -> float:
        return min((s.next_t_s for s in self.streams.values()), default=float("inf"))
