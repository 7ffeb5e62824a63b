"""One partition of a tiled reconstruction in its own fresh process:
``python -m avr_mission.recon.partition_task FOLDER``.

``FOLDER`` holds ``task.json`` (the config, the mesh kind, the visits' folder names) and
``visits/<visit>/`` (the partition's ``photos.json`` and photos), as the Dask task
(:func:`avr_mission.recon.tiles.run_partition`) wrote them from its inputs. The process
reconstructs them into ``FOLDER/out`` (:func:`reconstruct.reconstruct`: dense unless the task
says sparse) and then writes ``FOLDER/keep``, what the task returns: the partition's
``sparse/0`` and ``report.json`` whole, and its ``points.ply``, ``proxy.ply``,
``dense/points.ply``, ``dense/mesh.ply`` and ``dense/frontier.ply`` cut to what its tile owns
(points whose (east, north) is nearest its core, faces whose centre is;
:func:`avr_mission.recon.plyparts.clip`), never its database or depth maps; and
``keep/partition.json`` (its time, peak memory and what it owns). On an
:class:`AvrMissionError` it exits :data:`avr_mission.cluster.FAILED` with the error pickled
(:func:`avr_mission.cluster.child_main`).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from avr_mission.cluster import child_main

OWNED = ("points.ply", "proxy.ply", "dense/points.ply", "dense/mesh.ply", "dense/frontier.ply")
"""The outputs cut to what the tile owns (those the partition made)."""


def keep_owned(out: Path, keep: Path, cores: list[Any], index: int, dense: bool) -> dict[str, Any]:
    """``out``'s outputs a tile returns into ``keep`` (see the module); what it owns, per file
    (vertices, faces). A dense task's proxy gets the dense face properties (0) where its
    partition made no dense model, so every tile's proxy has the same properties."""
    import shutil

    from avr_mission.recon import plyparts
    from avr_mission.recon.proxy import DENSE_PROPS

    shutil.copytree(out / "sparse", keep / "sparse")
    shutil.copyfile(out / "report.json", keep / "report.json")
    owned = plyparts.owned_by([tuple(c) for c in cores], index)
    counts: dict[str, Any] = {}
    for rel in OWNED:
        if (out / rel).is_file():
            (keep / rel).parent.mkdir(parents=True, exist_ok=True)
            counts[rel] = list(plyparts.clip(out / rel, keep / rel, owned))
    if dense:
        plyparts.add_face_properties(keep / "proxy.ply", DENSE_PROPS)
    return counts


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
        from avr_mission.recon.tiles import (
            KEEP_DIR,
            OUT_DIR,
            PARTITION_FILE,
            TASK_FILE,
            VISITS_DIR,
        )

        memory.reset_peak_rss()
        t0 = time.perf_counter()
        task = json.loads((folder / TASK_FILE).read_text(encoding="utf-8"))
        cfg = config_from_dict(task["config"], source=f"tile {task['tile']}")
        visits = [folder / VISITS_DIR / name for name in task["visits"]]
        out, keep = folder / OUT_DIR, folder / KEEP_DIR
        area = folder / task["area"] if task.get("area") else None
        dense = bool(task.get("dense", False))
        reconstruct(visits, out, cfg, dense=dense, mesh_kind=task["mesh"], area=area)
        t_own = time.perf_counter()
        owned = keep_owned(out, keep, task["cores"], int(task["index"]), dense)
        measured = {
            "tile": task["tile"],
            "time_s": round(time.perf_counter() - t0, 2),
            "clip_s": round(time.perf_counter() - t_own, 3),
            "memory_peak_gib": round(memory.peak_rss_bytes() / memory.GIB, 3),
            "owned": owned,
            "mesh_poisson_depth": cfg.recon.mesh_poisson_depth if dense else None,
        }
        atomic_write_text(keep / PARTITION_FILE, json.dumps(measured, indent=1) + "\n")

    return child_main(folder, work)


if __name__ == "__main__":
    sys.exit(main())
