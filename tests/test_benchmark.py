"""tools/benchmark.py --quick runs end to end on the tiny site (plans, tour section, sizes)."""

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
        "--no-loop",
        "--methods",
        "avr,zigzag,uniform-grid",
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
    assert set(rows) == {"avr", "zigzag", "uniform-grid"}
    target = rows["avr"]["photos"]
    assert res["target_views"] == target
    for m in ("zigzag", "uniform-grid"):
        assert rows[m]["ok"] and abs(rows[m]["photos"] - target) <= 0.05 * target
        assert rows[m]["count_ok"] is True
    text = doc.read_text()
    assert "| avr (ours) |" in text and "**" in text  # best of each column marked
    assert "## Tour" in text and "left out, not estimated" in text
    assert (tmp_path / "benchmark_metrics.png").stat().st_size > 1000
    t = res["tour"]
    assert t["ours_m"] <= t["paper_m"] + 1e-6 and t["ratio"] >= 1.0
