"""Atomic outputs: all or nothing, with ordinary file modes."""

from __future__ import annotations

import json
import logging
import os
import re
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


def _stage_tiles(out: Path, names: list[str], stale: re.Pattern[str] | None = None) -> None:
    with StagedDir(out, stale=stale) as stage:
        for name in names:
            atomic_write_text(stage.path / "tiles" / name / "mission.plan", name)
            atomic_write_text(stage.path / "tiles" / name / "plan.json", "{}")
        atomic_write_text(stage.path / "plan.json", json.dumps(names))


def test_a_staged_folder_replaces_the_earlier_runs_and_keeps_what_the_user_put_there(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    # a tiled plan planned again into its folder (it used to fail at the very end:
    # os.replace onto the earlier, non-empty tiles/)
    out = tmp_path / "site"
    mission = re.compile(r"^mission(_\d+)?\.plan$")
    _stage_tiles(out, ["000", "001", "002"], mission)
    _stage_tiles(out, ["000", "001"], mission)  # a coarser cut: no tile 002 left behind
    assert sorted(p.name for p in (out / "tiles").iterdir()) == ["000", "001"]
    assert sorted(p.name for p in out.iterdir()) == ["plan.json", "tiles"]
    # a flight log beside a tile's mission is the user's: the earlier folder is kept aside
    log = out / "tiles" / "001" / "mission-flight-20261217-090000.mcap"
    log.write_bytes(b"flown")
    with caplog.at_level(logging.WARNING, logger="avr_mission.fileio"):
        _stage_tiles(out, ["000", "001", "002", "003"], mission)
    assert sorted(p.name for p in (out / "tiles").iterdir()) == ["000", "001", "002", "003"]
    assert (out / "tiles.earlier" / "001" / log.name).read_bytes() == b"flown"
    assert "001/mission-flight-20261217-090000.mcap" in caplog.text
    assert "tiles.earlier" in caplog.text
    (out / "tiles" / "003" / "notes.txt").write_text("mine")
    _stage_tiles(out, ["000"], mission)  # never over an earlier one kept
    assert (out / "tiles.earlier-2" / "003" / "notes.txt").read_text() == "mine"
    assert (out / "tiles.earlier" / "001" / log.name).is_file()
    assert json.loads((out / "plan.json").read_text()) == ["000"]
    assert not [p for p in out.iterdir() if p.name.startswith(".")]
