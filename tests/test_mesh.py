"""mesh.py: loading real and synthetic proxies, bad input, remeshing, facts."""

from __future__ import annotations

import hashlib
import logging
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from avr_mission import mesh
from avr_mission.errors import MeshError

SCENES = Path(__file__).resolve().parents[2] / "shared" / "scenes"


def ascii_ply(v: np.ndarray, f: np.ndarray) -> str:
    """A triangle mesh as ASCII PLY text, written by hand so it can hold NaN and empty meshes."""
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {len(v)}\nproperty float x\nproperty float y"
        f"\nproperty float z\nelement face {len(f)}\nproperty list uchar int vertex_indices\n"
        "end_header\n"
    )
    return (
        head
        + "".join(f"{a} {b} {c}\n" for a, b, c in v)
        + "".join(f"3 {a} {b} {c}\n" for a, b, c in f)
    )


@pytest.mark.parametrize("suffix", ["ply", "obj", "stl", "glb"])
def test_every_format_round_trips_geometry(suffix: str, tmp_path: Path) -> None:
    box = trimesh.creation.box((4.0, 6.0, 3.0))
    path = tmp_path / f"box.{suffix}"
    box.export(path)
    loaded = mesh.load_mesh(path)
    assert len(loaded.faces) == 12
    assert np.allclose(loaded.bounds, box.bounds, atol=1e-6)
    assert loaded.area == pytest.approx(box.area, rel=1e-6)
    assert loaded.is_watertight


def test_glb_scene_is_flattened_with_node_transforms(tmp_path: Path) -> None:
    scene = trimesh.Scene()
    scene.add_geometry(
        trimesh.creation.box((2, 2, 2)),
        transform=trimesh.transformations.translation_matrix([10, 0, 0]),
    )
    scene.add_geometry(trimesh.creation.box((2, 2, 2)))
    path = tmp_path / "two.glb"
    scene.export(path)
    loaded = mesh.load_mesh(path)
    assert len(loaded.faces) == 24
    assert np.allclose(loaded.bounds, [[-1, -1, -1], [11, 1, 1]], atol=1e-6)


@pytest.mark.parametrize("scene", ["gz_gas_station", "gz_truss_bridge"])
def test_real_non_watertight_proxies_load(scene: str) -> None:
    path = SCENES / scene / "scene.ply"
    if not path.exists():
        pytest.skip("shared scenes not present")
    loaded = mesh.load_mesh(path)
    assert len(loaded.faces) > 3000
    assert not loaded.is_watertight
    assert np.isclose(loaded.bounds[0, 2], 0.0, atol=1e-6)


def _write(tmp: Path, name: str, text: str | bytes) -> Path:
    p = tmp / name
    if isinstance(text, bytes):
        p.write_bytes(text)
    else:
        p.write_text(text)
    return p


def test_bad_inputs_raise_one_line_mesh_errors(tmp_path: Path) -> None:
    box = trimesh.creation.box((10, 10, 10))
    nan_v = box.vertices.copy()
    nan_v[0] = [np.nan, 0, 0]
    inf_v = box.vertices.copy()
    inf_v[3] = [0, np.inf, 0]
    flat = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    mm = trimesh.creation.box((20_000, 30_000, 9_000))
    mm.export(tmp_path / "mm.stl")
    km = trimesh.creation.box((0.2, 0.3, 0.1))
    km.export(tmp_path / "km.ply")
    cases = {
        "missing": (tmp_path / "nope.ply", "not found"),
        "format": (_write(tmp_path, "mesh.xyz", "1 2 3\n"), "unknown mesh format"),
        "garbage": (_write(tmp_path, "garbage.stl", b"\x00\x01 not a mesh"), "no triangles"),
        "empty": (
            _write(tmp_path, "empty.ply", ascii_ply(np.zeros((0, 3)), np.zeros((0, 3), int))),
            "no triangles",
        ),
        "nan": (_write(tmp_path, "nan.ply", ascii_ply(nan_v, box.faces)), "NaN or infinite"),
        "inf": (_write(tmp_path, "inf.ply", ascii_ply(inf_v, box.faces)), "NaN or infinite"),
        "degenerate": (
            _write(tmp_path, "flat.ply", ascii_ply(flat, np.array([[0, 1, 2]]))),
            "degenerate",
        ),
        "mm": (tmp_path / "mm.stl", "look like millimetres"),
        "km": (tmp_path / "km.ply", "looks like kilometres"),
    }
    for name, (path, needle) in cases.items():
        with pytest.raises(MeshError) as info:
            mesh.load_mesh(path)
        msg = str(info.value)
        assert needle in msg, (name, msg)
        assert path.name in msg, (name, msg)
        assert "\n" not in msg


