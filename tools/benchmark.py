"""The evidence table: ours against every baseline at equal photo count, per scene.

For every scene, ours (``plan``, adaptive viewing rectangles) is planned first; its photo
count is the target every baseline is scaled to (``plan --method M --views N``). Every method
runs through the same planner tail, mission export and validation. One config serves every
scene (``missions/example.toml``); only the site's home changes (the synthetic sites' clear
take-off pad at the origin, else 10 m off the mesh's south-west corner). Nothing is tuned per
scene.

Columns now: photos (and whether the equal-count rule holds), flown path length, the
missions' flight-time estimate, planning time, the area share of faces seen by >= t views and
with Q >= Q* (the paper's quality model, views within d +- eps_d), the share "reconstructable"
(>= t views, a pair in the triangulation range and Q >= Q*), and the share seen by >= t views
at any distance up to 4 d (so far-away views, like a zig-zag's, count too).

The reconstruction columns come from the closed loop, one stage function per step as the
demo calls them: ``fly`` (simulated PX4) -> ``render_visit`` (photos from the true mesh) ->
``reconstruct`` -> ``evaluate``; plus the paper's explore-then-exploit protocol: the zig-zag's
flight is visit 1, ours planned on its reconstruction's proxy is visit 2, and the next visit
(``next_visit``) on the reconstruction of both is visit 3, each reconstructed with the visits
before it. ``--no-loop`` leaves them out; they are never estimated.

The tour section: l_f / LB of ours per scene, our tour against the paper's MST-doubling
construction and LKH (elkai) on the same views, and planning time against proxy size.

    .venv/bin/python tools/benchmark.py --quick          # tiny site, small sizes (< 10 min)
    .venv/bin/python tools/benchmark.py                  # every scene, 10k..1M faces
    .venv/bin/python tools/benchmark.py my_site.ply      # plus your own mesh

Every doc is written with its results beside it (``docs/benchmark.json`` for
``docs/benchmark.md``), so ``--collect`` can write a doc again, or join scenes run apart,
without the work folders:

    .venv/bin/python tools/benchmark.py --collect docs/benchmark.json out/benchmark
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware  # noqa: E402
from provenance import command, record, shown_path  # noqa: E402

from avr_mission import config as cfgmod  # noqa: E402
from avr_mission import quality  # noqa: E402
from avr_mission.demo.pipeline import DEMO_AREA, DEMO_SCENE  # noqa: E402
from avr_mission.errors import AvrMissionError  # noqa: E402
from avr_mission.fileio import atomic_write_text  # noqa: E402
from avr_mission.geo import LocalFrame, Origin  # noqa: E402
from avr_mission.plan import tour  # noqa: E402
from avr_mission.plan.pipeline import METHODS  # noqa: E402

CONFIG = ROOT / "missions" / "example.toml"
FAR_FACTOR = 4.0
"""The "seen at any distance" column counts views up to this many times d from a face."""
SIZES = (10_000, 100_000, 1_000_000)
QUICK_SIZES = (10_000, 30_000)
LKH_MAX_VIEWS = 2000
QUICK_OVERRIDES: dict[str, dict[str, Any]] = {
    "planning": {"view_budget": 30},
    "render": {"width_px": 480, "height_px": 360},
    "recon": {"max_num_features": 1024, "dense_max_image_size_px": 240, "mesh_poisson_depth": 8},
    "sim": {"speed_factor": 30.0},
}
"""What ``--quick`` changes in the config, for every scene and method alike: few, small photos
and a faster simulated clock, so the whole loop runs on the tiny site in minutes."""


@dataclass
class Row:
    """One method on one scene."""

    method: str
    ok: bool = True
    error: str = ""
    values: dict[str, Any] = field(default_factory=dict)


COLUMNS: list[tuple[str, str, str]] = [
    # key, header, best ("max", "min" or "")
    ("photos", "photos", ""),
    ("count_ok", "equal count", ""),
    ("path_m", "path m", "min"),
    ("flight_min", "flight min (estimated)", "min"),
    ("missions", "missions", ""),
    ("plan_s", "planning s", "min"),
    ("kappa_t", ">= t views %", "max"),
    ("q_star", "Q >= Q* %", "max"),
    ("reconstructable", "reconstructable %", "max"),
    ("far_t", f">= t views within {FAR_FACTOR:g} d %", "max"),
    ("components", "view graph components", "min"),
    ("predicted_registered_pct", "predicted registered %", "max"),
]


# ----------------------------------------------------------------------------- scenes


def shared_scenes() -> list[Path]:
    """The real scenes (``scene.json``) of the shared scenes folder, wherever it is."""
    for base in (ROOT.parent / "shared", ROOT.parents[1] / "shared", ROOT / "shared"):
        if (base / "scenes").is_dir():
            return sorted((base / "scenes").glob("*/scene.json"))
    return []


SAME_AS_BUNDLED = {"gz_gas_station": "gas_station"}
"""Shared scenes the bundled example already is (the same model and transform, with its
ground and survey area): run once, under the bundled name."""


def tiny_site(path: Path) -> Path:
    """A small building with an overhanging roof on a ground patch (the CI site)."""
    ground = trimesh.creation.box((30.0, 30.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    house = trimesh.creation.box((8.0, 6.0, 5.0))
    house.apply_translation((0.0, 0.0, 2.5))
    roof = trimesh.creation.box((12.0, 10.0, 0.4))
    roof.apply_translation((0.0, 0.0, 5.2))
    trimesh.util.concatenate([ground, house, roof]).export(path)
    return path


@dataclass(frozen=True)
class Scene:
    """One benchmark scene: what is planned on, what the camera renders, the site's area."""

    name: str
    mesh: Path
    """The true geometry every method plans on (the truth ``evaluate`` judges)."""
    synthetic: bool
    render: Path
    """What the loop's camera renders: a mesh, or a ``scene.json`` (textures, ground)."""
    area: Path | None = None
    """The site's polygon that ``reconstruct --area`` crops the proxy to (the backdrop ground
    left out, as the demo does)."""


def bundled_scene(work: Path, cfg: cfgmod.Config) -> Scene:
    """The demo's textured gas station (``missions/scenes/gas_station``), planned on its true
    geometry (the model and the ground next to it, as ``evaluate`` judges it) and rendered
    from its ``scene.json``, cropped to its survey area."""
    from avr_mission.demo.pipeline import write_truth

    work.mkdir(parents=True, exist_ok=True)
    mesh = write_truth(DEMO_SCENE, work / "gas_station.ply", cfg)
    return Scene("gas_station", mesh, False, DEMO_SCENE, DEMO_AREA)


