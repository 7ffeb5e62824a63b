"""Photos that form models of their own are kept, each aligned by its logged positions.

One visit over three houses far apart: a 3 x 4 grid of nadir photos over house A, another
over house B 50 m east, and a straight row of 10 over house C 50 m west. No photo of one group
sees what another sees, so COLMAP maps three models. The two grids are kept and joined into
one model in ENU; the row is dropped, because a Sim3 from cameras on a line cannot fix the
model's roll about it. pycolmap really extracts, matches and maps the rendered photos.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pycolmap
import pytest
import trimesh

from avr_mission.recon.reconstruct import reconstruct
from avr_mission.render.visit import render_visit
from tests.test_recon import _config
from tests.test_render_log import write_log

pytestmark = pytest.mark.slow

HOUSES_E_M = {"A": 0.0, "B": 50.0, "C": -50.0}


def _site(path: Path) -> Path:
    ground = trimesh.creation.box(extents=(140.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    parts = [ground]
    for east in HOUSES_E_M.values():
        walls = trimesh.creation.box(extents=(6.0, 4.0, 3.0))
        walls.apply_translation((east, 0.0, 1.5))
        roof = trimesh.creation.box(extents=(8.5, 6.5, 0.3))
        roof.apply_translation((east, 0.0, 3.15))
        parts += [walls, roof]
    trimesh.util.concatenate(parts).export(path)
    return path


def _grid(east: float) -> list:
    return [
        ((east + x, y, 12.0), 0.0, -90.0) for x in (-2.0, 0.0, 2.0) for y in (-3.0, -1.0, 1.0, 3.0)
    ]


def _row(east: float) -> list:
    return [((east - 6.75 + 1.5 * k, 0.0, 12.0), 0.0, -90.0) for k in range(10)]


@pytest.fixture(scope="module")
def three_groups(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    root = tmp_path_factory.mktemp("models")
    cfg = _config()
    truth = _site(root / "site.ply")
    views = _grid(HOUSES_E_M["A"]) + _grid(HOUSES_E_M["B"]) + _row(HOUSES_E_M["C"])
    render_visit(write_log(root / "log" / "flight.mcap", views), truth, root / "visit", cfg)
    out = reconstruct([root / "visit"], root / "recon", cfg).out
    return json.loads((out / "report.json").read_text()), out


def _group(name: str) -> str:
    """Which group a photo belongs to, from its 1-based index in flight order."""
    k = int(name.rsplit("_", 1)[1].split(".")[0]) - 1
    return "A" if k < 12 else "B" if k < 24 else "C"


def test_both_grids_register_in_one_model_in_enu(three_groups: tuple[dict, Path]) -> None:
    report, out = three_groups
    kept = [m for m in report["models"] if m["kept"]]
    assert len(kept) == 2 and all(m["images"] >= 10 for m in kept), report["models"]
    registered = {g: 0 for g in HOUSES_E_M}
    for img in report["images"]:
        if img["registered"]:
            registered[_group(img["name"])] += 1
            # each group sits where it was flown, though nothing ties it to the other
            assert (
                np.linalg.norm(np.subtract(img["position_enu_m"], img["prior_position_enu_m"]))
                < 0.1
            )
    assert registered["A"] >= 10 and registered["B"] >= 10
    rec = pycolmap.Reconstruction(out / "sparse" / "0")
    assert rec.num_reg_images() == report["images_registered"] == registered["A"] + registered["B"]
    east = np.array([p.xyz[0] for p in rec.points3D.values()])
    # points of both houses' grounds, none from the row's model
    assert (np.abs(east - HOUSES_E_M["A"]) < 15).sum() > 500
    assert (np.abs(east - HOUSES_E_M["B"]) < 15).sum() > 500
    assert not (np.abs(east - HOUSES_E_M["C"]) < 15).any()


def test_the_row_of_photos_on_a_line_is_dropped_and_the_report_says_why(
    three_groups: tuple[dict, Path],
) -> None:
    report, _ = three_groups
    dropped = [m for m in report["models"] if not m["kept"]]
    assert len(dropped) == 1 and "line" in dropped[0]["why"], report["models"]
    assert dropped[0]["align_rms_m"] is None
    assert not any(img["registered"] for img in report["images"] if _group(img["name"]) == "C")


def test_the_global_mappers_check_finds_a_model_off_its_logged_positions(
    three_groups: tuple[dict, Path],
) -> None:
    """``recon.mapper = "auto"`` keeps the global model only where it fits the logged
    positions: the kept model (aligned in ENU) fits them; with a third of its photos logged
    20 m from where the model has them, it does not, and the model is not moved."""
    from avr_mission.config import config_from_dict
    from avr_mission.recon.sfm import global_misfit

    report, out = three_groups
    rec = pycolmap.Reconstruction(out / "sparse" / "0")
    priors = {
        img["name"]: np.asarray(img["prior_position_enu_m"], dtype=np.float64)
        for img in report["images"]
        if img["registered"]
    }
    cfg = config_from_dict({}, source="<t>").recon
    assert global_misfit(rec, priors, cfg) == ""
    before = {i: img.projection_center() for i, img in rec.images.items() if img.has_pose}
    names = sorted(priors)
    moved = {
        n: p + (np.array([20.0, 0.0, 0.0]) if k % 3 == 0 else 0.0)
        for k, (n, p) in enumerate(zip(names, (priors[n] for n in names), strict=True))
    }
    why = global_misfit(rec, moved, cfg)
    assert why.startswith("off its logged positions") and f"of {len(names)} cameras" in why
    for i, c in before.items():
        assert np.allclose(rec.images[i].projection_center(), c)


def test_a_model_off_its_logged_positions_is_named() -> None:
    from avr_mission.recon.sfm import off_its_positions

    logged = np.array([[float(k), 0.0, 10.0] for k in range(20)])
    # a good model: every camera within a few decimetres
    good = logged + np.array([0.3, -0.2, 0.1])
    assert off_its_positions(good, logged, 1.0) == ""
    # half of an orbit mirrored to the far side (the truss's exhaustive structure scan)
    bad = logged.copy()
    bad[10:, 1] += 35.0
    why = off_its_positions(bad, logged, 1.0)
    assert "10 of 20 cameras within recon.align_max_error_m = 1.0 m" in why
