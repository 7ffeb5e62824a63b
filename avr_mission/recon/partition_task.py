"""One partition of a tiled reconstruction in its own fresh process:
``python -m avr_mission.recon.partition_task FOLDER``.

``FOLDER`` holds ``task.json`` (the config, the mesh kind, the visits' folder names) and
``visits/<visit>/`` (the partition's ``photos.json`` and photos), as the Dask task
(:func:`avr_mission.recon.tiles.run_partition`) wrote them from its inputs. The process
reconstructs them, sparse, into ``FOLDER/out`` (:func:`reconstruct.reconstruct`) and writes
``out/partition.json`` (its time and peak memory); on an :class:`AvrMissionError` it exits
:data:`avr_mission.cluster.FAILED` with the error pickled (:func:`avr_mission.cluster.child_main`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from avr_mission.cluster import child_main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    args = ap.parse_args(argv)
    folder: Path = args.folder

    def work() -> None:
        from avr_mission.config import config_from_dict
        from avr_mission.fileio import atomic_write_text
        from avr_mission.plan import memory
        from avr_mission.recon.reconstruct import reconstruct
        from avr_mission.recon.tiles import OUT_DIR, PARTITION_FILE, TASK_FILE, VISITS_DIR

        memory.reset_peak_rss()
        t0 = time.perf_counter()
        task = json.loads((folder / TASK_FILE).read_text(encoding="utf-8"))
        cfg = config_from_dict(task["config"], source=f"tile {task['tile']}")
        visits = [folder / VISITS_DIR / name for name in task["visits"]]
        out = folder / OUT_DIR
        reconstruct(visits, out, cfg, dense=False, mesh_kind=task["mesh"])
        measured = {
            "tile": task["tile"],
            "time_s": round(time.perf_counter() - t0, 2),
            "memory_peak_gib": round(memory.peak_rss_bytes() / memory.GIB, 3),
        }
        atomic_write_text(out / PARTITION_FILE, json.dumps(measured, indent=1) + "\n")

    return child_main(folder, work)


if __name__ == "__main__":
    sys.exit(main())
