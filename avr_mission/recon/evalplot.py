"""``evaluate``'s PNG plots: accuracy and depth-error histograms, a completeness map."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from avr_mission.fileio import atomic_open

MAP_SAMPLES = 60_000
"""At most this many surface samples are drawn on the completeness map."""


def _hist(ax: Any, values_mm: NDArray[np.float64], tau_mm: float, title: str, xlabel: str) -> None:
    if len(values_mm) == 0:
        ax.text(0.5, 0.5, "no samples", ha="center", va="center", transform=ax.transAxes)
        ax.set_title(title)
        return
    top = max(float(np.percentile(values_mm, 99)), tau_mm * 1.5, 1.0)
    ax.hist(np.clip(values_mm, 0, top), bins=80, color="#4477aa")
    ax.axvline(float(np.median(values_mm)), color="k", ls="--", label="median")
    ax.axvline(float(np.percentile(values_mm, 90)), color="k", ls=":", label="p90")
    if tau_mm > 0:
        ax.axvline(tau_mm, color="#cc3311", label="tau")
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("count")
    ax.legend()


def write_plots(
    folder: Path,
    metrics: dict[str, Any],
    dist_m: NDArray[np.float64],
    samples: NDArray[np.float64],
    covered: NDArray[np.bool_],
    seen: NDArray[np.bool_],
    depth_error_m: NDArray[np.float64],
) -> list[Path]:
    """``accuracy.png``, ``depth_error.png`` and ``completeness.png`` in ``folder``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tau_mm = float(metrics["tau_m"]) * 1000.0
    model = metrics["model"]
    written = []
    for name, values, title, xlabel in (
        (
            "accuracy.png",
            dist_m * 1000.0,
            f"{model} points: distance to the true surface",
            "distance, mm",
        ),
        (
            "depth_error.png",
            depth_error_m * 1000.0,
            f"{model} depth vs ground-truth depth maps",
            "|depth error|, mm",
        ),
    ):
        fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
        _hist(ax, values, tau_mm if name == "accuracy.png" else 0.0, title, xlabel)
        fig.tight_layout()
        with atomic_open(folder / name, "wb", encoding=None) as fh:
            fig.savefig(fh, format="png")
        plt.close(fig)
        written.append(folder / name)
    rng = np.random.default_rng(0)
    pick = rng.permutation(len(samples))[:MAP_SAMPLES]
    s, c, v = samples[pick], covered[pick], seen[pick]
    order = np.argsort(s[:, 2])  # draw low samples first, roofs on top
    s, c, v = s[order], c[order], v[order]
    colour = np.where(
        c[:, None],
        [[0.13, 0.6, 0.2]],
        np.where(v[:, None], [[0.85, 0.2, 0.1]], [[0.75, 0.75, 0.75]]),
    )
    fig, ax = plt.subplots(figsize=(7, 6.5), dpi=110)
    ax.scatter(s[:, 0], s[:, 1], c=colour, s=1.0, linewidths=0)
    ax.set_aspect("equal")
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    comp = metrics.get("completeness_observed")
    ax.set_title(
        f"completeness at tau = {tau_mm:.0f} mm: green within tau, red seen but missed, grey "
        f"unseen\n(observed {comp * 100 if comp is not None else float('nan'):.1f} %, "
        f"whole surface {metrics['completeness'] * 100:.1f} %)",
        fontsize=9,
    )
    fig.tight_layout()
    with atomic_open(folder / "completeness.png", "wb", encoding=None) as fh:
        fig.savefig(fh, format="png")
    plt.close(fig)
    written.append(folder / "completeness.png")
    return written
