"""``reconstruct --tiles``: a tiled site's photos reconstructed per tile on Dask and merged.

A synthetic site of 2 x 2 tiles (four blocks on textured ground), its nadir photos rendered
from the true mesh (no flight: the log is written in code, as ``test_recon`` does), small
(320 x 240 px) so pycolmap is quick. The tile layout is the planner's own
(:func:`avr_mission.plan.tiles.layout`), written as the site plan.json lists it. The partitions
are reconstructed, dense, on an embedded Dask cluster of 2 workers and merged tile by tile; the
merged model is compared with one dense reconstruction of the same photos.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pycolmap
import pytest
import trimesh

from avr_mission.cli import main
from avr_mission.config import config_from_dict, load_config, replace
from avr_mission.errors import ReconstructionError
from avr_mission.export.qgc import read_plan
from avr_mission.nextvisit.stage import next_visit
from avr_mission.plan.tiles import layout
from avr_mission.recon.evaluate import evaluate
from avr_mission.recon.partition import nearest_core
from avr_mission.recon.reconstruct import reconstruct
from avr_mission.recon.tiles import partition_photos, read_layout
from avr_mission.recon.visits import Photo
from avr_mission.render.visit import render_visit
from tests.test_render_log import HOME, write_log

HALF_M = 17.5
"""The photos lie on a grid over [-HALF_M, HALF_M]^2, the tiles' cores cover it."""
STEP_M = 7.0
"""Photo spacing of the grid (at 16 m: 76 % overlap)."""
CONFIG = """
[camera]
image_width_px = 320
image_height_px = 240
hfov_deg = 84.0
[render]
width_px = 320
height_px = 240
detail_wavelength_m = 0.15
[recon]
max_num_features = 1024
spatial_neighbors = 8
mesh_poisson_depth = 8
[tiles]
jobs = 2
[evaluate]
tau_m = 0.5
surface_samples = 30000
"""


def _scene(path: Path) -> Path:
    parts = [trimesh.creation.box(extents=(2 * HALF_M + 10, 2 * HALF_M + 10, 0.2))]
    parts[0].apply_translation((0.0, 0.0, -0.1))
    rng = np.random.default_rng(1)
    for cx in (-HALF_M / 2, HALF_M / 2):
        for cy in (-HALF_M / 2, HALF_M / 2):
            h, (w, d) = rng.uniform(3, 6), rng.uniform(4, 7, 2)
            block = trimesh.creation.box(extents=(w, d, h))
            block.apply_translation((cx, cy, h / 2))
            parts.append(block)
    trimesh.util.concatenate(parts).export(path)
    return path


def _plan(path: Path, rows: list[dict], overlap_m: float) -> Path:
    """The keys of a tiled plan.json that ``reconstruct --tiles`` reads."""
    lat, lon, amsl = HOME
    origin = {"latitude_deg": lat, "longitude_deg": lon, "height_m": amsl}
    plan = {"format": "avr-mission-tiled-plan", "overlap_m": overlap_m, "origin": origin}
    path.write_text(json.dumps(plan | {"tiles": rows}))
    return path


