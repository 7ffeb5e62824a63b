"""Tiled plans on a real Dask cluster: a `dask scheduler` and `dask worker` processes on
127.0.0.1, started here and always killed at the end.

The plan through ``--scheduler`` equals the embedded cluster's (only timing and host fields
differ), still completes when a worker is killed by its PID mid-run, and is refused before
anything starts when no worker's memory holds the largest tile.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from avr_mission.city import city
from avr_mission.cli import main
from avr_mission.cluster import WorkerTally, worker_label
from avr_mission.model import Plan

ROOT = Path(__file__).resolve().parents[1]
CONFIG = (
    "[planning]\ndistance_m = 20.0\nview_budget = 600\nimprove_tour = false\n"
    "[mission]\nflight_time_budget_s = 3000.0\n"
)
MEASURED = {"time_s", "memory_peak_gib", "host"}
"""Per-tile fields that are measurements of the run (timing, host), not the plan."""


def _dask(*args: str) -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    return [str(exe), *args] if exe.exists() else [sys.executable, "-m", "dask", *args]


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Cluster:
    """A scheduler and named workers, each a subprocess with a known PID."""

    def __init__(self, tmp: Path, workers: int, memory_bytes: float) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []
        self.clients: list[Any] = []
        self.workers: dict[str, subprocess.Popen[bytes]] = {}
        sched_file = tmp / "scheduler.json"
        log = (tmp / "dask.log").open("ab")
        self.procs.append(
            subprocess.Popen(
                [
                    *_dask("scheduler", "--host", "127.0.0.1", "--port", "0"),
                    *("--no-dashboard", "--scheduler-file", str(sched_file)),
                ],
                env=_env(),
                stdout=log,
                stderr=log,
            )
        )
        deadline = time.monotonic() + 60.0
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert sched_file.exists(), (tmp / "dask.log").read_text()
        self.address = json.loads(sched_file.read_text())["address"]
        for k in range(workers):
            name = f"w{k}"
            proc = subprocess.Popen(
                [
                    *_dask("worker", self.address, "--name", name, "--nthreads", "1"),
                    *("--no-nanny", "--no-dashboard", "--host", "127.0.0.1"),
                    *("--resources", f"MEMORY={memory_bytes:.0f}"),
                ],
                env=_env(),
                stdout=log,
                stderr=log,
            )
            self.procs.append(proc)
            self.workers[name] = proc

    def client(self) -> Any:
        from distributed import Client

        c = Client(self.address, timeout=30)
        self.clients.append(c)
        c.wait_for_workers(len(self.workers), timeout=90)
        return c

    def kill(self) -> None:
        for c in self.clients:
            c.close()
        for p in reversed(self.procs):
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            p.wait(timeout=30)


@pytest.fixture
def cluster(tmp_path: Path) -> Iterator[Cluster]:
    c = Cluster(tmp_path, workers=2, memory_bytes=8e9)
    try:
        yield c
    finally:
        c.kill()


def _site(tmp: Path) -> tuple[Path, Path]:
    mesh = tmp / "city.ply"
    city((90.0, 45.0), seed=5, cell_m=5.0, block_cells=6).export(mesh)
    cfg = tmp / "c.toml"
    cfg.write_text(CONFIG)
    return mesh, cfg


def _plan_cmd(mesh: Path, cfg: Path, out: Path) -> list[str]:
    cli = [sys.executable, "-m", "avr_mission.cli", "plan", str(mesh), "-c", str(cfg)]
    return [*cli, "--out", str(out), "--no-plot", "--tile-m", "45"]


def _stable(out: Path) -> dict[str, Any]:
    """OUT/plan.json less what measures or places the run (timings, memory peaks, the
    cluster and its hosts, the engine's settings)."""
    plan = json.loads((out / "plan.json").read_text())
    for key in ("timings_s", "memory", "cluster"):
        plan.pop(key)
    plan["params"].pop("cluster")
    plan["params"]["tiles"].pop("jobs")
    for row in plan["tiles"]:
        for key in MEASURED:
            row.pop(key)
    return plan


def _views(out: Path, plan: dict[str, Any]) -> list[np.ndarray]:
    return [
        np.array([v.position_enu_m for v in Plan.read(out / r["plan"]).views])
        for r in plan["tiles"]
    ]


def _mission(path: Path) -> Any:
    def strip(x: Any) -> Any:
        if isinstance(x, dict):
            return {k: strip(v) for k, v in x.items() if k != "planSha256"}
        if isinstance(x, list):
            return [strip(v) for v in x]
        return x

    return strip(json.loads(path.read_text()))


def _assert_same_plan(a: Path, b: Path) -> None:
    pa, pb = _stable(a), _stable(b)
    assert pa == pb
    for va, vb in zip(_views(a, pa), _views(b, pb), strict=True):
        np.testing.assert_array_equal(va, vb)
    for row in pa["tiles"]:
        for name in row["missions"]:
            # the same items; planSha256 hashes the tile's plan.json, timings and all
            mission_a, mission_b = (_mission(x / row["folder"] / name) for x in (a, b))
            assert mission_a == mission_b


@pytest.mark.slow
def test_a_running_cluster_plans_like_the_embedded_one_even_when_a_worker_dies(
    tmp_path: Path, cluster: Cluster
) -> None:
    mesh, cfg = _site(tmp_path)
    embedded = tmp_path / "embedded"
    assert main([*_plan_cmd(mesh, cfg, embedded)[3:], "--jobs", "2"]) == 0
    assert json.loads((embedded / "plan.json").read_text())["cluster"]["scheduler"] == "embedded"

    client = cluster.client()
    # a task knows its worker, so the progress bar can count the tiles done per worker
    label = client.submit(worker_label, pure=False).result()
    workers = client.scheduler_info(n_workers=-1)["workers"]
    assert label in {a.removeprefix("tcp://") for a in workers}
    # through --scheduler: the same plan
    remote = tmp_path / "remote"
    cmd = [*_plan_cmd(mesh, cfg, remote), "--scheduler", cluster.address]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=_env())
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"Dask cluster {cluster.address}: 2 worker threads" in res.stderr
    site = json.loads((remote / "plan.json").read_text())
    assert site["cluster"]["scheduler"] == cluster.address and site["cluster"]["workers"] == 2
    _assert_same_plan(embedded, remote)

    # kill the worker planning a tile, by its PID, mid-run: Dask runs the task elsewhere
    again = tmp_path / "again"
    cmd = [*_plan_cmd(mesh, cfg, again), "--scheduler", cluster.address]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True, env=_env())
    victim = None
    deadline = time.monotonic() + 300.0
    while victim is None and time.monotonic() < deadline and proc.poll() is None:
        names = {a: w["name"] for a, w in client.scheduler_info(n_workers=-1)["workers"].items()}
        for addr, keys in client.processing().items():
            if any(str(k).startswith("avr-tile-") for k in keys):
                victim = names[addr]
                break
        time.sleep(0.05)
    assert victim is not None, "no tile was seen running"
    time.sleep(1.0)  # well into the tile
    os.kill(cluster.workers[victim].pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err[-3000:]
    assert cluster.workers[victim].poll() is not None
    _assert_same_plan(embedded, again)


@pytest.mark.slow
def test_workers_too_small_for_the_largest_tile_refuse_before_anything_starts(
    tmp_path: Path,
) -> None:
    small = Cluster(tmp_path, workers=1, memory_bytes=1e6)
    try:
        small.client().close()
        mesh, cfg = _site(tmp_path)
        out = tmp_path / "out"
        cmd = [*_plan_cmd(mesh, cfg, out), "--scheduler", small.address]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=_env())
    finally:
        small.kill()
    assert res.returncode == 2, res.stderr[-3000:]
    err = [ln for ln in res.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1, res.stderr[-3000:]
    assert "tile 0" in err[0] and "holds 0.00 GiB" in err[0] and "--resources MEMORY=" in err[0]
    assert not out.exists()


def test_the_progress_counts_the_tasks_done_per_worker_once_there_are_several() -> None:
    tally = WorkerTally()
    assert tally.add("127.0.0.1:4001", "tile 000 done") == "tile 000 done"
    assert tally.add("127.0.0.1:4001", "tile 001 done") == "tile 001 done"
    assert (
        tally.add("127.0.0.1:4002", "tile 002 done")
        == "tile 002 done (by worker: 127.0.0.1:4001 2, 127.0.0.1:4002 1)"
    )
    assert WorkerTally().add(None, "tile 000 done") == "tile 000 done"
