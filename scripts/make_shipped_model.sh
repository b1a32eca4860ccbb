#!/usr/bin/env bash
# Regenerate the shipped small RACCT checkpoint under testdata/models/racct-small
# with the project's own examples and fixed seeds, in the `nti` recipe
# (nti::experiment::Recipe::nti, chosen on the validation seeds; docs/policy.md):
#   collect_demos (experienced operator, the demonstration seeds 1..N) -> the paper's
#   force filter (70 % of the safety thresholds) -> train_racct (small RACCT, recipe nti,
#   training seed 2) -> the recipe's two DAgger rounds (each: 80 rollouts of the latest
#   policy on demonstration-set phantoms 10 001.., the steady experienced operator
#   labelling every step with a correction towards its plan and its label executed on
#   half of the steps, every rollout added unfiltered, retrained from scratch;
#   nti::experiment::train_with_takeovers, RoundKind::Dagger) -> of the three models (the
#   first training and the two rounds) the one with the most successes in 20 closed-loop
#   trials on the validation seeds (nti::experiment::Selection). The same
#   demonstrations, filter, recipe and seed as the RACCT row of
#   `evaluate --train-seeds 0,1,2` for training seed 2, and as the policy_study chain
#   `dagbc-s2` (docs/policy.md, thirteenth sitting). Seed 2 is the best of the recipe's
#   training seeds 0, 1, 2 on the validation seeds (round 2: 20/20 on 20 trials, 59/60
#   on 60; seeds 0 and 1: 19 and 58 each). Under the ninth sitting's recipe it was seed 1.
# Usage: scripts/make_shipped_model.sh [EPISODES] [STEPS] [OUT] [SEED]
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-80}
steps=${2:-2000}
out=${3:-testdata/models/racct-small}
seed=${4:-2}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cargo run --release --example collect_demos -- --out "$work/demos" --operator experienced --episodes "$episodes" --seed 1
cargo run --release --example filter_demos -- "$work/demos" --fraction 0.7
rm -rf "$out"
cargo run --release --example train_racct -- --data "$work/demos" --out "$out" \
  --variant racct --preset small --recipe nti --steps "$steps" --seed "$seed" --filter-fraction 0.7
# Keep what loading needs (weights, config, statistics).
rm -rf "$out/checkpoints" "$out/optimizer.safetensors" "$out/train_state.json" "$out/takeover-work"
ls -la "$out"