def grounded_scene(name: str, source: Path, work: Path, cfg: cfgmod.Config) -> Scene:
    """A scene rendered with a backdrop ground around it, so that no photo shows the camera
    sky past the model's edge, which no real site does (``scene.json`` key ``ground``).

    A mesh (a synthetic site) brings its own ground patch: only the backdrop past its bounds
    is added, and the mesh stays the truth. A shared ``scene.json`` (a model without ground)
    gets the bundled gas station's ground: the 3 m beside the model are the site's ground, in
    the truth every method plans on. The area is the truth's footprint."""
    from avr_mission.demo.pipeline import write_truth

    folder = work / name
    folder.mkdir(parents=True, exist_ok=True)
    synthetic = source.suffix.lower() != ".json"
    if synthetic:
        meta = {"main_file": str(source.resolve()), "ground": {"site": False}}
    else:
        meta = json.loads(source.read_text(encoding="utf-8"))
        meta["main_file"] = str((source.parent / meta["main_file"]).resolve())
        meta["ground"] = {"site": True}
    rendered = folder / "scene.json"
    rendered.write_text(json.dumps(meta, indent=1))
    mesh = source if synthetic else write_truth(rendered, work / f"{name}.ply", cfg)
    lo, hi = trimesh.load(mesh, force="mesh").bounds
    frame = LocalFrame(Origin.from_site(cfg.site))
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    ll = frame.enu_to_geodetic(np.column_stack([corners, np.zeros(4)]))
    ring = [[float(lon), float(lat)] for lat, lon, _ in ll]
    area = folder / "area.geojson"
    area.write_text(
        json.dumps(
            {
                "type": "Feature",
                "properties": {"name": f"{name}: the true mesh's footprint"},
                "geometry": {"type": "Polygon", "coordinates": [[*ring, ring[0]]]},
            }
        )
    )
    return Scene(name, mesh, synthetic, rendered, area)


HOMES = {"tiny": [-15.0, -15.0, 0.0]}
"""Homes of the scenes built here (the tiny site's corner of its ground patch)."""


def home_for(mesh_path: Path, synthetic: bool) -> list[float]:
    """Home: the synthetic sites' take-off pad (origin), else 10 m off the SW corner; z on
    the ground below it (the mesh, where a ray down hits it)."""
    mesh = trimesh.load(mesh_path, force="mesh")
    assert isinstance(mesh, trimesh.Trimesh)
    lo = mesh.bounds[0]
    xy = np.zeros(2) if synthetic else lo[:2] - 10.0
    hits = mesh.ray.intersects_location(
        np.array([[xy[0], xy[1], mesh.bounds[1][2] + 10.0]]), np.array([[0.0, 0.0, -1.0]])
    )[0]
    z = float(hits[:, 2].max()) if len(hits) else float(lo[2])
    return [float(xy[0]), float(xy[1]), z]


# ----------------------------------------------------------------------------- stages


def loop_stages_available() -> bool:
    """Whether photos, reconstruction and evaluation can run here (their modules exist)."""
    return all(
        importlib.util.find_spec(m) is not None
        for m in ("avr_mission.render.visit", "avr_mission.recon.reconstruct")
    )


VISIT2_ROW = "ours, visit 2"
"""The paper's explore-then-exploit protocol: the zig-zag is visit 1; visit 2 is ours planned
on the proxy of its reconstruction (never on the true mesh), both visits reconstructed
together."""
VISIT3_ROW = "ours, visit 3"
"""The next visit planned on the reconstruction of visits 1 and 2; all three reconstructed."""
EXTRA_ROWS = (VISIT2_ROW, VISIT3_ROW)
"""Rows with more photos than the target (earlier visits' included): never marked best."""

LOOP_COLUMNS: list[tuple[str, str, str]] = [
    ("flown_min", "flight min (flown)", "min"),
    ("photos_taken", "photos taken", ""),
    ("closest_photo_m", "closest photo to the true surface m", ""),
    ("images_registered", "registered", "max"),
    ("registered_pct", "registered %", "max"),
    ("models", "models", "min"),
    ("weak_failed", "predicted weak, failed", ""),
    ("accuracy_mean_mm", "accuracy mean mm", "min"),
    ("accuracy_median_mm", "accuracy median mm", "min"),
    ("completeness_pct", "completeness at tau %", "max"),
    ("f_score_pct", "F-score at tau %", "max"),
    ("depth_error_mean_mm", "depth error mm", "min"),
    ("pixel_completeness_pct", "pixel completeness %", "max"),
    ("model", "model", ""),
]
DENSE_COLUMNS: list[tuple[str, str, str]] = [
    ("dense_completeness_50_pct", "dense completeness at 50 mm %", "max"),
    ("dense_completeness_200_pct", "dense completeness at 200 mm %", "max"),
    ("dense_accuracy_median_mm", "dense accuracy median mm", "min"),
    ("dense_depth_error_mean_mm", "dense depth error mean mm", "min"),
    ("dense_depth_error_std_mm", "dense depth error std mm", "min"),
    ("dense_pixel_completeness_pct", "dense pixel completeness %", "max"),
    ("dense_placement_mm", "placement mm (GNSS)", ""),
    ("dense_completeness_50_placed_pct", "dense completeness at 50 mm, placement removed %", "max"),
]
"""The dense model's columns (``evaluate``'s ``dense`` object), where a row has them."""
PAPER_TABLE = {
    "zigzag": (211.5, 203.4, 14.5),
    "uniform-grid": (189.3, 143.5, 19.3),
    "gvs": (143.9, 120.3, 18.4),
    VISIT2_ROW: (114.3, 105.7, 29.5),
    VISIT3_ROW: (104.9, 103.2, 29.8),
}
"""Peng & Isler's Table I: depth error mean and std (mm) and completeness (%, pixels with a
dense depth against the truth's) per method, at equal photo count."""


def loop_metrics(
    missions: list[Path],
    scene: Path,
    truth: Path,
    cfg: cfgmod.Config,
    out: Path,
    visits: list[Path] | None = None,
    from_recon: Path | None = None,
    area: Path | None = None,
    reuse_flights: bool = False,
) -> dict[str, Any]:
    """fly (simulated PX4) -> render the photos -> reconstruct -> evaluate, one plan.

    Each of the plan's ``missions`` (one per battery) is flown and rendered as a visit of its
    own; all are reconstructed together. ``scene``: what the camera renders (a mesh or a
    ``scene.json``). ``visits`` / ``from_recon``: earlier visits reconstructed together with
    this one (visits 2 and 3); ``area``: the site's polygon the proxy is cropped to;
    ``reuse_flights``: a visit folder that already holds this mission flown and rendered
    (:func:`flown_as_planned`) is not flown again. Returns the table's loop columns, the recon
    folder and the visits.
    """
    from avr_mission.flight.fly import fly
    from avr_mission.render.visit import render_visit

    flown = []
    for k, one in enumerate(missions, start=1):
        # visit folders are named apart: COLMAP stores photos as <visit folder>/<photo>
        visit = out / (out.name if len(missions) == 1 else f"{out.name}-{k}")
        if not (reuse_flights and flown_as_planned(visit, one)):
            fly(one, cfg, log_path=visit / "flight.mcap", sitl="builtin")
            render_visit(visit / "flight.mcap", scene, visit, cfg)
        flown.append(visit)
    return judge_visits([*(visits or []), *flown], truth, cfg, out, from_recon, area)


