#!/usr/bin/env bash
# The main job on the bundled example, from a fresh clone: install, plan the village scene,
# fly every mission against the simulated PX4 vehicle, and replay the flight logs.
# Everything is written under out/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/bootstrap.sh
export MAVLINK20=1 MPLBACKEND=Agg
out=out/demo
rm -rf "$out"
avr=.venv/bin/avr-mission
echo "== plan"
$avr plan missions/scenes/village.ply --config missions/example.toml --out "$out/plan"
echo "== fly (simulated PX4 vehicle, $(ls "$out"/plan/mission*.plan | wc -l) mission(s))"
for mission in "$out"/plan/mission*.plan; do
  name=$(basename "$mission" .plan)
  $avr fly "$mission" --sitl builtin --config missions/example.toml --speed-factor 20 \
    --no-progress --log "$out/$name.mcap"
  echo "== replay $name"
  $avr replay "$out/$name.mcap" --out "$out/$name-replay"
done
echo "demo written to $out/"
