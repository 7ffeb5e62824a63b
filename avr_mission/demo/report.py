"""The demo's ``report.md`` and its plots.

- ``quality.png``: completeness, precision and F-score (``evaluate``) and the photos
  registered, per visit; and the quality model's shares of the visible proxy area per visit
  (the last ``next`` run's table).
- ``coverage.png``: the true surface, top and side views, coloured by whether a reconstructed
  point lies within tau after each visit.
- ``flights.png``: the three flown tracks and their photos over the true model.
- ``photos.png``: sample photos of every visit.
- ``meshes.png``: each visit's dense mesh coloured by its error against the truth
  (:mod:`avr_mission.demo.dense`, with the report's dense tables).
"""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from avr_mission.config import Config
from avr_mission.demo.dense import dense_section, plot_meshes
from avr_mission.fileio import atomic_write_text

if TYPE_CHECKING:
    from avr_mission.demo.pipeline import DemoRun

COLOURS = ("tab:blue", "tab:orange", "tab:green", "tab:red")
SAMPLES = 40_000
"""True-surface samples drawn in the coverage map."""


def write_report(run: DemoRun, cfg: Config, truth: Path) -> Path:
    """Write the plots and ``report.md`` into the demo folder; returns the report's path."""
    import matplotlib

    matplotlib.use("Agg")
    out = run.out
    from avr_mission import mesh as meshmod

    true_mesh = meshmod.load_mesh(truth)
    plots = [
        plot_quality(run, out / "quality.png"),
        plot_coverage(run, true_mesh, cfg.evaluate.tau_m, out / "coverage.png"),
        plot_flights(run, true_mesh, out / "flights.png"),
        plot_photos(run, out / "photos.png"),
    ]
    recons = [(f"visit {v['visit']}", Path(v["recon"])) for v in run.visits]
    if any((r / "dense" / "mesh.ply").is_file() for _, r in recons):
        plots.append(plot_meshes(recons, true_mesh, cfg.camera, out / "meshes.png"))
    text = report_markdown(run, cfg, [p.name for p in plots])
    return atomic_write_text(out / "report.md", text)


def _visit_kind(k: int) -> str:
    return {1: "survey", 2: "AVR plan on the survey's proxy"}.get(k, "next visit")


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f} %"


def _mm(v: float | None) -> str:
    return "-" if v is None else f"{v:.0f}"


