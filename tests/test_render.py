"""The renderer, the scene loader and the photo file, on scenes built in code (no flight).

Depth must equal the analytic ray distances, face ids the faces a second, independent ray
caster (trimesh's pure-numpy one) hits, UV textures must land where their UVs say; the photo's
EXIF / XMP are written with piexif and read back with Pillow's own parser.
"""

from __future__ import annotations

import dataclasses
import json
import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
import trimesh
from PIL import Image

from avr_mission.config import CameraConfig, RenderConfig
from avr_mission.errors import MeshError
from avr_mission.render.camera import (
    CameraPose,
    Intrinsics,
    quat_ned_to_r_enu_from_cam,
    r_enu_from_cam_yaw_pitch_roll,
    yaw_pitch_roll_deg,
)
from avr_mission.render.photo import PhotoTags, jpeg_bytes
from avr_mission.render.renderer import Renderer
from avr_mission.render.scene import load_scene
from avr_mission.sim.gimbal import euler_to_quaternion

PLAIN = RenderConfig(detail_amplitude=0.0, ambient=1.0, shadows=False, workers=1)
"""No detail texture and flat light: pixel colours are the albedo."""


def _pose(position: tuple[float, float, float], yaw: float, pitch: float) -> CameraPose:
    return CameraPose.from_arrays(np.array(position), r_enu_from_cam_yaw_pitch_roll(yaw, pitch, 0))


def _plane_and_box(path: Path) -> Path:
    ground = trimesh.Trimesh(
        vertices=[[-100, -100, 0], [100, -100, 0], [100, 100, 0], [-100, 100, 0]],
        faces=[[0, 1, 2], [0, 2, 3]],
    )
    box = trimesh.creation.box(extents=(4.0, 4.0, 3.0))
    box.apply_translation((0.0, 8.0, 1.5))
    trimesh.util.concatenate([ground, box]).export(path)
    return path


def test_camera_frames() -> None:
    # yaw 0, level: optical axis north, image right east, image down is down
    r = r_enu_from_cam_yaw_pitch_roll(0.0, 0.0, 0.0)
    assert np.allclose(r @ [0, 0, 1], [0, 1, 0]) and np.allclose(r @ [1, 0, 0], [1, 0, 0])
    assert np.allclose(r @ [0, 1, 0], [0, 0, -1])
    # yaw 90 (east), pitch -90: looking down, image top towards east
    r = quat_ned_to_r_enu_from_cam(euler_to_quaternion(0.0, -90.0, 90.0))
    assert np.allclose(r @ [0, 0, 1], [0, 0, -1], atol=1e-12)
    assert np.allclose(r @ [0, -1, 0], [1, 0, 0], atol=1e-12)
    for ypr in [(10.0, -30.0, 0.0), (250.0, -80.0, 5.0), (359.0, 20.0, -3.0)]:
        back = yaw_pitch_roll_deg(r_enu_from_cam_yaw_pitch_roll(*ypr))
        assert np.allclose(back, ypr, atol=1e-9)


def test_depth_equals_analytic_ray_distance(tmp_path: Path) -> None:
    scene = load_scene(_plane_and_box(tmp_path / "s.ply"))
    renderer = Renderer(scene, PLAIN)
    intr = Intrinsics.from_fov(CameraConfig(hfov_deg=70.0), 64, 48)
    height = 12.5
    pose = _pose((3.0, -20.0, height), yaw=20.0, pitch=-25.0)
    out = renderer.render(pose, intr)
    # every ray of the lower half hits the ground plane z = 0 unless the box is in the way
    cam = intr.pixel_rays_cam()
    world = cam @ pose.rotation.T
    t = height / -world[:, 2]
    z_depth = t * cam[:, 2]  # cam z = 1: z-depth is the ray parameter itself
    on_ground = (out.faces.ravel() >= 0) & (out.faces.ravel() < 2)
    assert on_ground.sum() > 500
    assert np.abs(out.depth_m.ravel()[on_ground] - z_depth[on_ground]).max() < 1e-3
    # rays above the horizon hit nothing: NaN depth, face -1
    sky = world[:, 2] > 0
    assert sky.any() and (out.faces.ravel()[sky] == -1).all()
    assert np.isnan(out.depth_m.ravel()[sky]).all()


