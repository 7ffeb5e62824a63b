"""Memory is estimated before it is spent: a 20 km site is refused in seconds at bounded RSS."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import trimesh

from avr_mission import mesh
from avr_mission.city import city
from avr_mission.cli import main
from avr_mission.config import config_from_dict, load_config
from avr_mission.plan import memory
from avr_mission.plan.pipeline import plan_to_dir

HWM = Path("/proc/self/status")
_peak_rss_bytes = memory.peak_rss_bytes
_reset_peak = memory.reset_peak_rss


@pytest.fixture(scope="module")
def site_20km(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("big") / "city_20km.ply"
    city((20_000.0, 20_000.0), seed=3, cell_m=250.0, block_cells=8).export(path)
    return path


def test_a_20_km_site_is_refused_by_the_estimate_at_bounded_memory(
    site_20km: Path, tmp_path: Path
) -> None:
    if not HWM.exists() or not _reset_peak():
        pytest.skip("needs /proc/self/status and clear_refs to measure the peak RSS")
    cfg = load_config(None)
    before = _peak_rss_bytes()
    _reset_peak()
    with pytest.raises(memory.PlanMemoryError) as info:
        plan_to_dir(site_20km, cfg, tmp_path / "out")
    grown = _peak_rss_bytes() - before
    msg = str(info.value)
    assert "limit" in msg and "--tile-m" in msg and "remesh_edge_m" in msg and "--scale" in msg
    assert "\n" not in msg
    assert grown < 300e6, f"peak RSS grew by {grown / 1e6:.0f} MB"
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())


def test_the_cli_refuses_with_exit_2_and_writes_nothing(
    site_20km: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[planning]\nmemory_limit_gib = 2.0\n")
    out = tmp_path / "out"
    assert (
        main(["plan", str(site_20km), "-c", str(cfg), "--out", str(out), "--tile-m", "5000"]) == 2
    )
    err = capsys.readouterr().err.strip()
    assert "above the limit of 2.0 GiB" in err and "--tile-m" in err
    assert len(err.splitlines()) == 1
    assert not out.exists() or not any(out.iterdir())


def test_remeshed_face_estimate_is_an_upper_estimate() -> None:
    m = city((150.0, 150.0), seed=2)
    for edge in (2.0, 4.0):
        est, real = memory.remeshed_faces(m, edge), len(mesh.prepare_proxy(m, edge).faces)
        assert real <= est <= 1.3 * real


def test_an_ordinary_plan_fits_and_a_small_limit_refuses() -> None:
    box = trimesh.creation.box((20.0, 20.0, 9.0))
    cfg = load_config(None)
    est = memory.check_plan_memory(box, cfg, 2.0)
    assert 0 < est.peak_bytes < 2 * memory.GIB and est.faces >= 12
    small = dataclasses.replace(
        cfg, planning=dataclasses.replace(cfg.planning, memory_limit_gib=0.1)
    )
    with pytest.raises(memory.PlanMemoryError, match=r"above the limit of 0\.1 GiB"):
        memory.check_plan_memory(box, small, 2.0)
    assert memory.available_bytes() > 0
    assert np.isfinite(memory.memory_limit_bytes(config_from_dict({})))


def test_huge_budgets_and_cluster_counts_count_too() -> None:
    box = trimesh.creation.box((20.0, 20.0, 9.0))
    base = load_config(None)

    def peak(edge: float, **planning: int) -> float:
        cfg = dataclasses.replace(base, planning=dataclasses.replace(base.planning, **planning))
        return memory.estimate_plan(box, cfg, edge).peak_bytes

    assert peak(2.0, view_budget=10_000_000) > 10 * peak(2.0)
    assert peak(0.02, clusters=1_000_000) - peak(0.02) > 3 * memory.GIB


def test_cutting_a_site_is_estimated_and_refused_before_it_starts(site_20km: Path) -> None:
    from avr_mission.plan import tiles

    cfg = load_config(None)
    proxy, _ = memory.load_proxy(site_20km, cfg)
    need = tiles.cut_need_bytes(proxy, cfg, 5000.0)
    # the site and every tile's clipped proxy (the tiles overlap: more than the site again)
    floor = memory.site_holder_bytes(len(proxy.faces))
    assert need > floor + len(proxy.faces) * memory.MODEL.input_face_bytes
    with pytest.raises(memory.PlanMemoryError, match=r"city: cutting this .* tiles of 5,000 m"):
        tiles.cut_site(proxy, cfg, 5000.0, floor, "city")
