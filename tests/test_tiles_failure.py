"""A tile that fails in a worker stops the tiled plan: exit 2, the tile named, nothing written."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from avr_mission.city import city

ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def test_a_tile_whose_mission_fails_its_checks_stops_the_run(tmp_path: Path) -> None:
    # every tile's mission has more items than mission.max_items allows: the export's checks
    # fail inside the worker (MissionChecksFailed), which once could not be unpickled and
    # left the pool waiting forever
    city((90.0, 45.0), seed=5, cell_m=5.0, block_cells=6).export(tmp_path / "city.ply")
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        "[planning]\ndistance_m = 20.0\nview_budget = 600\nimprove_tour = false\n"
        "[mission]\nflight_time_budget_s = 3000.0\nmax_items = 12\n"
    )
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "avr_mission.cli", "plan", str(tmp_path / "city.ply")]
    cmd += ["-c", str(cfg), "--out", str(out), "--no-plot", "--tile-m", "45", "--jobs", "2"]
    # bounded: the hang this guards against never returns
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=400, env=_env())
    assert res.returncode == 2, res.stderr[-3000:]
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1, res.stderr[-3000:]
    assert "Traceback" not in res.stderr
    err = errors[0]
    assert err.startswith("error: tile 00"), err
    assert "max_items" in err and "mission" in err, err
    assert not out.exists() or not any(out.iterdir()), list(out.rglob("*"))