def test_face_ids_match_an_independent_ray_caster(tmp_path: Path) -> None:
    scene = load_scene(_plane_and_box(tmp_path / "s.ply"))
    renderer = Renderer(scene, PLAIN)
    intr = Intrinsics.from_fov(CameraConfig(hfov_deg=60.0), 40, 30)
    pose = _pose((-6.0, -2.0, 7.0), yaw=45.0, pitch=-35.0)
    out = renderer.render(pose, intr)
    cam = intr.pixel_rays_cam()
    dirs = cam @ pose.rotation.T
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    ref = trimesh.ray.ray_triangle.RayMeshIntersector(scene.mesh)
    expected = ref.intersects_first(np.repeat(pose.position[None], len(dirs), 0), dirs)
    faces = out.faces.ravel()
    assert (faces[faces >= 2]).size > 50  # the box is in view
    agree = faces == expected
    assert agree.mean() > 0.98
    # where they differ the ray runs along a shared edge: both faces contain the hit point
    points = pose.position + dirs * (out.depth_m.ravel() / cam[:, 2])[:, None]
    for i in np.flatnonzero(~agree):
        tri = scene.mesh.triangles[faces[i]]
        closest = trimesh.triangles.closest_point(tri[None], points[i][None])[0]
        assert np.linalg.norm(closest - points[i]) < 1e-3


def test_uv_texture_lands_where_the_uvs_say(tmp_path: Path) -> None:
    # a 2 x 2 texture: top-left red, top-right green, bottom-left blue, bottom-right white
    tex = np.zeros((2, 2, 3), np.uint8)
    tex[0, 0], tex[0, 1], tex[1, 0], tex[1, 1] = (255, 0, 0), (0, 255, 0), (0, 0, 255), (255,) * 3
    image = Image.fromarray(tex).resize((64, 64), Image.Resampling.NEAREST)
    quad = trimesh.Trimesh(
        vertices=[[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]],
        faces=[[0, 1, 2], [0, 2, 3]],
        visual=trimesh.visual.TextureVisuals(
            uv=[[0, 0], [1, 0], [1, 1], [0, 1]],
            image=image,  # v = 1 is the image top
        ),
        process=False,
    )
    path = tmp_path / "quad.glb"
    quad.export(path)
    scene = load_scene(path)
    assert scene.textured_share == 1.0
    intr = Intrinsics.from_fov(CameraConfig(hfov_deg=40.0), 40, 40)
    # looking straight down with the image top towards north: north-west is the top-left
    out = Renderer(scene, PLAIN).render(_pose((0.0, 0.0, 10.0), yaw=0.0, pitch=-90.0), intr)
    rgb = out.rgb.astype(int)
    assert (rgb[8, 8] > [200, -1, -1]).all() and rgb[8, 8, 1:].max() < 60  # red
    assert rgb[8, 31, 1] > 200 and rgb[8, 31, [0, 2]].max() < 60  # green
    assert rgb[31, 8, 2] > 200 and rgb[31, 8, :2].max() < 60  # blue
    assert rgb[31, 31].min() > 200  # white


def test_gazebo_model_with_material_script_and_scene_json(tmp_path: Path) -> None:
    model = tmp_path / "site" / "original" / "hut"
    (model / "meshes").mkdir(parents=True)
    (model / "materials" / "scripts").mkdir(parents=True)
    (model / "materials" / "textures").mkdir(parents=True)
    box = trimesh.creation.box(extents=(400.0, 400.0, 100.0))  # inches
    uv = np.c_[box.vertices[:, 0] / 400.0 + 0.5, box.vertices[:, 2] / 100.0 + 2.5]  # v > 1
    box.visual = trimesh.visual.TextureVisuals(uv=uv)
    (model / "meshes" / "hut.dae").write_bytes(trimesh.exchange.dae.export_collada(box))
    Image.new("RGB", (8, 8), (10, 200, 30)).save(model / "materials/textures/Hut_Diffuse.png")
    Image.new("RGB", (8, 8), (255, 0, 255)).save(model / "materials/textures/Hut_Normal.png")
    (model / "materials" / "scripts" / "hut.material").write_text(
        "material Hut/Normal\n{ technique { pass { texture_unit {\n texture Hut_Normal.png\n"
        "} } } }\nmaterial Hut/Diffuse\n{ technique { pass { texture_unit {\n"
        " texture Hut_Diffuse.png\n} } } }\n"
    )
    s = 0.0254
    (tmp_path / "site" / "scene.json").write_text(
        json.dumps(
            {
                "main_file": "original/hut/meshes/hut.dae",
                "transform_original_to_scene": [
                    [s, 0, 0, 0],
                    [0, s, 0, 0],
                    [0, 0, s, 50 * s],
                    [0, 0, 0, 1],
                ],
            }
        )
    )
    scene = load_scene(tmp_path / "site" / "scene.json")
    assert np.allclose(scene.mesh.bounds, [[-5.08, -5.08, 0.0], [5.08, 5.08, 2.54]], atol=1e-6)
    assert scene.textured_share == 1.0 and len(scene.textures) == 1
    out = Renderer(scene, PLAIN).render(
        _pose((0.0, 0.0, 12.0), 0.0, -90.0), Intrinsics.from_fov(CameraConfig(), 16, 12)
    )
    centre = out.rgb[6, 8].astype(int)
    assert abs(centre[0] - 10) < 8 and abs(centre[1] - 200) < 8 and abs(centre[2] - 30) < 8