def _spot(core: tuple[float, float, float, float]) -> tuple[float, float, float]:
    """A tile's take-off spot: on the ground 2.5 m inside its core's outer corner."""
    x = core[0] + 2.5 if core[0] < 0 else core[2] - 2.5
    y = core[1] + 2.5 if core[1] < 0 else core[3] - 2.5
    return (x, y, 0.0)


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("recon_tiles")
    (root / "c.toml").write_text(CONFIG)
    cfg = config_from_dict(tomllib.loads(CONFIG), source="<test>")
    truth = _scene(root / "true.ply")
    grid = np.arange(-HALF_M, HALF_M + 1e-6, STEP_M)
    views = [
        ((float(x), float(y), 16.0), 0.0, -90.0)
        for j, y in enumerate(grid)
        for x in (grid if j % 2 == 0 else grid[::-1])
    ]
    render_visit(write_log(root / "logs" / "v1" / "flight.mcap", views), truth, root / "v1", cfg)
    tiles = layout(np.array([[-HALF_M, -HALF_M], [HALF_M, HALF_M]]), HALF_M, 6.0, 10.0)
    rows = [
        {
            "id": t.id,
            "ij": list(t.ij),
            "folder": f"tiles/{t.name}",
            "core_enu_m": list(t.core),
            "home_enu_m": list(_spot(t.core)),
            "takeoff": {"source": "own", "from_tile": t.id},
        }
        for t in tiles
    ]
    # a fifth tile far off, where no photo was taken: it needs no new view and gets no mission
    far = {"id": 4, "ij": [5, 5], "folder": "tiles/004", "core_enu_m": [60.0, 60.0, 95.0, 95.0]}
    plan = _plan(root / "plan.json", [*rows, far | {"home_enu_m": [62.5, 62.5, 0.0]}], 6.0)
    return {"root": root, "truth": truth, "visit": root / "v1", "plan": plan}


@pytest.mark.slow
def test_tiles_reconstructed_on_two_workers_merge_like_one_reconstruction(
    site: dict[str, Path], capfd: pytest.CaptureFixture[str]
) -> None:
    root, cfg_path = site["root"], site["root"] / "c.toml"
    tiled = root / "tiled"
    args = ["reconstruct", str(site["visit"]), "--out", str(tiled), "-c", str(cfg_path)]
    assert main([*args, "--tiles", str(site["plan"]), "--jobs", "2"]) == 0
    err = capfd.readouterr().err
    assert "Dask cluster embedded: 2 worker threads, dashboard http" in err
    report = json.loads((tiled / "report.json").read_text())
    t = report["tiles"]
    assert report["format"] == "avr-mission recon 1" and len(t["partitions"]) == 4
    assert t["cluster"]["workers"] == 2
    for p in t["partitions"]:
        assert 15 <= p["photos"] <= 25 and p["registered"] >= 0.8 * p["photos"]
        assert (tiled / p["folder"] / "sparse" / "0" / "images.bin").is_file()
        # meshed at the site's resolution: a partition spans less than the site
        assert p["mesh_poisson_depth"] < load_config(cfg_path).recon.mesh_poisson_depth
    # neighbours share the photos over their seam, and place them alike
    side = [q for q in t["pairs"] if q["photos_shared"] >= 5]
    assert len(side) >= 4 and t["centres_agree"]
    for q in t["pairs"]:
        assert q["registered_in_both"] > 0 and q["centre_gap_max_m"] <= 0.2
    # one model in ENU, every photo once, as a single reconstruction's folder
    rec = pycolmap.Reconstruction(tiled / "sparse" / "0")
    assert rec.num_reg_images() == report["images_registered"] >= 0.9 * report["images_total"]
    assert rec.num_points3D() == t["sparse_model"]["points"] >= report["points"] > 1000
    models = [
        pycolmap.Reconstruction(tiled / p["folder"] / "sparse" / "0") for p in t["partitions"]
    ]
    for e in report["images"]:  # each photo's pose is its owner partition's, as in sparse/0
        img = rec.find_image_with_name(e["name"])
        assert e["registered"] == (img is not None and img.has_pose)
        if e["registered"]:
            assert np.allclose(img.projection_center(), e["position_enu_m"], atol=1e-6)
            # and it observes in sparse/0 exactly what it observed in its owner's model
            owner = next(
                m.find_image_with_name(e["name"])
                for m in models
                if m.find_image_with_name(e["name"]) is not None
                and np.allclose(
                    m.find_image_with_name(e["name"]).projection_center(), img.projection_center()
                )
            )
            assert img.num_points3D == owner.num_points3D > 0
    assert not (tiled / "database.db").exists()
    _assert_dense_is_the_tiles_owned_parts(tiled, report)

    cfg = config_from_dict(tomllib.loads(CONFIG), source=str(cfg_path))
    single = reconstruct([site["visit"]], root / "single", cfg)
    assert single.report["model"] == "dense"
    m_one = evaluate(single.out, site["truth"], root / "eval_single", cfg, plot=False)
    m_tiled = evaluate(tiled, site["truth"], root / "eval_tiled", cfg, plot=False)
    assert m_tiled["model"] == "dense" and m_tiled["completeness"] > 0.2
    assert abs(m_tiled["completeness"] - m_one["completeness"]) <= 0.05
    assert m_tiled["precision"] >= m_one["precision"] - 0.05
    # dense completeness within 5 points of the single run's at every tau (measured: 7.3 /
    # 9.4 % at 50 mm, 40.1 / 40.2 % at 100 mm, 45.4 / 45.5 % at 200 mm), and the dense model
    # covers more at 200 mm than the sparse points at 500 mm
    for one, til in zip(m_one["dense"]["at_tau"], m_tiled["dense"]["at_tau"], strict=True):
        assert abs(til["completeness"] - one["completeness"]) <= 0.05, (one, til)
    assert m_tiled["dense"]["at_tau"][-1]["completeness"] > m_tiled["completeness"]
    # the depth maps stayed on the workers; the merged cloud renders into the photos all the same
    assert m_tiled["dense"]["depth_map_pixel_completeness"] is None
    assert m_tiled["dense"]["pixel_completeness"] > 0.0
    # next reads the merged folder as any reconstruction's
    cfg = replace(cfg, "planning", distance_m=10.0, view_budget=60, clearance_m=1.0)
    cfg = replace(cfg, "site", home_enu_m=(-21.0, -21.0, 0.0))
    result = next_visit(tiled, cfg, root / "next", plot=False)
    assert result.status == "planned", result.reason
    assert result.visits[0]["photos"] == report["images_total"]
    _assert_missions_per_tile(root / "next", result.visits[-1]["photos"], site["plan"])