def judge_visits(
    all_visits: list[Path],
    truth: Path,
    cfg: cfgmod.Config,
    out: Path,
    from_recon: Path | None = None,
    area: Path | None = None,
) -> dict[str, Any]:
    """Reconstruct the visits together into ``out/recon`` and evaluate against ``truth``.

    The model is judged however few photos registered (three at least: the smallest
    ``recon.min_registered_fraction``, for every method alike): a method whose photos do not
    connect gets its small model's figures, and the registered column says how many."""
    from avr_mission.recon.evaluate import evaluate
    from avr_mission.recon.reconstruct import reconstruct

    cfg = cfgmod.replace(cfg, "recon", min_registered_fraction=1e-6)
    rec = reconstruct(all_visits, out / "recon", cfg, from_recon=from_recon, area=area)
    m = evaluate(out / "recon", truth, out / "eval", cfg, plot=False)
    return _loop_values(rec.report, m, out, all_visits, truth)


def flown_as_planned(visit: Path, mission_path: Path) -> bool:
    """Whether ``visit`` holds this mission flown and rendered: its flight log holds the
    mission's planned photos and home, and its ``photos.json`` (written last) was rendered
    from that very log (its ``log_sha256``; before the manifest had it, written after the
    log). A run stopped during a later flight into the same folder leaves the new log beside
    the photos of the old one: the plant's run of 2026-12-25 took an earlier plan's
    reconstruction for the new plan's so. (The ``.plan`` files themselves differ from run to
    run: they carry the planning times.)"""
    from avr_mission.fileio import file_sha256
    from avr_mission.flight.items import planned_photos, read_mission
    from avr_mission.flight.log import read_flight_log
    from avr_mission.flight.schemas import METADATA_NAME
    from avr_mission.render.visit import MANIFEST

    log, manifest = visit / "flight.mcap", visit / MANIFEST
    if not (log.is_file() and manifest.is_file()):
        return False
    rendered_from = json.loads(manifest.read_text()).get("log_sha256")
    if rendered_from is None:
        if manifest.stat().st_mtime < log.stat().st_mtime:
            return False
    elif rendered_from != file_sha256(log):
        return False
    meta = read_flight_log(log).metadata.get(METADATA_NAME, {})
    mission = read_mission(mission_path)
    photos = [p.to_json() for p in planned_photos(mission.items, mission.view_ids)]
    home = [mission.home_lat_deg, mission.home_lon_deg, mission.home_alt_amsl_m]
    return bool(meta.get("planned_photos") == photos and meta.get("planned_home") == home)


def reused_loop(
    out: Path, missions: list[Path], earlier: list[Path], truth: Path
) -> dict[str, Any] | None:
    """The loop columns a finished earlier run left in ``out`` (``--resume``), else None.

    Only a run that flew the photos of these very ``missions`` (:func:`flown_as_planned`)
    after these ``earlier`` visits is reused: a plan whose photos changed since is flown
    again."""
    report, metrics = out / "recon" / "report.json", out / "eval" / "metrics.json"
    if not (report.is_file() and metrics.is_file()):
        return None
    rep = json.loads(report.read_text())
    visits = [Path(v) for v in rep["visits"]]
    flown = visits[len(earlier) :]
    if visits[: len(earlier)] != earlier or len(flown) != len(missions):
        return None
    if not all(flown_as_planned(v, m) for v, m in zip(flown, missions, strict=True)):
        return None
    # and reconstructed after they were rendered (a run stopped in reconstruct keeps the
    # reconstruction of the photos before)
    if any(report.stat().st_mtime < (v / "photos.json").stat().st_mtime for v in flown):
        return None
    return _loop_values(rep, json.loads(metrics.read_text()), out, visits, truth)


def closest_photo_m(visits: list[Path], truth: Path) -> float | None:
    """How close the photos of ``visits`` came to the true surface (metres, from where each was
    rendered): what a plan on an incomplete proxy risks, which the simulated vehicle, flying
    through the true mesh, does not show."""
    pos = [
        p["render_position_enu_m"]
        for v in visits
        if (v / "photos.json").is_file()
        for p in json.loads((v / "photos.json").read_text())["photos"]
    ]
    if not pos:
        return None
    mesh = trimesh.load(truth, force="mesh")
    return float(np.abs(trimesh.proximity.signed_distance(mesh, np.asarray(pos))).min())


def _loop_values(
    report: dict[str, Any], m: dict[str, Any], out: Path, all_visits: list[Path], truth: Path
) -> dict[str, Any]:
    def pct(x: Any) -> float | None:
        return None if x is None else 100.0 * float(x)

    return {
        "flown_min": flown_minutes([v for v in all_visits if v.parent == out]),
        "photos_taken": report.get("images_total"),
        "closest_photo_m": closest_photo_m([v for v in all_visits if v.parent == out], truth),
        "images_registered": report.get("images_registered"),
        "accuracy_mean_mm": m["accuracy_mm"]["mean"],
        "accuracy_median_mm": m["accuracy_mm"]["median"],
        "completeness_pct": pct(m.get("completeness")),
        "f_score_pct": pct(m.get("f_score")),
        "depth_error_mean_mm": m["depth_error_mm"]["mean"],
        "pixel_completeness_pct": pct(m.get("pixel_completeness")),
        "model": m.get("model"),
        **_dense_values(m.get("dense")),
        "_recon": str(out / "recon"),
        "_visits": [str(v) for v in all_visits],
    }


def _dense_values(d: dict[str, Any] | None) -> dict[str, Any]:
    """The dense columns of a row from ``metrics.json``'s ``dense`` object (none if absent)."""
    if not d:
        return {}
    at = {round(1000 * t["tau_m"]): t for t in d["at_tau"]}

    def pct(x: Any) -> float | None:
        return None if x is None else 100.0 * float(x)

    return {
        "dense_completeness_50_pct": pct(at[50]["completeness"]) if 50 in at else None,
        "dense_completeness_200_pct": pct(at[200]["completeness"]) if 200 in at else None,
        "dense_accuracy_median_mm": d["accuracy_mm"]["median"],
        "dense_depth_error_mean_mm": d["depth_error_mm"]["mean"],
        "dense_depth_error_std_mm": d["depth_error_mm"]["std"],
        "dense_pixel_completeness_pct": pct(d.get("pixel_completeness")),
        "dense_pixel_coverage_pct": pct(d.get("pixel_coverage")),
        **_placement_values(d.get("placement")),
    }


