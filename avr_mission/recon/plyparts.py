"""Binary PLY files cut to what a tile owns, and the tiles' parts joined into the site's file
without holding the site (``reconstruct --tiles``, :mod:`avr_mission.recon.tiles`).

A part is a binary little-endian PLY of a ``vertex`` element and optionally a ``face`` element
whose ``vertex_indices`` are triangles (``list uchar int``), with any scalar properties, as
this project's files are (``points.ply``, ``proxy.ply``, ``dense/points.ply``,
``dense/mesh.ply``, ``dense/frontier.ply``). :func:`clip` keeps the vertices (a point cloud) or
the faces (a mesh, by the centre of each face) a tile owns; :class:`PlyJoin` appends parts to
the site's file as they come: their records go to temporary body files beside the target
(the faces' indices shifted by the vertices before them) and :meth:`PlyJoin.finish` writes
the header with the totals and the bodies behind it, so the client holds one part at a time.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np
from numpy.typing import NDArray

from avr_mission.errors import ReconstructionError
from avr_mission.fileio import atomic_open

_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
LIST = "vertex_indices"
"""The one list property a part may have: a face's three vertex indices."""


@dataclass
class Element:
    """One PLY element: its header lines after ``element NAME N`` and its records."""

    name: str
    lines: list[str]
    data: NDArray[np.void]


@dataclass
class Ply:
    comments: list[str]
    elements: list[Element] = field(default_factory=list)

    def get(self, name: str) -> Element | None:
        return next((e for e in self.elements if e.name == name), None)


def _dtype(path: Path, lines: list[str]) -> np.dtype[np.void]:
    fields: list[tuple[str, str] | tuple[str, str, tuple[int]]] = []
    for ln in lines:
        words = ln.split()
        if words[1] == "list":
            if words[4] != LIST or _TYPES.get(words[2]) != "u1" or words[3] not in _TYPES:
                raise ReconstructionError(f"{path}: list property {ln!r} is not a face's")
            fields += [("_n", "u1"), (LIST, "<" + _TYPES[words[3]], (3,))]
        elif words[1] in _TYPES:
            fields.append((words[2], "<" + _TYPES[words[1]]))
        else:
            raise ReconstructionError(f"{path}: property type {words[1]!r} unknown")
    return np.dtype(fields)


def read_ply(path: Path) -> Ply:
    """A binary little-endian PLY part whose faces are all triangles.

    Raises :class:`ReconstructionError` naming the file for anything else."""
    path = Path(path)
    raw = path.read_bytes()
    end = raw.find(b"end_header\n")
    if not raw.startswith(b"ply\n") or end < 0:
        raise ReconstructionError(f"{path}: not a PLY file")
    header = raw[:end].decode("ascii").splitlines()
    if "format binary_little_endian 1.0" not in header:
        raise ReconstructionError(f"{path}: not binary little-endian PLY")
    ply = Ply([ln[len("comment ") :] for ln in header if ln.startswith("comment ")])
    counts: list[tuple[str, int, list[str]]] = []
    for ln in header:
        if ln.startswith("element "):
            _, name, size = ln.split()
            counts.append((name, int(size), []))
        elif ln.startswith("property ") and counts:
            counts[-1][2].append(ln)
    pos = end + len(b"end_header\n")
    for name, n, lines in counts:
        dt = _dtype(path, lines)
        data = np.frombuffer(raw, dtype=dt, count=n, offset=pos).copy()
        pos += n * dt.itemsize
        if LIST in (dt.names or ()) and n and np.any(data["_n"] != 3):
            raise ReconstructionError(f"{path}: element {name} has faces other than triangles")
        ply.elements.append(Element(name, lines, data))
    return ply


def _header(ply: Ply, counts: dict[str, int]) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0"]
    lines += [f"comment {c}" for c in ply.comments]
    for e in ply.elements:
        lines.append(f"element {e.name} {counts[e.name]}")
        lines += e.lines
    return ("\n".join(lines) + "\nend_header\n").encode("ascii")


def write_ply(ply: Ply, path: Path) -> Path:
    with atomic_open(path, "wb", encoding=None) as fh:
        fh.write(_header(ply, {e.name: len(e.data) for e in ply.elements}))
        for e in ply.elements:
            fh.write(e.data.tobytes())
    return path


def xyz_of(ply: Ply) -> NDArray[np.float64]:
    v = ply.get("vertex")
    if v is None:
        return np.zeros((0, 3))
    return np.column_stack([v.data["x"], v.data["y"], v.data["z"]]).astype(np.float64)


