#!/usr/bin/env bash
# The cross-stack loop nti -> LeRobot -> nti on CPU (docs/data-format.md):
# scripted demonstrations on the phantom, exported as LeRobotDataset v3.0 with
# the frames as nti's perception sees them, a few steps of LeRobot's ACT
# training (ResNet-18 from scratch: no pretrained weights are downloaded), and
# the LeRobot checkpoint driving the phantom through nti's control loop.
#
#   scripts/cross_stack_lerobot.sh WORKDIR [PYTHON] [STEPS]
#
# PYTHON is an interpreter with lerobot 0.4.4 (default python3); STEPS the
# training steps (default 3). A few steps prove the plumbing (features,
# shapes, normalisation), not a policy that intubates.
set -euo pipefail
work=${1:?usage: $0 WORKDIR [PYTHON] [STEPS]}
python=${2:-python3}
steps=${3:-3}
cd "$(dirname "$0")/.."
mkdir -p "$work"
for d in demos demos-lerobot act report; do
  if [ -e "$work/$d" ]; then
    echo "$work/$d exists: use a fresh WORKDIR" >&2
    exit 1
  fi
done

cargo run --release --example collect_demos -- --out "$work/demos" --episodes 4 --seed 7
cargo run --release --example export_lerobot -- --dataset "$work/demos" \
  --out "$work/demos-lerobot" --repo-id nti/phantom-perceived --perceived
HF_HUB_OFFLINE=1 "$python" -m lerobot.scripts.lerobot_train \
  --dataset.repo_id=nti/phantom-perceived --dataset.root="$work/demos-lerobot" \
  --policy.type=act --policy.device=cpu --policy.push_to_hub=false \
  --policy.pretrained_backbone_weights=null \
  --steps="$steps" --batch_size=8 --num_workers=0 --log_freq=1 \
  --save_freq="$steps" --eval_freq=0 --wandb.enable=false --seed=1000 \
  --output_dir="$work/act"
checkpoint="$work/act/checkpoints/$(printf %06d "$steps")/pretrained_model"
cargo run --release --example autonomous_nti -- --checkpoint "$checkpoint" --lerobot \
  --trials 2 --seed 1000 --report "$work/report"
