"""Write the bundled synthetic scenes as binary PLY to missions/scenes/.

Usage: ``python tools/make_scenes.py [--edge-m 1.0] [--seed 0] [--out missions/scenes]``.
Each file is the output of :func:`avr_mission.scenes.build_scene`, so it can be rebuilt
bit for bit from the same seed and edge length.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import trimesh

from avr_mission import scenes
from avr_mission.fileio import atomic_write_bytes


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--edge-m", type=float, default=1.0, help="target edge length, metres")
    parser.add_argument("--seed", type=int, default=0, help="scene seed")
    root = Path(__file__).resolve().parents[1]
    parser.add_argument("--out", type=Path, default=root / "missions" / "scenes")
    args = parser.parse_args(argv)
    for name in scenes.SCENE_NAMES:
        mesh = scenes.build_scene(name, seed=args.seed, edge_m=args.edge_m)
        path = args.out / f"{name}.ply"
        atomic_write_bytes(path, trimesh.exchange.ply.export_ply(mesh, encoding="binary"))
        size_mb = path.stat().st_size / 2**20
        sys.stdout.write(
            f"{path}: {len(mesh.faces)} faces, {mesh.area:.0f} m^2, {size_mb:.2f} MB\n"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