def clip(
    src: Path, dst: Path, owned: Callable[[NDArray[np.float64]], NDArray[np.bool_]]
) -> tuple[int, int]:
    """``src`` cut to what ``owned`` ((n, 3) ENU points -> (n,) bool) keeps into ``dst``: a
    point cloud by its vertices, a mesh by the centres of its faces (the vertices they use
    kept, renumbered). Returns (vertices, faces) written."""
    ply = read_ply(src)
    vertex, face = ply.get("vertex"), ply.get("face")
    if vertex is None:
        raise ReconstructionError(f"{src}: no vertex element")
    xyz = xyz_of(ply)
    if face is None:
        vertex.data = vertex.data[owned(xyz)]
        write_ply(ply, dst)
        return len(vertex.data), 0
    tri = face.data[LIST].astype(np.int64)
    centres = xyz[tri].mean(axis=1) if len(tri) else np.zeros((0, 3))
    face.data = face.data[owned(centres)]
    used = np.unique(face.data[LIST].astype(np.int64))
    renumber = np.full(len(xyz), -1, np.int64)
    renumber[used] = np.arange(len(used))
    face.data[LIST] = renumber[face.data[LIST].astype(np.int64)]
    vertex.data = vertex.data[used]
    write_ply(ply, dst)
    return len(vertex.data), len(face.data)


class PlyJoin:
    """The site's PLY file, joined from the tiles' parts as they come (see the module)."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.first: Ply | None = None
        self.counts: dict[str, int] = {}
        self.bodies: dict[str, BinaryIO] = {}

    def add(self, part: Path) -> Ply:
        """Append ``part`` (same elements and properties as the first part); returns it read."""
        ply = read_ply(part)
        if self.first is None:
            self.first = Ply(
                ply.comments, [Element(e.name, e.lines, e.data[:0]) for e in ply.elements]
            )
            self.path.parent.mkdir(parents=True, exist_ok=True)
            for e in ply.elements:
                self.counts[e.name] = 0
                self.bodies[e.name] = open(self._body(e.name), "wb")  # noqa: SIM115
        want = [(e.name, e.lines) for e in self.first.elements]
        if [(e.name, e.lines) for e in ply.elements] != want:
            raise ReconstructionError(
                f"{part}: its elements and properties differ from the other tiles' "
                f"{self.path.name}; reconstruct the site again with one config"
            )
        shift = self.counts.get("vertex", 0)
        for e in ply.elements:
            data = e.data
            if e.name == "face" and shift:
                data = data.copy()
                data[LIST] += shift
            self.bodies[e.name].write(data.tobytes())
            self.counts[e.name] += len(data)
        return ply

    def _body(self, name: str) -> Path:
        return self.path.with_name(f".{self.path.name}.{name}.body")

    def finish(self) -> int | None:
        """Write the joined file (header, then the bodies); the vertices written, or None when
        no part came (nothing is written)."""
        if self.first is None:
            return None
        for fh in self.bodies.values():
            fh.close()
        with atomic_open(self.path, "wb", encoding=None) as out:
            out.write(_header(self.first, self.counts))
            for e in self.first.elements:
                with open(self._body(e.name), "rb") as body:
                    shutil.copyfileobj(body, out, 1 << 22)
        for e in self.first.elements:
            os.unlink(self._body(e.name))
        return self.counts.get("vertex", 0)

    def close(self) -> None:
        """Drop the bodies (a failed run)."""
        for name, fh in self.bodies.items():
            fh.close()
            with_path = self._body(name)
            if with_path.exists():
                os.unlink(with_path)


def owned_by(
    cores: list[tuple[float, float, float, float]], k: int
) -> Callable[[NDArray[np.float64]], NDArray[np.bool_]]:
    """The ownership test of tile ``k``: points whose (east, north) is nearest its core."""
    from avr_mission.recon.partition import nearest_core

    def test(xyz: NDArray[np.float64]) -> NDArray[np.bool_]:
        return np.asarray(nearest_core(xyz[:, :2], cores) == k)

    return test


def add_face_properties(path: Path, names: tuple[str, ...]) -> None:
    """Give the faces of the mesh at ``path`` the float properties ``names`` it lacks (0)."""
    ply = read_ply(path)
    face = ply.get("face")
    if face is None:
        raise ReconstructionError(f"{path}: no face element")
    missing = [n for n in names if n not in (face.data.dtype.names or ())]
    if not missing:
        return
    descr = [(n, face.data.dtype.fields[n][0]) for n in face.data.dtype.names or ()]  # type: ignore[index]
    data = np.zeros(len(face.data), dtype=descr + [(n, "<f4") for n in missing])
    for n in face.data.dtype.names or ():
        data[n] = face.data[n]
    face.data = data
    face.lines = face.lines + [f"property float {n}" for n in missing]
    write_ply(ply, path)