def _placement_values(placed: dict[str, Any] | None) -> dict[str, Any]:
    """The placement columns (evaluate's best-fit shift of the cloud to the truth)."""
    if not placed:
        return {}
    at = {round(1000 * t["tau_m"]): t["completeness"] for t in placed["at_tau_placed"]}
    return {
        "dense_placement_mm": placed["offset_mm"],
        "dense_completeness_50_placed_pct": 100.0 * at[50] if 50 in at else None,
    }


def view_graph_check(plan_json: Path, report_json: Path) -> dict[str, Any]:
    """The plan's predicted registration against what its reconstruction registered (the
    view graph's check, :func:`viewgraph.compare_with_reconstruction`): the share of its
    photos registered into the mapper's models, and how many views the graph called weak or
    outside its main component that failed; none where the plan has no view graph."""
    from avr_mission.plan.viewgraph import compare_with_reconstruction

    if not plan_json.is_file():
        return {}
    try:
        c = compare_with_reconstruction(plan_json, report_json)
    except AvrMissionError:
        return {}
    return {
        "registered_pct": 100.0 * c["actual_registered_share"],
        "models": c.get("models"),
        "weak_failed": len(c.get("weak_failed", [])) + len(c.get("outside_failed", [])),
    }


def paper_table(res: dict[str, Any]) -> list[str]:
    """One scene's rows laid out as Peng & Isler's Table I (the dense model's depth error and
    pixel completeness at equal photo count), with each row's ratio to the zig-zag's and the
    paper's own ratios beside; no lines where no row is dense."""
    rows = [r for r in res["rows"] if r.get("ok") and r.get("dense_depth_error_mean_mm")]
    if not rows:
        return []
    zig = next((r for r in rows if r["method"] == "zigzag"), None)
    p_mean, _, p_comp = PAPER_TABLE["zigzag"]

    def ratio(a: Any, b: Any) -> str:
        return "-" if a is None or not b else f"{a / b:.2f}"

    lines = [
        "| method | depth error avg mm | depth error std mm | completeness % | pixels with a "
        "depth % | error / zig-zag's | completeness / zig-zag's | paper: error / zig-zag's | "
        "paper: completeness / zig-zag's |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        mean, std = r["dense_depth_error_mean_mm"], r["dense_depth_error_std_mm"]
        comp = r.get("dense_pixel_completeness_pct")
        cover = r.get("dense_pixel_coverage_pct")
        paper = PAPER_TABLE.get(r["method"])
        name = "avr (ours)" if r["method"] == "avr" else r["method"]
        lines.append(
            f"| {name} | {mean:.1f} | {std:.1f} | {_fmt('x', comp)} | {_fmt('x', cover)} | "
            f"{ratio(mean, zig and zig['dense_depth_error_mean_mm'])} | "
            f"{ratio(comp, zig and zig.get('dense_pixel_completeness_pct'))} | "
            f"{ratio(paper[0], p_mean) if paper else '-'} | "
            f"{ratio(paper[2], p_comp) if paper else '-'} |"
        )
    return lines


def flown_minutes(visits: list[Path]) -> float | None:
    """Take-off to landing of the flights in these visit folders, summed, in the vehicle's
    minutes (:attr:`~avr_mission.flight.replay.Timeline.airborne_s`); None when a log lacks
    it."""
    from avr_mission.flight.replay import load_timeline

    total_s = 0.0
    for visit in visits:
        air = load_timeline(visit / "flight.mcap").airborne_s
        if air is None:
            return None
        total_s += air
    return total_s / 60.0 if visits else None


LOOP_FOLDERS = {VISIT2_ROW: "visit2", VISIT3_ROW: "visit3"}
"""The loop folder (``<scene>/loop/<folder>``) of a row other than a method's."""


def run_loop(
    scene: Scene,
    cfg: cfgmod.Config,
    rows: list[Row],
    work: Path,
    resume: bool = False,
    rejudge: bool = False,
) -> list[Row]:
    """The loop columns of every row, and the paper's protocol: ours planned on the zig-zag's
    reconstruction (visit 2), then its next visit (visit 3).

    ``resume``: rows whose reconstruction and evaluation an earlier run finished in ``work``
    are read back, not run again. ``rejudge``: every row is reconstructed and evaluated
    again, from the flights an earlier run left in ``work`` where they fly today's missions
    (after a change to the reconstruction or the evaluation). With either, a flight that
    matches is not flown again."""
    from avr_mission.demo.pipeline import write_truth

    name = scene.name
    truth = write_truth(scene.render, work / name / "truth.ply", cfg)

    def loop(missions: list[Path], out: Path, base: Row | None = None) -> dict[str, Any]:
        earlier = base.values if base is not None else {}
        before = [Path(v) for v in earlier.get("_visits", [])]
        if resume and not rejudge and (done := reused_loop(out, missions, before, truth)):
            return done
        return loop_metrics(
            missions,
            scene.render,
            truth,
            cfg,
            out,
            visits=before,
            from_recon=Path(earlier["_recon"]) if "_recon" in earlier else None,
            area=scene.area,
            reuse_flights=resume or rejudge,
        )

    for row in rows:
        if not row.ok:
            continue
        missions = sorted((work / name / row.method).glob("mission*.plan"))
        try:
            row.values.update(loop(missions, work / name / "loop" / row.method))
        except AvrMissionError as exc:
            row.values["loop_error"] = str(exc)
        if "_recon" in row.values:
            row.values.update(
                view_graph_check(
                    work / name / row.method / "plan.json",
                    Path(row.values["_recon"]) / "report.json",
                )
            )
    extra: list[Row] = []
    zigzag = next((r for r in rows if r.method == "zigzag" and "_recon" in r.values), None)
    if zigzag is not None:
        v2 = Row(VISIT2_ROW)
        plan_dir = work / name / "visit2"
        proxy = Path(zigzag.values["_recon"]) / "proxy.ply"
        try:
            planned, _ = plan_one(proxy, cfg, "avr", None, plan_dir)
            if not planned.ok:
                raise AvrMissionError(planned.error)
            # its quality shares are of the reconstruction's proxy, not of the truth's
            keep = ("path_m", "flight_min", "missions", "plan_s")
            v2.values.update({k: planned.values[k] for k in keep})
            v2.values.update(
                loop(
                    sorted(plan_dir.glob("mission*.plan")), work / name / "loop" / "visit2", zigzag
                )
            )
            v2.values["photos"] = zigzag.values["photos"] + planned.values["photos"]
        except AvrMissionError as exc:
            v2.values["loop_error"] = str(exc)
        extra.append(v2)
        if "_recon" in v2.values:
            extra.append(_next_row(VISIT3_ROW, v2, cfg, work / name, "visit3", loop))
    return rows + extra


def _next_row(
    label: str,
    base: Row,
    cfg: cfgmod.Config,
    folder: Path,
    stem: str,
    loop: Callable[[list[Path], Path, Row | None], dict[str, Any]],
) -> Row:
    """``label``: the next visit planned on ``base``'s reconstruction, flown, and reconstructed
    with ``base``'s visits (plan in ``folder/stem``, loop in ``folder/loop/stem``)."""
    from avr_mission.nextvisit.stage import next_visit

    row = Row(label)
    plan_dir = folder / stem
    try:
        verdict = next_visit(Path(base.values["_recon"]), cfg, plan_dir, plot=False)
        if verdict.converged:
            row.values["loop_error"] = "next: converged, no new views"
            return row
        missions = sorted(plan_dir.glob("mission*.plan"))
        row.values.update(loop(missions, folder / "loop" / stem, base))
        views = json.loads((plan_dir / "plan.json").read_text())["views"]
        row.values["photos"] = base.values["photos"] + len(views)
    except AvrMissionError as exc:
        row.values["loop_error"] = str(exc)
    return row


def far_share(result: Any, cfg: cfgmod.Config) -> float:
    """Area share of faces seen by >= t views within FAR_FACTOR d (any distance up to it)."""
    from avr_mission.plan.params import resolved_params

    d = resolved_params(cfg)["d_m"]
    half = 0.5 * FAR_FACTOR * d
    pos = np.array([v.position_enu_m for v in result.plan.views], dtype=np.float64)
    look = np.array([v.look_enu for v in result.plan.views], dtype=np.float64)
    vis = quality.visibility(result.index, pos, look, cfg.camera, half, half)
    n = np.diff(vis.tocsr().indptr)
    area = result.index.face_areas
    return float(area[n >= cfg.planning.min_views_per_face].sum() / area.sum())


def plan_one(
    mesh: Path, cfg: cfgmod.Config, method: str, target: int | None, out: Path
) -> tuple[Row, Any]:
    from avr_mission.export.qgc import read_plan
    from avr_mission.plan.pipeline import plan_to_dir

    t0 = time.perf_counter()
    try:
        result = plan_to_dir(mesh, cfg, out, plot=False, method=method, target_views=target)
    except AvrMissionError as exc:
        return Row(method, ok=False, error=str(exc)), None
    plan_s = time.perf_counter() - t0
    plan, q = result.plan, result.plan.quality
    missions = sorted(out.glob("mission*.plan"))
    flight_s = sum(float(read_plan(m).meta.get("estimatedFlightTime_s", 0.0)) for m in missions)
    values = {
        "photos": len(plan.views),
        "count_ok": plan.method.get("count_within_tolerance"),
        "count_note": plan.method.get("count_note", ""),
        "path_m": q["flown_path_length_m"],
        "flight_min": flight_s / 60.0,
        "missions": len(missions),
        "plan_s": plan_s,
        "kappa_t": 100.0 * q["share_kappa_ge_t"],
        "q_star": 100.0 * q["share_q_ge_qstar"],
        "reconstructable": 100.0 * q["share_reconstructable"],
        "far_t": 100.0 * far_share(result, cfg),
    }
    graph = q.get("view_graph") or {}
    if "predicted_registered_share" in graph:
        values["predicted_registered_pct"] = 100.0 * graph["predicted_registered_share"]
        values["components"] = graph.get("components")
    return Row(method, values=values), result


def run_scene(
    scene: Scene,
    cfg0: cfgmod.Config,
    methods: list[str],
    work: Path,
    loop: bool = True,
    overrides: dict[str, dict[str, Any]] | None = None,
    resume: bool = False,
    rejudge: bool = False,
    run: dict[str, str] | None = None,
) -> dict[str, Any]:
    """Every method on one scene at our photo count, and the tour comparison; ``overrides``
    (already applied to ``cfg0``) and ``run`` (the commit and command, :func:`provenance.record`)
    are recorded with the results, its paths as a reader can follow them (relative to the
    repository or to ``work``); ``resume``, ``rejudge``: see :func:`run_loop`."""
    name, mesh = scene.name, scene.mesh
    home = HOMES.get(name) or home_for(mesh, scene.synthetic)
    cfg = cfgmod.replace(cfg0, "site", home_enu_m=tuple(home))
    (work / name).mkdir(parents=True, exist_ok=True)
    rows: list[Row] = []
    ours, result = plan_one(mesh, cfg, "avr", None, work / name / "avr")
    rows.append(ours)
    target = ours.values.get("photos") if ours.ok else None
    tour_row: dict[str, Any] = {}
    if result is not None:
        plan = result.plan
        pos = np.array([v.position_enu_m for v in plan.views])
        home_air = tuple(
            np.asarray(cfg.site.home_enu_m) + np.array([0, 0, cfg.mission.takeoff_altitude_m])
        )
        lkh = tour.lkh_length_m(pos, home_air) if len(pos) <= LKH_MAX_VIEWS else math.nan
        tour_row = {
            "views": len(pos),
            "ratio": plan.tour.ratio,
            "bound": plan.tour.bound_factor,
            "ours_m": plan.tour.length_m,
            "paper_m": plan.tour.paper_length_m,
            "lkh_m": lkh,
            "improved_by": plan.tour.improved_by,
        }
    for method in methods:
        if method == "avr":
            continue
        row, _ = plan_one(mesh, cfg, method, target, work / name / method)
        rows.append(row)
    if loop and loop_stages_available():
        rows = run_loop(scene, cfg, rows, work, resume, rejudge)
    out = {
        "scene": name,
        "mesh": shown_path(mesh, work),
        "rendered": shown_path(scene.render, work),
        "area": None if scene.area is None else shown_path(scene.area, work),
        "provenance": run or {},
        "home_enu_m": list(cfg.site.home_enu_m),
        "target_views": target,
        "loop": bool(loop and loop_stages_available()),
        "rows": [
            {"method": r.method, "ok": r.ok, "error": r.error}
            | {k: v for k, v in r.values.items() if not k.startswith("_")}
            for r in rows
        ],
        "tour": tour_row,
        "overrides": overrides or {},
    }
    (work / name / "results.json").write_text(json.dumps(out, indent=1, default=float))
    return out


def run_sizes(sizes: tuple[int, ...], cfg0: cfgmod.Config, work: Path) -> list[dict[str, Any]]:
    """Planning time (ours, end to end, no plot) against proxy size: the village refined."""
    from bench_plan import proxy_with_faces

    from avr_mission.plan.pipeline import plan_to_dir

    cfg = cfgmod.replace(cfg0, "site", home_enu_m=(0.0, 0.0, 0.0))
    cfg = cfgmod.replace(cfg, "mission", flight_time_budget_s=1e6)
    out = []
    for n in sizes:
        with tempfile.TemporaryDirectory(dir=work) as tmp:
            path = Path(tmp) / "proxy.ply"
            proxy_with_faces(n).export(path)
            t0 = time.perf_counter()
            try:
                res = plan_to_dir(path, cfg, Path(tmp) / "out", plot=False)
            except AvrMissionError as exc:  # the config cannot plan this proxy: say so
                print(f"sizes: {n:,} faces: {exc}", file=sys.stderr)
                out.append({"faces": n, "error": str(exc)})
                continue
            total = time.perf_counter() - t0
        out.append(
            {"faces": len(res.proxy.faces), "views": len(res.plan.views), "plan_s": total,
             "ratio": res.plan.tour.ratio}
        )  # fmt: skip
    return out


# ----------------------------------------------------------------------------- report


def _fmt(key: str, v: Any) -> str:
    if v is None:
        return "-"
    if key == "count_ok":
        return "yes" if v else "NO"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        return f"{v:,.1f}" if abs(v) >= 10 else f"{v:.2f}"
    return str(v)


def scene_table(res: dict[str, Any]) -> list[str]:
    rows = res["rows"]
    cols = list(COLUMNS)
    if res.get("loop"):
        # a column that came after the scene's run (its results have no such key) is left out
        cols += [
            c for c in LOOP_COLUMNS if c[0] != "closest_photo_m" or any(c[0] in r for r in rows)
        ]
    if any(r.get("dense_depth_error_mean_mm") is not None for r in rows):
        cols += DENSE_COLUMNS
    best: dict[str, float] = {}
    for key, _, how in cols:
        vals = [
            r[key]
            for r in rows
            if r.get("ok")
            and r["method"] not in EXTRA_ROWS  # more photos than the others: not compared
            and isinstance(r.get(key), (int, float))
            and not isinstance(r[key], bool)
        ]
        if how and vals:
            best[key] = max(vals) if how == "max" else min(vals)
    lines = [
        "| method | " + " | ".join(h for _, h, _ in cols) + " |",
        "|---|" + "---:|" * len(cols),
    ]
    for r in rows:
        if not r.get("ok"):
            lines.append(f"| {r['method']} | failed: {r['error']} |" + " |" * (len(cols) - 1))
            continue
        cells = []
        for key, _, _ in cols:
            cell = _fmt(key, r.get(key))
            if key in best and r.get(key) == best[key]:
                cell = f"**{cell}**"
            cells.append(cell)
        name = "avr (ours)" if r["method"] == "avr" else r["method"]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    notes = [f"- {r['method']}: {r['count_note']}" for r in rows if r.get("count_note")]
    notes += [
        f"- {r['method']}: loop failed: {r['loop_error']}" for r in rows if r.get("loop_error")
    ]
    return lines + (["", *notes] if notes else [])


def plot(results: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if any(r.get("dense_depth_error_mean_mm") for s in results for r in s["rows"]):
        keys = [
            ("dense_completeness_50_pct", "dense completeness at 50 mm %"),
            ("dense_depth_error_mean_mm", "dense depth error mean mm"),
            ("dense_pixel_completeness_pct", "dense pixel completeness %"),
            ("completeness_pct", "sparse completeness at tau %"),
        ]
    elif any(s.get("loop") for s in results):
        keys = [
            ("accuracy_median_mm", "accuracy median mm"),
            ("depth_error_mean_mm", "depth error mean mm"),
            ("completeness_pct", "completeness at tau %"),
            ("kappa_t", ">= t views %"),
        ]
    else:
        keys = [
            ("kappa_t", ">= t views %"),
            ("q_star", "Q >= Q* %"),
            ("far_t", f">= t views within {FAR_FACTOR:g} d %"),
            ("path_m", "path m"),
        ]
    methods = [
        m
        for m in [*METHODS, *EXTRA_ROWS]
        if any(r["method"] == m for s in results for r in s["rows"])
    ]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 4.0))
    width = 0.8 / max(len(methods), 1)
    for ax, (key, title) in zip(axes, keys, strict=True):
        for k, m in enumerate(methods):
            vals = []
            for s in results:
                r = next((r for r in s["rows"] if r["method"] == m and r.get("ok")), None)
                v = r.get(key) if r is not None else None
                vals.append(float(v) if isinstance(v, (int, float)) else math.nan)
            ax.bar(np.arange(len(results)) + k * width, vals, width, label=m)
        if key.endswith("_mm"):
            # one misaligned model (hundreds of mm) would flatten the others' tens of mm
            ax.set_yscale("log")
        ax.set_xticks(np.arange(len(results)) + 0.4 - width / 2)
        ax.set_xticklabels([s["scene"] for s in results], rotation=30, ha="right")
        ax.set_title(title)
    handles, labels = axes[0].get_legend_handles_labels()
    # below the panels, where no bar is hidden behind it
    fig.legend(handles, labels, loc="lower center", ncol=len(methods), fontsize=8)
    fig.tight_layout(rect=(0.0, 0.08, 1.0, 1.0))
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_doc(
    results: list[dict[str, Any]],
    sizes: list[dict[str, Any]],
    doc: Path,
    argv: list[str],
    config: Path = CONFIG,
    note: str = "",
    work: Path | None = None,
) -> None:
    """Write ``doc`` (and its results beside it, ``.json``) from ``results`` and ``sizes``;
    ``argv`` is the command that wrote it, ``work`` its work folder (None for ``--collect``,
    whose scenes each carry their own run's command and commit)."""
    plot_path = doc.parent / f"{doc.stem}_metrics.png"
    doc.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(
        doc.with_suffix(".json"),
        json.dumps(
            {"config": config.name, "results": results, "sizes": sizes}, indent=1, default=float
        ),
    )
    if results:
        plot(results, plot_path)
    ran_on = {(r.get("provenance") or {}).get("hardware") for r in [*results, *sizes]}
    machines = hardware() if work is not None else "; ".join(sorted(str(h) for h in ran_on))
    lines = [
        "# Benchmark: ours against the baselines at equal photo count",
        "",
        (
            f"Written by `{command(argv, work)}`"
            if work is not None
            else f"Collected by `{command(argv)}` from the scenes' own runs (under each "
            "scene: the command and commit that produced it; WORK is that run's --out folder)"
        )
        + ", "
        + time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
        + ".",
        "",
        *([note, ""] if note else []),
        f"Hardware: {machines}. Times are wall-clock; other work may have shared the two "
        "cores while this ran, so planning times vary from run to run.",
        "",
        f"Config: `{config.name}` for every scene; only home changes. Every baseline is "
        "scaled to our photo count (within 5 %, or the table says NO and why). Best in each "
        "column in bold. Shares are of the proxy's area.",
        "",
    ]
    changed = next((r["overrides"] for r in results if r.get("overrides")), None)
    if changed:
        keys = ", ".join(f"{s}.{k} = {v}" for s, kv in changed.items() for k, v in kv.items())
        lines += [f"Quick run (--quick): {keys}, for every method alike.", ""]
    if not any(r.get("loop") for r in results):
        lines += [
            "The reconstruction columns (images registered, accuracy, completeness, F-score, "
            "depth error, pixel completeness, sparse/dense) and ours at visits 2 and 3 come "
            "from the closed loop (fly, render, reconstruct, evaluate, next); this run did not "
            "include it (--no-loop or not in this build): they are left out, not estimated.",
            "",
        ]
    else:
        lines += [
            "Loop columns: each plan flown by the simulated vehicle, its photos rendered from "
            "the true mesh, reconstructed (COLMAP through pycolmap) and evaluated against the "
            "true mesh (accuracy and completeness at evaluate.tau_m; depth error and pixel "
            "completeness against the rendered depth). 'ours, "
            "visit 2' and 'ours, visit 3' follow the paper's explore-then-exploit protocol: "
            "the zig-zag row's flight is visit 1, visit 2 is our plan on the proxy of its "
            "reconstruction (never on the true mesh; its quality shares, being of that proxy, "
            "are left out), visit 3 the next visit on the reconstruction of visits 1 and 2, "
            "each reconstructed with the visits before it; their photo counts include the "
            "earlier visits', so they are not marked best. A model is "
            "judged however few photos registered (three at least, for every method alike; "
            "'registered' says how many took part). 'photos "
            "taken' counts every capture the flight made: a view the vehicle missed or took out "
            "of tolerance is taken again in flight (both photos kept, as in any visit), and a "
            "view it never reached is missing. 'closest photo to the true surface m': how "
            "near the row's own photos came to the true mesh (where each was rendered from; "
            "the simulated vehicle flies through it, a real one would not): ours and the "
            "baselines plan on the truth and keep planning.clearance_m, visits 2 and 3 plan "
            "on a reconstruction, which may lack a surface. "
            "'flight min (estimated)' is the mission files' "
            "own estimate (`estimatedFlightTime_s`, what splitting for the battery uses), "
            "'flight min (flown)' the simulated vehicle's take-off to landing, retakes "
            "included, summed over the row's own flights (for visits 2 and 3, that visit's). "
            "'registered %' is the share of the plan's photos in the mapper's models, to read "
            "beside the view graph's 'predicted registered %' (docs/matching.md); 'predicted "
            "weak, failed' counts the views it called weakly linked or outside its main "
            "component that did not register. Each model is placed by its logged "
            "positions alone, as a flight without ground control points is: 'placement mm "
            "(GNSS)' is the length of the translation that best fits the dense cloud to the "
            "truth (evaluate's `dense.placement`), and 'dense completeness at 50 mm, "
            "placement removed %' the completeness with that translation taken off, the "
            "shape alone (a few centimetres of placement move the 50 mm figure by tens of "
            "points; '-' where the row was evaluated before evaluate reported it).",
            "",
            "Every scene is rendered with a ground around it (`scene.json` key `ground`), so "
            "no photo sees the camera sky past the model's edge: the synthetic sites bring "
            "their own ground patch and get only a backdrop past it (rendered, not judged); a "
            "shared model without ground gets the bundled gas station's ground, whose 3 m "
            "beside the model are part of the truth every method plans on. Reconstructions "
            "are cropped to the truth's footprint; `WORK/NAME.ply` is the truth a run wrote "
            "there from the scene (the model and its ground within 3 m). "
            + ", ".join(f"`{a}` is the bundled `{b}`" for a, b in SAME_AS_BUNDLED.items())
            + " (run once).",
            "",
        ]
    for res in results:
        shown = res.get("rendered") or res["mesh"]
        run = res.get("provenance") or {}
        made = (
            f"Run: `{run['command']}` on commit {run['commit']}, {run['date']}."
            if run
            else "Run: its command and commit were not recorded."
        )
        home = ", ".join(f"{v:.2f}" for v in res["home_enu_m"])
        lines += [f"## {res['scene']}", "", f"Planned on `{res['mesh']}`, rendered from "
                  f"`{shown}`, home ({home}) m ENU, target {res['target_views']} photos. "
                  f"{made}", ""]  # fmt: skip
        lines += [*scene_table(res), ""]
        paper = paper_table(res)
        if paper:
            lines += [
                f"{res['scene']} as the paper's Table I (the dense point cloud rendered into "
                "each row's own photos through their true poses, against the rendered truth "
                "depth, at the site's pixels: depth error over the pixels with a depth; "
                "completeness: the share of true pixels showing a point within 50 mm of the "
                "true surface; pixels with a depth: every pixel the cloud covers, as the paper "
                "counts, which the splats' cover saturates, so the ratios are of the "
                "completeness):",
                "",
                *paper,
                "",
            ]
    if results:
        lines += [f"![metrics per method per scene]({plot_path.name})", ""]
    lines += ["## Tour", "", "| scene | views | l_f / LB | bound | ours m | paper (MST doubling) m "
              "| LKH m | kept |", "|---|---:|---:|---:|---:|---:|---:|---|"]  # fmt: skip
    for res in results:
        t = res["tour"]
        if t:
            lines.append(
                f"| {res['scene']} | {t['views']} | {t['ratio']:.2f} | {t['bound']:.1f} | "
                f"{t['ours_m']:,.1f} | {t['paper_m']:,.1f} | {_fmt('x', t['lkh_m'])} | "
                f"{t['improved_by'] or 'paper'} |"
            )
    if not sizes:
        atomic_write_text(doc, "\n".join(lines) + "\n")
        return
    size_cfgs = sorted({str(s.get("config", config.name)) for s in sizes}) or [config.name]
    lines += ["", "Planning time against proxy size (ours, end to end without plot; the village "
              f"scene refined; config {', '.join(size_cfgs)}):", "",
              "| faces | views | planning s | l_f / LB |", "|---:|---:|---:|---:|"]  # fmt: skip
    lines += [
        f"| {s['faces']:,} | not planned: {s['error']} | - | - |"
        if "error" in s
        else f"| {s['faces']:,} | {s['views']} | {s['plan_s']:.1f} | {s['ratio']:.2f} |"
        for s in sizes
    ]
    runs = sorted({f"`{s['provenance']['command']}` on commit {s['provenance']['commit']}"
                   for s in sizes if s.get("provenance")})  # fmt: skip
    lines += ["", f"Run: {'; '.join(runs)}." if runs else "Run: not recorded."]
    atomic_write_text(doc, "\n".join(lines) + "\n")


