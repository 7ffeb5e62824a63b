"""The baselines ours is compared with (the paper's "Comparison Methods", plus what operators
fly today). Each is a function ``(site, cfg, target_views, timer) -> Candidate``: where the
photos are and in which order; :func:`avr_mission.plan.method_base.finish_plan` runs them through
the same safety checks, quality model, tour and routing as ours.

- ``zigzag``: nadir lawnmower at a fixed altitude (:mod:`.surveys`);
- ``oblique``: the photogrammetry double grid, cross-hatched, camera tilted 45 degrees
  (:mod:`.surveys`);
- ``structure-scan``: QGroundControl's Structure Scan, orbits in layers (:mod:`.structure_scan`);
- ``uniform-grid``: views on a uniform 3D grid in free space (:mod:`.uniform_grid`);
- ``gvs``: greedy view selection on our rectangles (:mod:`.gvs`).
"""

from __future__ import annotations

from collections.abc import Callable

from avr_mission.config import Config
from avr_mission.plan.baselines import gvs, structure_scan, surveys, uniform_grid
from avr_mission.plan.method_base import Candidate, Site, StageTimer

Baseline = Callable[[Site, Config, int | None, StageTimer], Candidate]

BASELINES: dict[str, Baseline] = {
    "zigzag": surveys.zigzag,
    "oblique": surveys.oblique,
    "structure-scan": structure_scan.structure_scan,
    "uniform-grid": uniform_grid.uniform_grid,
    "gvs": gvs.gvs,
}
