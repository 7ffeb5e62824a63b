"""What worker processes log reaches the user through the program's own handlers, and a
warning is said once.

A worker process started with ``spawn`` has no handler of its own: logging's last resort
prints its warnings raw on stderr, beside the CLI's rich ones, and every worker that loads the
same file warns about it again (the demo showed one mesh warning three times). Workers started
with :func:`worker_initializer` send their records to the parent through a queue
(:func:`parent_queue`); the parent hands each to its own logger of the same name, so its
handlers, levels and :class:`SayOnce` apply as to its own records.
"""

from __future__ import annotations

import atexit
import logging
import logging.handlers
import multiprocessing.context
from typing import Any


class SayOnce(logging.Filter):
    """Passes each distinct warning or error (level, logger, text) once; info and debug
    records always."""

    def __init__(self) -> None:
        super().__init__()
        self._said: set[tuple[int, str, str]] = set()

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno < logging.WARNING:
            return True
        key = (record.levelno, record.name, record.getMessage())
        if key in self._said:
            return False
        self._said.add(key)
        return True


class _ToOwnLoggers(logging.handlers.QueueListener):
    """Hands each worker record to the parent's logger of the same name."""

    def handle(self, record: logging.LogRecord) -> None:
        logger = logging.getLogger(record.name)
        if logger.isEnabledFor(record.levelno):
            logger.handle(record)


_QUEUES: dict[str, Any] = {}


def parent_queue(ctx: multiprocessing.context.BaseContext) -> Any:
    """The queue this process's workers of start method ``ctx`` log to, with its listener
    running (one per process and start method, stopped and drained at exit)."""
    method = ctx.get_start_method()
    if method not in _QUEUES:
        queue = ctx.Queue()
        listener = _ToOwnLoggers(queue)
        listener.start()
        atexit.register(listener.stop)
        _QUEUES[method] = queue
    return _QUEUES[method]


def worker_initializer(queue: Any, level: int) -> None:
    """In a worker process: every record at ``level`` or above goes to the parent through
    ``queue`` (see :func:`parent_queue`), none is printed here."""
    root = logging.getLogger()
    for handler in list(root.handlers):
        root.removeHandler(handler)
    root.addHandler(logging.handlers.QueueHandler(queue))
    root.setLevel(level)
