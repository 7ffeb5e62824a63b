"""One tile task in its own fresh process: ``python -m avr_mission.plan.tile_task FOLDER``.

A Dask worker (:mod:`avr_mission.plan.tile_cluster`) runs each tile in a new process, as the
multiprocessing pool once did with ``maxtasksperchild=1``: a process that planned a tile keeps
some of its heap, and the next tile's peak would start from there, above its estimate. The
process plans ``FOLDER`` (task.json + proxy.ply, :func:`tile_run.plan_tile`) and exits 0; on an
:class:`AvrMissionError` it leaves the error, pickled, in ``FOLDER/error.pickle`` (a private
hand-over to its worker, never an output) and exits :data:`FAILED`. It ends itself when its
worker dies (a killed worker must not leave its tile running).
"""

from __future__ import annotations

import argparse
import os
import pickle
import sys
import threading
import time
from pathlib import Path

FAILED = 3
"""Exit status of a task that failed for bad input (the error is in ERROR_FILE)."""
ERROR_FILE = "error.pickle"
"""The failed task's error, pickled, for its worker to raise again."""
NO_PLOT = "--no-plot"


def _die_with(parent_pid: int, period_s: float = 0.5) -> None:
    """Exit as soon as the process that started this one is gone (then the parent is init)."""

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(137)
            time.sleep(period_s)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument(NO_PLOT, dest="plot", action="store_false")
    args = ap.parse_args(argv)
    _die_with(os.getppid())
    from avr_mission.errors import AvrMissionError
    from avr_mission.fileio import atomic_write_bytes
    from avr_mission.plan import memory, tile_run

    memory.reset_peak_rss()
    try:
        tile_run.plan_tile(args.folder, plot=args.plot)
    except AvrMissionError as exc:
        atomic_write_bytes(args.folder / ERROR_FILE, pickle.dumps(exc))
        return FAILED
    return 0


if __name__ == "__main__":
    sys.exit(main())
