"""The MCAP flight log: a crash-safe writer and a reader that recovers truncated files.

Crash safety: messages go into small zstd chunks (32 KiB) and the writer flushes at least every
``flush_interval_s``, so a killed executor leaves every message up to its last flush readable
(with mcap's default 1 MiB chunks a writer killed after seconds leaves nothing). The reader walks
the records in file order (mcap's streaming reader, the one ``NonSeekingReader`` uses with
``log_time_order=False``), keeps every complete record and stops quietly at a torn end.

The log is written straight to its final path, not to a temporary file renamed at the end:
after a crash the partial log is the record of what happened, so it must be where the user
looks for it.
"""

from __future__ import annotations

import json
import logging
import os
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mcap.exceptions import McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer
from zstandard import ZstdError

from avr_mission.errors import FlightLogError
from avr_mission.flight.schemas import CHANNELS

logger = logging.getLogger(__name__)

CHUNK_SIZE_BYTES = 32 * 1024
"""Chunk size of the flight log; small, so little is lost when the writer is killed."""


def _finite(obj: Any) -> Any:
    """``obj`` with every NaN or infinity replaced by None (JSON has no NaN)."""
    if isinstance(obj, float):
        return obj if obj == obj and obj not in (float("inf"), float("-inf")) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _stamp(t_ns: int) -> dict[str, int]:
    return {"sec": t_ns // 1_000_000_000, "nsec": t_ns % 1_000_000_000}


class FlightLogWriter:
    """Writes one flight log; every channel of :data:`schemas.CHANNELS` is registered up front.

    Parameters
    ----------
    path
        The ``.mcap`` file to create (replaced when it exists).
    flush_interval_s
        Longest time between flushes to the operating system, seconds.

    Raises
    ------
    FlightLogError
        When the file cannot be created (missing or read-only folder, a folder in the way).
    """

    def __init__(self, path: str | Path, flush_interval_s: float = 0.5) -> None:
        self.path = Path(path)
        self.flush_interval_s = flush_interval_s
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed in close())
        except OSError as exc:
            raise FlightLogError(
                f"{self.path}: cannot create the flight log "
                f"({exc.strerror or exc}); pass a writable --log path"
            ) from None
        self._writer = Writer(
            self._stream, chunk_size=CHUNK_SIZE_BYTES, compression=CompressionType.ZSTD
        )
        self._writer.start(profile="", library="avr-mission")
        self._channels: dict[str, int] = {}
        for topic, schema in CHANNELS.items():
            sid = self._writer.register_schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            self._channels[topic] = self._writer.register_channel(
                topic=topic, message_encoding="json", schema_id=sid
            )
        self._sequence = 0
        self._last_flush = time.monotonic()
        self.message_count = 0
        self.closed = False
        self.flush()  # the magic and the channels on disk at once: a log killed now reads

    def write(self, topic: str, payload: dict[str, Any], t_ns: int | None = None) -> None:
        """Log one message on ``topic``; ``timestamp`` is added from ``t_ns`` (unix ns, now)."""
        if self.closed:
            return
        t = time.time_ns() if t_ns is None else t_ns
        body = {"timestamp": _stamp(t), **payload}
        try:
            data = json.dumps(body, allow_nan=False)
        except ValueError:
            data = json.dumps(_finite(body), allow_nan=False)
        self._writer.add_message(
            channel_id=self._channels[topic],
            log_time=t,
            publish_time=t,
            data=data.encode(),
            sequence=self._sequence,
        )
        self._sequence += 1
        self.message_count += 1
        if time.monotonic() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def add_metadata(self, name: str, data: dict[str, Any]) -> None:
        """Write a metadata record; values that are not strings are stored as JSON."""
        flat = {
            k: v if isinstance(v, str) else json.dumps(_finite(v), allow_nan=False)
            for k, v in data.items()
        }
        self._writer.add_metadata(name, flat)
        self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand everything to the operating system."""
        if self.closed:
            return
        self._writer.flush()
        self._last_flush = time.monotonic()

    def close(self) -> None:
        """Write the summary section and close the file (safe to call twice)."""
        if self.closed:
            return
        try:
            self._writer.finish()
            self._stream.flush()
            os.fsync(self._stream.fileno())
        finally:
            self._stream.close()
            self.closed = True

    def __enter__(self) -> FlightLogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass
class FlightLog:
    """Everything recovered from a flight log.

    ``messages[topic]`` is a list of ``(log_time_ns, payload)`` in log-time order;
    ``metadata[name]`` maps keys to decoded values (JSON where it parses).
    """

    path: Path
    metadata: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, dict[str, Any]]]] = field(default_factory=dict)
    complete: bool = False
    """True when the file ended with its footer (the writer closed it cleanly)."""
    end_error: str = ""
    """Why reading stopped early, for a truncated file."""

    def topic(self, name: str) -> list[tuple[int, dict[str, Any]]]:
        return self.messages.get(name, [])

    @property
    def message_count(self) -> int:
        return sum(len(v) for v in self.messages.values())


def _decode_value(text: str) -> Any:
    try:
        return json.loads(text)
    except ValueError:
        return text


def read_flight_log(path: str | Path) -> FlightLog:
    """Read every complete record of a flight log, also from a truncated (crashed) file.

    Raises
    ------
    FlightLogError
        When the file is missing or is not an MCAP file at all.
    """
    p = Path(path)
    log = FlightLog(path=p)
    channels: dict[int, Channel] = {}
    try:
        handle = open(p, "rb")  # noqa: SIM115 (closed below)
    except OSError as exc:
        raise FlightLogError(
            f"{p}: cannot open the flight log ({exc.strerror or exc}); check the path"
        ) from None
    with handle:
        head = handle.read(8)
        if head != b"\x89MCAP0\r\n":
            raise FlightLogError(
                f"{p}: not an MCAP file (bad magic); pass a flight log written by 'avr-mission fly'"
            )
        handle.seek(0)
        reader = StreamReader(handle)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    channels[record.id] = record
                elif isinstance(record, Message):
                    ch = channels.get(record.channel_id)
                    if ch is None:
                        continue
                    try:
                        payload = json.loads(record.data)
                    except ValueError:
                        continue
                    log.messages.setdefault(ch.topic, []).append((record.log_time, payload))
                elif isinstance(record, Metadata):
                    log.metadata[record.name] = {
                        k: _decode_value(v) for k, v in record.metadata.items()
                    }
                elif isinstance(record, Schema):
                    continue
            log.complete = True
        except (McapError, EOFError, ValueError, OSError, ZstdError, struct.error) as exc:
            # A killed writer leaves a torn last record: keep what came before it.
            log.end_error = f"{type(exc).__name__}: {exc}"
    for msgs in log.messages.values():
        msgs.sort(key=lambda m: m[0])
    if not log.complete:
        logger.info(
            "%s: truncated flight log, recovered %d messages (%s)",
            p,
            log.message_count,
            log.end_error,
        )
    return log
