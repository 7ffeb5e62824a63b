"""Which code, command and files produced a benchmark's table, written so any reader can
follow it: paths relative to the repository (``missions/scenes/plant.ply``), to the shared
folder beside it (``../shared/scenes/...``) or to the run's work folder (``WORK/...``, what
``--out`` named), never one machine's scratch paths."""

from __future__ import annotations

import shlex
import subprocess
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORK = "WORK"
"""How a doc names the run's work folder (``--out``)."""


def shown_path(path: str | Path, work: Path | None = None) -> str:
    """``path`` as a reader of the doc can follow it: relative to the repository, to the
    shared folder beside it, or to the work folder ``work`` (as ``WORK/...``). A path
    that is none of those keeps only its name (``.../NAME``)."""
    p = Path(path)
    if not p.is_absolute():
        return p.as_posix()
    p = p.resolve()
    bases: list[tuple[Path, str]] = []
    if work is not None:
        bases.append((work.resolve(), WORK))
    bases += [(ROOT, ""), (ROOT.parent / "shared", "../shared")]
    for base, prefix in bases:
        if p.is_relative_to(base):
            rel = p.relative_to(base).as_posix()
            if rel == ".":
                return prefix or "."
            return f"{prefix}/{rel}" if prefix else rel
    return f".../{p.name}"


def commit() -> str:
    """The checkout's commit (short hash), with ``+changes`` when the tree differs from it;
    ``unknown`` outside a git checkout."""
    try:
        head = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+changes" if dirty else "")


def command(argv: list[str], work: Path | None = None) -> str:
    """The benchmark's command line as run, its path arguments shown by :func:`shown_path`."""
    shown = []
    for arg in argv:
        looks_like_path = "/" in arg or Path(arg).suffix in {".toml", ".ply", ".json", ".md"}
        shown.append(shown_path(arg, work) if looks_like_path and not arg.startswith("-") else arg)
    return "python tools/benchmark.py " + " ".join(shlex.quote(a) for a in shown)


def record(argv: list[str], work: Path) -> dict[str, str]:
    """What a scene's results carry: the machine, the commit, the command and the time of the
    run."""
    from hardware import hardware

    return {
        "hardware": hardware(),
        "commit": commit(),
        "command": command(argv, work),
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
