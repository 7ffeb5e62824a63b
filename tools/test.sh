#!/usr/bin/env bash
# The whole test suite: lint (ruff), format check, type check (mypy), import contracts
# (lint-imports), then pytest (all tests, the slow end-to-end flights included), one test file
# per worker process: AVR_TEST_WORKERS of them (default 2, one per core here; 0 runs in this
# process), the longest files first (tests/conftest.py; xdist would otherwise start the files with
# the most tests first and end on the one-test quick benchmark). Pass extra pytest arguments,
# e.g. -m "not slow".
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/bootstrap.sh
export MAVLINK20=1 MPLBACKEND=Agg
echo "== ruff"
.venv/bin/ruff check avr_mission tests tools
.venv/bin/ruff format --check avr_mission tests tools
echo "== mypy"
.venv/bin/mypy avr_mission
echo "== import contracts (pyproject.toml [tool.importlinter])"
.venv/bin/lint-imports
echo "== pytest"
.venv/bin/python -m pytest --durations=30 -n "${AVR_TEST_WORKERS:-2}" --dist loadfile \
    --no-loadscope-reorder "$@"
