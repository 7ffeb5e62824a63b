"""The plan's data model and its one file format, ``plan.json``.

Frames: every position is local ENU in metres (x east, y north, z up) relative to the site
origin in ``plan.json``'s ``origin``. Look directions are unit vectors in the same frame.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from avr_mission.errors import MissionFormatError
from avr_mission.fileio import atomic_write_text

PLAN_FORMAT_VERSION = 1

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Rectangle:
    """An adaptive viewing rectangle P_i: a planar rectangle at distance d from its cluster.

    ``center_enu_m`` is the rectangle centre, ``axis_u``/``axis_v`` its in-plane unit axes
    (u along the longer side), ``normal`` the unit normal pointing away from the scene (the
    camera looks along ``-normal``), ``size_m`` = (length along u, length along v).
    """

    id: int
    center_enu_m: tuple[float, float, float]
    axis_u: tuple[float, float, float]
    axis_v: tuple[float, float, float]
    normal: tuple[float, float, float]
    size_m: tuple[float, float]
    cluster_face_count: int = 0
    cluster_area_m2: float = 0.0

    @property
    def area_m2(self) -> float:
        return float(self.size_m[0] * self.size_m[1])

    def corners_enu_m(self) -> FloatArray:
        """(4, 3) float, the corners in order around the rectangle."""
        c = np.asarray(self.center_enu_m)
        u = np.asarray(self.axis_u) * self.size_m[0] / 2.0
        v = np.asarray(self.axis_v) * self.size_m[1] / 2.0
        return np.array([c - u - v, c + u - v, c + u + v, c - u + v])


@dataclass(frozen=True)
class View:
    """One camera view: where the photo is taken and where the camera looks."""

    id: int
    rect_id: int
    position_enu_m: tuple[float, float, float]
    look_enu: tuple[float, float, float]
    """Unit look direction (optical axis) in ENU."""

    @property
    def yaw_deg(self) -> float:
        """Heading of the look direction, degrees clockwise from north in [0, 360)."""
        e, n, _ = self.look_enu
        if math.hypot(e, n) < 1e-9:
            return 0.0
        return math.degrees(math.atan2(e, n)) % 360.0

    @property
    def pitch_deg(self) -> float:
        """Camera pitch in degrees, negative = looking down, in [-90, 90]."""
        e, n, u = self.look_enu
        return math.degrees(math.atan2(u, math.hypot(e, n)))


@dataclass(frozen=True)
class Waypoint:
    """One stop of the flown path: a view (photo) or a transit point (no photo)."""

    position_enu_m: tuple[float, float, float]
    view_id: int | None = None
    """Id of the :class:`View` photographed here, or None for a transit point."""


@dataclass
class TourReport:
    """What the tour stage measured."""

    length_m: float
    """l_f: length of the flown path from home back to home, metres."""
    lower_bound_m: float
    """LB = max(MST weight, sum Area(P_i) / (4 d)), metres."""
    paper_length_m: float
    """Length of the paper's construction (sweeps + doubled MST, shortcut), metres."""
    bound_factor: float
    """12 d / r + 6, the paper's approximation factor (2 for MST doubling over free views,
    0 where a baseline flies its own fixed order: no guarantee)."""
    mst_weight_m: float
    area_bound_m: float
    improved_by: str = ""
    """Which improvement was kept ("", "2-opt", "or-opt", "lkh"), empty if none was shorter."""
    link_weight_m: float = 0.0
    """Metres of tour a consecutive pair of photos that the view graph does not link cost in
    the tour's last search (``matching.tour_link_weight`` x d); 0: the tour is length alone."""
    shortest_length_m: float = 0.0
    """With ``link_weight_m``: the shortest tour found before that search, metres."""
    shortest_linked_share: float = float("nan")
    """With ``link_weight_m``: the share of consecutive photos linked on that shortest tour."""
    linked_share: float = float("nan")
    """With ``link_weight_m``: the share of consecutive photos linked on the kept tour."""

    @property
    def ratio(self) -> float:
        return self.length_m / self.lower_bound_m if self.lower_bound_m > 0 else math.inf


