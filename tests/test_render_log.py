"""``avr-mission render LOG --scene TRUE --out VISIT`` on flight logs written in code.

The logs hold what the executor writes for each photo (``/camera/image_captured`` from both
components, ``/camera/capture``), so rendering replays them without a simulator. The visit
folder must follow ``docs/CONTRACTS.md`` 1, the MCAP with photos must open in mcap's reader with
Foxglove's schema, and bad input must exit 2 naming the file, inputs untouched.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from mcap.reader import make_reader

from avr_mission.flight.captures import camera_report_fields
from avr_mission.flight.link import camera_matrix_enu, matrix_to_quat
from avr_mission.flight.log import FlightLogWriter
from avr_mission.flight.schemas import METADATA_NAME
from avr_mission.geo import LocalFrame, Origin
from avr_mission.sim.camera import Pose, captured_message
from avr_mission.sim.gimbal import euler_to_quaternion

HOME = (47.3977419, 8.5455938, 488.0)
VIEWS = [((0.0, -12.0, 10.0), 0.0, -45.0), ((10.0, 0.0, 12.0), 270.0, -60.0), ((0, 0, 15), 0, -90)]
"""(ENU position, camera yaw clockwise from north, pitch) of each photo."""


def _scene(path: Path) -> Path:
    ground = trimesh.creation.box(extents=(80.0, 80.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    block = trimesh.creation.box(extents=(6.0, 6.0, 5.0))
    block.apply_translation((0.0, 0.0, 2.5))
    trimesh.util.concatenate([ground, block]).export(path)
    return path


def _fields(msg: object) -> dict[str, object]:
    d = msg.to_dict()  # type: ignore[attr-defined]
    d["file_url"] = ""
    return d


def write_log(
    path: Path,
    views: list = VIEWS,
    captures: bool = True,
    raw: bool = True,
    view_ids: list[int] | None = None,
) -> Path:
    """A flight log with what the executor logs for each photo of ``views`` (planned view ids
    ``view_ids``, default 100, 101, ...).

    ``raw=False``: no ``/camera/image_captured`` (a PX4 SITL without camera component, or a
    log from before that channel), only the executor's matched captures.
    """
    origin = Origin(*HOME)
    frame = LocalFrame(origin)
    with FlightLogWriter(path) as w:
        w.add_metadata(METADATA_NAME, {"origin": origin.to_json(), "format": "1"})
        if not captures:
            return path
        for i, (enu, yaw, pitch) in enumerate(views):
            lat, lon, amsl = frame.enu_to_latlon_amsl(enu)[0]
            pose = Pose(
                i * 5.0, 1000 * (i + 1), lat, lon, amsl, enu[2], enu, enu,
                0.0, 0.0, yaw, pitch, 0.0, pitch, 0.0, i,
            )  # fmt: skip
            t = 1_797_000_000_000_000_000 + i * 5_000_000_000
            ap = captured_message(pose, euler_to_quaternion(0, pitch, 0), 1, i)
            cam = captured_message(pose, euler_to_quaternion(0, pitch, yaw), 0, i, "", t // 1000)
            for compid, msg in ((1, ap), (100, cam)) if raw else ():
                w.write("/camera/image_captured", camera_report_fields(1, compid, _fields(msg)), t)
            cw, cx, cy, cz = matrix_to_quat(camera_matrix_enu(yaw, pitch))
            w.write(
                "/camera/capture",
                {
                    "capture_index": 2 * i,
                    "image_index": i,
                    "component_id": 1,
                    "time_boot_ms": pose.time_boot_ms,
                    "view_id": 100 + i if view_ids is None else view_ids[i],
                    "latitude_deg": ap.lat / 1e7,
                    "longitude_deg": ap.lon / 1e7,
                    "alt_amsl_m": ap.alt / 1000,
                    "alt_rel_m": ap.relative_alt / 1000,
                    "position_enu_m": [float(v) for v in enu],
                    "camera_yaw_deg": yaw,
                    "gimbal_pitch_deg": pitch,
                    "camera_orientation_enu": {"w": cw, "x": cx, "y": cy, "z": cz},
                    "status": "ok",
                },
                t,
            )
    return path


def _cli(*args: str | Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, MAVLINK20="1", MPLBACKEND="Agg")
    return subprocess.run(
        [sys.executable, "-m", "avr_mission.cli", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
        check=False,
    )


def _main(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, str]:
    """The CLI in this process (faster than a subprocess): exit code and stderr."""
    from avr_mission.cli import main

    code = main([str(a) for a in args])
    return code, capsys.readouterr().err


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_render_writes_the_visit_folder_of_the_contract(tmp_path: Path) -> None:
    log = write_log(tmp_path / "in" / "flight.mcap")
    scene = _scene(tmp_path / "true.ply")
    before = _sha(log), _sha(scene)
    visit = tmp_path / "visit"
    r = _cli("render", log, "--scene", scene, "-o", visit, "--width", "64", "--height", "48")
    assert r.returncode == 0, r.stderr
    assert (_sha(log), _sha(scene)) == before  # inputs untouched
    m = json.loads((visit / "photos.json").read_text())
    assert m["format"] == "avr-mission photos 1"
    assert m["camera"]["model"] == "PINHOLE" and m["camera"]["width_px"] == 64
    assert m["origin"]["lat_deg"] == HOME[0] and m["log"] == "flight.mcap"
    assert m["scene"]["sha256"] == _sha(scene)
    assert "simulation choice" in m["simulation"]["detail_texture"]
    assert (visit / "flight.mcap").read_bytes() == log.read_bytes()
    assert [p["name"] for p in m["photos"]] == ["IMG_00001.jpg", "IMG_00002.jpg", "IMG_00003.jpg"]
    assert sorted(p.name for p in (visit / "photos").iterdir()) == [p["name"] for p in m["photos"]]
    for p, (enu, yaw, pitch) in zip(m["photos"], VIEWS, strict=True):
        assert np.allclose(p["render_position_enu_m"], enu, atol=0.01)  # 1e-7 deg quantised
        assert np.allclose(p["prior_position_enu_m"], enu)
        assert (p["prior_yaw_deg"], p["prior_pitch_deg"]) == (yaw, pitch)
        r_cam = np.array(p["render_R_enu_from_cam"])
        y, pt = np.radians(yaw), np.radians(pitch)
        look = [np.sin(y) * np.cos(pt), np.cos(y) * np.cos(pt), np.sin(pt)]
        assert np.allclose(r_cam[:, 2], look, atol=1e-6)
        depth = np.load(visit / p["depth"])
        faces = np.load(visit / p["faces"])
        assert depth.shape == (48, 64) and depth.dtype == np.float32
        assert faces.shape == (48, 64) and faces.dtype == np.int32
        assert (np.isnan(depth) == (faces < 0)).all()
    # the nadir photo from 15 m: the block's roof (z = 5) is 10 m away at the image centre
    nadir = np.load(visit / m["photos"][2]["depth"])
    assert abs(float(nadir[24, 32]) - 10.0) < 0.01


def test_log_with_photos_opens_in_mcaps_reader(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = write_log(tmp_path / "flight.mcap")
    args = ("--scene", _scene(tmp_path / "t.ply"), "--width", "64", "--height", "48")
    code, err = _main(capsys, "render", log, *args, "--no-progress")
    assert code == 0, err
    with open(tmp_path / "flight-photos.mcap", "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        names = {s.name for s in summary.schemas.values()}
        assert {
            "foxglove.CompressedImage",
            "foxglove.PoseInFrame",
            "foxglove.CameraCalibration",
            "foxglove.FrameTransform",
        } <= names
        photos = [
            json.loads(msg.data)
            for schema, ch, msg in reader.iter_messages(topics=["/camera/photo"])
            if schema is not None and schema.name == "foxglove.CompressedImage"
        ]
        f.seek(0)
        topics = {ch.topic for _, ch, _ in make_reader(f).iter_messages()}
    assert len(photos) == 3 and all(p["format"] == "jpeg" for p in photos)
    import base64
    import io

    from PIL import Image

    img = Image.open(io.BytesIO(base64.b64decode(photos[0]["data"])))
    assert img.size == (64, 48)  # no larger than the photo
    assert {"/camera/capture", "/camera/image_captured", "/camera/photo_pose"} <= topics


def test_bad_input_exits_2_naming_the_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scene = _scene(tmp_path / "true.ply")
    empty = write_log(tmp_path / "empty.mcap", captures=False)
    code, err = _main(capsys, "render", empty, "--scene", scene, "--out", tmp_path / "v1")
    assert code == 2 and "empty.mcap" in err and "no photo captures" in err
    assert "Traceback" not in err
    log = write_log(tmp_path / "flight.mcap")
    code, err = _main(
        capsys, "render", log, "--scene", tmp_path / "nope.ply", "-o", tmp_path / "v2"
    )
    assert code == 2 and "nope.ply" in err and "not found" in err
    mm = trimesh.creation.box(extents=(40000.0, 40000.0, 5000.0))
    mm.export(tmp_path / "mm.ply")
    code, err = _main(capsys, "render", log, "--scene", tmp_path / "mm.ply", "-o", tmp_path / "v3")
    assert code == 2 and "mm.ply" in err and "millimetres" in err
    code, err = _main(capsys, "render", tmp_path / "missing.mcap", "--scene", scene)
    assert code == 2 and "missing.mcap" in err
    assert not (tmp_path / "v2" / "photos.json").exists()
    assert not (tmp_path / "v3" / "photos.json").exists()


def test_log_without_camera_component_renders_from_the_matched_captures(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = write_log(tmp_path / "flight.mcap", raw=False)
    args = ("--scene", _scene(tmp_path / "t.ply"), "--width", "32", "--height", "24")
    code, err = _main(capsys, "render", log, *args, "--no-progress")
    assert code == 0, err
    m = json.loads((tmp_path / "photos.json").read_text())
    assert [p["render_source"] for p in m["photos"]] == ["autopilot"] * 3
    for p, (_, yaw, pitch) in zip(m["photos"], VIEWS, strict=True):
        assert np.allclose(p["render_yaw_pitch_roll_deg"][:2], [yaw % 360, pitch], atol=1e-6)


def test_rendering_again_leaves_only_this_logs_photos(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    scene = _scene(tmp_path / "t.ply")
    visit = tmp_path / "visit"
    small = ("--width", "16", "--height", "12", "--no-progress", "-o", visit)
    assert _main(capsys, "render", write_log(tmp_path / "a.mcap"), "--scene", scene, *small)[0] == 0
    b = write_log(tmp_path / "b.mcap", views=VIEWS[:2])
    assert _main(capsys, "render", b, "--scene", scene, *small)[0] == 0
    assert sorted(p.name for p in (visit / "photos").iterdir()) == [
        "IMG_00001.jpg",
        "IMG_00002.jpg",
    ]
    assert len(list((visit / "truth").iterdir())) == 4
    assert len(json.loads((visit / "photos.json").read_text())["photos"]) == 2


def test_a_warning_of_the_render_workers_is_said_once(tmp_path: Path) -> None:
    """The scene's loader warns of a degenerate face in the CLI and in each of the two render
    worker processes: the user reads it once, through the CLI's handler (the demo printed it
    three times, twice raw from the workers)."""
    # enough photos for two worker processes (render.visit.POOL_MIN_SHOTS_PER_WORKER each)
    views = [((x, -12.0, 10.0), 0.0, -45.0) for x in np.linspace(-8.0, 8.0, 8)]
    log = write_log(tmp_path / "flight.mcap", views)
    mesh = trimesh.load_mesh(_scene(tmp_path / "clean.ply"), process=False)
    v = len(mesh.vertices)
    bad = trimesh.Trimesh(
        np.vstack([mesh.vertices, [[30.0, 30.0, 0.0], [31.0, 30.0, 0.0], [32.0, 30.0, 0.0]]]),
        np.vstack([mesh.faces, [[v, v + 1, v + 2]]]),  # collinear: zero area
        process=False,
    )
    scene = tmp_path / "true.ply"
    bad.export(scene)
    config = tmp_path / "two_workers.toml"
    config.write_text("[render]\nworkers = 2\n")
    r = _cli(
        "render", log, "--scene", scene, "-o", tmp_path / "visit", "--config", config,
        "--width", "64", "--height", "48",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    said = " ".join(r.stderr.split())  # rich wraps long lines
    assert said.count("dropped 1 degenerate and 0 duplicate faces") == 1, r.stderr
    assert (tmp_path / "visit" / "photos.json").is_file()
