#!/usr/bin/env bash
# The main job, from a fresh clone: install, then run the whole loop in simulation on the
# bundled gas station (avr-mission demo): survey -> fly (photos rendered) -> reconstruct ->
# AVR plan on the proxy -> fly -> reconstruct -> next visit -> fly -> reconstruct -> evaluate.
# Everything is written under out/demo/ (report.md, plots, one folder per stage).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/bootstrap.sh
export MAVLINK20=1 MPLBACKEND=Agg
exec .venv/bin/avr-mission demo --out out/demo "$@"