def test_degenerate_and_duplicate_faces_are_dropped_with_counts(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    box = trimesh.creation.box((10, 10, 10))
    v = np.vstack([box.vertices, [[0, 0, 50], [1, 0, 50], [2, 0, 50]]])
    f = np.vstack([box.faces, box.faces[:2][:, ::-1], [[8, 9, 10], [0, 0, 1]]])
    path = _write(tmp_path, "dirty.ply", ascii_ply(v, f))
    with caplog.at_level(logging.WARNING, logger="avr_mission.mesh"):
        loaded = mesh.load_mesh(path)
    assert len(loaded.faces) == 12
    assert len(loaded.vertices) == 8
    assert "dropped 2 degenerate and 2 duplicate faces of 16" in caplog.text


def _check_remesh(src: trimesh.Trimesh, max_edge: float) -> trimesh.Trimesh:
    out = mesh.prepare_proxy(src, max_edge)
    lengths = np.linalg.norm(np.diff(out.vertices[out.edges_unique], axis=1)[:, 0], axis=1)
    assert lengths.max() <= max_edge + 1e-9
    assert out.area == pytest.approx(src.area, rel=1e-9)
    # every new vertex lies on the original surface
    _, dist, _ = trimesh.proximity.closest_point(src, out.vertices)
    assert dist.max() < 1e-9
    # every child face keeps its parent's normal (winding preserved)
    _, _, parent = trimesh.proximity.closest_point(src, out.triangles_center)
    assert (np.einsum("ij,ij->i", out.face_normals, src.face_normals[parent]) > 1 - 1e-9).all()
    # conforming: no T-junctions, a closed input stays closed
    if src.is_watertight:
        assert out.is_watertight
    return out


def test_remesh_is_conforming_exact_and_keeps_normals() -> None:
    box = trimesh.creation.box((10.0, 3.0, 7.0))
    out = _check_remesh(box, 0.9)
    assert len(out.faces) > 12 * 16


def test_remesh_splits_a_few_large_skinny_triangles() -> None:
    v = np.array([[0, 0, 0], [40, 0, 0], [40, 0.5, 0], [0, 30, 2]], dtype=float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    _check_remesh(trimesh.Trimesh(v, f, process=False), 1.0)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), edge=st.floats(0.3, 3.0))
def test_remesh_property_random_meshes(seed: int, edge: float) -> None:
    rng = np.random.default_rng(seed)
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=float(rng.uniform(2, 8)))
    sphere.vertices += rng.normal(scale=0.3, size=sphere.vertices.shape)
    _check_remesh(sphere, edge)


def test_remesh_rejects_bad_edge() -> None:
    with pytest.raises(MeshError, match="remesh_edge_m"):
        mesh.prepare_proxy(trimesh.creation.box(), 0.0)


def test_mesh_facts(tmp_path: Path) -> None:
    path = tmp_path / "b.ply"
    trimesh.creation.box((2, 4, 6)).export(path)
    m = mesh.load_mesh(path)
    facts = mesh.mesh_facts(m, path)
    assert facts["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
    assert facts["faces"] == 12 and facts["vertices"] == 8
    assert facts["area_m2"] == pytest.approx(2 * (8 + 12 + 24))
    assert facts["bounds_m"] == [[-1.0, -2.0, -3.0], [1.0, 2.0, 3.0]]
    assert facts["watertight"] is True
    assert facts["path"] == str(path)


def _collada_box(tmp_path: Path, unit_m: float | None, up: str) -> Path:
    """A 10 x 20 x 30 unit box as COLLADA with the given <unit> and <up_axis>."""
    box = trimesh.creation.box((10.0, 20.0, 30.0))
    box.apply_translation((0.0, 0.0, 15.0))
    text = trimesh.exchange.dae.export_collada(box).decode()
    unit = "" if unit_m is None else f'<unit name="u" meter="{unit_m}"/>'
    text = text.replace("<up_axis>Y_UP</up_axis>", f"{unit}<up_axis>{up}</up_axis>")
    path = tmp_path / f"box_{up}.dae"
    path.write_text(text)
    return path


def test_collada_is_read_in_its_own_unit_and_up_axis(tmp_path: Path) -> None:
    """A Gazebo model's DAE is a proxy too: plan reads it scaled by its <unit> and turned
    z up by its <up_axis>; --scale (mesh.scale) replaces the file's unit."""
    z_up = mesh.load_mesh(_collada_box(tmp_path, 0.0254, "Z_UP"))
    assert np.allclose(z_up.extents, np.array([10.0, 20.0, 30.0]) * 0.0254)
    assert np.isclose(z_up.bounds[0][2], 0.0)
    y_up = mesh.load_mesh(_collada_box(tmp_path, 0.0254, "Y_UP"))  # file y is up: z here
    assert np.allclose(y_up.extents, np.array([10.0, 30.0, 20.0]) * 0.0254)
    assert np.allclose(mesh.load_mesh(_collada_box(tmp_path, None, "Z_UP")).extents, (10, 20, 30))
    scaled = mesh.load_mesh(_collada_box(tmp_path, 0.0254, "Z_UP"), scale=0.1)
    assert np.allclose(scaled.extents, (1.0, 2.0, 3.0))
    with pytest.raises(MeshError, match="up_axis"):
        mesh.load_mesh(_collada_box(tmp_path, 1.0, "W_UP"))


@pytest.mark.skipif(not (SCENES / "gz_truss_bridge").is_dir(), reason="shared scenes absent")
def test_gazebo_collada_matches_its_scene_ply() -> None:
    """The shared truss bridge's original DAE (inches, Z_UP) reads as its scene.ply, which is
    the same geometry scaled by 0.0254 and lifted so that its lowest point is at z = 0."""
    folder = SCENES / "gz_truss_bridge"
    dae = mesh.load_mesh(folder / "original" / "truss_bridge" / "meshes" / "truss_bridge.dae")
    ply = mesh.load_mesh(folder / "scene.ply")
    assert len(dae.faces) == len(ply.faces)
    lift = np.array([0.0, 0.0, -dae.bounds[0][2]])
    assert np.allclose(dae.bounds + lift, ply.bounds, atol=1e-5)
