"""The photos of a tiled site partitioned by the tiles of its plan (``reconstruct --tiles``).

The layout is the tiled plan's (``OUT/plan.json``, format ``avr-mission-tiled-plan``): each
tile's core, east and north metres. A photo belongs to every partition whose square (its core
grown by the overlap) holds its logged camera position; one in no square goes to the nearest
core's, so none is lost (see :mod:`avr_mission.recon.tiles`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from avr_mission.errors import ReconstructionError
from avr_mission.recon.visits import Photo

TILED_PLAN_FORMAT = "avr-mission-tiled-plan"
"""The format of a tiled plan's ``OUT/plan.json`` (:data:`plan.tile_site.TILED_FORMAT`)."""
Box = tuple[float, float, float, float]
"""x0, y0, x1, y1: a rectangle of the ground plan, ENU metres."""


@dataclass(frozen=True)
class TileBox:
    """One tile of the plan's layout: its folder name and core (x0, y0, x1, y1), ENU m."""

    name: str
    core: Box
    ij: tuple[int, int]


@dataclass
class Partition:
    """One tile's share of the photos."""

    tile: TileBox
    square: Box
    """The core grown by the overlap: the photos whose camera lies in it."""
    photos: list[Photo] = field(default_factory=list)


def partition_mesh_depth(site_depth: int, squares: list[Box], square: Box) -> int:
    """The screened Poisson depth for one partition's mesh at the resolution ``site_depth``
    gives the whole site: the octree halves its cell with each level over the points' extent,
    so a partition a quarter of the site's width reaches the site's cell two levels sooner.
    (At the site's own depth every partition would be meshed finer than the site in one piece,
    at the cost of a site's mesh each: 912 s of meshing over 9 partitions against 64 s in one
    piece, ``tools/bench_recon_tiles.py``.) At least 5, the smallest depth ``recon`` takes."""
    box = np.array(squares, dtype=np.float64)
    site = float(max(box[:, 2].max() - box[:, 0].min(), box[:, 3].max() - box[:, 1].min()))
    own = float(max(square[2] - square[0], square[3] - square[1]))
    if own <= 0.0 or site <= own:
        return site_depth
    return max(5, site_depth - round(float(np.log2(site / own))))


def read_layout(plan: Path) -> tuple[list[TileBox], float, dict[str, Any]]:
    """The tiles (name, core), the overlap and the origin of a tiled plan's ``plan.json``.

    Raises :class:`ReconstructionError` naming the file and what to give instead."""
    plan = Path(plan)
    try:
        raw = json.loads(plan.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ReconstructionError(
            f"{plan}: missing; give --tiles the plan.json of a tiled `avr-mission plan`"
        ) from None
    except (OSError, UnicodeDecodeError, ValueError) as exc:
        raise ReconstructionError(f"{plan}: not readable JSON ({exc})") from None
    if not isinstance(raw, dict) or raw.get("format") != TILED_PLAN_FORMAT:
        got = raw.get("format") if isinstance(raw, dict) else None
        raise ReconstructionError(
            f"{plan}: format {got!r}, not {TILED_PLAN_FORMAT!r}; give --tiles the site's "
            "plan.json of a tiled plan (plan --tile-m), not a tile's"
        )
    tiles: list[TileBox] = []
    try:
        for row in raw["tiles"]:
            core = tuple(float(v) for v in row["core_enu_m"])
            if len(core) != 4 or not (core[0] < core[2] and core[1] < core[3]):
                raise ValueError(f"core_enu_m {list(core)}")
            name = str(row.get("folder", f"tiles/{int(row['id']):03d}")).removeprefix("tiles/")
            ij = tuple(int(v) for v in row.get("ij", (len(tiles), 0)))
            tiles.append(TileBox(name, (core[0], core[1], core[2], core[3]), (ij[0], ij[1])))
        overlap = float(raw["overlap_m"])
        origin = dict(raw["origin"])
    except (KeyError, TypeError, ValueError) as exc:
        raise ReconstructionError(
            f"{plan}: 'tiles' rows need core_enu_m [x0, y0, x1, y1], and the plan "
            f"overlap_m and origin ({type(exc).__name__}: {exc}); plan the site again"
        ) from None
    if not tiles:
        raise ReconstructionError(f"{plan}: lists no tile; plan the site again")
    return tiles, overlap, origin


def _box_distance(xy: np.ndarray, box: Box) -> np.ndarray:
    """(n,) distance of the (n, 2) points to the rectangle, 0 inside."""
    dx = np.maximum(np.maximum(box[0] - xy[:, 0], xy[:, 0] - box[2]), 0.0)
    dy = np.maximum(np.maximum(box[1] - xy[:, 1], xy[:, 1] - box[3]), 0.0)
    return np.hypot(dx, dy)


def nearest_core(xy: np.ndarray, cores: list[Box]) -> np.ndarray:
    """(n,) index of the core nearest each (n, 2) point (the first of those it lies in)."""
    if len(xy) == 0:
        return np.zeros(0, dtype=np.int64)
    d = np.stack([_box_distance(np.asarray(xy, float), c) for c in cores])
    return np.asarray(np.argmin(d, axis=0), dtype=np.int64)


def partition_photos(
    photos: list[Photo], tiles: list[TileBox], overlap_m: float
) -> list[Partition]:
    """Each tile's photos: those whose logged camera (east, north) lies in its core grown by
    ``overlap_m``; a photo in none goes to the tile of the nearest core. Tiles with no photo
    are left out."""
    from avr_mission.plan.tile_layout import grow

    parts = [Partition(t, grow(t.core, overlap_m)) for t in tiles]
    xy = np.array([p.prior_position_enu_m[:2] for p in photos], dtype=np.float64).reshape(-1, 2)
    placed = np.zeros(len(photos), dtype=bool)
    for part in parts:
        inside = _box_distance(xy, part.square) == 0.0
        part.photos = [p for p, k in zip(photos, inside, strict=True) if k]
        placed |= inside
    for k in np.flatnonzero(~placed):
        parts[int(nearest_core(xy[k : k + 1], [t.core for t in tiles])[0])].photos.append(photos[k])
    order = {p.name: i for i, p in enumerate(photos)}
    for part in parts:
        part.photos.sort(key=lambda p: order[p.name])
    return [p for p in parts if p.photos]


def unshared_neighbours(parts: list[Partition]) -> list[tuple[str, str]]:
    """Neighbouring tiles (sharing a side) whose partitions share no photo."""
    out = []
    for i, a in enumerate(parts):
        for b in parts[i + 1 :]:
            if abs(a.tile.ij[0] - b.tile.ij[0]) + abs(a.tile.ij[1] - b.tile.ij[1]) != 1:
                continue
            if not {p.name for p in a.photos} & {p.name for p in b.photos}:
                out.append((a.tile.name, b.tile.name))
    return out
