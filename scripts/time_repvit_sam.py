#!/usr/bin/env python3
"""Time nti's Candle RepViT-SAM beside the same PyTorch model, in one run, interleaved.

    # the published Python model code (only sam/repvit_sam/ is used), e.g. from a mirror:
    mkdir -p /tmp/repvit && git --git-dir=MIRROR archive HEAD sam | tar -x -C /tmp/repvit
    cargo build --release --example segment_tube
    /work/venv-torch/bin/python scripts/time_repvit_sam.py --repvit /tmp/repvit \
        --segment-tube $CARGO_TARGET_DIR/release/examples/segment_tube [--rounds 3] [--runs 3]

The model is the released RepViT-SAM's shape (`build_sam_repvit`: RepViT's `repvit`
config, 1024x1024 input, the 256-wide two-way-transformer decoder) with seeded random
weights: `scripts/make_repvit_sam_goldens.py --full` builds it from the checkout's own
classes, saves its state dict as the official checkpoint is saved and converts it with
`scripts/convert_repvit_sam.py` (into `--work`, once; reused afterwards). Both sides then
load the same `weights.safetensors`. `--small` uses the committed small goldens
(testdata/repvit_sam, 256x256 input) instead: a dry run of the script in seconds, not a
figure to report.

The frame is the goldens' synthetic frame scaled to the camera's 640x480 (so that the
pre- and post-processing work at the camera's size), prompted with one box, multimask
output. Each round runs both sides, `--runs` times each, alternating which goes first;
each side reports the median of its runs:

- nti: `segment_tube --time RUNS` (its own process; loading the checkpoint is not
  timed): `RepVitSam::embed_image` (resize, normalise, pad, encode) and
  `RepVitSam::predict` (prompt encoder, mask decoder, upsampling to the frame,
  threshold).
- PyTorch: the same steps through the reference's `SamPredictor`: `set_image` and
  `predict(box=..., multimask_output=True)`; also the bare `image_encoder` forward on the
  preprocessed input, for reference.

Both use `--threads` threads (torch.set_num_threads, RAYON_NUM_THREADS for nti; default:
every core). The summary is the median over rounds of each side's medians, the ratio
nti / PyTorch, and the load average before and after; `--json FILE` also writes them.
"""
import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import time

import numpy as np
import torch
from PIL import Image
from safetensors.torch import load_file

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..")
# The goldens' box on their 160x120 frame.
BOX_160 = [12.0, 30.0, 145.0, 90.0]
SCALE = 4  # 160x120 -> 640x480


def loadavg():
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def median_ms(runs, f):
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        f()
        ts.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(ts))


def prepare(args):
    """The weights, model.json and a 640x480 frame; returns their paths and the box."""
    if args.small:
        weights_dir = os.path.join(ROOT, "testdata", "repvit_sam")
    else:
        weights_dir = args.work
        if not os.path.exists(os.path.join(weights_dir, "weights.safetensors")):
            print(f"building the released-shape model with random weights in {weights_dir} ...",
                  file=sys.stderr)
            subprocess.run(
                [sys.executable, os.path.join(HERE, "make_repvit_sam_goldens.py"), "--repvit",
                 args.repvit, "--full", "--out", weights_dir],
                check=True,
            )
    os.makedirs(args.work, exist_ok=True)
    small = Image.open(os.path.join(weights_dir, "frame.png")).convert("RGB")
    frame_path = os.path.join(args.work, "frame640.png")
    small.resize((small.width * SCALE, small.height * SCALE), Image.BILINEAR).save(frame_path)
    box = [v * SCALE for v in BOX_160]
    return weights_dir, frame_path, box


def torch_model(args, weights_dir):
    sys.path.insert(0, HERE)
    import make_repvit_sam_goldens as goldens

    model, config = goldens.build(argparse.Namespace(repvit=args.repvit, full=not args.small))
    state = {k: v.float() if v.is_floating_point() else v
             for k, v in load_file(os.path.join(weights_dir, "weights.safetensors")).items()}
    model.load_state_dict(state)
    model.eval()
    from repvit_sam.predictor import SamPredictor

    return model, config, SamPredictor(model)


def time_torch(args, model, predictor, frame, box):
    enc = median_ms(args.runs, lambda: predictor.set_image(frame))
    x = model.preprocess(
        torch.as_tensor(predictor.transform.apply_image(frame)).permute(2, 0, 1)
        .contiguous()[None].float())
    bare = median_ms(args.runs, lambda: model.image_encoder(x))
    dec = median_ms(args.runs, lambda: predictor.predict(box=box, multimask_output=True))
    return {"encoder_ms": enc, "bare_encoder_ms": bare, "decoder_ms": dec}


LINE = re.compile(r"image encoder ([0-9.]+) ms .*decoder \+ post-processing ([0-9.]+) ms")


