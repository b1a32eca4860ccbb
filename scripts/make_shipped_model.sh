#!/usr/bin/env bash
# Regenerate the shipped small RACCT checkpoint under testdata/models/racct-small
# with the project's own examples and fixed seeds:
#   collect_demos (experienced operator, seeds 1..N) -> the paper's force filter (70 % of
#   the safety thresholds) -> train_racct (small RACCT, seed 0).
# The same demonstrations, filter, steps and seed as the RACCT row of `evaluate`.
# Usage: scripts/make_shipped_model.sh [EPISODES] [STEPS]
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-40}
steps=${2:-2000}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cargo run --release --example collect_demos -- --out "$work/demos" --operator experienced --episodes "$episodes" --seed 1
cargo run --release --example filter_demos -- "$work/demos" --fraction 0.7
rm -rf testdata/models/racct-small
cargo run --release --example train_racct -- --data "$work/demos" --out testdata/models/racct-small \
  --variant racct --preset small --steps "$steps" --seed 0 --filter-fraction 0.7
# Keep what loading needs (weights, config, statistics) and the loss curve.
rm -rf testdata/models/racct-small/checkpoints testdata/models/racct-small/optimizer.safetensors \
  testdata/models/racct-small/train_state.json
ls -la testdata/models/racct-small
