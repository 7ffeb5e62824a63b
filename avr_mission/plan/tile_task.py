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
import sys
from pathlib import Path

from avr_mission.cluster import ERROR_FILE, FAILED, child_main

__all__ = ["ERROR_FILE", "FAILED", "NO_PLOT", "main"]

NO_PLOT = "--no-plot"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument(NO_PLOT, dest="plot", action="store_false")
    args = ap.parse_args(argv)

    def work() -> None:
        from avr_mission.plan import memory, tile_run

        memory.reset_peak_rss()
        tile_run.plan_tile(args.folder, plot=args.plot)

    return child_main(args.folder, work)


if __name__ == "__main__":
    sys.exit(main())