def test_detail_texture_is_attached_to_the_surface(tmp_path: Path) -> None:
    scene = load_scene(_plane_and_box(tmp_path / "s.ply"))
    cfg = dataclasses.replace(PLAIN, detail_amplitude=0.3)
    renderer = Renderer(scene, cfg)
    intr = Intrinsics.from_fov(CameraConfig(hfov_deg=50.0), 60, 60)
    a = renderer.render(_pose((0.0, -30.0, 10.0), 0.0, -90.0), intr)
    b = renderer.render(_pose((0.0, -30.0, 10.0), 90.0, -90.0), intr)  # same spot, turned
    # the same ground point has the same colour in both views (rotated by 90 degrees)
    assert np.abs(a.rgb.astype(int) - np.rot90(b.rgb, k=-1).astype(int)).mean() < 3.0
    grey = a.rgb.astype(float).mean(axis=2)
    base = 255 * np.mean(cfg.base_rgb)
    assert 0.05 * base < grey.std() and grey.min() > 0.65 * base and grey.max() < 1.35 * base


def test_scene_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match=r"missing\.ply"):
        load_scene(tmp_path / "missing.ply")
    mm = trimesh.creation.box(extents=(40000.0, 30000.0, 9000.0))  # millimetres
    mm.export(tmp_path / "mm.ply")
    with pytest.raises(MeshError, match=r"mm\.ply.*millimetres"):
        load_scene(tmp_path / "mm.ply")


def test_exif_and_xmp_read_back_with_pillow() -> None:
    tags = PhotoTags(
        latitude_deg=47.3977419,
        longitude_deg=-8.5455938,
        alt_amsl_m=512.345,
        alt_rel_m=24.345,
        t_utc_us=1_797_000_000_123_456,
        focal_mm=7.33,
        sensor_width_mm=13.2,
        camera_yaw_deg=250.0,
        camera_pitch_deg=-62.5,
        camera_roll_deg=0.0,
        vehicle_yaw_deg=251.5,
    )
    rgb = (np.random.default_rng(0).random((48, 64, 3)) * 255).astype(np.uint8)
    import io

    img = Image.open(io.BytesIO(jpeg_bytes(rgb, tags, 90)))
    assert img.format == "JPEG" and img.size == (64, 48)
    exif = img.getexif()
    assert exif[0x010F] == "avr-mission" and exif[0x0110] == "simulated camera"
    sub = exif.get_ifd(0x8769)
    assert sub[0x9003] == "2026:12:11 14:40:00"  # DateTimeOriginal (UTC)
    assert sub[0x9291] == "123"  # SubSecTimeOriginal
    assert math.isclose(float(sub[0x920A]), 7.33)  # FocalLength
    assert sub[0xA405] == round(7.33 * 36 / 13.2)  # FocalLengthIn35mmFilm
    assert (sub[0xA002], sub[0xA003]) == (64, 48)
    gps = exif.get_ifd(0x8825)
    d, m, s = (float(v) for v in gps[2])
    assert gps[1] == "N" and math.isclose(d + m / 60 + s / 3600, 47.3977419, abs_tol=1e-9)
    d, m, s = (float(v) for v in gps[4])
    assert gps[3] == "W" and math.isclose(d + m / 60 + s / 3600, 8.5455938, abs_tol=1e-9)
    assert math.isclose(float(gps[6]), 512.345) and gps[5] in (0, b"\x00")
    root = ET.fromstring(img.info["xmp"].decode("utf-8").split("?>", 1)[1].rsplit("<?", 1)[0])
    dji = "{http://www.dji.com/drone-dji/1.0/}"
    desc = root.find(".//{http://www.w3.org/1999/02/22-rdf-syntax-ns#}Description")
    assert desc is not None
    assert float(desc.attrib[dji + "GimbalYawDegree"]) == pytest.approx(-110.0)
    assert float(desc.attrib[dji + "GimbalPitchDegree"]) == pytest.approx(-62.5)
    assert float(desc.attrib[dji + "GimbalRollDegree"]) == 0.0
    assert float(desc.attrib[dji + "FlightYawDegree"]) == pytest.approx(-108.5)
    assert float(desc.attrib[dji + "AbsoluteAltitude"]) == pytest.approx(512.345)
    assert float(desc.attrib[dji + "GpsLongitude"]) == pytest.approx(-8.5455938)


