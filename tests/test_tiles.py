"""Tiled sites: tiles cover the site with no gap; a tiled plan covers like an untiled one."""

from __future__ import annotations

import itertools
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import trimesh

from avr_mission.city import city
from avr_mission.cli import main
from avr_mission.config import config_from_dict
from avr_mission.errors import MissionFormatError
from avr_mission.model import Plan
from avr_mission.plan import tiles


def _points_on_faces(m: trimesh.Trimesh) -> np.ndarray:
    """(F * 4, 3): every face's centroid and a point near each corner."""
    tri = np.asarray(m.triangles)
    c = tri.mean(axis=1)
    near = 0.9 * tri + 0.1 * c[:, None, :]
    return np.concatenate([c, near.reshape(-1, 3)])


def test_tiles_cover_every_face_with_no_gap() -> None:
    site = city((130.0, 95.0), seed=4, cell_m=5.0, block_cells=6)
    tl = tiles.layout(site.bounds[:, :2], 40.0, 8.0, 10.0)
    assert len(tl) == 4 * 3
    # the cores partition the site: every face centroid in exactly one core
    c = np.asarray(site.triangles_center)
    owners = np.zeros(len(c), dtype=int)
    for t in tl:
        x0, y0, x1, y1 = t.core
        owners += (c[:, 0] >= x0) & (c[:, 0] < x1) & (c[:, 1] >= y0) & (c[:, 1] < y1)
    on_far_edge = (c[:, 0] >= site.bounds[1, 0]) | (c[:, 1] >= site.bounds[1, 1])
    assert np.all(owners[~on_far_edge] == 1)
    # every point of every face lies on some tile's proxy (clipped to its planned box)
    pts = _points_on_faces(site)
    covered = np.zeros(len(pts), dtype=bool)
    for t in tl:
        part = tiles.clip_mesh(site, t.planned)
        assert part is not None
        x0, y0, x1, y1 = t.planned
        inside = (pts[:, 0] >= x0) & (pts[:, 0] <= x1) & (pts[:, 1] >= y0) & (pts[:, 1] <= y1)
        if not inside.any():
            continue
        _, dist, _ = trimesh.proximity.closest_point(part, pts[inside])
        covered[np.flatnonzero(inside)[dist < 1e-6]] = True
    assert covered.all(), f"{(~covered).sum()} face points on no tile"
    # consecutive tiles are neighbours (serpentine order)
    for a, b in itertools.pairwise(tl):
        assert abs(a.ij[0] - b.ij[0]) + abs(a.ij[1] - b.ij[1]) == 1


@pytest.mark.slow
def test_a_tiled_plan_covers_a_small_site_like_the_untiled_one(tmp_path: Path) -> None:
    site = city((90.0, 45.0), seed=5, cell_m=5.0, block_cells=6)
    mesh_path = tmp_path / "city.ply"
    site.export(mesh_path)
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "[planning]\ndistance_m = 20.0\nview_budget = 600\nimprove_tour = false\n"
        "[mission]\nflight_time_budget_s = 3000.0\n"
    )
    whole, tiled = tmp_path / "whole", tmp_path / "tiled"
    assert main(["plan", str(mesh_path), "-c", str(cfg), "--out", str(whole), "--no-plot"]) == 0
    assert (
        main(
            [
                "plan",
                str(mesh_path),
                "-c",
                str(cfg),
                "--out",
                str(tiled),
                "--no-plot",
                "--tile-m",
                "45",
                "--jobs",
                "2",
            ]
        )
        == 0
    )
    q = Plan.read(whole / "plan.json").quality
    site_plan = json.loads((tiled / "plan.json").read_text())
    assert site_plan["format"] == tiles.TILED_FORMAT and len(site_plan["tiles"]) == 2
    cov = site_plan["coverage"]
    for key in ("share_seen", "share_open_seen", "share_reconstructable"):
        assert abs(cov[key] - q[key]) <= 0.02, (key, cov[key], q[key])
    # every tile is a task folder with its inputs and an ordinary plan as output
    for row in site_plan["tiles"]:
        folder = tiled / row["folder"]
        assert {"task.json", "proxy.ply", "plan.json", "tile.json"} <= {
            p.name for p in folder.iterdir()
        }
        tile_plan = Plan.read(folder / "plan.json")
        x0, y0, x1, y1 = row["fence_enu_m"]
        pos = np.array([v.position_enu_m for v in tile_plan.views])
        assert np.all((pos[:, 0] >= x0) & (pos[:, 0] <= x1) & (pos[:, 1] >= y0) & (pos[:, 1] <= y1))
    # every tile's measured peak (its own, though a pool process plans several) is under its
    # estimate, and the site's report says so
    for row in site_plan["tiles"]:
        assert 0.0 < row["memory_peak_gib"] <= row["memory_estimate_gib"], row
    mem = site_plan["memory"]
    assert mem["tiles_over_estimate"] == 0
    assert mem["machine_estimate_gib"] <= mem["limit_gib"]
    orders = [f["order"] for f in site_plan["flights"]]
    assert orders == list(range(1, len(orders) + 1))
    assert {f["tile"] for f in site_plan["flights"]} == {r["id"] for r in site_plan["tiles"]}
    with pytest.raises(MissionFormatError, match="tiled site plan"):
        Plan.read(tiled / "plan.json")
    assert not [p for p in tiled.rglob(".stage-*")]


def test_tile_size_choice() -> None:
    cfg = config_from_dict({})
    assert tiles.tile_size_m(cfg, 500.0, None) is None
    assert tiles.tile_size_m(cfg, 800.0, None) == tiles.DEFAULT_AUTO_TILE_M
    assert tiles.tile_size_m(cfg, 100.0, 30.0) == 30.0
    assert tiles.tile_size_m(config_from_dict({"tiles": {"size_m": 70.0}}), 100.0, None) == 70.0


@pytest.mark.slow
def test_ctrl_c_leaves_nothing_half_written(tmp_path: Path) -> None:
    site = city((90.0, 45.0), seed=6, cell_m=5.0, block_cells=6)
    mesh_path = tmp_path / "city.ply"
    site.export(mesh_path)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "avr_mission.cli", "plan", str(mesh_path), "--out", str(out)]
    # SIGINT as a terminal's Ctrl-C sends it; a shell's background job (a CI run started with
    # `&`) passes SIGINT on ignored, and Python then installs no KeyboardInterrupt handler
    proc = subprocess.Popen(
        [*cmd, "--tile-m", "45", "--no-plot"],
        stderr=subprocess.PIPE,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120.0
    # interrupt once the first tile's task folder is staged (planning has begun)
    while not list(out.glob(".stage-*/tiles/*/task.json")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert not out.exists() or not any(out.iterdir()), list(out.rglob("*"))
