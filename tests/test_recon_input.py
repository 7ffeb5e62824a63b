"""Bad input to ``reconstruct`` and ``evaluate``: exit 2, the file named, inputs untouched.

The visits are rendered from logs written in code at a tiny resolution (no simulator).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from avr_mission.cli import main
from avr_mission.config import config_from_dict
from avr_mission.render.visit import render_visit
from tests.test_render_log import write_log

VIEWS = [((x, 0.0, 10.0), 0.0, -90.0) for x in (-2.0, 0.0, 2.0)]


@pytest.fixture(scope="module")
def visit(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("recon-input")
    ground = trimesh.creation.box(extents=(30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    ground.export(root / "true.ply")
    cfg = config_from_dict({"render": {"width_px": 64, "height_px": 48}}, source="<test>")
    log = write_log(root / "log" / "flight.mcap", VIEWS)
    render_visit(log, root / "true.ply", root / "visit1", cfg)
    return root / "visit1"


def _tree_sha(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _run(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, str]:
    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def _copy(visit: Path, tmp_path: Path, name: str = "visit1") -> Path:
    return Path(shutil.copytree(visit, tmp_path / name))


def _bad_reconstruct(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, v: Path, *expected: str
) -> None:
    before = _tree_sha(v)
    code, err = _run(capsys, "reconstruct", v, "--out", tmp_path / "recon")
    assert code == 2, err
    for text in expected:
        assert text in err, err
    assert "Traceback" not in err
    assert _tree_sha(v) == before  # inputs untouched
    assert not (tmp_path / "recon" / "report.json").exists()  # nothing half written


def test_missing_photo(capsys: pytest.CaptureFixture[str], visit: Path, tmp_path: Path) -> None:
    v = _copy(visit, tmp_path)
    (v / "photos" / "IMG_00002.jpg").unlink()
    _bad_reconstruct(capsys, tmp_path, v, "IMG_00002.jpg", "missing")


def test_visit_without_captures(
    capsys: pytest.CaptureFixture[str], visit: Path, tmp_path: Path
) -> None:
    v = _copy(visit, tmp_path)
    m = json.loads((v / "photos.json").read_text())
    m["photos"] = []
    (v / "photos.json").write_text(json.dumps(m))
    _bad_reconstruct(capsys, tmp_path, v, "photos.json", "no captures")
    # a flown visit that was never rendered: says how to render it
    w = tmp_path / "flown"
    w.mkdir()
    shutil.copy(visit / "flight.mcap", w / "flight.mcap")
    _bad_reconstruct(capsys, tmp_path, w, "photos.json", "avr-mission render")


def test_photos_that_do_not_match_the_manifest(
    capsys: pytest.CaptureFixture[str], visit: Path, tmp_path: Path
) -> None:
    v = _copy(visit, tmp_path)
    Image.new("RGB", (32, 24), (90, 90, 90)).save(v / "photos" / "IMG_00003.jpg")
    _bad_reconstruct(capsys, tmp_path, v, "IMG_00003.jpg", "32x24", "do not match")
    w = _copy(visit, tmp_path, "visit2")
    shutil.copy(w / "photos" / "IMG_00001.jpg", w / "photos" / "IMG_00099.jpg")
    _bad_reconstruct(capsys, tmp_path, w, "IMG_00099.jpg", "not in", "do not match")
    # two photos swapped: their EXIF GPS (written from the log) is 4 m from the manifest's
    u = _copy(visit, tmp_path, "visit3")
    a, b = u / "photos" / "IMG_00001.jpg", u / "photos" / "IMG_00003.jpg"
    data = a.read_bytes()
    a.write_bytes(b.read_bytes())
    b.write_bytes(data)
    _bad_reconstruct(capsys, tmp_path, u, "IMG_00001.jpg", "EXIF GPS", "do not match the log")


def test_too_few_photos_register(
    capsys: pytest.CaptureFixture[str], visit: Path, tmp_path: Path
) -> None:
    v = _copy(visit, tmp_path)
    for p in (v / "photos").iterdir():  # featureless photos of the right size
        Image.new("RGB", (64, 48), (120, 120, 120)).save(p, quality=92)
    _bad_reconstruct(capsys, tmp_path, v, "photos", "0 of 3 photos registered")


def test_from_must_hold_the_earlier_visits(
    capsys: pytest.CaptureFixture[str], visit: Path, tmp_path: Path
) -> None:
    code, err = _run(capsys, "reconstruct", visit, "--from", tmp_path / "nowhere", "-o", tmp_path)
    assert code == 2 and "nowhere" in err and "report.json" in err


def test_a_bad_area_fails_before_any_step(
    capsys: pytest.CaptureFixture[str], visit: Path, tmp_path: Path
) -> None:
    before = _tree_sha(visit)
    for area, text in ((tmp_path / "none.geojson", "not found"), (visit / "photos.json", "")):
        code, err = _run(capsys, "reconstruct", visit, "--area", area, "-o", tmp_path / "r")
        assert code == 2 and str(area) in err and text in err and "Traceback" not in err, err
        assert not (tmp_path / "r").exists()
    assert _tree_sha(visit) == before


def test_evaluate_refuses_a_truth_mesh_in_millimetres(
    capsys: pytest.CaptureFixture[str], visit: Path, tmp_path: Path
) -> None:
    recon = tmp_path / "recon"
    recon.mkdir()
    (recon / "report.json").write_text(json.dumps({"format": "avr-mission recon 1"}))
    # a 12 m x 10 m x 9 m building in millimetres (as read in metres: a structure 9 km tall)
    mm = trimesh.creation.box(extents=(12_000.0, 10_000.0, 9_000.0))
    mm.export(tmp_path / "true_mm.ply")
    code, err = _run(
        capsys, "evaluate", recon, "--truth", tmp_path / "true_mm.ply", "-o", tmp_path / "ev"
    )
    assert code == 2 and "true_mm.ply" in err and "millimetres" in err, err
    assert not (tmp_path / "ev" / "metrics.json").exists()
    np.testing.assert_equal(
        json.loads((recon / "report.json").read_text())["format"], "avr-mission recon 1"
    )
