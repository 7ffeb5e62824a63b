"""A true scene with its appearance: geometry the face ids index, plus UV textures or colours.

:func:`load_scene` reads PLY / OBJ / GLB / STL meshes (vertex or face colours, UV textures) and
COLLADA models as Gazebo ships them. For a COLLADA model the scene graph is flattened with each
node's own transform (``Scene.dump(concatenate=False)``) before the scene transform of a
``scene.json`` is applied (the layout of ``../shared/scenes/*``: ``main_file`` and
``transform_original_to_scene``). Gazebo names a model's diffuse image in its OGRE material
script (``materials/scripts/*.material``), not in the DAE, so when the DAE's own material has no
image, the script's diffuse texture (or ``materials/textures/*diffuse*``) is used. UVs wrap
(models use v > 1).

The geometry is cleaned exactly as :func:`avr_mission.mesh.load_mesh` cleans a proxy (merged
vertices, degenerate and duplicate faces dropped) and per-face appearance follows the kept
faces. For PLY / OBJ / GLB / STL files ``load_scene(p).mesh`` therefore has the same faces, in
the same order, as ``load_mesh(p)``: the face ids of ``truth/*.faces.npy`` index either.

A ``scene.json`` may add a flat ground to the simulated world (key ``ground``, see
:class:`Ground`): a model without one would show the camera sky under and between its parts,
which no real site does. Its faces follow the model's: first the site's ground (within
``truth_margin_m`` of the model's footprint, part of the truth ``evaluate`` measures, see
:attr:`SceneAppearance.n_truth_faces`), then the backdrop (only rendered).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import math
import re
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray
from PIL import Image

from avr_mission.errors import MeshError
from avr_mission.mesh import (
    SUPPORTED_SUFFIXES,
    check_units,
    clean_mesh_kept,
    collada_frame,
    collada_z_up,
    faces_subset,
    flatten_parts,
)
from avr_mission.mesh import TOLERANCES as MESH_TOLERANCES

log = logging.getLogger(__name__)

SCENE_SUFFIXES = (*SUPPORTED_SUFFIXES, ".dae")
"""Files :func:`load_scene` reads (besides a ``scene.json`` naming one of them)."""

MAX_TEXTURE_PX = 4096
"""Textures larger than this on a side are downscaled when loaded (memory)."""


@dataclass
class SceneAppearance:
    """Geometry and appearance of a true scene.

    Attributes
    ----------
    mesh : trimesh.Trimesh
        ENU metres, z up; ``truth/*.faces.npy`` index its faces.
    corner_uv : (F, 3, 2) float32
        Texture coordinates of each face corner (0 where the face has no texture).
    face_texture : (F,) int32
        Index into :attr:`textures`, -1 for an untextured face.
    textures : list of (h, w, 3) float32
        Diffuse images, values in [0, 1], row 0 at the top (v = 1).
    corner_rgb : (F, 3, 3) float32
        Colour of each face corner in [0, 1]: the vertex / face / material colour, or the base
        colour for faces that have none; a texture replaces it.
    source : Path
    sha256 : str
        Of the scene file that was loaded (the ``scene.json`` when one was given).
    texture_files : list of str
    """

    mesh: trimesh.Trimesh
    corner_uv: NDArray[np.float32]
    face_texture: NDArray[np.int32]
    textures: list[NDArray[np.float32]]
    corner_rgb: NDArray[np.float32]
    source: Path
    sha256: str
    texture_files: list[str] = field(default_factory=list)
    n_truth_faces: int = -1
    """Faces ``[0, n_truth_faces)`` are the site's truth (the model, and its ground where a
    ``scene.json`` adds one); the rest is backdrop ground, rendered but not evaluated. -1: all."""

    @property
    def truth_mesh(self) -> trimesh.Trimesh:
        """The part of the scene ``evaluate`` measures against (see :attr:`n_truth_faces`)."""
        if self.n_truth_faces < 0 or self.n_truth_faces == len(self.mesh.faces):
            return self.mesh
        return faces_subset(self.mesh, np.arange(self.n_truth_faces))

    @property
    def textured_share(self) -> float:
        """Share of the faces that carry a texture."""
        return float((self.face_texture >= 0).mean()) if len(self.face_texture) else 0.0


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def load_scene(
    path: str | Path, base_rgb: tuple[float, float, float] = (0.62, 0.6, 0.56)
) -> SceneAppearance:
    """Load a true scene with its appearance.

    Parameters
    ----------
    path
        A PLY, OBJ, GLB or STL file in metres (ENU, z up), a DAE in its own ``<unit>`` and
        ``<up_axis>`` (as ``plan`` reads it), or a ``scene.json`` whose
        ``main_file`` (relative to it) is the model and ``transform_original_to_scene`` (4x4)
        takes it to metres.
    base_rgb
        Colour of faces without texture or colour, in [0, 1].

    Raises
    ------
    MeshError
        Missing or unreadable file, no triangles, NaN vertices, a size that says another unit,
        or a ``scene.json`` without ``main_file``.
    """
    p = Path(path)
    if not p.is_file():
        raise MeshError(f"{p}: scene file not found; pass the true mesh with --scene")
    transform, ground = None, None
    model = p
    if p.suffix.lower() == ".json":
        model, transform, ground = _read_scene_json(p)
    suffix = model.suffix.lower()
    if suffix not in SCENE_SUFFIXES:
        raise MeshError(
            f"{model}: unknown scene format '{model.suffix}'; give a PLY, OBJ, GLB, STL or DAE "
            "file, or a scene.json"
        )
    try:
        with _quiet_trimesh():
            loaded = trimesh.load(str(model), file_type=suffix[1:], process=False)
    except Exception as exc:  # trimesh and pycollada raise many kinds for corrupt files
        text = str(exc).strip().splitlines()
        raise MeshError(
            f"{model}: cannot read the {suffix[1:].upper()} file ({type(exc).__name__}: "
            f"{text[0][:120] if text else 'no details'}); re-export it as a triangle mesh"
        ) from None
    parts = flatten_parts(loaded)
    if not parts:
        raise MeshError(f"{model}: no triangles could be read; export the scene as a mesh")
    textures: list[NDArray[np.float32]] = []
    texture_files: list[str] = []
    fallback = _gazebo_diffuse(model) if suffix == ".dae" else None
    verts, faces, uvs, tex_ids, rgbs = [], [], [], [], []
    offset = 0
    for part in parts:
        v = np.asarray(part.vertices, dtype=np.float64)
        f = np.asarray(part.faces, dtype=np.int64)
        uv, image, rgb = _part_appearance(part, base_rgb)
        if uv is not None and image is None and fallback is not None:
            image = fallback
        tid = -1
        if uv is not None and image is not None:
            tid = len(textures)
            textures.append(_texture_array(image))
            texture_files.append(str(getattr(image, "filename", "") or ""))
            corner_uv = uv[f].astype(np.float32)
        else:
            corner_uv = np.zeros((len(f), 3, 2), np.float32)
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
        uvs.append(corner_uv)
        tex_ids.append(np.full(len(f), tid, np.int32))
        rgbs.append(rgb[f] if rgb.ndim == 2 and len(rgb) == len(v) else rgb)
    vertices = np.concatenate(verts)
    if transform is not None:
        vertices = trimesh.transform_points(vertices, transform)
    elif suffix == ".dae":  # a DAE given alone: in its own unit and up axis, as plan reads it
        unit_m, up = collada_frame(model)
        vertices = collada_z_up(vertices, up, model) * unit_m
    if not np.isfinite(vertices).all():
        raise MeshError(f"{model}: vertices with NaN or infinite coordinates; repair the mesh")
    mesh, kept = clean_mesh_kept(vertices, np.concatenate(faces), str(model), MESH_TOLERANCES)
    check_units(mesh, str(p), MESH_TOLERANCES)
    scene = SceneAppearance(
        mesh=mesh,
        corner_uv=np.concatenate(uvs)[kept],
        face_texture=np.concatenate(tex_ids)[kept],
        textures=textures,
        corner_rgb=np.concatenate(rgbs).astype(np.float32)[kept],
        source=p,
        sha256=_sha256(p),
        texture_files=texture_files,
    )
    if ground is not None:
        scene = ground.added_to(scene)
    log.info(
        "scene %s: %d faces, %d textures, %.0f %% of the faces textured",
        p,
        len(mesh.faces),
        len(textures),
        100 * scene.textured_share,
    )
    return scene


@contextlib.contextmanager
def _quiet_trimesh() -> Iterator[None]:
    """Hide trimesh's tracebacks for images a model names but does not ship (bump maps)."""
    logger = logging.getLogger("trimesh")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


@dataclass(frozen=True)
class Ground:
    """A flat ground under a scene (``scene.json`` key ``ground``), in metres.

    It lies ``GROUND_BELOW_M`` under the model's lowest point (no coplanar faces), over the
    model's xy bounds grown by ``margin_m``, in square cells of ``cell_m``; the cells within
    ``truth_margin_m`` of those bounds are the site's ground (evaluated), the rest backdrop.
    With ``site`` false the model brings its own ground over its bounds (a synthetic site's
    patch): every cell is backdrop, none is the truth.
    """

    rgb: tuple[float, float, float] = (0.36, 0.36, 0.34)
    margin_m: float = 30.0
    cell_m: float = 2.0
    truth_margin_m: float = 3.0
    site: bool = True

    @classmethod
    def from_json(cls, raw: Any, where: Path) -> Ground:
        known = {"rgb", "margin_m", "cell_m", "truth_margin_m", "site"}
        if not isinstance(raw, dict) or set(raw) - known:
            raise MeshError(
                f"{where}: 'ground' must be a table with keys among {sorted(known)}; got "
                f"{raw!r:.80}"
            )
        try:
            g = cls(
                rgb=tuple(float(c) for c in raw.get("rgb", cls.rgb)),  # type: ignore[arg-type]
                margin_m=float(raw.get("margin_m", cls.margin_m)),
                cell_m=float(raw.get("cell_m", cls.cell_m)),
                truth_margin_m=float(raw.get("truth_margin_m", cls.truth_margin_m)),
                site=raw.get("site", cls.site),
            )
        except (TypeError, ValueError) as exc:
            raise MeshError(f"{where}: 'ground': {exc}; give numbers") from None
        if not isinstance(g.site, bool):
            raise MeshError(f"{where}: ground.site = {g.site!r}: give true or false")
        if len(g.rgb) != 3 or not all(0.0 <= c <= 1.0 for c in g.rgb):
            raise MeshError(f"{where}: ground.rgb = {g.rgb}: give three values in 0..1")
        if not (g.cell_m > 0 and 0 <= g.truth_margin_m <= g.margin_m):
            raise MeshError(f"{where}: ground needs cell_m > 0 and 0 <= truth_margin_m <= margin_m")
        return g

    def added_to(self, scene: SceneAppearance) -> SceneAppearance:
        """``scene`` with this ground's faces after its own (site ground, then backdrop)."""
        lo, hi = scene.mesh.bounds
        z = float(lo[2]) - GROUND_BELOW_M
        n = [max(1, math.ceil((hi[i] - lo[i] + 2 * self.margin_m) / self.cell_m)) for i in (0, 1)]
        xs = np.linspace(lo[0] - self.margin_m, hi[0] + self.margin_m, n[0] + 1)
        ys = np.linspace(lo[1] - self.margin_m, hi[1] + self.margin_m, n[1] + 1)
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        verts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z)])
        i, j = np.meshgrid(np.arange(n[0]), np.arange(n[1]), indexing="ij")
        a = (i * (n[1] + 1) + j).ravel()
        b, c, d = a + (n[1] + 1), a + (n[1] + 2), a + 1
        quads = np.column_stack([a, b, c, d])  # counter-clockwise seen from above: normals up
        cx, cy = (xs[:-1] + xs[1:]) / 2, (ys[:-1] + ys[1:]) / 2
        centre = np.column_stack([np.repeat(cx, n[1]), np.tile(cy, n[0])])  # order of ``a``
        m = self.truth_margin_m
        if self.site:
            site = np.all((centre >= lo[:2] - m) & (centre <= hi[:2] + m), axis=1)
            order = np.r_[np.flatnonzero(site), np.flatnonzero(~site)]
        else:  # all backdrop; the model's own ground hides it within the bounds, except where
            # the model is an open sheet that a ray from outside can pass under (a rim's edge)
            site = np.zeros(len(centre), bool)
            order = np.arange(len(centre))
        quads = quads[order]
        tris = np.stack([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
        n_old_v, n_old_f = len(scene.mesh.vertices), len(scene.mesh.faces)
        mesh = trimesh.Trimesh(
            np.vstack([scene.mesh.vertices, verts]),
            np.vstack([scene.mesh.faces, tris + n_old_v]),
            process=False,
        )
        n_new = len(tris)
        n_truth = (scene.n_truth_faces if scene.n_truth_faces >= 0 else n_old_f) + 2 * int(
            site.sum()
        )
        rgb = np.broadcast_to(np.asarray(self.rgb, np.float32), (n_new, 3, 3))
        return SceneAppearance(
            mesh=mesh,
            corner_uv=np.concatenate([scene.corner_uv, np.zeros((n_new, 3, 2), np.float32)]),
            face_texture=np.concatenate([scene.face_texture, np.full(n_new, -1, np.int32)]),
            textures=scene.textures,
            corner_rgb=np.concatenate([scene.corner_rgb, rgb]),
            source=scene.source,
            sha256=scene.sha256,
            texture_files=scene.texture_files,
            n_truth_faces=n_truth,
        )


GROUND_BELOW_M = 0.01
"""The ground lies this far under the model's lowest point, so no face of it is coplanar."""


def _read_scene_json(p: Path) -> tuple[Path, NDArray[np.float64] | None, Ground | None]:
    try:
        meta = json.loads(p.read_text(encoding="utf-8"))
        main = meta["main_file"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise MeshError(
            f"{p}: not a scene.json with a 'main_file' ({type(exc).__name__}: {exc}); "
            "pass a mesh file or a scene.json as in ../shared/scenes"
        ) from None
    model = (p.parent / str(main)).resolve()
    ground = Ground.from_json(meta["ground"], p) if "ground" in meta else None
    raw = meta.get("transform_original_to_scene")
    if raw is None:
        return model, None, ground
    t = np.asarray(raw, dtype=np.float64)
    if t.shape != (4, 4) or not np.isfinite(t).all():
        raise MeshError(f"{p}: transform_original_to_scene must be a finite 4x4 matrix")
    return model, t, ground


def _part_appearance(
    part: trimesh.Trimesh, base_rgb: tuple[float, float, float]
) -> tuple[NDArray[np.float64] | None, Any, NDArray[np.float64]]:
    """(per-vertex uv or None, PIL image or None, colours) of one mesh part.

    Colours are (V, 3) per vertex, or (F, 3, 3) per face corner.
    """
    n_v, n_f = len(part.vertices), len(part.faces)
    base = np.broadcast_to(np.asarray(base_rgb, np.float64), (n_f, 3, 3)).copy()
    visual = part.visual
    if isinstance(visual, trimesh.visual.TextureVisuals):
        material = visual.material
        image = getattr(material, "baseColorTexture", None) or getattr(material, "image", None)
        uv = None
        if visual.uv is not None and len(visual.uv) == n_v:
            uv = np.asarray(visual.uv, dtype=np.float64)
        colour = _material_rgb(material)
        if colour is not None:
            base[:] = colour
        return uv, image, base
    if isinstance(visual, trimesh.visual.ColorVisuals) and visual.defined:
        if visual.kind == "vertex":
            return None, None, np.asarray(visual.vertex_colors, np.float64)[:, :3] / 255.0
        if visual.kind == "face":
            fc = np.asarray(visual.face_colors, np.float64)[:, :3] / 255.0
            return None, None, np.repeat(fc[:, None, :], 3, axis=1)
    return None, None, base


def _material_rgb(material: Any) -> NDArray[np.float64] | None:
    for name in ("baseColorFactor", "diffuse", "main_color"):
        c = getattr(material, name, None)
        if c is not None:
            c = np.asarray(c, dtype=np.float64).ravel()[:3]
            return c / 255.0 if c.max() > 1.0 else c
    return None


def _texture_array(image: Any) -> NDArray[np.float32]:
    img = image.convert("RGB")
    if max(img.size) > MAX_TEXTURE_PX:
        scale = MAX_TEXTURE_PX / max(img.size)
        img = img.resize((max(1, round(img.width * scale)), max(1, round(img.height * scale))))
    return np.asarray(img, dtype=np.float32) / 255.0


_TEXTURE_LINE = re.compile(r"^\s*texture\s+(\S+)", re.MULTILINE)
_MATERIAL_LINE = re.compile(r"^\s*material\s+(\S+)", re.MULTILINE)


def _gazebo_diffuse(dae: Path) -> Any:
    """The diffuse image of a Gazebo model (``<model>/meshes/x.dae``), or None.

    The OGRE material scripts name the textures; the one of a material or file called
    "diffuse" wins, else the first texture named. Without scripts, ``textures/*diffuse*``.
    """
    model_dir = dae.parent.parent
    textures_dir = model_dir / "materials" / "textures"
    candidates: list[tuple[int, Path]] = []
    for script in sorted((model_dir / "materials" / "scripts").glob("*.material")):
        text = script.read_text(encoding="utf-8", errors="replace")
        for block in re.split(r"(?=^\s*material\s)", text, flags=re.MULTILINE):
            mat = _MATERIAL_LINE.search(block)
            for tex in _TEXTURE_LINE.findall(block):
                name = (mat.group(1) if mat else "") + " " + tex
                candidates.append((0 if "diffuse" in name.lower() else 1, textures_dir / tex))
    if not candidates:
        candidates = [(0, t) for t in sorted(textures_dir.glob("*")) if "diffuse" in t.name.lower()]
    for _, path in sorted(candidates, key=lambda c: c[0]):
        if path.is_file():
            try:
                img = Image.open(path)
                img.load()
            except OSError:
                continue
            log.info("%s: diffuse texture from the Gazebo material: %s", dae, path)
            return img
    return None