def _assert_dense_is_the_tiles_owned_parts(tiled: Path, report: dict) -> None:
    """The site's dense points, dense mesh and proxy are the partitions' owned parts joined:
    each point and face centre nearest its own tile's core, none twice; no depth map or
    database came back from a worker."""
    from avr_mission.recon.plyparts import read_ply, xyz_of

    t = report["tiles"]
    cores = [p["core_enu_m"] for p in t["partitions"]]
    assert report["model"] == "dense" and report["proxy"] == "dense-mesh"
    assert not (tiled / "dense" / "stereo").exists() and not list(tiled.rglob("*.db"))
    assert not list(tiled.rglob("depth_maps"))
    for rel, element in (("dense/points.ply", "vertex"), ("dense/mesh.ply", "face")):
        site = read_ply(tiled / rel)
        total = 0
        for k, p in enumerate(t["partitions"]):
            part = read_ply(tiled / p["folder"] / rel)
            xyz = xyz_of(part)
            if element == "face":
                xyz = xyz[part.get("face").data["vertex_indices"].astype(int)].mean(axis=1)
            assert len(xyz) and np.all(nearest_core(xyz[:, :2], cores) == k), (rel, k)
            total += len(xyz)
        assert total == len(site.get(element).data) > 1000, rel
    assert report["dense"]["points"] == len(read_ply(tiled / "dense/points.ply").get("vertex").data)
    proxy = read_ply(tiled / "proxy.ply").get("face").data
    assert len(proxy) == report["proxy_faces"] and proxy["dense_point_density_per_m2"].max() > 0
    assert {"unobserved", "dense_views_mean"} <= set(proxy.dtype.names)


