#!/usr/bin/env bash
# Regenerate the shipped small RACCT checkpoint under testdata/models/racct-small
# with the project's own examples and fixed seeds:
#   collect_demos (experienced operator, the demonstration seeds 1..N) -> the paper's
#   force filter (70 % of the safety thresholds) -> train_racct (small RACCT, the `nti`
#   recipe's training, nti::experiment::Recipe::nti, training seed 2) -> two DAgger
#   rounds (each: 80 rollouts of the latest policy on demonstration-set phantoms
#   10 001.., the steady experienced operator labelling every step with a correction
#   towards its plan and its label executed on half of the steps, every rollout added
#   unfiltered, retrained from scratch; nti::experiment::train_with_takeovers,
#   RoundKind::Dagger) -> of the three models (the first training and the two rounds)
#   the one with the most successes in 20 closed-loop trials on the validation seeds.
# That is the thirteenth sitting's recipe (`--takeover-rounds 2 --selection-trials 20`),
# the same demonstrations, filter and seed as the policy_study chain `dagbc-s2` and as
# round 2 of `d3-s2` (docs/policy.md). The recipe today has a third round and chooses on
# 60 trials (fifteenth sitting); the model its pre-registered shipping rule picked
# (seed 3) failed the main-job check (8 of 10 on one fresh set), so by the same rule the
# shipped model stayed this one. Seed 2 is the best of training seeds 0, 1, 2 of the
# thirteenth sitting's recipe on the validation seeds (round 2: 20/20 on 20 trials,
# 59/60 on 60).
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
  --variant racct --preset small --recipe nti --takeover-rounds 2 --selection-trials 20 \
  --steps "$steps" --seed "$seed" --filter-fraction 0.7
# Keep what loading needs (weights, config, statistics).
rm -rf "$out/checkpoints" "$out/optimizer.safetensors" "$out/train_state.json" "$out/takeover-work"
ls -la "$out"