def collected(
    sources: list[Path],
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], set[str]]:
    """The scene results and size rows of work folders (``*/results.json``, ``sizes.json``)
    and of docs' results (``benchmark.json``), in the order given (a scene met twice keeps its
    later results in its first place), and the config names the docs' results were run with."""
    scenes: dict[str, dict[str, Any]] = {}
    scaling: list[dict[str, Any]] = []
    configs: set[str] = set()
    for src in sources:
        if src.is_file():
            try:
                kept = json.loads(src.read_text())
            except json.JSONDecodeError as exc:
                raise ValueError(f"--collect: {src} is not JSON ({exc})") from None
            if not isinstance(kept, dict) or not {"results", "sizes"} <= set(kept):
                raise ValueError(
                    f"--collect: {src} has no 'results' and 'sizes': "
                    "give a doc's results (benchmark.json) or a work folder"
                )
            found, sizes = kept["results"], kept["sizes"]
            configs |= {kept["config"]} if kept.get("config") else set()
        elif src.is_dir():
            found = [json.loads(p.read_text()) for p in sorted(src.glob("*/results.json"))]
            for res in found:
                _flown_from_logs(res, src / res["scene"] / "loop")
            sizes = (
                json.loads((src / "sizes.json").read_text())
                if (src / "sizes.json").exists()
                else []
            )
        else:
            raise ValueError(
                f"--collect: {src} is neither a work folder nor a doc's results (.json)"
            )
        work = src if src.is_dir() else None
        for res in found:  # results written before their paths were kept as shown
            for key in ("mesh", "rendered", "area"):
                if res.get(key):
                    res[key] = shown_path(res[key], work)
        scenes |= {res["scene"]: res for res in found}
        scaling += sizes
    return list(scenes.values()), scaling, configs


