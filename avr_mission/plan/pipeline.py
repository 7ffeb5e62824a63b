"""The ``plan`` stage: load the proxy, pick a method, write its plan.

The methods are ours (:func:`avr_plan.plan_views`, adaptive viewing rectangles) and the
baselines it is compared with (:mod:`avr_mission.plan.baselines`), every one run through the
same tail (:mod:`method_base`: the safety checks, gimbal limits, the paper's quality model,
the tour, obstacle-safe routing, and the same mission export and validation).

Equal photo count: a target count (``--views N`` or ``--match PLAN_JSON``) scales every method
(the overlaps of the grid-like ones, the subsample of the uniform grid, the stop of the greedy
selection, the budget B of ours). The rule holds when the planned count is within
:data:`method_base.COUNT_TOLERANCE` of the target; where a method cannot reach it,
``plan.json``'s ``method`` says so and why.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import trimesh

from avr_mission import config as cfgmod
from avr_mission.config import Config
from avr_mission.errors import ConfigError
from avr_mission.export import MISSION_FILE
from avr_mission.fileio import StagedDir
from avr_mission.model import Plan
from avr_mission.plan import memory
from avr_mission.plan.avr_plan import plan_views
from avr_mission.plan.baselines import BASELINES
from avr_mission.plan.method_base import (
    PlanResult,
    StageTimer,
    count_rule,
    finish_plan,
    prepare_site,
    write_plan_files,
)

METHODS = ("avr", "zigzag", "oblique", "structure-scan", "uniform-grid", "gvs")
"""Every planner ``avr-mission plan --method`` runs; "avr" (ours) is the default."""


def target_from_plan(path: str | Path) -> int:
    """The photo count of a plan.json (``--match``): the target for the other methods."""
    n = len(Plan.read(path).views)
    if n < 1:
        raise ConfigError(f"{path}: --match needs a plan with at least one view")
    return n


def plan_method(
    proxy: trimesh.Trimesh,
    cfg: Config,
    method: str = "avr",
    target_views: int | None = None,
    mesh_info: dict[str, Any] | None = None,
    timer: StageTimer | None = None,
) -> PlanResult:
    """Plan with ``method`` on a loaded proxy, scaled to ``target_views`` photos if given."""
    if method not in METHODS:
        raise ConfigError(f"--method {method!r}: choose one of {', '.join(METHODS)}")
    if target_views is not None and target_views < 1:
        raise ConfigError(f"--views {target_views}: need at least one view")
    timer = timer or StageTimer()
    if method == "avr":
        run_cfg = cfg
        if target_views is not None:
            run_cfg = cfgmod.replace(cfg, "planning", view_budget=int(target_views))
        result = plan_views(proxy, run_cfg, mesh_info, timer)
        n = len(result.plan.views)
        result.plan.method = {
            "name": "avr",
            **count_rule(
                target_views,
                n,
                f"adaptive viewing rectangles need only {n} views here: planning.view_budget "
                f"B = {target_views} caps the count but does not add views",
            ),
        }
        return result
    site = prepare_site(proxy, cfg, timer, name=str((mesh_info or {}).get("path", "proxy")))
    candidate = BASELINES[method](site, cfg, target_views, timer)
    return finish_plan(site, cfg, candidate, target_views, mesh_info, timer)


def plan_to_dir(
    mesh_path: str | Path,
    cfg: Config,
    out_dir: str | Path,
    plot: bool = True,
    write_missions: bool = True,
    loaded: tuple[trimesh.Trimesh, dict[str, Any]] | None = None,
    progress: Callable[[str], None] | None = None,
    method: str = "avr",
    target_views: int | None = None,
) -> PlanResult:
    """The ``plan`` stage: load the proxy, plan, and write every artefact into ``out_dir``.

    ``loaded`` is the proxy and its facts when already loaded (:func:`memory.load_proxy`);
    ``progress(stage)`` is called as each stage starts.
    Writes ``plan.json``, ``quality.ply``, ``plan.png`` (unless ``plot`` is False) and the
    mission files. Everything is staged and moved in at the end, so a failure leaves nothing.
    ``method`` picks the planner (ours, "avr", or a baseline of :data:`METHODS`) and
    ``target_views`` the photo count every method is scaled to (equal photo count).
    """
    timer = StageTimer(progress)
    with timer.stage("load"):
        proxy, info = loaded or memory.load_proxy(mesh_path, cfg)
    result = plan_method(proxy, cfg, method, target_views, info, timer)
    out = Path(out_dir)
    with StagedDir(out, stale=MISSION_FILE) as stage:
        write_plan_files(result, cfg, stage.path, timer, plot=plot, write_missions=write_missions)
        names = sorted(x.name for x in stage.path.iterdir())
    result.files = [out / n for n in names]
    return result
