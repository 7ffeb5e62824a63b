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

The reconstruction columns come from the closed loop, stage by stage through the CLI commands
of the contract (docs: CONTRACTS.md): ``fly MISSION --sitl --log VISIT/flight.mcap --scene
TRUE.ply`` (photos), ``reconstruct VISIT --out RECON``, ``evaluate RECON --truth TRUE.ply --out
EVAL``; they are added when those commands exist (:func:`loop_stages_available`) and left out
otherwise; never estimated.

The tour section: l_f / LB of ours per scene, our tour against the paper's MST-doubling
construction and LKH (elkai) on the same views, and planning time against proxy size.

    .venv/bin/python tools/benchmark.py --quick          # tiny site, small sizes (< 10 min)
    .venv/bin/python tools/benchmark.py                  # every scene, 10k..1M faces
    .venv/bin/python tools/benchmark.py my_site.ply      # plus your own mesh
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from hardware import hardware  # noqa: E402

from avr_mission import config as cfgmod  # noqa: E402
from avr_mission import quality  # noqa: E402
from avr_mission.errors import AvrMissionError  # noqa: E402
from avr_mission.plan import tour  # noqa: E402
from avr_mission.plan.methods import METHODS  # noqa: E402

CONFIG = ROOT / "missions" / "example.toml"
FAR_FACTOR = 4.0
"""The "seen at any distance" column counts views up to this many times d from a face."""
SIZES = (10_000, 100_000, 1_000_000)
QUICK_SIZES = (10_000, 30_000)
LKH_MAX_VIEWS = 2000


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
    ("flight_min", "flight min", "min"),
    ("missions", "missions", ""),
    ("plan_s", "planning s", "min"),
    ("kappa_t", ">= t views %", "max"),
    ("q_star", "Q >= Q* %", "max"),
    ("reconstructable", "reconstructable %", "max"),
    ("far_t", f">= t views within {FAR_FACTOR:g} d %", "max"),
]


# ----------------------------------------------------------------------------- scenes


def shared_scenes() -> list[Path]:
    """The real meshes (``scene.ply``) of the shared scenes folder, wherever it is."""
    for base in (ROOT.parent / "shared", ROOT.parents[1] / "shared", ROOT / "shared"):
        if (base / "scenes").is_dir():
            return sorted((base / "scenes").glob("*/scene.ply"))
    return []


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


HOMES = {"tiny": [-15.0, -15.0, 0.0]}
"""Homes of the scenes built here (the tiny site's corner of its ground patch)."""


def write_config_toml(cfg: cfgmod.Config, path: Path) -> Path:
    """The config as TOML (for the CLI stages of the loop); unset (None) keys left out."""

    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = []
    for section, keys in cfgmod.config_to_dict(cfg).items():
        lines.append(f"[{section}]")
        lines += [f"{k} = {value(v)}" for k, v in keys.items() if v is not None]
    path.write_text("\n".join(lines) + "\n")
    cfgmod.load_config(path)  # it must read back
    return path


def home_for(mesh_path: Path, synthetic: bool) -> list[float]:
    """Home: the synthetic sites' take-off pad (origin), else 10 m off the SW corner; z on
    the ground below it (the mesh, where a ray down hits it)."""
    mesh = trimesh.load(mesh_path, force="mesh")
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
        importlib.util.find_spec(m) is not None for m in ("avr_mission.render", "avr_mission.recon")
    )


def loop_metrics(plan_dir: Path, scene: Path, cfg_path: Path, out: Path) -> dict[str, Any]:
    """fly (photos) -> reconstruct -> evaluate for one plan, through the contract's commands;
    returns metrics.json plus the report's registered images."""
    from avr_mission.cli import main

    visit, recon, ev = out / "visit1", out / "recon", out / "eval"
    missions = sorted(plan_dir.glob("mission*.plan"))
    if len(missions) != 1:
        raise AvrMissionError(f"{plan_dir}: {len(missions)} missions; the loop flies one")
    steps = [
        ["fly", str(missions[0]), "--sitl", "--config", str(cfg_path), "--log",
         str(visit / "flight.mcap"), "--scene", str(scene), "--no-progress"],
        ["reconstruct", str(visit), "--out", str(recon)],
        ["evaluate", str(recon), "--truth", str(scene), "--out", str(ev)],
    ]  # fmt: skip
    for argv in steps:
        if main(argv) != 0:
            raise AvrMissionError(f"'avr-mission {' '.join(argv[:2])}' failed")
    metrics = json.loads((ev / "metrics.json").read_text())
    report = json.loads((recon / "report.json").read_text())
    metrics["images_registered"] = report.get("images_registered")
    metrics["model"] = report.get("model")
    return metrics


def far_share(result: Any, cfg: cfgmod.Config) -> float:
    """Area share of faces seen by >= t views within FAR_FACTOR d (any distance up to it)."""
    from avr_mission.plan.pipeline import resolved_params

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
    return Row(method, values=values), result


