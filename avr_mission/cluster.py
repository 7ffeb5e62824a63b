"""Dask distributed for the site's tasks: tiled plans and tiled reconstructions.

What both share (:mod:`avr_mission.plan.tile_cluster` plans tiles with it,
:mod:`avr_mission.recon.tiles` reconstructs partitions):

- :func:`client_for`: a Dask client to ``cluster.scheduler`` when set, else to an embedded
  ``LocalCluster`` of worker processes (one thread each) closed at the end;
- :func:`dashboard`: the cluster's dashboard address to print;
- :func:`run_child`: a task's work in a fresh process on the worker (``python -m MODULE
  FOLDER``): a process keeps some of its heap, and the next task's peak would start from there;
  the child ends itself when its worker dies (:func:`die_with`), and an
  :class:`AvrMissionError` it raises crosses back pickled (:data:`ERROR_FILE`);
- :func:`as_finished`: the futures as they finish, the rest cancelled when one fails.

No shared filesystem is assumed: a task carries its inputs as bytes and returns its outputs as
bytes; the client writes them. A worker that dies mid-task has its task run again elsewhere by
Dask (``distributed.scheduler.allowed-failures`` times).
"""

from __future__ import annotations

import contextlib
import logging
import os
import pickle
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from avr_mission.config import Config
from avr_mission.errors import AvrMissionError, ClusterError

log = logging.getLogger(__name__)

MEMORY = "MEMORY"
"""The Dask worker resource that holds memory, in bytes."""
FAILED = 3
"""Exit status of a child task that failed for bad input (the error is in ERROR_FILE)."""
ERROR_FILE = "error.pickle"
"""The failed child task's error, pickled, for its worker to raise again."""


