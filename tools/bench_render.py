"""Benchmark of the photo renderer: megapixels per second, one process and a pool of two.

Scenes: a synthetic textured site built here (ground, buildings, a canopy: every pixel hits
the surface, the worst case for shading), and the Gazebo gas station with its own texture
(``../shared/scenes/gz_gas_station/scene.json``, when present; no ground, so part of each
photo is sky). Views: oblique and nadir photos at 10-15 m around the site, as a survey and an
AVR plan take them. Each case renders the views at 1024x768 and 800x600, with and without sun
shadows, in this process (one core) and through the render pool of two worker processes (what
``render`` uses on two cores; pool start-up excluded, it is paid once per visit). The table
gives wall-clock and CPU seconds per photo, megapixels per second both ways (CPU time is what
the renderer costs; wall time depends on what else the machine runs) and the share of pixels
that hit the surface.

    .venv/bin/python tools/bench_render.py            # every case
    .venv/bin/python tools/bench_render.py --quick    # 800x600, shadows on, fewer views
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import trimesh
from PIL import Image
from rich.console import Console
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from avr_mission.config import CameraConfig, RenderConfig  # noqa: E402
from avr_mission.geo import Origin  # noqa: E402
from avr_mission.render.camera import (  # noqa: E402
    CameraPose,
    Intrinsics,
    r_enu_from_cam_yaw_pitch_roll,
)
from avr_mission.render.renderer import Renderer  # noqa: E402
from avr_mission.render.scene import load_scene  # noqa: E402
from avr_mission.render.visit import RenderSetup, render_pool  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware  # noqa: E402

GAS_STATION = next(
    (
        p / "shared" / "scenes" / "gz_gas_station" / "scene.json"
        for p in (ROOT.parent, ROOT.parent.parent)  # beside the checkout, or a worktree's
        if (p / "shared" / "scenes" / "gz_gas_station" / "scene.json").exists()
    ),
    ROOT.parent / "shared" / "scenes" / "gz_gas_station" / "scene.json",
)
RESOLUTIONS = ((1024, 768), (800, 600))


def synthetic_site(folder: Path) -> Path:
    """A 60 x 60 m textured site as GLB: ground, four buildings, a canopy (seeded)."""
    rng = np.random.default_rng(0)
    parts = [trimesh.creation.box((60, 60, 0.4))]
    parts[0].apply_translation((0, 0, -0.2))
    for x, y in ((-12, -12), (12, -12), (-12, 12), (12, 12)):
        w, l, h = rng.uniform(6, 12, 3)
        b = trimesh.creation.box((w, l, h))
        b.apply_translation((x, y, h / 2))
        parts.append(b)
    canopy = trimesh.creation.box((12, 8, 0.3))
    canopy.apply_translation((0, 0, 5.0))
    parts.append(canopy)
    mesh = trimesh.util.concatenate(parts)
    # planar UVs in metres / 8, a seeded colour texture
    uv = mesh.vertices[:, :2] / 8.0
    tex = (rng.random((256, 256, 3)) * 120 + 80).astype(np.uint8)
    image = Image.fromarray(tex).resize((1024, 1024), Image.Resampling.BICUBIC)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=image)
    path = folder / "site.glb"
    mesh.export(path)
    return path


def views(center: np.ndarray, radius_m: float, n: int) -> list[CameraPose]:
    """``n`` photos on a ring around ``center`` looking at it, every fourth one nadir."""
    out = []
    for k in range(n):
        az = 2 * math.pi * k / n
        if k % 4 == 3:
            pos = center + np.array(
                [radius_m * 0.3 * math.cos(az), radius_m * 0.3 * math.sin(az), 15]
            )
            out.append(CameraPose.from_arrays(pos, r_enu_from_cam_yaw_pitch_roll(0, -90, 0)))
            continue
        pos = center + np.array(
            [radius_m * math.sin(az), radius_m * math.cos(az), 10 + 5 * (k % 2)]
        )
        look = center - pos
        yaw = math.degrees(math.atan2(look[0], look[1])) % 360
        pitch = math.degrees(math.atan2(look[2], math.hypot(look[0], look[1])))
        out.append(CameraPose.from_arrays(pos, r_enu_from_cam_yaw_pitch_roll(yaw, pitch, 0)))
    return out


def run_single(
    renderer: Renderer, poses: list[CameraPose], intr: Intrinsics
) -> tuple[float, float, float]:
    """(wall s per photo, CPU s per photo, hit share) rendering in this process."""
    renderer.render(poses[0], intr)  # warm-up: camera ray cache
    hits = 0.0
    t0, c0 = time.perf_counter(), time.process_time()
    for p in poses:
        hits += float((renderer.render(p, intr).faces >= 0).mean())
    n = len(poses)
    return (time.perf_counter() - t0) / n, (time.process_time() - c0) / n, hits / n


def _pool_render(args: tuple[CameraPose, Intrinsics]) -> float:
    """CPU seconds one worker spent on one photo."""
    from avr_mission.render.visit import _WORKER

    c0 = time.process_time()
    _WORKER["renderer"].render(*args)
    return time.process_time() - c0


def run_pool(
    scene_path: Path, cfg: RenderConfig, poses: list[CameraPose], intr: Intrinsics
) -> tuple[float, float]:
    """(wall s, CPU s) per photo through a pool of two worker processes (start-up excluded)."""
    setup = RenderSetup(str(scene_path), CameraConfig(), cfg, Origin(0, 0, 0).to_json())
    with render_pool(setup, 2) as pool:
        list(pool.map(_pool_render, [(poses[0], intr)] * 2))  # start both workers
        t0 = time.perf_counter()
        cpu = sum(pool.map(_pool_render, [(p, intr) for p in poses]))
        return (time.perf_counter() - t0) / len(poses), cpu / len(poses)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--scene", choices=("all", "synthetic", "gas-station"), default="all")
    args = ap.parse_args()
    n_views = 6 if args.quick else 12
    resolutions = RESOLUTIONS[1:] if args.quick else RESOLUTIONS
    shadow_modes = (True,) if args.quick else (True, False)
    console = Console()
    table = Table(title="photo rendering (Embree ray casting + numpy shading)")
    cols = ("scene", "size", "shadows", "procs", "photos", "hit %", "wall s/photo", "Mpx/s wall",
            "CPU s/photo", "Mpx/s per core")  # fmt: skip
    for col in cols:
        table.add_column(col, justify="left" if col == "scene" else "right")
    with tempfile.TemporaryDirectory() as tmp:
        scenes = []
        if args.scene in ("all", "synthetic"):
            scenes.append(("synthetic", synthetic_site(Path(tmp)), np.zeros(3), 20.0))
        if args.scene in ("all", "gas-station") and GAS_STATION.exists():
            scenes.append(("gas station", GAS_STATION, np.array([0, -9, 3]), 16.0))
        for name, path, center, radius in scenes:
            scene = load_scene(path)
            poses = views(center, radius, n_views)
            for shadows in shadow_modes:
                cfg = dataclasses.replace(RenderConfig(), shadows=shadows, workers=1)
                renderer = Renderer(scene, cfg)
                for w, h in resolutions:
                    intr = Intrinsics.from_fov(CameraConfig(), w, h)
                    mpx = w * h / 1e6
                    s1, c1, hit = run_single(renderer, poses, intr)
                    s2, c2 = run_pool(path, cfg, poses, intr)
                    for procs, s, c in ((1, s1, c1), (2, s2, c2)):
                        table.add_row(
                            name, f"{w}x{h}", "on" if shadows else "off", str(procs),
                            str(len(poses)), f"{100 * hit:.0f}", f"{s:.2f}", f"{mpx / s:.2f}",
                            f"{c:.2f}", f"{mpx / c:.2f}",
                        )  # fmt: skip
    load = Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"
    table.caption = (
        f"{hardware()}; load average {load} at the end. 'Mpx/s per core' is pixels per CPU "
        "second of the rendering processes: the rate a core gives when it is not shared."
    )
    console.print(table)


if __name__ == "__main__":
    main()
