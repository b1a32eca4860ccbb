#!/usr/bin/env bash
# Regenerate the shipped small RACCT checkpoint under testdata/models/racct-small
# with the project's own examples and fixed seeds:
#   collect_demos (experienced operator, the demonstration seeds 1..N) -> the paper's
#   force filter (70 % of the safety thresholds) -> train_racct (small RACCT, the `nti`
#   recipe's training, nti::experiment::Recipe::nti, training seed 1) -> three DAgger
#   rounds (each: 80 rollouts of the latest policy on demonstration-set phantoms
#   10 001.., the steady experienced operator labelling every step with a correction
#   towards its plan and its label executed on half of the steps, every rollout added
#   unfiltered, retrained from scratch; nti::experiment::train_with_takeovers,
#   RoundKind::Dagger) -> of the four models (the first training and the three rounds)
#   the gentlest among those within 3 successes of the best in 60 closed-loop trials on
#   the validation seeds (Selection::GentlestOnValidation: the lowest mean nostril peak
#   Fx + Fy + Fz of the successes; sixteenth sitting). The policy's state carries the
#   tube's shape outside the nose as Camera 1's tracker sees it (visible length, slack;
#   eighteenth sitting).
# That is the recipe as it is, with the same demonstrations, filter and seed as the
# policy_study chain `ts-s1`, whose round 3 it reproduces (docs/policy.md). Seed 1 is
# the training seed the pre-registered shipping rule (sixteenth sitting) picks among
# seeds 0-4: of the models with at least 58/60 on the validation seeds, the lowest
# validation nostril peaks (59/60; then at least 9/10 on each of three fresh sets of
# the main job).
# Usage: scripts/make_shipped_model.sh [EPISODES] [STEPS] [OUT] [SEED]
set -euo pipefail
cd "$(dirname "$0")/.."
episodes=${1:-80}
steps=${2:-2000}
out=${3:-testdata/models/racct-small}
seed=${4:-1}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
cargo run --release --example collect_demos -- --out "$work/demos" --operator experienced --episodes "$episodes" --seed 1
cargo run --release --example filter_demos -- "$work/demos" --fraction 0.7
rm -rf "$out"
cargo run --release --example train_racct -- --data "$work/demos" --out "$out" \
  --variant racct --preset small --recipe nti \
  --steps "$steps" --seed "$seed" --filter-fraction 0.7
# Keep what loading needs (weights, config, statistics).
rm -rf "$out/checkpoints" "$out/optimizer.safetensors" "$out/train_state.json" "$out/takeover-work"
ls -la "$out"
