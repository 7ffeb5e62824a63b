"""What one ``next`` run decided (:class:`NextResult`), and the shares of the visible area a
set of photos makes good (:func:`open_shares`), shared by :mod:`avr_mission.nextvisit.stage`
and :mod:`avr_mission.nextvisit.newviews`."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from avr_mission import quality
from avr_mission.config import Config
from avr_mission.plan.method_base import PlanResult
from avr_mission.raycast import SceneIndex

FloatArray = NDArray[np.float64]

SHARE_KEYS = ("seen", "kappa_ge_t", "q_ge_qstar", "ok", "reconstructable")
"""Columns of the visits table, shares of the visible area: seen by a photo, by t photos,
Q >= Q*, both of these ("ok"), and the planner's reconstructable (t photos, a pair inside the
triangulation range, Q >= Q*)."""


@dataclass
class NextResult:
    """What one ``next`` run decided."""

    status: str
    """"planned", "target met", "converged" or "nothing reachable"."""
    reason: str
    """One sentence for the user."""
    visits: list[dict[str, Any]]
    """The per-visit table (one row per visit so far, plus the planned one)."""
    regions: list[dict[str, Any]]
    quality_now: dict[str, Any]
    plan_result: PlanResult | None = None
    """The plan of the new views (an untiled reconstruction's; None on a tiled one)."""
    tiles: list[dict[str, Any]] | None = None
    """On a tiled reconstruction, one row per tile: its views, planned regions and their
    area, its take-off spot and missions (``OUT/tiles/NNN/``); None on an untiled one."""
    files: list[Path] = field(default_factory=list)
    timings_s: dict[str, float] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        return self.status != "planned"

    @property
    def new_views(self) -> int:
        """How many new views the next visit takes (over every tile)."""
        if self.tiles is not None:
            return int(sum(r["views"] for r in self.tiles))
        return len(self.plan_result.plan.views) if self.plan_result is not None else 0


def open_shares(
    fq: quality.FaceQuality,
    areas: FloatArray,
    open_mask: NDArray[np.bool_],
    t: int,
    q_star: float,
) -> dict[str, float]:
    """Shares of the visible area (:data:`SHARE_KEYS`) under one face quality."""
    total = float(areas[open_mask].sum())
    k_ok = np.asarray(fq.kappa) >= t
    q_ok = np.asarray(fq.quality) >= q_star
    masks = {
        "seen": np.asarray(fq.kappa) >= 1,
        "kappa_ge_t": k_ok,
        "q_ge_qstar": q_ok,
        "ok": k_ok & q_ok,
        "reconstructable": k_ok & q_ok & np.asarray(fq.pair_in_range),
    }
    return {
        f"share_{k}": float(areas[m & open_mask].sum()) / total if total > 0 else 0.0
        for k, m in masks.items()
    }


def face_quality_of(
    vis: sp.csr_matrix, index: SceneIndex, positions: Any, cfg: Config
) -> quality.FaceQuality:
    pl = cfg.planning
    return quality.face_quality(
        vis,
        index,
        positions,
        theta_range_deg=(pl.triangulation_min_deg, pl.triangulation_max_deg),
    )


def t3(v: Any) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))