def report_markdown(run: DemoRun, cfg: Config, plots: list[str]) -> str:
    """The report's text: what ran, how long, what each visit gave, where the files are."""
    lines = [
        "# avr-mission demo",
        "",
        f"The loop of Peng & Isler's adaptive view planning, in simulation, on `{run.scene}` "
        f"with the config `{run.config_path}`. The true mesh is used by the simulated camera "
        "(a photo rendered from it for every capture in the flight log) and by `evaluate` only; "
        "visit 2 is planned on the "
        "reconstruction of visit 1, visit 3 on the low-quality regions of the reconstruction "
        "of visits 1 and 2. Photos use a surface-attached detail texture (a simulation "
        "choice: the model's own texture is too coarse for SIFT). The simulated world has a "
        "flat ground under the model (the scene's `ground`); the truth `evaluate` measures is "
        "the model plus the ground within a few metres of it, and every proxy is cropped to "
        "the survey area (`reconstruct --area`), so the visits plan for the site.",
        "",
        "## Visits",
        "",
        "| visit | plan | photos (confirmed / planned) | registered / taken so far | points | "
        f"completeness at {cfg.evaluate.tau_m * 1000:.0f} mm | of the observed surface | "
        "precision | F-score | accuracy median / p90 mm |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for v in run.visits:
        m, r = v["metrics"], v["recon_report"]
        acc = m["accuracy_mm"]
        lines.append(
            f"| {v['visit']} | {_visit_kind(v['visit'])} | {v['photos_confirmed']} / "
            f"{v['photos_planned']} | {r['images_registered']} / {r['images_total']} | "
            f"{m['points']:,} | {_pct(m['completeness'])} | "
            f"{_pct(m['completeness_observed'])} | {_pct(m['precision'])} | "
            f"{_pct(m['f_score'])} | {_mm(acc['median'])} / {_mm(acc['p90'])} |"
        )
    comp = [v["metrics"]["completeness"] for v in run.visits]
    rising = all(b > a for a, b in itertools.pairwise(comp))
    lines += [
        "",
        f"Completeness {'rises with every visit' if rising else 'does NOT rise with every visit'}"
        f": {' -> '.join(_pct(c) for c in comp)}. These are the SfM points' figures; "
        + (
            "the dense model's are below."
            if run.visits[-1]["metrics"].get("dense")
            else "the model is SPARSE (`reconstruct --sparse` or `recon.dense = false`)."
        ),
        "",
        *dense_section(run.visits),
    ]
    if run.verdicts:
        last = run.verdicts[-1]
        lines += [
            "## The quality model on the last proxy (`next`)",
            "",
            "Shares of the visible proxy area under the photos taken up to each visit "
            "(|kappa| >= t, Q >= Q*, both, and with a pair inside the triangulation range):",
            "",
            "| visit | photos | so far | seen | >= t views | Q >= Q* | both | reconstructable |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for row in last["visits"]:
            lines.append(
                f"| {row['name']} | {row['photos']} | {row['photos_so_far']} | "
                f"{_pct(row['share_seen'])} | {_pct(row['share_kappa_ge_t'])} | "
                f"{_pct(row['share_q_ge_qstar'])} | {_pct(row['share_ok'])} | "
                f"{_pct(row['share_reconstructable'])} |"
            )
        lines += [""]
        for i, verdict in enumerate(run.verdicts):
            when = "before visit 3" if i == 0 and len(run.verdicts) > 1 else "after the last visit"
            lines.append(f"- `next` {when}: **{verdict['status']}**: {verdict['reason']}")
            q = verdict.get("quality") or {}
            if "area_unobserved_m2" in q:
                lines.append(
                    f"  The proxy's frontier (no photo has seen into the space behind it): "
                    f"{q['area_unobserved_m2']:,.0f} m^2 of the {q['area_visible_m2']:,.0f} "
                    f"m^2 visible; thin support below {q['min_point_density_per_m2']:.0f} "
                    "points per m^2."
                )
        lines += [""]
    lines += [
        "## Time per stage",
        "",
        "| stage | s | output |",
        "|---|---|---|",
    ]
    for st in run.stages:
        lines.append(f"| {st['name']} | {st['seconds']:.1f} | `{st['path']}` |")
    total = sum(st["seconds"] for st in run.stages)
    lines += [f"| **all** | **{total:.1f}** | |", "", "## Plots", ""]
    lines += [f"![{p}]({p})" for p in plots]
    lines += [
        "",
        "## Where everything is",
        "",
        "- `planK/`: plan.json (or survey.json) and the mission files of visit K "
        "(`.plan`, `.waypoints`, `.kml`, `.kmz`); `plan3/next.json` and `visits.csv`: the "
        "low-quality regions and the verdict",
        "- `visitK/`: `flight.mcap` (the flight log), `photos/` (JPEG with EXIF/XMP), `truth/` "
        "(depth and face-id maps), `photos.json`, `flight-photos.mcap` (with photo previews "
        "for Foxglove)",
        "- `reconK/`: the COLMAP database and model (`sparse/0`), `points.ply`, `proxy.ply`, "
        "`report.json`",
        "- `evalK/`: `metrics.json` and the evaluation plots",
        "- `truth.ply`: the true mesh `evaluate` measures against",
        "",
    ]
    return "\n".join(lines)


def plot_quality(run: DemoRun, path: Path) -> Path:
    """Completeness, precision, F-score and photos registered per visit; model shares."""
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    ks = [v["visit"] for v in run.visits]
    for key, label in (
        ("completeness", "completeness (whole true mesh)"),
        ("completeness_observed", "completeness (observed surface)"),
        ("precision", "precision"),
        ("f_score", "F-score"),
    ):
        vals = [v["metrics"][key] or 0.0 for v in run.visits]
        ax1.plot(ks, [100 * x for x in vals], marker="o", label=label)
    ax1.set_xticks(ks)
    ax1.set_xlabel("visit")
    ax1.set_ylabel("%")
    ax1.set_ylim(0, 100)
    tau = run.visits[0]["metrics"]["tau_m"] * 1000 if run.visits else 0
    ax1.set_title(f"evaluate (tau = {tau:.0f} mm)")
    ax1.legend(fontsize=8)
    if run.verdicts:
        rows = run.verdicts[-1]["visits"]
        names = [r["name"] for r in rows]
        x = np.arange(len(rows))
        keys = ("share_seen", "share_kappa_ge_t", "share_q_ge_qstar", "share_reconstructable")
        for i, key in enumerate(keys):
            ax2.bar(x + (i - 1.5) * 0.2, [100 * r[key] for r in rows], 0.2, label=key[6:])
        ax2.set_xticks(x, names, fontsize=8)
        ax2.set_ylim(0, 100)
        ax2.set_ylabel("% of the visible proxy area")
        ax2.set_title("quality model on the last proxy (photos so far)")
        ax2.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _points(recon: Path) -> NDArray[np.float64]:
    from avr_mission.recon.points import read_points_ply

    return read_points_ply(recon / "points.ply")


def plot_coverage(run: DemoRun, true_mesh: trimesh.Trimesh, tau_m: float, path: Path) -> Path:
    """The true surface after each visit: green within tau of a point, red not."""
    import matplotlib.pyplot as plt

    samples, _ = trimesh.sample.sample_surface(true_mesh, SAMPLES, seed=0)
    n = max(len(run.visits), 1)
    fig, axes = plt.subplots(2, n, figsize=(4.5 * n, 8), squeeze=False)
    for i, v in enumerate(run.visits):
        gap, _ = cKDTree(_points(Path(v["recon"]))).query(samples, workers=-1)
        ok = gap <= tau_m
        colour = np.where(ok[:, None], [[0.1, 0.65, 0.2]], [[0.85, 0.15, 0.1]])
        top = np.argsort(samples[:, 2])  # higher samples drawn last (seen from above)
        axes[0, i].scatter(samples[top, 0], samples[top, 1], c=colour[top], s=0.3)
        axes[0, i].set_aspect("equal")
        axes[0, i].set_title(f"after visit {v['visit']}: {100 * ok.mean():.1f} % within tau")
        side = np.argsort(-samples[:, 1])  # seen from the south
        axes[1, i].scatter(samples[side, 0], samples[side, 2], c=colour[side], s=0.3)
        axes[1, i].set_aspect("equal")
        axes[1, i].set_title("from the south")
    fig.suptitle(f"true surface, green: a point within {tau_m * 1000:.0f} mm")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_flights(run: DemoRun, true_mesh: trimesh.Trimesh, path: Path) -> Path:
    """Every flown track and its photos over the true model, top view and 3D."""
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from avr_mission.flight.replay import load_timeline

    fig = plt.figure(figsize=(13, 6))
    ax1 = fig.add_subplot(1, 2, 1)
    ax2 = fig.add_subplot(1, 2, 2, projection="3d")
    tri = true_mesh.vertices[true_mesh.faces]
    ax1.tripcolor(
        true_mesh.vertices[:, 0],
        true_mesh.vertices[:, 1],
        true_mesh.faces,
        facecolors=tri[:, :, 2].mean(axis=1),
        cmap="Greys",
        alpha=0.6,
    )
    ax2.add_collection3d(Poly3DCollection(tri, facecolor="0.7", edgecolor="none", alpha=0.5))
    for v, colour in zip(run.visits, COLOURS, strict=False):
        tl = load_timeline(Path(v["visit_dir"]) / "flight.mcap")
        p, c = tl.position_enu_m, tl.capture_position_enu_m
        photos = json.loads((Path(v["visit_dir"]) / "photos.json").read_text())["photos"]
        label = f"visit {v['visit']} ({len(photos)} photos)"  # two capture reports per photo
        ax1.plot(p[:, 0], p[:, 1], color=colour, lw=0.8, label=label)
        ax1.scatter(c[:, 0], c[:, 1], color=colour, s=6)
        ax2.plot(p[:, 0], p[:, 1], p[:, 2], color=colour, lw=0.8)
        ax2.scatter(c[:, 0], c[:, 1], c[:, 2], color=colour, s=4)
    ax1.set_aspect("equal")
    ax1.set_xlabel("east (m)")
    ax1.set_ylabel("north (m)")
    ax1.legend(fontsize=8, loc="upper right")
    ax1.set_title("flights over the true model (top)")
    ax2.set_xlabel("east")
    ax2.set_ylabel("north")
    ax2.set_zlabel("up")
    lo, hi = true_mesh.bounds
    ax2.set_xlim(lo[0] - 15, hi[0] + 15)
    ax2.set_ylim(lo[1] - 15, hi[1] + 15)
    ax2.set_zlim(0, hi[2] + 15)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_photos(run: DemoRun, path: Path, per_visit: int = 3) -> Path:
    """``per_visit`` photos of every visit, evenly spread over its flight."""
    import matplotlib.pyplot as plt
    from PIL import Image

    n = max(len(run.visits), 1)
    fig, axes = plt.subplots(n, per_visit, figsize=(4 * per_visit, 3.2 * n), squeeze=False)
    for i, v in enumerate(run.visits):
        manifest = json.loads((Path(v["visit_dir"]) / "photos.json").read_text())
        photos: list[dict[str, Any]] = manifest["photos"]
        picks = np.linspace(0, len(photos) - 1, per_visit).round().astype(int)
        for j, ax in enumerate(axes[i]):
            ax.axis("off")
            if photos and j < len(picks):
                photo = photos[int(picks[j])]
                with Image.open(Path(v["visit_dir"]) / "photos" / photo["name"]) as im:
                    ax.imshow(np.asarray(im))
                pitch = photo.get("prior_pitch_deg")  # null where the log had no gimbal pitch
                aim = "pitch not logged" if pitch is None else f"pitch {pitch:.0f} deg"
                ax.set_title(f"visit {v['visit']}: {photo['name']} ({aim})", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path
