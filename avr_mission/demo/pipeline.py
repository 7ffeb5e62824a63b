"""``avr-mission demo``: the whole loop in simulation, as a list of stage calls.

survey -> fly -> render -> reconstruct -> evaluate;
plan (AVR on the reconstruction's proxy) -> fly -> render -> reconstruct -> evaluate;
next (low-quality regions of the reconstruction) -> fly -> render -> reconstruct -> evaluate;
next again (the verdict after visit 3) -> report.

The photos are rendered from the flight log after each flight (``avr-mission render``), not by
the simulated camera's capture hook during it (``fly --scene``; both give the same files):
on 2 cores the renders would compete with the simulated vehicle for the CPU.

The site's true mesh is used by the simulated camera (``fly --scene``) and by ``evaluate``
only; every plan after the survey is made on the reconstruction's own proxy. Each stage writes
its folder under ``out`` (``plan1``, ``visit1``, ``recon1``, ``eval1``, ...), so any of them can
be inspected or re-run by hand with the CLI.
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rich.console import Console

from avr_mission.config import Config, load_config
from avr_mission.errors import AvrMissionError
from avr_mission.fileio import OutputError, atomic_write_text
from avr_mission.model import jsonable

log = logging.getLogger(__name__)

ROOT = Path(__file__).resolve().parents[2]
DEMO_CONFIG = ROOT / "missions" / "demo.toml"
DEMO_SCENE = ROOT / "missions" / "scenes" / "gas_station" / "scene.json"
DEMO_AREA = ROOT / "missions" / "scenes" / "gas_station" / "survey_area.geojson"
MARKER = "demo.json"
"""Written first into the demo folder; a folder holding it may be replaced by a new run."""
VISITS = 3


class DemoError(AvrMissionError):
    """The demo cannot run (an output folder that is not a demo's, a visit that failed)."""


@dataclass
class DemoRun:
    """What the demo did: time per stage, and the artefacts of every visit."""

    out: Path
    config_path: Path
    scene: Path
    stages: list[dict[str, Any]] = field(default_factory=list)
    """{"name", "seconds", "path"} in the order run."""
    visits: list[dict[str, Any]] = field(default_factory=list)
    """Per visit: "plan", "visit", "recon", "eval" folders, "photos", "metrics", "recon_report"."""
    verdicts: list[dict[str, Any]] = field(default_factory=list)
    """next.json of each ``next`` run (before visit 3, after visit 3)."""

    def to_json(self) -> dict[str, Any]:
        return {
            "format": "avr-mission demo 1",
            "out": str(self.out),
            "config": str(self.config_path),
            "scene": str(self.scene),
            "stages": self.stages,
            "visits": self.visits,
            "verdicts": self.verdicts,
        }


class _Stages:
    """Numbered stage headers on the console, and the time of every stage."""

    def __init__(self, run: DemoRun, console: Console, total: int) -> None:
        self.run, self.console, self.total = run, console, total

    @contextmanager
    def stage(self, name: str, path: Path) -> Iterator[None]:
        n = len(self.run.stages) + 1
        self.console.rule(f"[bold][{n}/{self.total}] {name}[/]  →  {path}", align="left")
        t0 = time.perf_counter()
        yield
        dt = time.perf_counter() - t0
        self.run.stages.append({"name": name, "seconds": round(dt, 2), "path": str(path)})
        self.console.print(f"[dim]{name}: {dt:.1f} s[/]")
        atomic_write_text(
            self.run.out / MARKER, json.dumps(self.run.to_json(), indent=1, default=jsonable)
        )


def prepare_out(out: Path) -> None:
    """An empty demo folder: a new one, or the folder of an earlier demo run (replaced)."""
    if out.exists() and any(out.iterdir()):
        if not (out / MARKER).is_file():
            raise OutputError(
                f"{out}: exists and is not the folder of an earlier demo run; choose another "
                "--out (the demo replaces only its own folders)"
            )
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


def run_demo(
    out: Path,
    config_path: Path = DEMO_CONFIG,
    scene: Path = DEMO_SCENE,
    area: Path = DEMO_AREA,
    console: Console | None = None,
) -> DemoRun:
    """Run the loop of three visits and write ``report.md`` with its plots into ``out``."""
    from avr_mission.demo import report
    from avr_mission.flight.fly import fly
    from avr_mission.nextvisit.stage import next_visit
    from avr_mission.plan.pipeline import plan_to_dir
    from avr_mission.plan.survey import survey_to_dir
    from avr_mission.recon.evaluate import evaluate
    from avr_mission.recon.reconstruct import reconstruct
    from avr_mission.render.visit import render_visit

    console = console or Console(soft_wrap=True)
    cfg = load_config(config_path)
    prepare_out(out)
    run = DemoRun(out=out, config_path=config_path, scene=scene)
    stages = _Stages(run, console, total=5 * VISITS + 3)
    truth = out / "truth.ply"
    with stages.stage("true mesh for evaluate (the simulated world)", truth):
        write_truth(scene, truth, cfg)
    visits: list[Path] = []
    recon: Path | None = None
    for k in range(1, VISITS + 1):
        plan_dir, visit, recon_k, eval_k = (
            out / f"{x}{k}" for x in ("plan", "visit", "recon", "eval")
        )
        if k == 1:
            with stages.stage("visit 1: survey (lawnmower over the area)", plan_dir):
                survey_to_dir(area, None, cfg, plan_dir)
        elif k == 2:
            assert recon is not None
            with stages.stage("visit 2: AVR plan on the survey's proxy", plan_dir):
                plan_to_dir(recon / "proxy.ply", cfg, plan_dir)
        else:
            assert recon is not None
            with stages.stage(f"visit {k}: next visit from the reconstruction", plan_dir):
                verdict = next_visit(recon, cfg, plan_dir)
            run.verdicts.append(_read_json(plan_dir / "next.json"))
            if verdict.converged:
                console.print(f"[bold green]{verdict.status}[/]: {verdict.reason}")
                break
        mission = _one_mission(plan_dir)
        with stages.stage(f"visit {k}: fly (simulated PX4)", visit / "flight.mcap"):
            flight = fly(
                mission, cfg, log_path=visit / "flight.mcap", sitl="builtin", progress=True
            )
        with stages.stage(f"visit {k}: render the photos from the true mesh", visit):
            render_visit(visit / "flight.mcap", scene, visit, cfg, progress=True)
        visits.append(visit)
        with stages.stage(f"visit {k}: reconstruct {len(visits)} visit(s)", recon_k):
            rec = reconstruct(visits, recon_k, cfg, from_recon=recon, progress=True, area=area)
        recon = recon_k
        with stages.stage(f"visit {k}: evaluate against the true mesh", eval_k):
            metrics = evaluate(recon_k, truth, eval_k, cfg)
        run.visits.append(
            {
                "visit": k,
                "plan": str(plan_dir),
                "visit_dir": str(visit),
                "recon": str(recon_k),
                "eval": str(eval_k),
                "photos_confirmed": flight.photos_confirmed,
                "photos_planned": flight.photos_planned,
                "recon_report": {x: v for x, v in rec.report.items() if x != "images"},
                "metrics": metrics,
            }
        )
    assert recon is not None
    final = out / f"plan{len(run.visits) + 1}"
    with stages.stage("verdict after the last visit (next)", final):
        next_visit(recon, cfg, final)
    run.verdicts.append(_read_json(final / "next.json"))
    with stages.stage("report", out / "report.md"):
        report.write_report(run, cfg, truth)
    return run


def write_truth(scene: Path, path: Path, cfg: Config) -> Path:
    """The true site's geometry as PLY (ENU metres), with the face order the renderer's
    face-id maps use (the backdrop ground the scene renders around it left out); only
    ``evaluate`` reads it."""
    from avr_mission.fileio import atomic_open
    from avr_mission.render.scene import load_scene

    mesh = load_scene(scene, cfg.render.base_rgb).truth_mesh
    data = mesh.export(file_type="ply", encoding="binary")
    with atomic_open(path, "wb", encoding=None) as handle:
        handle.write(data)
    return path


def _one_mission(plan_dir: Path) -> Path:
    missions = sorted(plan_dir.glob("mission*.plan"))
    if len(missions) != 1:
        raise DemoError(
            f"{plan_dir}: {len(missions)} missions; the demo flies one per visit (raise "
            "mission.flight_time_budget_s in the demo config)"
        )
    return missions[0]


def _read_json(path: Path) -> dict[str, Any]:
    doc: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return doc
