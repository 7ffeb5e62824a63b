"""`avr-mission next`: new views exactly where the photos taken left the proxy short.

The reconstruction folder is written here in the contract's layout (proxy.ply with per-face
evidence, report.json, each visit's photos.json) from a scene built in code; the photos taken
are the views of a real plan of that scene, less the ones on its north side.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import trimesh

from avr_mission import quality, scenes
from avr_mission.cli import main
from avr_mission.config import CameraConfig, load_config, replace
from avr_mission.flight.log import FlightLogWriter
from avr_mission.flight.schemas import METADATA_NAME
from avr_mission.model import Plan, View
from avr_mission.nextvisit.reconstruction import load_proxy
from avr_mission.plan import repair
from avr_mission.plan.avr_plan import plan_views
from avr_mission.plan.params import resolved_params
from avr_mission.raycast import SceneIndex
from avr_mission.recon.proxy import EVIDENCE_PROPS, write_proxy_ply

PHOTO = CameraConfig(image_width_px=800, image_height_px=600, hfov_deg=84.0)
DENSE = 50.0
"""Point density of well-supported faces, points per m^2 (the threshold is 5)."""


def _config(tmp: Path, body: str = "") -> Path:
    path = tmp / "m.toml"
    path.write_text(
        "[planning]\ndistance_m = 8.0\nview_budget = 300\n"
        "[site]\nhome_enu_m = [-20.0, -20.0, 0.0]\n"
        "[mission]\nflight_time_budget_s = 5000.0\n" + body
    )
    return path


def _building() -> trimesh.Trimesh:
    """A 12 x 8 x 6 m block standing on z = 0 (no bottom: it stands on the ground)."""
    box = scenes.grid_box(
        (12.0, 8.0, 6.0), 1.0, trimesh.transformations.translation_matrix((0, 0, 3))
    )
    box.update_faces(box.face_normals[:, 2] > -0.5)
    box.remove_unreferenced_vertices()
    return box


def _evidence(density: np.ndarray) -> dict[str, np.ndarray]:
    """Face evidence: supported faces get typical values, unsupported ones 0."""
    some = density > 0
    return {
        "point_density_per_m2": density,
        "track_length_mean": np.where(some, 3.5, 0.0),
        "tri_angle_deg_median": np.where(some, 9.0, 0.0),
        "reproj_error_px_mean": np.where(some, 0.6, 0.0),
    }


def _ply_with_evidence(mesh: trimesh.Trimesh, density: np.ndarray) -> str:
    """ASCII PLY with the reconstruction's face properties (as `reconstruct` writes them)."""
    props = "".join(f"property float {k}\n" for k in EVIDENCE_PROPS)
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {len(mesh.vertices)}\nproperty float x\n"
        f"property float y\nproperty float z\nelement face {len(mesh.faces)}\n"
        f"property list uchar int vertex_indices\n{props}end_header\n"
    )
    verts = "".join(f"{a} {b} {c}\n" for a, b, c in mesh.vertices)
    rows = "".join(
        f"3 {a} {b} {c} {rho} {3.5 if rho else 0} {9.0 if rho else 0} {0.6 if rho else 0}\n"
        for (a, b, c), rho in zip(mesh.faces, density, strict=True)
    )
    return head + verts + rows


