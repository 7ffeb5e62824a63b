"""``avr-mission reconstruct`` and ``avr-mission evaluate``: thin typer commands over the stages."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

console = Console(soft_wrap=True)  # paths left whole, as avr_mission.cli.console


def _models(parts: list[dict[str, Any]]) -> str:
    """'2 (64 + 19 photos), 1 dropped': the mapper's models kept and joined."""
    kept = [str(p["images"]) for p in parts if p["kept"]]
    text = f"{len(kept)} ({' + '.join(kept)} photos)"
    dropped = len(parts) - len(kept)
    return text + (f", {dropped} dropped" if dropped else "")


def _fmt(v: object, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec) if isinstance(v, float) else str(v)


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{v * 100:.1f} %"


def _tiled(
    visits: list[Path],
    out: Path,
    cfg: Any,
    plan: Path,
    mesh: str | None,
    area: Path | None,
    from_recon: Path | None,
    resume: bool,
    sparse: bool,
) -> Any:
    """``reconstruct --tiles``: the partitions on Dask with a bar counting those done."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from avr_mission.errors import ConfigError
    from avr_mission.recon.tiles import reconstruct_tiled

    if from_recon is not None or resume:
        raise ConfigError(
            "--tiles: --from and --resume are for a reconstruction in one piece; "
            "reconstruct every visit of the tiled site again with --tiles"
        )
    err = Console(stderr=True, soft_wrap=True)
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn())
    with Progress(*columns, TimeElapsedColumn(), console=err, transient=True) as bar:
        task = bar.add_task("partitions", total=None)

        def report(text: str, done: int, total: int) -> None:
            bar.update(task, description=text, completed=done, total=total)

        def notify(line: str) -> None:
            bar.console.print(line, highlight=False)

        return reconstruct_tiled(
            visits,
            out,
            cfg,
            plan,
            mesh_kind=mesh,
            area=area,
            progress=report,
            notify=notify,
            dense=False if sparse else None,
        )


def _tiles_table(t: dict[str, Any]) -> Table:
    """Per partition: photos, registered, models, time; per pair the shared camera centres."""
    table = Table(
        title=f"partitions (overlap {t['overlap_m']:g} m, {t['cluster']['scheduler']} cluster)"
    )
    for col in ("tile", "photos", "registered", "models", "points", "dense points", "s", "GiB"):
        table.add_column(col, justify="right")
    for p in t["partitions"]:
        table.add_row(
            p["tile"],
            str(p["photos"]),
            str(p["registered"]),
            _models(p["models"]),
            f"{p.get('points_owned', '-')} of {p['points']}",
            "-"
            if p.get("dense_points") is None
            else f"{p.get('dense_points_owned')} of {p['dense_points']}",
            _fmt(p["time_s"], ".1f"),
            _fmt(p["memory_peak_gib"], ".2f"),
        )
    gaps = [
        f"{a}-{b}: {q['registered_in_both']} shared, max {_fmt(q['centre_gap_max_m'], '.3f')} m"
        for q in t["pairs"]
        for a, b in [q["tiles"]]
    ]
    verdict = "agree" if t["centres_agree"] else "DO NOT agree"
    table.caption = (
        f"shared camera centres {verdict} (limit {t['centre_tolerance_m']:g} m): " + "; ".join(gaps)
    )
    return table


def register(app: typer.Typer) -> None:
    """Add ``reconstruct`` and ``evaluate`` to the CLI."""

    @app.command()
    def reconstruct(
        visits: Annotated[
            list[Path],
            typer.Argument(help="Visit folders (photos.json + photos/), in flight order."),
        ],
        out: Annotated[Path, typer.Option("--out", "-o", help="Reconstruction folder.")],
        from_recon: Annotated[
            Path | None,
            typer.Option(
                "--from",
                help="Earlier reconstruction of the first visits: its database is reused "
                "(their features are not extracted again, their pairs not matched again).",
            ),
        ] = None,
        config: Annotated[
            Path | None,
            typer.Option("--config", "-c", help="Mission config TOML (its recon table)."),
        ] = None,
        sparse: Annotated[
            bool,
            typer.Option(
                "--sparse",
                help="Stop at the sparse model (no depth maps, fusion or dense mesh).",
            ),
        ] = False,
        resume: Annotated[
            bool,
            typer.Option(
                "--resume",
                help="OUT holds this reconstruction already (e.g. an interrupted dense step): "
                "reuse its sparse model and finished depth maps.",
            ),
        ] = False,
        mesh: Annotated[
            str | None,
            typer.Option(
                "--mesh", help="Proxy surface: heightfield, poisson or auto (recon.mesh)."
            ),
        ] = None,
        area: Annotated[
            Path | None,
            typer.Option(
                "--area",
                help="The site's polygon (GeoJSON or KML): the proxy keeps only the faces over it.",
            ),
        ] = None,
        tiles: Annotated[
            Path | None,
            typer.Option(
                "--tiles",
                help="The site's tiled plan (PLAN_OUT/plan.json): reconstruct the photos per "
                "tile (core + tiles.recon_overlap_m) on Dask and merge them into one model.",
            ),
        ] = None,
        jobs: Annotated[
            int | None,
            typer.Option("--jobs", "-j", help="With --tiles: partitions at once (tiles.jobs)."),
        ] = None,
        scheduler: Annotated[
            str | None,
            typer.Option(
                "--scheduler",
                help="With --tiles: reconstruct on the running Dask cluster at this address "
                "(tcp://HOST:8786; cluster.scheduler); default: an embedded local cluster.",
            ),
        ] = None,
    ) -> None:
        """Reconstruct visits with pycolmap (SIFT, spatial matching, mapping, every model aligned to ENU by its logged positions and joined; then depth maps, fusion and a dense mesh); write the COLMAP model, points.ply, dense/points.ply, dense/mesh.ply, proxy.ply and report.json. With --tiles, a tiled site per tile on Dask (dense on each worker unless --sparse), merged tile by tile into the site's files."""  # noqa: E501
        from avr_mission import config as cfgmod
        from avr_mission.errors import ConfigError
        from avr_mission.recon.reconstruct import reconstruct as run

        if mesh not in (None, "heightfield", "poisson", "auto"):
            raise ConfigError(f"--mesh {mesh}: give heightfield, poisson or auto")
        cfg = cfgmod.load_config(config)
        if jobs is not None:
            cfg = cfgmod.replace(cfg, "tiles", jobs=jobs)
        if scheduler is not None:
            cfg = cfgmod.replace(cfg, "cluster", scheduler=scheduler)
        result: Any
        if tiles is not None:
            result = _tiled(visits, out, cfg, tiles, mesh, area, from_recon, resume, sparse)
        else:
            if jobs is not None or scheduler is not None:
                raise ConfigError("--jobs and --scheduler reconstruct tiles: give --tiles too")
            result = run(
                visits,
                out,
                cfg,
                from_recon=from_recon,
                dense=False if sparse else None,
                mesh_kind=mesh,
                progress=True,
                area=area,
                resume=resume,
            )
        r = result.report
        table = Table(title=f"reconstruction: {out}")
        table.add_column("")
        table.add_column("value", justify="right")
        rows = [
            ("model", r["model"].upper()),
            ("photos registered", f"{r['images_registered']} / {r['images_total']}"),
            ("models joined", _models(r.get("models", []))),
            ("photos extracted now", str(r["images_extracted"])),
            ("image pairs matched", str(r["image_pairs_matched"])),
            ("points", str(r["points"])),
            ("mean track length", _fmt(r["track_length_mean"])),
            ("mean reprojection error px", _fmt(r["reprojection_error_px_mean"], ".3f")),
            ("camera centres vs logged, RMS m", _fmt(r["align_rms_m"], ".3f")),
            ("proxy", r["proxy"]),
        ]
        d = r.get("dense")
        if d:
            rows += [
                ("dense method", d["method"]),
                (
                    "depth maps / photos",
                    f"{d['depth_maps']} / {d['images']} ({d['images_without_partner']} without "
                    f"a partner, {d['depth_maps_reused']} reused)",
                ),
                ("depth map size px", "x".join(str(v) for v in d["depth_map_size_px"])),
                ("dense points", str(d["points"])),
                ("dense mesh faces", str(d["mesh_faces"])),
            ]
        rows += [(f"time {k} s", f"{v:.1f}") for k, v in r["times_s"].items()]
        for row in rows:
            table.add_row(*row)
        table.caption = "files: " + ", ".join(str(p.relative_to(out)) for p in result.files)
        console.print(table)
        if "tiles" in r:
            console.print(_tiles_table(r["tiles"]))
        for warning in r.get("warnings", []):
            console.print(f"[bold yellow]warning[/]: {warning}")
        if r["model"] == "sparse":
            why = result.dense_skipped or "--sparse was given (or recon.dense is false)"
            console.print(f"[bold yellow]the model is SPARSE[/] (SfM points only): {why}")

    @app.command()
    def evaluate(
        recon: Annotated[Path, typer.Argument(help="Reconstruction folder (reconstruct --out).")],
        truth: Annotated[
            Path, typer.Option("--truth", help="True mesh (PLY, OBJ, STL, GLB), ENU metres.")
        ],
        out: Annotated[Path, typer.Option("--out", "-o", help="Evaluation folder.")],
        config: Annotated[
            Path | None,
            typer.Option("--config", "-c", help="Mission config TOML (its evaluate table)."),
        ] = None,
        tau_m: Annotated[
            float | None, typer.Option("--tau", help="Override evaluate.tau_m (metres).")
        ] = None,
        no_plot: Annotated[bool, typer.Option("--no-plot", help="Skip the PNG plots.")] = False,
    ) -> None:
        """Accuracy, completeness, F-score, depth error and pixel completeness of a reconstruction against the true mesh; write metrics.json and PNG plots."""  # noqa: E501
        from avr_mission import config as cfgmod
        from avr_mission.recon.evaluate import evaluate as run

        cfg = cfgmod.load_config(config)
        if tau_m is not None:
            cfg = cfgmod.replace(cfg, "evaluate", tau_m=tau_m)
        m = run(recon, truth, out, cfg, plot=not no_plot)
        acc, dep = m["accuracy_mm"], m["depth_error_mm"]
        tau_mm = m["tau_m"] * 1000
        table = Table(title=f"evaluation of {recon} ({m['model'].upper()} model)")
        table.add_column("")
        table.add_column("value", justify="right")
        for row in (
            ("points", str(m["points"])),
            (
                "accuracy mean / median / p90 mm",
                " / ".join(_fmt(acc[k], ".1f") for k in ("mean", "median", "p90")),
            ),
            (f"precision at {tau_mm:.0f} mm", _pct(m["precision"])),
            (
                f"completeness at {tau_mm:.0f} mm (observed surface)",
                _pct(m["completeness_observed"]),
            ),
            (f"completeness at {tau_mm:.0f} mm (whole true mesh)", _pct(m["completeness"])),
            (f"F-score at {tau_mm:.0f} mm", _pct(m["f_score"])),
            (
                "depth error mean / std mm",
                f"{_fmt(dep['mean'], '.1f')} / {_fmt(dep['std'], '.1f')}",
            ),
            ("pixel completeness", _pct(m["pixel_completeness"])),
        ):
            table.add_row(*row)
        d = m.get("dense")
        if d:
            table.add_section()
            dacc, ddep = d["accuracy_mm"], d["depth_error_mm"]
            table.add_row("DENSE points", str(d["points"]))
            table.add_row(
                "dense accuracy mean / median / p90 mm",
                " / ".join(_fmt(dacc[k], ".1f") for k in ("mean", "median", "p90")),
            )
            for t in d["at_tau"]:
                table.add_row(
                    f"dense at {t['tau_m'] * 1000:.0f} mm: precision / completeness "
                    "(of what a camera can see) / F",
                    f"{_pct(t['precision'])} / {_pct(t['completeness'])} "
                    f"({_pct(t.get('completeness_visible'))}) / {_pct(t['f_score'])}",
                )
            placed = d.get("placement")
            if placed:
                dx, dy, dz = (1000 * x for x in placed["translation_m"])
                table.add_row(
                    "placement: the cloud's best-fit shift to the truth (GNSS error) mm",
                    f"{placed['offset_mm']:.0f} (east {dx:.0f}, north {dy:.0f}, up {dz:.0f})",
                )
                table.add_row(
                    "dense completeness with that shift removed (shape alone)",
                    " / ".join(
                        f"{_pct(t['completeness'])} at {t['tau_m'] * 1000:.0f} mm"
                        for t in placed["at_tau_placed"]
                    ),
                )
            table.add_row(
                "dense depth error mean / median / std mm (the cloud in every photo)",
                " / ".join(_fmt(ddep[k], ".1f") for k in ("mean", "median", "std")),
            )
            first_mm = d["pixel_completeness_at_tau"][0]["tau_m"] * 1000
            table.add_row(
                f"dense pixel completeness: within {first_mm:.0f} mm (with any depth)",
                f"{_pct(d['pixel_completeness'])} ({_pct(d['pixel_coverage'])})",
            )
            dmap = d["depth_map_error_mm"]
            table.add_row(
                "the depth maps alone: pixel completeness / error mean mm",
                f"{_pct(d['depth_map_pixel_completeness'])} / {_fmt(dmap['mean'], '.1f')}",
            )
            regions = d["regions"]
            for name in ("roof", "wall", "under_overhang", "ground", "underside"):
                r = regions[name]
                if not r["area_share"]:
                    continue
                table.add_row(
                    f"missing at {regions['tau_m'] * 1000:.0f} mm: {name} "
                    f"({r['area_share'] * 100:.0f} % of the area)",
                    f"{_pct(r['missing'])} (unseen {_pct(r['missing_not_seen'])}, seen once "
                    f"{_pct(r['missing_seen_once'])}, no match "
                    f"{_pct(r['missing_seen_twice_no_dense_match'])})",
                )
        table.caption = f"files in {out}: metrics.json" + (
            "" if no_plot else ", accuracy.png, completeness.png, depth_error.png"
        )
        console.print(table)
        console.print(f"[bold yellow]{m['note']}[/]")
