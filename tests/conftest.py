"""The suite's order: the longest test files first, so that the workers of ``-n N --dist
loadfile --no-loadscope-reorder`` (tools/test.sh) do not end on one long file while the others
sit idle (without that flag xdist starts the files with the most tests first, and the one-test
quick benchmark came last)."""

from __future__ import annotations

import pytest

LONGEST_FIRST = (
    "test_benchmark.py",
    "test_flight_px4_calibrated.py",
    "test_methods.py",
    "test_dense.py",
    "test_flight_sim.py",
    "test_flight_cli.py",
    "test_recon_tiles.py",
    "test_recon.py",
    "test_dask_cluster.py",
    "test_matchability.py",
    "test_loop_end_to_end.py",
    "test_repair.py",
    "test_recon_models.py",
    "test_tiles_failure.py",
    "test_tiles.py",
)
"""Test files by their time in the suite, longest first (measured with ``--durations=0`` on the
two-core machine, 2026-12-25: 290 s down to 33 s); the others follow in their own order."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    rank = {name: k for k, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: in-file order kept