def _shared_scenes() -> Path | None:
    here = Path(__file__).resolve().parents[1]
    for base in (here.parent, here.parent.parent):  # a checkout, or a worktree of one
        if (base / "shared" / "scenes").is_dir():
            return base / "shared" / "scenes"
    return None


@pytest.mark.parametrize("name", ["gz_gas_station", "gz_truss_bridge"])
def test_gazebo_scene_faces_are_the_scene_ply_faces(name: str) -> None:
    """Rendering the textured DAE, face ids index scene.ply (what evaluate is given)."""
    scenes = _shared_scenes()
    if scenes is None:
        pytest.skip("../shared/scenes not present")
    from avr_mission.mesh import load_mesh

    textured = load_scene(scenes / name / "scene.json")
    plain = load_mesh(scenes / name / "scene.ply")
    assert textured.textured_share == 1.0
    assert len(textured.mesh.faces) == len(plain.faces)
    assert np.abs(textured.mesh.triangles - plain.triangles).max() < 1e-5


def _box_scene_json(folder: Path, ground: object) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    box = trimesh.creation.box(extents=(4.0, 6.0, 3.0))
    box.apply_translation((0.0, 0.0, 1.5))
    box.export(folder / "box.ply")
    (folder / "scene.json").write_text(json.dumps({"main_file": "box.ply", "ground": ground}))
    return folder / "scene.json"


def test_a_scene_json_adds_a_ground_whose_site_part_is_the_truth(tmp_path: Path) -> None:
    path = _box_scene_json(
        tmp_path / "site", {"margin_m": 10.0, "cell_m": 1.0, "truth_margin_m": 2.0}
    )
    scene = load_scene(path)
    n_box = 12
    assert len(scene.mesh.faces) == n_box + 2 * 24 * 26  # (4 + 20) x (6 + 20) cells of 1 m
    assert scene.n_truth_faces == n_box + 2 * 8 * 10  # the cells within 2 m of the footprint
    truth = scene.truth_mesh
    assert np.isclose(truth.area, 2 * (4 * 6 + 4 * 3 + 6 * 3) + 8 * 10)
    assert np.allclose(scene.mesh.bounds[0], [-12.0, -13.0, -0.01])
    assert (scene.mesh.face_normals[n_box:, 2] > 0.99).all()  # the ground faces up
    # no sky in a nadir photo over the ground beside the box, and the face ids say ground
    out = Renderer(scene, PLAIN).render(
        _pose((8.0, 0.0, 3.0), 0.0, -90.0), Intrinsics.from_fov(CameraConfig(), 16, 12)
    )
    assert np.isfinite(out.depth_m).all() and (out.faces >= n_box).all()


def test_a_backdrop_only_ground_leaves_the_models_own_ground_alone(tmp_path: Path) -> None:
    # a synthetic site brings its ground patch: the added ground is all backdrop
    folder = tmp_path / "patch"
    folder.mkdir()
    patch = trimesh.creation.box(extents=(8.0, 6.0, 0.2))
    patch.apply_translation((0.0, 0.0, -0.1))
    patch.export(folder / "patch.ply")
    ground = {"margin_m": 4.0, "cell_m": 1.0, "site": False}
    (folder / "scene.json").write_text(json.dumps({"main_file": "patch.ply", "ground": ground}))
    scene = load_scene(folder / "scene.json")
    n_patch = 12
    assert scene.n_truth_faces == n_patch  # the backdrop is never the truth
    assert len(scene.mesh.faces) == n_patch + 2 * 16 * 14
    # a nadir photo over the patch's edge sees ground on both sides of it, no sky
    out = Renderer(scene, PLAIN).render(
        _pose((4.0, 0.0, 4.0), 0.0, -90.0), Intrinsics.from_fov(CameraConfig(), 16, 12)
    )
    assert np.isfinite(out.depth_m).all()
    assert (out.faces < n_patch).any() and (out.faces >= n_patch).any()
    with pytest.raises(MeshError, match=r"scene\.json.*ground\.site"):
        load_scene(_box_scene_json(tmp_path / "c", {"site": "no"}))


def test_a_bad_ground_names_the_scene_file(tmp_path: Path) -> None:
    with pytest.raises(MeshError, match=r"scene\.json.*ground"):
        load_scene(_box_scene_json(tmp_path / "a", {"margin": 5.0}))
    with pytest.raises(MeshError, match=r"scene\.json.*truth_margin_m"):
        load_scene(_box_scene_json(tmp_path / "b", {"margin_m": 1.0, "truth_margin_m": 3.0}))