def _write_recon(
    root: Path,
    mesh: trimesh.Trimesh,
    density: np.ndarray,
    visits: list[list[View]],
    origin: dict[str, float],
    binary: bool = True,
) -> Path:
    """A reconstruction folder in the contract's layout, and one folder per visit."""
    recon = root / "recon"
    recon.mkdir(parents=True)
    if binary:  # as `reconstruct` writes it
        evidence = _evidence(density)
        write_proxy_ply(mesh, evidence, recon / "proxy.ply")
    else:
        (recon / "proxy.ply").write_text(_ply_with_evidence(mesh, density))
    images = []
    fx = PHOTO.focal_px
    camera = {
        "model": "PINHOLE",
        "width_px": PHOTO.image_width_px,
        "height_px": PHOTO.image_height_px,
        "fx_px": fx,
        "fy_px": fx,
        "cx_px": PHOTO.image_width_px / 2,
        "cy_px": PHOTO.image_height_px / 2,
    }
    visit_dirs = []
    for k, views in enumerate(visits):
        vdir = root / f"visit{k + 1}"
        vdir.mkdir()
        visit_dirs.append(str(vdir))
        photos = []
        for i, v in enumerate(views):
            name = f"IMG_{i + 1:05d}.jpg"
            photos.append(
                {
                    "name": name,
                    "capture_index": i,
                    "view_id": v.id,
                    "t_ns": i * 10**9,
                    "prior_position_enu_m": list(v.position_enu_m),
                    "prior_yaw_deg": v.yaw_deg,
                    "prior_pitch_deg": v.pitch_deg,
                    "prior_roll_deg": 0.0,
                }
            )
            images.append(
                {
                    "name": f"{vdir.name}/{name}",
                    "visit": k,
                    "registered": True,
                    "prior_position_enu_m": list(v.position_enu_m),
                }
            )
        (vdir / "photos.json").write_text(
            json.dumps(
                {
                    "format": "avr-mission photos 1",
                    "origin": origin,
                    "camera": camera,
                    "photos": photos,
                }
            )
        )
    report = {
        "format": "avr-mission recon 1",
        "model": "sparse",
        "origin": origin,
        "camera": camera,
        "visits": visit_dirs,
        "images_total": len(images),
        "images_registered": len(images),
        "images": images,
    }
    (recon / "report.json").write_text(json.dumps(report))
    return recon


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> dict[str, object]:
    """The building, a plan of it, and the views of that plan not on the north side."""
    tmp = tmp_path_factory.mktemp("site")
    cfg_path = _config(tmp)
    cfg = load_config(cfg_path)
    building = _building()
    full = plan_views(building, cfg).plan.views
    south = [v for v in full if v.look_enu[1] > -0.3]  # none looks south from the north side
    o = cfg.site
    origin = {
        "lat_deg": o.origin_latitude_deg,
        "lon_deg": o.origin_longitude_deg,
        "alt_amsl_m": o.origin_height_m,
    }
    return {
        "tmp": tmp,
        "cfg_path": cfg_path,
        "mesh": building,
        "full": full,
        "south": south,
        "origin": origin,
    }