def _flown_from_logs(res: dict[str, Any], loop: Path) -> None:
    """Fill in the flown minutes of rows judged before the column existed, from the flight
    logs the run left in its work folder."""
    for row in res.get("rows", []):
        folder = loop / LOOP_FOLDERS.get(row["method"], row["method"])
        if "flown_min" not in row and "photos_taken" in row and folder.is_dir():
            visits = sorted(p.parent for p in folder.glob("*/flight.mcap"))
            row["flown_min"] = flown_minutes(visits)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", type=Path, help="more scenes (PLY, ENU metres, z up)")
    ap.add_argument("--quick", action="store_true", help="tiny site and small sizes only")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods")
    ap.add_argument(
        "--sizes", default="", help="proxy sizes (faces), comma-separated; 'none' skips them"
    )
    ap.add_argument("--seed", type=int, default=0, help="planning.seed for every method")
    ap.add_argument("--config", type=Path, default=CONFIG, help="the one config of every scene")
    ap.add_argument("--no-loop", action="store_true", help="plans only: no fly/render/recon")
    ap.add_argument(
        "--resume",
        action="store_true",
        help="reuse the reconstructions and evaluations an earlier run finished in --out "
        "(same config and seed) where its flight logs hold the same planned photos; plans are "
        "made again (they are deterministic), and a plan whose photos changed is flown again",
    )
    ap.add_argument(
        "--rejudge",
        action="store_true",
        help="as --resume, but reconstruct and evaluate every row again from the flights and "
        "photos an earlier run left in --out (after a change to reconstruct or evaluate); "
        "a plan whose photos changed is flown again",
    )
    ap.add_argument(
        "--scenes", default="", help="only these scenes (comma-separated names); none: sizes only"
    )
    ap.add_argument(
        "--collect",
        nargs="+",
        type=Path,
        default=None,
        help="run nothing: write --doc from these work folders (*/results.json, sizes.json) or "
        "docs' results (benchmark.json, written beside every doc)",
    )
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "benchmark", help="work folder")
    ap.add_argument(
        "--doc",
        type=Path,
        default=None,
        help="the doc to write (its results beside it as .json); default: benchmark.md in "
        "--out for a run (a run of some scenes must not replace docs/benchmark.md, which "
        "--collect writes from every scene's run), docs/benchmark.md with --collect",
    )
    ap.add_argument(
        "--note",
        default="",
        help="with --collect: a paragraph under the doc's title (which code the runs used)",
    )
    args = ap.parse_args(argv)
    if args.doc is None:
        args.doc = ROOT / "docs" / "benchmark.md" if args.collect else args.out / "benchmark.md"
    if args.collect:
        try:
            results, scaling, configs = collected(args.collect)
        except ValueError as exc:
            ap.error(str(exc))
        config = args.config
        if "--config" not in argv and len(configs) == 1:
            config = Path(configs.pop())  # what the collected results were run with
        shown = [a for a in argv if a != args.note and a != "--note"]  # the note is printed
        write_doc(results, scaling, args.doc, shown, config, args.note)
        sys.stdout.write(args.doc.read_text())
        return 0
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        ap.error(f"unknown methods {unknown}; choose from {', '.join(METHODS)}")
    cfg0 = cfgmod.replace(cfgmod.load_config(args.config), "planning", seed=args.seed)
    overrides = QUICK_OVERRIDES if args.quick else {}
    for section, values in overrides.items():
        cfg0 = cfgmod.replace(cfg0, section, **values)
    args.out.mkdir(parents=True, exist_ok=True)
    keep = set(args.scenes.split(",")) if args.scenes else None

    def wanted(name: str) -> bool:
        return keep is None or name in keep

    scenes: list[Scene] = []
    if wanted("tiny"):
        scenes.append(grounded_scene("tiny", tiny_site(args.out / "tiny.ply"), args.out, cfg0))
    if not args.quick:
        for p in sorted((ROOT / "missions" / "scenes").glob("*.ply")):
            if wanted(p.stem):
                scenes.append(grounded_scene(p.stem, p, args.out, cfg0))
        if wanted("gas_station"):
            scenes.append(bundled_scene(args.out, cfg0))
        for p in shared_scenes():
            name = p.parent.name
            if wanted(name) and name not in SAME_AS_BUNDLED:
                scenes.append(grounded_scene(name, p, args.out, cfg0))
    scenes += [Scene(p.stem, p, False, p) for p in args.meshes]
    results = []
    run = record(argv, args.out)
    for scene in scenes:
        sys.stderr.write(f"scene {scene.name} ...\n")
        results.append(
            run_scene(
                scene,
                cfg0,
                methods,
                args.out,
                not args.no_loop,
                overrides,
                args.resume,
                args.rejudge,
                run,
            )
        )
        # partial results survive an interruption
        write_doc(results, [], args.doc, argv, args.config, work=args.out)
    sizes: tuple[int, ...]
    if args.sizes == "none":
        sizes = ()
    elif args.sizes:
        sizes = tuple(int(s) for s in args.sizes.split(","))
    else:
        sizes = QUICK_SIZES if args.quick else SIZES
    scaling = [
        row | {"config": args.config.name, "provenance": run}
        for row in run_sizes(sizes, cfg0, args.out)
    ]
    (args.out / "sizes.json").write_text(json.dumps(scaling, indent=1))
    write_doc(results, scaling, args.doc, argv, args.config, work=args.out)
    sys.stdout.write(args.doc.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
