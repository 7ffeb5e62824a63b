"""tools/benchmark.py --quick runs end to end on the tiny site: plans, the whole loop (fly,
render, reconstruct, evaluate, next visit), the tour section and the sizes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.slow, pytest.mark.timeout(900)]


def test_benchmark_quick(tmp_path: Path) -> None:
    doc = tmp_path / "benchmark.md"
    cmd = [
        sys.executable,
        str(ROOT / "tools" / "benchmark.py"),
        "--quick",
        "--methods",
        "avr",
        "--sizes",
        "3000",
        "--out",
        str(tmp_path / "work"),
        "--doc",
        str(doc),
    ]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=850, check=False)
    assert run.returncode == 0, run.stderr[-3000:]
    res = json.loads((tmp_path / "work" / "tiny" / "results.json").read_text())
    rows = {r["method"]: r for r in res["rows"]}
    # ours only, to keep the suite short: the baselines' plans, equal counts and flights are
    # tested in test_methods, and their loop rows run through the same loop_metrics
    assert set(rows) == {"avr", "avr + next visit"}
    target = rows["avr"]["photos"]
    assert res["target_views"] == target == 30  # --quick's view budget
    # the plan was flown, its photos rendered, reconstructed and judged against the truth
    assert res["loop"] is True
    for m in ("avr",):
        r = rows[m]
        assert "loop_error" not in r, r.get("loop_error")
        assert (
            r["photos_taken"] >= 0.9 * r["photos"] and r["images_registered"] >= 0.5 * r["photos"]
        )
        assert 0.0 < r["completeness_pct"] <= 100.0 and r["accuracy_median_mm"] > 0.0
        assert r["depth_error_mean_mm"] > 0.0 and r["model"] in {"sparse", "dense"}
    nxt = rows["avr + next visit"]
    assert "loop_error" not in nxt or "converged" in nxt["loop_error"], nxt
    if "loop_error" not in nxt:  # a next visit flew: more photos, all reconstructed together
        assert nxt["photos"] > target and nxt["photos_taken"] > rows["avr"]["photos_taken"]
    text = doc.read_text()
    assert "| avr (ours) |" in text and "**" in text  # best of each column marked
    assert "Quick run (--quick): planning.view_budget = 30" in text
    assert "## Tour" in text and "| faces |" in text
    assert (tmp_path / "benchmark_metrics.png").stat().st_size > 1000
    t = res["tour"]
    assert t["ours_m"] <= t["paper_m"] + 1e-6 and t["ratio"] >= 1.0