def _tree_hash(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def _new_view_vis(plan: Plan, index: SceneIndex, cfg_path: Path) -> sp.csc_matrix:
    cfg = load_config(cfg_path)
    p = resolved_params(cfg)
    return quality.visibility(
        index,
        [v.position_enu_m for v in plan.views],
        [v.look_enu for v in plan.views],
        cfg.camera,
        p["d_m"],
        p["eps_d_m"],
    ).tocsc()


def test_new_views_look_exactly_at_the_regions_that_lacked_views(
    site: dict[str, object], tmp_path: Path
) -> None:
    mesh = site["mesh"]
    assert isinstance(mesh, trimesh.Trimesh)
    centers = mesh.triangles_center
    # a patch of the south wall, seen well, where the reconstruction found no points
    thin = (mesh.face_normals[:, 1] < -0.9) & (np.abs(centers[:, 0]) < 2.0) & (centers[:, 2] < 3)
    density = np.where(thin, 0.0, DENSE)
    recon = _write_recon(tmp_path, mesh, density, [site["south"]], site["origin"])  # type: ignore[list-item, arg-type]
    before = _tree_hash(tmp_path)
    out = tmp_path / "visit2"
    cfg_path = site["cfg_path"]
    assert main(["next", str(recon), "--config", str(cfg_path), "--out", str(out)]) == 0
    assert _tree_hash(tmp_path / "recon") == {
        k.removeprefix("recon/"): v for k, v in before.items() if k.startswith("recon/")
    }
    names = {p.name for p in out.iterdir()}
    assert {"plan.json", "next.json", "visits.csv", "quality.ply", "mission.plan"} <= names
    plan = Plan.read(out / "plan.json")
    doc = json.loads((out / "next.json").read_text())
    assert doc["status"] == "planned" and not doc["converged"]

    # the deficiency, computed here from the photos taken and the evidence
    cfg = load_config(cfg_path)
    p = resolved_params(cfg)
    proxy, evidence = load_proxy(recon / "proxy.ply", p["d_m"] / 4.0)
    index = SceneIndex(proxy)
    south: list[View] = site["south"]  # type: ignore[assignment]
    pos = np.array([v.position_enu_m for v in south])
    vis_taken = quality.visibility(
        index, pos, [v.look_enu for v in south], PHOTO, p["d_m"], p["eps_d_m"]
    )
    fq = quality.face_quality(vis_taken, index, pos)
    open_mask = repair.open_faces(index, seed=0)
    deficient = open_mask & (
        (fq.kappa < p["t"])
        | (fq.quality < p["q_star"])
        | (evidence["point_density_per_m2"] < cfg.next.min_point_density_per_m2)
    )
    vis_new = _new_view_vis(plan, index, cfg_path)
    assert len(plan.views) < cfg.planning.view_budget  # the budget did not run out

    # every new view sees a deficient face
    sees_deficient = np.asarray(vis_new[deficient].sum(axis=0)).ravel()
    assert (sees_deficient > 0).all()
    # the north wall, never photographed, is what the new views look at
    north = proxy.face_normals[:, 1] > 0.9
    assert (fq.kappa[north] == 0).all()
    seen_new = np.asarray(vis_new.sum(axis=1)).ravel() > 0
    area = proxy.area_faces
    assert area[north & seen_new].sum() >= 0.9 * area[north].sum()
    # the patch without points is looked at again, though enough photos saw it
    thin_now = evidence["point_density_per_m2"] < 1.0
    assert thin_now.any() and (fq.kappa[thin_now] >= p["t"]).mean() > 0.5
    assert area[thin_now & seen_new].sum() >= 0.5 * area[thin_now].sum()
    # no low-quality region of the planned size is left unvisited
    planned = [r for r in doc["regions"] if r["planned"]]
    assert planned and all(r["new_views_seeing"] > 0 for r in planned)
    # the per-visit table: the visit so far and the planned one, shares rising
    rows = doc["visits"]
    assert [r["name"] for r in rows] == ["visit1", "next (planned)"]
    assert rows[0]["photos"] == len(south) and rows[1]["photos"] == len(plan.views)
    assert rows[1]["share_seen"] > rows[0]["share_seen"]
    assert rows[1]["share_ok"] > rows[0]["share_ok"]
    assert (out / "visits.csv").read_text().splitlines()[0].startswith("visit,name,photos")
    assert plan.quality["visits"] == rows


def test_converged_when_the_last_visit_gained_too_little(
    site: dict[str, object], tmp_path: Path
) -> None:
    mesh = site["mesh"]
    assert isinstance(mesh, trimesh.Trimesh)
    south: list[View] = site["south"]  # type: ignore[assignment]
    recon = _write_recon(
        tmp_path,
        mesh,
        np.full(len(mesh.faces), DENSE),
        [south, south[:2]],  # visit 2 took two of visit 1's photos again
        site["origin"],  # type: ignore[arg-type]
    )
    cfg_path = _config(tmp_path, "[next]\ntarget_share = 1.0\nmin_gain = 0.02\n")
    out = tmp_path / "visit3"
    assert main(["next", str(recon), "--config", str(cfg_path), "--out", str(out)]) == 0
    doc = json.loads((out / "next.json").read_text())
    assert doc["converged"] and doc["status"] == "converged"
    assert doc["plan"] is None
    assert {p.name for p in out.iterdir()} == {"next.json", "visits.csv"}  # no mission
    gain = doc["visits"][1]["share_ok"] - doc["visits"][0]["share_ok"]
    assert 0 <= gain < 0.02 and "converged" in doc["reason"]


def test_target_met_writes_no_mission(site: dict[str, object], tmp_path: Path) -> None:
    mesh = site["mesh"]
    assert isinstance(mesh, trimesh.Trimesh)
    recon = _write_recon(
        tmp_path,
        mesh,
        np.full(len(mesh.faces), DENSE),
        [site["full"]],
        site["origin"],  # type: ignore[list-item, arg-type]
    )
    cfg_path = _config(tmp_path, "[next]\ntarget_share = 0.3\n")
    out = tmp_path / "visit2"
    assert main(["next", str(recon), "--config", str(cfg_path), "--out", str(out)]) == 0
    doc = json.loads((out / "next.json").read_text())
    assert doc["status"] == "target met"
    assert not list(out.glob("*.plan")) and not (out / "plan.json").exists()


def test_bad_reconstruction_exits_2_and_touches_nothing(
    site: dict[str, object], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mesh = site["mesh"]
    assert isinstance(mesh, trimesh.Trimesh)
    recon = _write_recon(
        tmp_path,
        mesh,
        np.full(len(mesh.faces), DENSE),
        [site["south"]],  # type: ignore[list-item]
        site["origin"],  # type: ignore[arg-type]
        binary=False,
    )
    cfg_path = site["cfg_path"]
    out = tmp_path / "out"

    def run() -> tuple[int, str]:
        code = main(["next", str(recon), "--config", str(cfg_path), "--out", str(out)])
        return code, capsys.readouterr().err

    # a photo whose log had no heading at its capture, not registered: no look to judge it by
    manifest = tmp_path / "visit1" / "photos.json"
    good = manifest.read_text()
    photos = json.loads(good)
    photos["photos"][0]["prior_yaw_deg"] = None
    manifest.write_text(json.dumps(photos))
    report = json.loads((recon / "report.json").read_text())
    report["images"][0]["registered"] = False
    (recon / "report.json").write_text(json.dumps(report))
    before = _tree_hash(tmp_path)
    code, err = run()
    assert code == 2 and "IMG_00001.jpg" in err and "prior_yaw_deg None" in err, err
    assert _tree_hash(tmp_path) == before and not out.exists()
    manifest.write_text(good)
    # a proxy without the reconstruction's evidence
    (recon / "proxy.ply").write_text(
        (recon / "proxy.ply").read_text().replace("point_density_per_m2", "density")
    )
    before = _tree_hash(tmp_path)
    code, err = run()
    assert code == 2 and "proxy.ply" in err and "point_density_per_m2" in err
    # another site origin than the config's
    report = json.loads((recon / "report.json").read_text())
    report["origin"]["lat_deg"] += 0.01
    (recon / "report.json").write_text(json.dumps(report))
    before = _tree_hash(tmp_path)
    code, err = run()
    assert code == 2 and "report.json" in err and "origin" in err
    # no reconstruction at all
    (recon / "report.json").unlink()
    before = _tree_hash(tmp_path)
    code, err = run()
    assert code == 2 and "report.json" in err and "reconstruct" in err
    assert _tree_hash(tmp_path) == before and not out.exists()


def test_the_frontier_of_the_observed_space_gets_new_views(
    site: dict[str, object], tmp_path: Path
) -> None:
    """Every face photographed and supported, but the north wall is the proxy's frontier
    (``unobserved``: no photo has seen into the space behind it): next plans views of it,
    and says why."""
    mesh = site["mesh"]
    assert isinstance(mesh, trimesh.Trimesh)
    recon = _write_recon(
        tmp_path,
        mesh,
        np.full(len(mesh.faces), DENSE),
        [site["full"]],
        site["origin"],  # type: ignore[list-item, arg-type]
    )
    north = mesh.face_normals[:, 1] > 0.5
    evidence = _evidence(np.where(north, 0.0, DENSE))
    evidence["unobserved"] = north.astype(np.float64)
    write_proxy_ply(mesh, evidence, recon / "proxy.ply")
    cfg_path = _config(tmp_path, "[next]\ntarget_share = 0.9\n")
    out = tmp_path / "visit2"
    assert main(["next", str(recon), "--config", str(cfg_path), "--out", str(out)]) == 0
    doc = json.loads((out / "next.json").read_text())
    assert doc["status"] == "planned"
    wall = float(mesh.area_faces[north].sum())
    assert doc["quality"]["area_unobserved_m2"] == pytest.approx(wall, rel=0.05)
    rows = [r for r in doc["regions"] if r["area_unobserved_m2"] > 0]
    assert sum(r["area_unobserved_m2"] for r in rows) == pytest.approx(wall, rel=0.05)
    assert sum(r["area_seen_by_new_views_m2"] for r in rows) > 0.8 * wall


def test_photos_are_judged_in_the_band_their_mission_was_planned_in(
    site: dict[str, object], tmp_path: Path
) -> None:
    """A plan whose d the budget's fit raised (here planned from 13 m where the config asks
    8 m) took its photos for that band: next reads it from the visit's flight log (the
    mission's ``distanceBand``, as ``fly`` records it) and judges them there. Judged at the
    config's d they count for little, and the loop would stop as if converged (the
    benchmark's plant: visit 2 planned at 17.4 m, judged at 10 m, 1.4 % good)."""
    mesh = site["mesh"]
    assert isinstance(mesh, trimesh.Trimesh)
    cfg_path = _config(tmp_path, "[next]\ntarget_share = 1.0\n")
    raised = replace(load_config(cfg_path), "planning", distance_m=13.0)
    views = plan_views(mesh, raised).plan.views
    band = {"d_m": 13.0, "eps_d_m": resolved_params(raised)["eps_d_m"]}
    centers = mesh.triangles_center  # a patch of the south wall without points: next plans
    thin = (mesh.face_normals[:, 1] < -0.9) & (np.abs(centers[:, 0]) < 2.0) & (centers[:, 2] < 3)
    density = np.where(thin, 0.0, DENSE)

    def judged(root: Path, with_log: bool) -> dict[str, object]:
        recon = _write_recon(root, mesh, density, [views], site["origin"])  # type: ignore[arg-type]
        if with_log:  # the visit's log as fly writes it: a real MCAP file, read back
            manifest = root / "visit1" / "photos.json"
            doc = json.loads(manifest.read_text())
            manifest.write_text(json.dumps({**doc, "log": "flight.mcap"}))
            with FlightLogWriter(root / "visit1" / "flight.mcap") as log:
                log.add_metadata(METADATA_NAME, {"distance_band": band})
        out = root / "next"
        assert main(["next", str(recon), "--config", str(cfg_path), "--out", str(out)]) == 0
        return json.loads((out / "next.json").read_text())  # type: ignore[no-any-return]

    logged = judged(tmp_path / "logged", with_log=True)
    dist = logged["quality"]["distance"]  # type: ignore[index]
    assert dist["d_m"] == 13.0 and dist["eps_d_m"] == band["eps_d_m"]
    assert dist["asked_d_m"] == 8.0 and "visit 1" in dist["source"]
    plan = Plan.read(tmp_path / "logged" / "next" / "plan.json")
    assert plan.params["resolved"]["d_m"] == 13.0  # the new views are planned in it too
    bare = judged(tmp_path / "bare", with_log=False)
    assert bare["quality"]["distance"]["d_m"] == 8.0  # type: ignore[index]
    ok_logged = logged["visits"][0]["share_ok"]  # type: ignore[index]
    ok_bare = bare["visits"][0]["share_ok"]  # type: ignore[index]
    assert ok_logged > 0.8 and ok_bare < 0.5 * ok_logged, (ok_logged, ok_bare)
