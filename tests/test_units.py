"""Unit judgement of proxy meshes: CAD/BIM exports in mm, inches, cm are caught with the factor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from avr_mission import mesh, scenes, units
from avr_mission.city import city
from avr_mission.cli import main
from avr_mission.config import config_from_dict
from avr_mission.plan import memory


def storeyed_building(storeys: int = 4, storey_m: float = 3.0) -> trimesh.Trimesh:
    """A 12 m x 10 m block of ``storeys`` storeys with floor slabs as balconies, on a lot."""
    h = storeys * storey_m
    parts = [trimesh.creation.box((12.0, 10.0, h))]
    parts[0].apply_translation((0.0, 0.0, h / 2))
    for k in range(1, storeys):
        slab = trimesh.creation.box((14.0, 12.0, 0.25))
        slab.apply_translation((0.0, 0.0, k * storey_m))
        parts.append(slab)
    lot = trimesh.creation.box((30.0, 30.0, 0.2))
    lot.apply_translation((0.0, 0.0, -0.1))
    out = trimesh.util.concatenate([*parts, lot])
    assert isinstance(out, trimesh.Trimesh)
    return out


@pytest.mark.parametrize(("unit", "factor"), [("mm", 0.001), ("in", 0.0254), ("cm", 0.01)])
def test_a_12_m_building_in_cad_units_is_refused_with_its_scale_factor(
    unit: str, factor: float, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    b = storeyed_building()
    b.apply_scale(1.0 / factor)
    path = tmp_path / f"building_{unit}.ply"
    b.export(path)
    out = tmp_path / "out"
    assert main(["plan", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert f"--scale {factor:g}" in err and units.UNIT_NAMES[unit] in err
    assert path.name in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())
    with pytest.raises(units.MeshUnitsError) as info:
        mesh.load_mesh(path)
    assert (info.value.unit, info.value.scale) == (unit, factor)
    # the factor applied (plan --scale / mesh.unit) gives the 12 m building, recorded
    cfg = config_from_dict({"mesh": {"unit": unit}})
    proxy, facts = memory.load_proxy(path, cfg)
    assert np.allclose(proxy.extents[:2], [30.0, 30.0]) and proxy.extents[2] == pytest.approx(12.2)
    assert (facts["unit"], facts["scale_to_m"]) == (unit, factor)
    _, facts = memory.load_proxy(path, config_from_dict({"mesh": {"scale": factor}}))  # --scale
    assert (facts["unit"], facts["scale_to_m"]) == (unit, factor)


def test_the_issues_20_m_building_in_mm_is_caught() -> None:
    b = trimesh.creation.box((20_000.0, 20_000.0, 9_000.0))
    j = units.judge_units(b)
    assert j.unit == "mm" and j.scores["m"] == -np.inf


def test_sites_in_metres_read_as_metres() -> None:
    for m in [
        *(scenes.build_scene(n, 0, 2.0) for n in scenes.SCENE_NAMES),
        storeyed_building(),
        city((300.0, 250.0), seed=0),
        city((20_000.0, 20_000.0), seed=0, cell_m=200.0),
    ]:
        assert units.judge_units(m).unit == "m"


def test_a_geo_reference_means_metres() -> None:
    b = storeyed_building()
    b.apply_scale(1.0 / 0.0254)  # reads as inches without a CRS
    assert units.judge_units(b).unit == "in"
    assert units.judge_units(b, georeferenced=True).unit == "m"
