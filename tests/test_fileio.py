"""Atomic outputs: all or nothing, with ordinary file modes."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from avr_mission.fileio import StagedDir, atomic_open, atomic_write_text


def test_atomic_write_gives_the_usual_mode_and_no_temp_files(tmp_path: Path) -> None:
    mask = os.umask(0o022)
    try:
        path = atomic_write_text(tmp_path / "a.txt", "hello")
    finally:
        os.umask(mask)
    assert path.read_text() == "hello"
    assert stat.S_IMODE(path.stat().st_mode) == 0o644
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_failed_write_keeps_the_old_file(tmp_path: Path) -> None:
    path = atomic_write_text(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError), atomic_open(path) as handle:
        handle.write("new, half")
        raise RuntimeError("disk on fire")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]


def test_staged_dir_moves_all_or_nothing(tmp_path: Path) -> None:
    out = tmp_path / "out"
    with pytest.raises(ValueError), StagedDir(out) as stage:
        atomic_write_text(stage.path / "one.json", "{}")
        raise ValueError("second output failed")
    assert list(out.iterdir()) == []
    with StagedDir(out) as stage:
        atomic_write_text(stage.path / "one.json", "{}")
        atomic_write_text(stage.path / "two.json", "{}")
    assert sorted(p.name for p in out.iterdir()) == ["one.json", "two.json"]