def _assert_missions_per_tile(out: Path, total: int, site_plan: Path) -> None:
    """next on a tiled reconstruction: one ordinary plan per tile with new views, each view in
    the tile whose core holds it, taking off from the tiled plan's spot; next.json's tile rows
    add up to the whole next visit."""
    doc = json.loads((out / "next.json").read_text())
    rows, planned = doc["tiles"], [r for r in doc["regions"] if r["planned"]]
    assert len(rows) == 5 and total > 0 and doc["plan"] == "plan.json"
    assert rows[4]["views"] == 0 and all(r["views"] for r in rows[:4])
    assert sum(r["views"] for r in rows) == total
    assert sum(r["regions"] for r in rows) == len(planned)
    assert sum(r["area_m2"] for r in rows) == pytest.approx(sum(r["area_m2"] for r in planned))
    assert not list(out.glob("mission*.plan"))  # the missions are the tiles'
    spots = {r["folder"]: r["home_enu_m"] for r in json.loads(site_plan.read_text())["tiles"]}
    cores = [r["core_enu_m"] for r in rows]
    seen: list[int] = []
    for row in rows:
        folder = out / row["folder"]
        if not row["views"]:
            assert not folder.exists() and row["missions"] == []
            continue
        plan = json.loads((folder / "plan.json").read_text())
        assert plan["home_enu_m"] == spots[row["folder"]] == row["home_enu_m"]
        assert row["takeoff"]["source"] == "plan" and len(plan["views"]) == row["views"]
        for v in plan["views"]:
            xy = np.array([v["position_enu_m"][:2]])
            assert nearest_core(xy, cores)[0] == rows.index(row)  # its core, or the nearest
        seen += [v["id"] for v in plan["views"]]
        photos = sum(len(read_plan(folder / m).photos) for m in row["missions"])
        assert row["missions"] and photos == row["views"]
    assert len(seen) == len(set(seen)) == total  # every new view in exactly one tile's mission
    site = json.loads((out / "plan.json").read_text())
    assert site["format"] == "avr-mission-tiled-plan" and site["views"] == total
    assert len(site["flights"]) == sum(len(r["missions"]) for r in rows)
    boxes, _, _ = read_layout(out / "plan.json")  # reconstruct --tiles reads it
    assert len(boxes) == sum(1 for r in rows if r["views"])


@pytest.mark.slow
def test_a_bad_partition_stops_the_run_naming_its_tile(
    site: dict[str, Path], capfd: pytest.CaptureFixture[str]
) -> None:
    root = site["root"]
    # tile 001's square holds one photo: too few to reconstruct
    rows = [
        {"id": 0, "ij": [0, 0], "folder": "tiles/000", "core_enu_m": [-18, -18, 12, 18]},
        {"id": 1, "ij": [1, 0], "folder": "tiles/001", "core_enu_m": [15, -19, 21, -15]},
    ]
    plan = _plan(root / "bad_plan.json", rows, 0.0)
    out = root / "bad"
    args = ["reconstruct", str(site["visit"]), "--out", str(out), "-c", str(root / "c.toml")]
    assert main([*args, "--tiles", str(plan)]) == 2
    lines = [ln for ln in capfd.readouterr().err.splitlines() if "error" in ln]
    assert len(lines) == 1 and lines[0].startswith("error: tile 001: ")
    assert "registered" in lines[0] and "nothing was written" in lines[0]
    assert not out.exists() or not any(p for p in out.iterdir() if not p.name.startswith("."))