def run_scene(
    name: str, mesh: Path, synthetic: bool, cfg0: cfgmod.Config, methods: list[str], work: Path
) -> dict[str, Any]:
    """Every method on one scene at our photo count, and the tour comparison."""
    home = HOMES.get(name) or home_for(mesh, synthetic)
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
    if loop_stages_available():
        cfg_path = write_config_toml(cfg, work / name / "config.toml")
        for row in rows:
            if row.ok:
                try:
                    row.values.update(
                        loop_metrics(
                            work / name / row.method,
                            mesh,
                            cfg_path,
                            work / name / "loop" / row.method,
                        )
                    )
                except AvrMissionError as exc:
                    row.values["loop_error"] = str(exc)
    out = {
        "scene": name,
        "mesh": str(mesh),
        "home_enu_m": list(cfg.site.home_enu_m),
        "target_views": target,
        "rows": [{"method": r.method, "ok": r.ok, "error": r.error, **r.values} for r in rows],
        "tour": tour_row,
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
            res = plan_to_dir(path, cfg, Path(tmp) / "out", plot=False)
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
    extra = sorted(
        {k for r in rows for k, v in r.items() if k.startswith(("accuracy", "completeness",
         "f_score", "depth", "pixel", "images_registered", "model"))}
    )  # fmt: skip
    cols += [(k, k.replace("_", " "), "") for k in extra]
    best: dict[str, float] = {}
    for key, _, how in cols:
        vals = [r[key] for r in rows if r.get("ok") and isinstance(r.get(key), (int, float))]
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

    keys = [("kappa_t", ">= t views %"), ("q_star", "Q >= Q* %"),
            ("far_t", f">= t views within {FAR_FACTOR:g} d %"), ("path_m", "path m")]  # fmt: skip
    methods = [m for m in METHODS if any(r["method"] == m for s in results for r in s["rows"])]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.2 * len(keys), 3.6))
    width = 0.8 / max(len(methods), 1)
    for ax, (key, title) in zip(axes, keys, strict=True):
        for k, m in enumerate(methods):
            vals = []
            for s in results:
                r = next((r for r in s["rows"] if r["method"] == m and r.get("ok")), None)
                vals.append(float(r[key]) if r is not None else 0.0)
            ax.bar(np.arange(len(results)) + k * width, vals, width, label=m)
        ax.set_xticks(np.arange(len(results)) + 0.4 - width / 2)
        ax.set_xticklabels([s["scene"] for s in results], rotation=30, ha="right")
        ax.set_title(title)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_doc(
    results: list[dict[str, Any]], sizes: list[dict[str, Any]], doc: Path, argv: list[str]
) -> None:
    plot_path = doc.parent / "benchmark_metrics.png"
    if results:
        plot(results, plot_path)
    lines = [
        "# Benchmark: ours against the baselines at equal photo count",
        "",
        f"`python tools/benchmark.py {' '.join(argv)}`, "
        + time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "",
        f"Hardware: {hardware()}. The machine was shared with other developers' builds and tests "
        "while this ran: planning times are inflated and vary from run to run.",
        "",
        "Config: `missions/example.toml` for every scene; only home changes. Every baseline is "
        "scaled to our photo count (within 5 %, or the table says NO and why). Best in each "
        "column in bold. Shares are of the proxy's area.",
        "",
    ]
    if not loop_stages_available():
        lines += [
            "The reconstruction columns (images registered, accuracy, completeness, F-score, "
            "depth error, pixel completeness, sparse/dense) and 'ours after visit 2 / visit 3' "
            "need the closed loop (render, reconstruct, evaluate, next), which is not in this "
            "build: they are left out, not estimated.",
            "",
        ]
    for res in results:
        lines += [f"## {res['scene']}", "", f"`{res['mesh']}`, home {res['home_enu_m']}, "
                  f"target {res['target_views']} photos", ""]  # fmt: skip
        lines += [*scene_table(res), ""]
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
    lines += ["", "Planning time against proxy size (ours, end to end without plot; the village "
              "scene refined):", "", "| faces | views | planning s | l_f / LB |",
              "|---:|---:|---:|---:|"]  # fmt: skip
    lines += [
        f"| {s['faces']:,} | {s['views']} | {s['plan_s']:.1f} | {s['ratio']:.2f} |" for s in sizes
    ]
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text("\n".join(lines) + "\n")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("meshes", nargs="*", type=Path, help="more scenes (PLY, ENU metres, z up)")
    ap.add_argument("--quick", action="store_true", help="tiny site and small sizes only")
    ap.add_argument("--methods", default=",".join(METHODS), help="comma-separated methods")
    ap.add_argument("--sizes", default="", help="proxy sizes (faces), comma-separated")
    ap.add_argument("--seed", type=int, default=0, help="planning.seed for every method")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "benchmark", help="work folder")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "benchmark.md")
    args = ap.parse_args(argv)
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        ap.error(f"unknown methods {unknown}; choose from {', '.join(METHODS)}")
    cfg0 = cfgmod.replace(cfgmod.load_config(CONFIG), "planning", seed=args.seed)
    args.out.mkdir(parents=True, exist_ok=True)
    scenes: list[tuple[str, Path, bool]] = [("tiny", tiny_site(args.out / "tiny.ply"), True)]
    if not args.quick:
        scenes += [(p.stem, p, True) for p in sorted((ROOT / "missions" / "scenes").glob("*.ply"))]
        scenes += [(p.parent.name, p, False) for p in shared_scenes()]
    scenes += [(p.stem, p, False) for p in args.meshes]
    results = []
    for name, mesh, synthetic in scenes:
        sys.stderr.write(f"scene {name} ...\n")
        results.append(run_scene(name, mesh, synthetic, cfg0, methods, args.out))
        write_doc(results, [], args.doc, argv)  # partial results survive an interruption
    if args.sizes:
        sizes = tuple(int(s) for s in args.sizes.split(","))
    else:
        sizes = QUICK_SIZES if args.quick else SIZES
    scaling = run_sizes(sizes, cfg0, args.out)
    write_doc(results, scaling, args.doc, argv)
    sys.stdout.write(args.doc.read_text())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
