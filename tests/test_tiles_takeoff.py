"""Take-off spots are decided when the site is cut: a tile whose core is all roofs flies from
its neighbour's nearest clear spot (or the site home), or the plan is refused at once."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from avr_mission.city import roofed_site
from avr_mission.cli import main
from avr_mission.config import config_from_dict
from avr_mission.errors import PlanError
from avr_mission.export.qgc import read_plan
from avr_mission.geo import LocalFrame, Origin
from avr_mission.plan import tiles

ROOF = (-27.5, -22.5, 27.5, 22.5)
"""Covers the middle core (-22.5..22.5 east) of three 45 m tiles over a 135 m x 45 m site."""

CONFIG = (
    "[planning]\ndistance_m = 20.0\nview_budget = 300\nimprove_tour = false\n"
    "[mission]\nflight_time_budget_s = 3000.0\n"
)


def test_a_core_under_a_roof_borrows_its_neighbours_spot(tmp_path: Path) -> None:
    site = roofed_site((135.0, 45.0), ROOF, height_m=9.0)
    mesh = tmp_path / "site.ply"
    site.export(mesh)
    cfg = tmp_path / "c.toml"
    cfg.write_text(CONFIG)
    out = tmp_path / "out"
    args = ["plan", str(mesh), "-c", str(cfg), "--out", str(out), "--no-plot", "--tile-m", "45"]
    assert main([*args, "--jobs", "2"]) == 0
    plan = json.loads((out / "plan.json").read_text())
    rows = {r["id"]: r for r in plan["tiles"]}
    assert sorted(rows) == [0, 1, 2]
    middle = next(r for r in rows.values() if r["core_enu_m"][0] < 0 < r["core_enu_m"][2])
    others = [r for r in rows.values() if r is not middle]
    for r in others:  # the outer tiles stand on their own ground
        assert r["takeoff"]["source"] == "own" and r["takeoff"]["from_tile"] == r["id"]
        x, y, z = r["takeoff"]["spot_enu_m"]
        c = r["core_enu_m"]
        assert c[0] <= x < c[2] and c[1] <= y < c[3] and abs(z) < 1e-6
    t = middle["takeoff"]
    assert t["source"] == "neighbour"
    lender = rows[t["from_tile"]]
    assert t["spot_enu_m"] == lender["takeoff"]["spot_enu_m"]
    # the nearest of the neighbours' spots to the middle core's centre (the origin)
    dists = [np.hypot(*r["takeoff"]["spot_enu_m"][:2]) for r in others]
    assert np.hypot(*t["spot_enu_m"][:2]) == pytest.approx(min(dists))
    x, y, z = t["spot_enu_m"]
    assert not (ROOF[0] <= x <= ROOF[2] and ROOF[1] <= y <= ROOF[3]) and abs(z) < 1e-6
    # the site plan says which tiles share that spot
    shared = [s for s in plan["takeoff_spots"] if s["shared"]]
    assert len(shared) == 1
    assert sorted(shared[0]["tiles"]) == sorted([middle["id"], lender["id"]])
    assert shared[0]["found_in"] == lender["id"]
    # and the middle tile's missions really take off there
    frame = LocalFrame(Origin.from_site(config_from_dict({}).site))
    assert middle["missions"]
    for name in middle["missions"]:
        home = read_plan(out / middle["folder"] / name).home_lat_lon_amsl
        home_enu = frame.latlon_amsl_to_enu([home])[0]
        assert np.linalg.norm(home_enu - np.asarray(t["spot_enu_m"])) < 0.05


def test_no_spot_within_the_budget_refuses_at_the_cut(tmp_path: Path) -> None:
    site = roofed_site((135.0, 45.0), ROOF, height_m=9.0)
    mesh = tmp_path / "site.ply"
    site.export(mesh)
    cfg = tmp_path / "c.toml"
    # the neighbours' spots are ~60 m from the middle core's far corner (24 s there and back
    # at 5 m/s) and the site home 300 m off; 0.005 of 2400 s usable allows 12 s
    cfg.write_text(
        CONFIG + "[tiles]\nmax_transit_share = 0.005\n[site]\nhome_enu_m = [-300.0, 0.0, 0.0]\n"
    )
    out = tmp_path / "out"
    args = ["plan", str(mesh), "-c", str(cfg), "--out", str(out), "--no-plot", "--tile-m", "45"]
    assert main(args) == 2
    assert not out.exists()
    from avr_mission.config import load_config
    from avr_mission.plan import memory

    c = load_config(cfg)
    proxy, _ = memory.load_proxy(mesh, c)
    with pytest.raises(PlanError, match=r"tile 001 .*no clear take-off spot.*max_transit_share"):
        tiles.cut_site(proxy, c, 45.0)