def time_nti(args, weights_dir, frame_path, box):
    cmd = [args.segment_tube, "--checkpoint", os.path.join(weights_dir, "weights.safetensors"),
           "--image", frame_path, "--box", ",".join(f"{v:g}" for v in box),
           "--out", os.path.join(args.work, "mask.png"), "--time", str(args.runs)]
    if args.small:
        cmd += ["--config", os.path.join(weights_dir, "model.json")]
    env = dict(os.environ, RAYON_NUM_THREADS=str(args.threads))
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env).stdout
    m = LINE.search(out)
    if not m:
        raise SystemExit(f"segment_tube printed no timing line:\n{out}")
    return {"encoder_ms": float(m.group(1)), "decoder_ms": float(m.group(2))}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repvit", required=True, help="checkout of THU-MIG/RepViT")
    parser.add_argument("--segment-tube", required=True, help="the built segment_tube example")
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--runs", type=int, default=3, help="runs per side and round (median)")
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--work", default="/tmp/nti-repvit-sam-timing")
    parser.add_argument("--small", action="store_true",
                        help="the committed small goldens (a dry run, not a figure)")
    parser.add_argument("--json", help="also write the results here")
    args = parser.parse_args()
    if args.rounds < 1 or args.runs < 1 or args.threads < 1:
        raise SystemExit("--rounds, --runs and --threads must be at least 1")
    torch.set_grad_enabled(False)
    torch.set_num_threads(args.threads)

    weights_dir, frame_path, box = prepare(args)
    model, config, predictor = torch_model(args, weights_dir)
    frame = np.array(Image.open(frame_path).convert("RGB"))
    box = np.array(box)
    side = config["image_size"]
    # One untimed pass of each, so that neither side's first round pays for warm-up.
    predictor.set_image(frame)
    predictor.predict(box=box, multimask_output=True)

    load_before = loadavg()
    rounds = []
    for r in range(args.rounds):
        sides = ["nti", "pytorch"] if r % 2 == 0 else ["pytorch", "nti"]
        result = {"load": loadavg(), "first": sides[0]}
        for s in sides:
            if s == "nti":
                result["nti"] = time_nti(args, weights_dir, frame_path, box)
            else:
                result["pytorch"] = time_torch(args, model, predictor, frame, box)
        rounds.append(result)
        n, p = result["nti"], result["pytorch"]
        print(f"round {r + 1}/{args.rounds} (load {result['load']}, {sides[0]} first): "
              f"encoder nti {n['encoder_ms']:.1f} ms, pytorch {p['encoder_ms']:.1f} ms "
              f"(bare forward {p['bare_encoder_ms']:.1f}); decoder nti {n['decoder_ms']:.1f} ms, "
              f"pytorch {p['decoder_ms']:.1f} ms", flush=True)
    load_after = loadavg()

    def med(s, k):
        return statistics.median(r[s][k] for r in rounds)

    summary = {
        "image_size": side,
        "small": args.small,
        "threads": args.threads,
        "torch": torch.__version__,
        "rounds": args.rounds,
        "runs": args.runs,
        "load_before": load_before,
        "load_after": load_after,
        "nti_encoder_ms": med("nti", "encoder_ms"),
        "pytorch_encoder_ms": med("pytorch", "encoder_ms"),
        "pytorch_bare_encoder_ms": med("pytorch", "bare_encoder_ms"),
        "nti_decoder_ms": med("nti", "decoder_ms"),
        "pytorch_decoder_ms": med("pytorch", "decoder_ms"),
        "per_round": rounds,
    }
    summary["encoder_ratio"] = summary["nti_encoder_ms"] / summary["pytorch_encoder_ms"]
    summary["decoder_ratio"] = summary["nti_decoder_ms"] / summary["pytorch_decoder_ms"]
    print(f"\n{side}x{side}, {args.threads} threads, torch {torch.__version__}, median over "
          f"{args.rounds} rounds of medians of {args.runs}; load {load_before} before, "
          f"{load_after} after" + ("  [--small: a dry run, not a figure]" if args.small else ""))
    print("| | image encoder (resize, normalise, pad, encode) | prompt encoder + mask decoder "
          "+ post-processing |")
    print("|---|---|---|")
    print(f"| nti (Candle) | {summary['nti_encoder_ms']:.1f} ms | "
          f"{summary['nti_decoder_ms']:.1f} ms |")
    print(f"| PyTorch (SamPredictor) | {summary['pytorch_encoder_ms']:.1f} ms (bare forward "
          f"{summary['pytorch_bare_encoder_ms']:.1f} ms) | {summary['pytorch_decoder_ms']:.1f} ms |")
    print(f"| nti / PyTorch | {summary['encoder_ratio']:.2f}x | {summary['decoder_ratio']:.2f}x |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(summary, f, indent=1)
            f.write("\n")


if __name__ == "__main__":
    main()
