"""tools/benchmark.py --quick runs end to end on the tiny site: plans, the whole loop (fly,
render, reconstruct, evaluate), the paper's visits 2 and 3 after the zig-zag, the tour section
and the sizes."""

from __future__ import annotations

import json
import shutil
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
        "zigzag",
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
    # ours and the zig-zag (visit 1 of the paper's protocol) only, to keep the suite short:
    # the other baselines' plans, equal counts and flights are tested in test_methods, and
    # their loop rows run through the same loop_metrics
    assert set(rows) == {"avr", "zigzag", "ours, visit 2", "ours, visit 3"}
    target = rows["avr"]["photos"]
    assert res["target_views"] == target == 30  # --quick's view budget
    # the plan was flown, its photos rendered, reconstructed and judged against the truth
    assert res["loop"] is True
    for m in ("avr", "zigzag"):
        r = rows[m]
        assert "loop_error" not in r, r.get("loop_error")
        assert (
            r["photos_taken"] >= 0.9 * r["photos"] and r["images_registered"] >= 0.5 * r["photos"]
        )
        assert 0.0 < r["completeness_pct"] <= 100.0 and r["accuracy_median_mm"] > 0.0
        assert r["depth_error_mean_mm"] > 0.0 and r["model"] in {"sparse", "dense"}
        # planned on the truth: no photo came within the clearance of it (2 m; the vehicle's
        # position error on top)
        assert r["closest_photo_m"] > 1.0, r
        # flown take-off to landing, against the mission's estimate (retakes on top)
        assert 0.8 * r["flight_min"] <= r["flown_min"] <= 1.6 * r["flight_min"], r
    # visit 2: ours planned on the zig-zag's reconstruction, reconstructed with it
    v2, v3 = rows["ours, visit 2"], rows["ours, visit 3"]
    assert "loop_error" not in v2, v2.get("loop_error")
    assert v2["photos"] > rows["zigzag"]["photos"]
    assert v2["photos_taken"] > rows["zigzag"]["photos_taken"]
    assert "kappa_t" not in v2  # its quality shares would be of the zig-zag's proxy
    assert (tmp_path / "work" / "tiny" / "visit2" / "plan.json").is_file()
    # visit 3: the next visit on visits 1 and 2, or the loop says it converged
    assert "loop_error" not in v3 or "converged" in v3["loop_error"], v3
    if "loop_error" not in v3:
        assert v3["photos"] > v2["photos"] and v3["photos_taken"] > v2["photos_taken"]
    text = doc.read_text()
    assert "| avr (ours) |" in text and "**" in text  # best of each column marked
    assert "Quick run (--quick): planning.view_budget = 30" in text
    assert "## Tour" in text and "| faces |" in text
    assert (tmp_path / "benchmark_metrics.png").stat().st_size > 1000
    t = res["tour"]
    assert t["ours_m"] <= t["paper_m"] + 1e-6 and t["ratio"] >= 1.0

    # --resume reuses a row only where its flight log holds today's planned photos and home,
    # after the same earlier visits
    sys.path.insert(0, str(ROOT / "tools"))
    import benchmark

    site = tmp_path / "work" / "tiny"
    zz = sorted((site / "zigzag").glob("mission*.plan"))
    again = benchmark.reused_loop(site / "loop" / "zigzag", zz, [], site / "truth.ply")
    assert again is not None and again["completeness_pct"] == rows["zigzag"]["completeness_pct"]
    assert again["closest_photo_m"] == rows["zigzag"]["closest_photo_m"]
    moved = json.loads(zz[0].read_text())
    moved["mission"]["plannedHomePosition"][2] += 1.0
    (tmp_path / "moved.plan").write_text(json.dumps(moved))
    assert (
        benchmark.reused_loop(
            site / "loop" / "zigzag", [tmp_path / "moved.plan"], [], site / "truth.ply"
        )
        is None
    )
    # --rejudge reconstructs again from a flight only where it flew today's mission
    flown = site / "loop" / "zigzag" / "zigzag"
    assert benchmark.flown_as_planned(flown, zz[0])
    assert not benchmark.flown_as_planned(flown, tmp_path / "moved.plan")
    # a later flight into the folder, stopped before its photos were rendered, leaves its log
    # beside the photos of the earlier one: those are not this log's
    refly = tmp_path / "refly"
    shutil.copytree(flown, refly)
    with (refly / "flight.mcap").open("ab") as log:
        log.write(b"\0")
    assert not benchmark.flown_as_planned(refly, zz[0])
    v2 = sorted((site / "visit2").glob("mission*.plan"))
    assert (
        benchmark.reused_loop(site / "loop" / "visit2", v2, [], site / "truth.ply") is None
    )  # not after visit 1
    first = [Path(v) for v in again["_visits"]]
    assert (
        benchmark.reused_loop(site / "loop" / "visit2", v2, first, site / "truth.ply") is not None
    )

    # the doc's results are kept beside it: --collect writes the same tables from them alone
    again = tmp_path / "again.md"
    run = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "benchmark.py"), "--collect",
         str(tmp_path / "benchmark.json"), "--doc", str(again)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-3000:]
    first = text.splitlines()
    second = again.read_text().replace("again_metrics.png", "benchmark_metrics.png").splitlines()
    assert first[3:] == second[3:] and "--collect" in second[2]  # all but the command line
    assert (tmp_path / "again_metrics.png").stat().st_size > 1000