def test_every_photo_is_in_each_partition_whose_square_holds_its_camera(tmp_path: Path) -> None:
    tiles = layout(np.array([[-20.0, -20.0], [20.0, 20.0]]), 20.0, 5.0, 10.0)
    rows = [
        {"id": t.id, "ij": list(t.ij), "folder": f"tiles/{t.name}", "core_enu_m": list(t.core)}
        for t in tiles
    ]
    boxes, overlap, _ = read_layout(_plan(tmp_path / "plan.json", rows, 5.0))
    assert overlap == 5.0 and [b.core for b in boxes] == [t.core for t in tiles]
    rng = np.random.default_rng(0)
    xy = np.vstack([rng.uniform(-22.0, 22.0, (300, 2)), [[60.0, -3.0]]])  # the last far east
    photos = [
        Photo(f"v/{k:03d}.jpg", tmp_path / f"{k:03d}.jpg", 0, (x, y, 20.0), {})
        for k, (x, y) in enumerate(xy)
    ]
    parts = partition_photos(photos, boxes, overlap)
    assert len(parts) == 4
    for part in parts:
        x0, y0, x1, y1 = part.square
        held_xy = (xy[:, 0] >= x0) & (xy[:, 0] <= x1) & (xy[:, 1] >= y0) & (xy[:, 1] <= y1)
        inside = {p.name for p, k in zip(photos, held_xy, strict=True) if k}
        mine = {p.name for p in part.photos}
        assert inside <= mine and len(mine - inside) <= 1
    held = [sum(p.name in {q.name for q in part.photos} for part in parts) for p in photos]
    assert min(held) >= 1  # none is lost
    assert sum(h >= 2 for h in held) > 50  # the overlaps share photos
    # the far photo goes to the nearest core: the east tiles' (x >= 0), the one at y = -3
    far = [part.tile.name for part in parts if photos[-1] in part.photos]
    assert len(far) == 1 and boxes[[b.name for b in boxes].index(far[0])].core[0] >= 0.0
    assert boxes[[b.name for b in boxes].index(far[0])].core[1] < -3.0


def test_a_tile_plan_is_refused_for_the_site_plan(tmp_path: Path) -> None:
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"format": "avr-mission plan 1", "views": []}))
    with pytest.raises(ReconstructionError, match="not 'avr-mission-tiled-plan'; give --tiles"):
        read_layout(plan)


def test_owned_parts_of_a_mesh_join_into_the_whole_once(tmp_path: Path) -> None:
    from avr_mission.recon.plyparts import PlyJoin, clip, owned_by, read_ply

    mesh = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    mesh.export(tmp_path / "m.ply", encoding="binary")
    tiles = layout(np.array([[-10.0, -10.0], [10.0, 10.0]]), 10.0, 2.0, 10.0)
    cores = [t.core for t in tiles]
    join = PlyJoin(tmp_path / "site" / "m.ply")
    faces = 0
    for k in range(len(cores)):
        _, f = clip(tmp_path / "m.ply", tmp_path / f"{k}.ply", owned_by(cores, k))
        faces += f
        join.add(tmp_path / f"{k}.ply")
    assert join.finish() is not None and faces == len(mesh.faces)
    site = trimesh.load(tmp_path / "site" / "m.ply", process=False)
    assert len(site.faces) == len(mesh.faces) and site.area == pytest.approx(mesh.area)
    assert sorted(p.name for p in (tmp_path / "site").iterdir()) == ["m.ply"]  # no body left
    points = read_ply(tmp_path / "0.ply")
    assert points.get("face") is not None
    # a part with other properties is refused, naming the file
    other = PlyJoin(tmp_path / "other.ply")
    other.add(tmp_path / "0.ply")
    trimesh.PointCloud(mesh.vertices).export(tmp_path / "cloud.ply", encoding="binary")
    with pytest.raises(ReconstructionError, match=r"cloud\.ply: its elements and properties"):
        other.add(tmp_path / "cloud.ply")
    other.close()


def test_a_partition_is_meshed_at_the_site_resolution_not_finer() -> None:
    from avr_mission.recon.partition import partition_mesh_depth

    squares = [(x, y, x + 60.0, y + 60.0) for x in (-10.0, 30.0, 70.0) for y in (-10.0, 30.0, 70.0)]
    # the site spans 140 m, a partition 60 m: one level sooner (log2 2.3 = 1.2)
    assert partition_mesh_depth(10, squares, squares[0]) == 9
    assert partition_mesh_depth(10, squares[:1], squares[0]) == 10  # one tile: the site's
    assert partition_mesh_depth(6, [(0.0, 0.0, 5000.0, 5000.0)], (0.0, 0.0, 60.0, 60.0)) == 5