@dataclass
class Plan:
    """Everything ``avr-mission plan`` decided, as written to ``plan.json``."""

    rectangles: list[Rectangle]
    views: list[View]
    waypoints: list[Waypoint]
    """The tour from home to home: view waypoints in photo order, transits between them.
    The first and last entries are home (view_id None)."""
    tour: TourReport
    origin: dict[str, Any]
    """{"latitude_deg", "longitude_deg", "height_m", "datum", "geoid_separation_m"}."""
    home_enu_m: tuple[float, float, float]
    params: dict[str, Any]
    """Every parameter used (config as dict plus resolved d, eps_d, r, Q*)."""
    quality: dict[str, Any] = field(default_factory=dict)
    """Area-weighted coverage and quality shares, plus per-face summary statistics."""
    dropped_views: list[dict[str, Any]] = field(default_factory=list)
    """Views removed for safety or budget: {"id", "position_enu_m", "reason"}."""
    mesh: dict[str, Any] = field(default_factory=dict)
    """{"path", "sha256", "faces", "vertices", "area_m2", "bounds_m"} of the proxy planned on."""
    timings_s: dict[str, float] = field(default_factory=dict)
    software: str = ""
    method: dict[str, Any] = field(default_factory=lambda: {"name": "avr"})
    """Which planner made the views ("avr" = adaptive viewing rectangles, or a baseline of
    :mod:`avr_mission.plan.pipeline`), its settings, and the equal photo count rule:
    {"name", "target_views", "views", "count_within_tolerance", "count_note", ...}."""

    @property
    def photo_order(self) -> list[int]:
        """View ids in the order they are photographed."""
        return [w.view_id for w in self.waypoints if w.view_id is not None]

    def view_by_id(self) -> dict[int, View]:
        return {v.id: v for v in self.views}

    # ---------------------------------------------------------------- json

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "format": "avr-mission-plan",
            "version": PLAN_FORMAT_VERSION,
            "software": self.software,
            "method": self.method,
            "origin": self.origin,
            "home_enu_m": list(self.home_enu_m),
            "mesh": self.mesh,
            "params": self.params,
            "rectangles": [
                {
                    "id": r.id,
                    "center_enu_m": list(r.center_enu_m),
                    "axis_u": list(r.axis_u),
                    "axis_v": list(r.axis_v),
                    "normal": list(r.normal),
                    "size_m": list(r.size_m),
                    "area_m2": r.area_m2,
                    "cluster_face_count": r.cluster_face_count,
                    "cluster_area_m2": r.cluster_area_m2,
                }
                for r in self.rectangles
            ],
            "views": [
                {
                    "id": v.id,
                    "rect_id": v.rect_id,
                    "position_enu_m": list(v.position_enu_m),
                    "look_enu": list(v.look_enu),
                    "yaw_deg": v.yaw_deg,
                    "pitch_deg": v.pitch_deg,
                }
                for v in self.views
            ],
            "tour": {
                "photo_order": self.photo_order,
                "waypoints": [
                    {"position_enu_m": list(w.position_enu_m), "view_id": w.view_id}
                    for w in self.waypoints
                ],
                "length_m": self.tour.length_m,
                "lower_bound_m": self.tour.lower_bound_m,
                "ratio": self.tour.ratio,
                "bound_factor": self.tour.bound_factor,
                "paper_length_m": self.tour.paper_length_m,
                "mst_weight_m": self.tour.mst_weight_m,
                "area_bound_m": self.tour.area_bound_m,
                "improved_by": self.tour.improved_by,
                **self._tour_links(),
            },
            "quality": self.quality,
            "dropped_views": self.dropped_views,
            "timings_s": self.timings_s,
        }

    def _tour_links(self) -> dict[str, Any]:
        """plan.json's ``tour.links`` where the tour kept consecutive photos linked."""
        t = self.tour
        if not t.link_weight_m > 0:
            return {}
        return {
            "links": {
                "weight_m": t.link_weight_m,
                "shortest_length_m": t.shortest_length_m,
                "shortest_linked_share": t.shortest_linked_share,
                "linked_share": t.linked_share,
            }
        }

    def write(self, path: str | Path) -> Path:
        """Write ``plan.json`` atomically."""
        text = json.dumps(self.to_json_dict(), indent=1, allow_nan=False, default=jsonable)
        return atomic_write_text(path, text + "\n")

    @classmethod
    def read(cls, path: str | Path) -> Plan:
        """Read a ``plan.json``; raise :class:`MissionFormatError` naming what is wrong."""
        p = Path(path)
        try:
            raw = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise MissionFormatError(f"{p}: plan file not found") from None
        except (OSError, ValueError) as exc:
            raise MissionFormatError(f"{p}: not a readable plan.json ({exc})") from None
        if isinstance(raw, dict) and raw.get("format") == "avr-mission-tiled-plan":
            raise MissionFormatError(
                f"{p}: is a tiled site plan; each tile's plan is in its folder, "
                "tiles/NNN/plan.json (listed under 'tiles')"
            )
        if not isinstance(raw, dict) or raw.get("format") != "avr-mission-plan":
            raise MissionFormatError(f"{p}: not an avr-mission plan.json (missing 'format')")
        if raw.get("version") != PLAN_FORMAT_VERSION:
            raise MissionFormatError(
                f"{p}: plan format version {raw.get('version')} is not "
                f"supported (expected {PLAN_FORMAT_VERSION}); re-plan"
            )
        try:
            return cls._from_raw(raw)
        except (KeyError, TypeError, ValueError) as exc:
            raise MissionFormatError(f"{p}: malformed plan.json ({exc!r})") from None

    @classmethod
    def _from_raw(cls, raw: dict[str, Any]) -> Plan:
        t = raw["tour"]
        rects = [
            Rectangle(
                id=r["id"],
                center_enu_m=_t3(r["center_enu_m"]),
                axis_u=_t3(r["axis_u"]),
                axis_v=_t3(r["axis_v"]),
                normal=_t3(r["normal"]),
                size_m=(r["size_m"][0], r["size_m"][1]),
                cluster_face_count=r.get("cluster_face_count", 0),
                cluster_area_m2=r.get("cluster_area_m2", 0.0),
            )
            for r in raw["rectangles"]
        ]
        views = [
            View(
                id=v["id"],
                rect_id=v["rect_id"],
                position_enu_m=_t3(v["position_enu_m"]),
                look_enu=_t3(v["look_enu"]),
            )
            for v in raw["views"]
        ]
        wps = [
            Waypoint(position_enu_m=_t3(w["position_enu_m"]), view_id=w["view_id"])
            for w in t["waypoints"]
        ]
        tour = TourReport(
            length_m=t["length_m"],
            lower_bound_m=t["lower_bound_m"],
            paper_length_m=t["paper_length_m"],
            bound_factor=t["bound_factor"],
            mst_weight_m=t["mst_weight_m"],
            area_bound_m=t["area_bound_m"],
            improved_by=t.get("improved_by", ""),
            link_weight_m=t.get("links", {}).get("weight_m", 0.0),
            shortest_length_m=t.get("links", {}).get("shortest_length_m", 0.0),
            shortest_linked_share=t.get("links", {}).get("shortest_linked_share", float("nan")),
            linked_share=t.get("links", {}).get("linked_share", float("nan")),
        )
        return cls(
            rectangles=rects,
            views=views,
            waypoints=wps,
            tour=tour,
            origin=raw["origin"],
            home_enu_m=_t3(raw["home_enu_m"]),
            params=raw["params"],
            quality=raw.get("quality", {}),
            dropped_views=raw.get("dropped_views", []),
            mesh=raw.get("mesh", {}),
            timings_s=raw.get("timings_s", {}),
            software=raw.get("software", ""),
            method=raw.get("method", {"name": "avr"}),
        )


def _t3(v: Any) -> tuple[float, float, float]:
    if len(v) != 3:
        raise ValueError(f"expected 3 coordinates, got {v!r}")
    return (float(v[0]), float(v[1]), float(v[2]))


def jsonable(obj: Any) -> Any:
    """``json.dumps`` default for numpy scalars and arrays."""
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.floating):
        return float(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