@contextlib.contextmanager
def client_for(cfg: Config, jobs: int, worker_bytes: float) -> Iterator[Any]:
    """A Dask client: to ``cluster.scheduler`` when set, else to an embedded LocalCluster of
    ``jobs`` worker processes (one thread each) holding ``worker_bytes`` of MEMORY each.
    Leaving the block closes the client and an embedded cluster (its workers end)."""
    from distributed import Client, LocalCluster

    addr, wait_s = cfg.cluster.scheduler, cfg.cluster.connect_timeout_s
    # distributed logs its life at INFO on its own logger; a task's failure is reported once,
    # by the command, not by every component that saw it
    logging.getLogger("distributed").setLevel(max(logging.WARNING, log.getEffectiveLevel()))
    if not addr:
        with (
            LocalCluster(
                n_workers=jobs,
                threads_per_worker=1,
                processes=True,
                memory_limit=0,  # memory is the MEMORY resource; the task runs in a child
                resources={MEMORY: worker_bytes},
                host="127.0.0.1",
                dashboard_address=":0",
                silence_logs=logging.CRITICAL,
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client
        return
    try:
        client = Client(addr, timeout=wait_s)
    except (OSError, TimeoutError) as exc:
        raise ClusterError(
            f"cluster.scheduler {addr}: no Dask scheduler answered within {wait_s:g} s "
            f"({type(exc).__name__}); start one with `dask scheduler` or drop --scheduler"
        ) from exc
    with client:
        try:
            client.wait_for_workers(1, timeout=wait_s)
        except TimeoutError as exc:
            raise ClusterError(
                f"cluster.scheduler {addr}: no worker joined within {wait_s:g} s; start "
                f"workers with `dask worker {addr} --nthreads 1`"
            ) from exc
        yield client


def dashboard(client: Any) -> str:
    """The cluster's dashboard address, or a line saying it has none."""
    services = client.scheduler_info(n_workers=0).get("services") or {}
    return str(client.dashboard_link) if "dashboard" in services else "no dashboard"


def worker_threads(client: Any) -> int:
    """Worker threads of the cluster (tasks it runs at once)."""
    workers = client.scheduler_info(n_workers=-1)["workers"]
    return sum(int(w.get("nthreads") or 1) for w in workers.values())


def run_child(module: str, folder: Path, args: list[str], what: str) -> None:
    """Run ``python -m module folder *args`` in a fresh process with this code on its path.

    Raises the child's own :class:`AvrMissionError` (it exited :data:`FAILED` and left it in
    ``folder/ERROR_FILE``), else RuntimeError naming ``what`` with the tail of its stderr
    when it exited non-zero."""
    root = str(Path(__file__).resolve().parents[1])  # the task's process runs this code
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH", "")) if p)
    cmd = [sys.executable, "-m", module, str(folder), *args]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    error = folder / ERROR_FILE
    if proc.returncode == FAILED and error.exists():
        raise pickle.loads(error.read_bytes())
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-20:]
        raise RuntimeError(f"{what} process exited {proc.returncode}:\n" + "\n".join(tail))


def die_with(parent_pid: int, period_s: float = 0.5) -> None:
    """In a child task: exit as soon as the process that started it is gone (then the parent
    is init), so a killed worker does not leave its task running."""

    def watch() -> None:
        while True:
            if os.getppid() != parent_pid:
                os._exit(137)
            time.sleep(period_s)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def child_main(folder: Path, work: Callable[[], object]) -> int:
    """A child task's body: ``work()``; 0, or :data:`FAILED` with its error left pickled in
    ``folder/ERROR_FILE`` (a private hand-over to its worker, never an output)."""
    from avr_mission.fileio import atomic_write_bytes

    die_with(os.getppid())
    try:
        work()
    except AvrMissionError as exc:
        atomic_write_bytes(folder / ERROR_FILE, pickle.dumps(exc))
        return FAILED
    return 0


def as_finished(
    client: Any,
    futures: dict[Any, str],
    failure: Callable[[str, BaseException | None], BaseException],
) -> Iterator[tuple[str, Any]]:
    """``(name, result)`` of each future as it finishes; the first that failed raises
    ``failure(name, its exception)``; leaving (done or failed) cancels the rest."""
    from distributed import as_completed

    try:
        for fut in as_completed(list(futures)):
            name = futures[fut]
            if fut.status != "finished":
                raise failure(name, fut.exception())
            yield name, fut.result()
    finally:
        client.cancel(list(futures), force=True)


def as_finished_bounded(
    client: Any,
    tasks: list[tuple[str, Callable[[], Any]]],
    in_flight: int,
    failure: Callable[[str, BaseException | None], BaseException],
) -> Iterator[tuple[str, Any]]:
    """As :func:`as_finished`, but each task is submitted (its ``submit()`` called, which
    returns its future) only while fewer than ``in_flight`` are pending, so the client holds
    the inputs of at most that many tasks at once (a partition's photos, say)."""
    from distributed import as_completed

    todo = list(tasks)
    names: dict[Any, str] = {}

    def submit_next() -> Any:
        name, submit = todo.pop(0)
        fut = submit()
        names[fut] = name
        return fut

    first = [submit_next() for _ in range(min(max(1, in_flight), len(todo)))]
    pending = as_completed(first)
    try:
        for fut in pending:
            name = names.pop(fut)
            if fut.status != "finished":
                raise failure(name, fut.exception())
            result = fut.result()  # the client lets go of the future: its result is ours
            if todo:
                pending.add(submit_next())
            yield name, result
    finally:
        if names:
            client.cancel(list(names), force=True)


def worker_label() -> str:
    """The Dask worker running the current task (its address less ``tcp://``), or this
    host's name outside a worker."""
    import socket

    try:
        from distributed import get_worker

        return str(get_worker().address).removeprefix("tcp://")
    except (ImportError, ValueError):
        return socket.gethostname()


class WorkerTally:
    """How many tasks each worker finished, for the progress bar: ``"tile 004 done"`` becomes
    ``"tile 004 done (by worker: 127.0.0.1:40123 3, 127.0.0.1:40125 2)"`` once more than one
    worker has finished one."""

    def __init__(self) -> None:
        self.counts: dict[str, int] = {}

    def add(self, worker: str | None, text: str) -> str:
        if worker:
            self.counts[worker] = self.counts.get(worker, 0) + 1
        if len(self.counts) < 2:
            return text
        each = ", ".join(f"{w} {n}" for w, n in sorted(self.counts.items()))
        return f"{text} (by worker: {each})"


def killed_worker(exc: BaseException | None) -> bool:
    """Whether ``exc`` says every worker that took the task died."""
    from distributed.scheduler import KilledWorker

    return isinstance(exc, KilledWorker)
