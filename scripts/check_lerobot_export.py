#!/usr/bin/env python3
"""Load an nti export with LeRobot itself and check it frame by frame against nti's reader.

    cargo run --release --example export_lerobot -- \
        --dataset DEMOS --out OUT --repo-id nti/phantom-demos --reference-json REF.json
    python scripts/check_lerobot_export.py --export OUT --reference REF.json \
        --repo-id nti/phantom-demos

REF.json is what nti's own reader (`nti_data::Dataset`) read from the source dataset:
every step's timestamp, state (pose and end-effector force), action and prosthesis
channels, rounded to the export's float type, and per-channel and position-weighted
sums of every decoded frame's RGB bytes. The script opens OUT with
`lerobot.datasets.lerobot_dataset.LeRobotDataset(repo_id, root=OUT)` (lerobot 0.4.4:
`pip install lerobot==0.4.4`), reads every frame through `__getitem__` (the path a
LeRobot training run takes), and requires exact equality: numbers bit for bit, images
pixel for pixel (also against the source PNG decoded by PIL). It then loads the dataset
once more with ACT-style `delta_timestamps` (an action chunk per frame) and checks the
chunks and their padding at episode ends. Exits 1 on the first mismatch.

Runs offline: `root` points at local files, so LeRobot never contacts the Hub.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def checksums(hwc: np.ndarray) -> dict:
    """The sums nti's export_lerobot example writes for a frame (row-major, channel last)."""
    flat = hwc.reshape(-1).astype(np.int64)
    weights = np.arange(flat.size, dtype=np.int64) % 251 + 1
    sums = [int(flat[c::3].sum()) for c in range(3)]
    return {"channel_sums": sums, "weighted_sum": int((flat * weights).sum())}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--export", required=True, type=Path, help="the LeRobot dataset nti exported")
    ap.add_argument("--reference", required=True, type=Path, help="export_lerobot --reference-json output")
    ap.add_argument("--repo-id", default="nti/phantom-demos")
    ap.add_argument("--chunk", type=int, default=10, help="action chunk length of the delta_timestamps check")
    args = ap.parse_args()

    import torch
    from PIL import Image

    import lerobot
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ref = json.loads(args.reference.read_text())
    steps = [(e, k, s) for e, ep in enumerate(ref["episodes"]) for k, s in enumerate(ep["steps"])]
    print(f"lerobot {lerobot.__version__}, torch {torch.__version__}")

    t0 = time.perf_counter()
    ds = LeRobotDataset(args.repo_id, root=args.export)
    print(f"loaded {args.repo_id} from {args.export} in {time.perf_counter() - t0:.2f} s: "
          f"{ds.num_episodes} episodes, {ds.num_frames} frames, fps {ds.fps}, "
          f"codebase_version {ds.meta.info['codebase_version']}")
    described = [f"{k} {v['dtype']} {list(v['shape'])}" for k, v in ds.features.items()]
    print("features: " + ", ".join(described))

    def fail(msg: str) -> int:
        print(f"MISMATCH: {msg}")
        return 1

    if ds.num_episodes != len(ref["episodes"]) or ds.num_frames != len(steps):
        return fail(f"{ds.num_episodes} episodes / {ds.num_frames} frames, nti reads "
                    f"{len(ref['episodes'])} / {len(steps)}")
    if ds.fps != ref["fps"]:
        return fail(f"fps {ds.fps}, nti {ref['fps']}")
    start = 0
    for e, ep in enumerate(ref["episodes"]):
        row = ds.meta.episodes[e]
        n = len(ep["steps"])
        if (row["dataset_from_index"], row["dataset_to_index"], row["length"]) != (start, start + n, n):
            return fail(f"episode {e} rows {row['dataset_from_index']}..{row['dataset_to_index']}, "
                        f"nti {start}..{start + n}")
        if row["nti/operator"] != ep["operator"] or row["nti/outcome"] != ep["outcome"]:
            return fail(f"episode {e} operator/outcome {row['nti/operator']}/{row['nti/outcome']}")
        start += n

    t0 = time.perf_counter()
    image_key = "observation.images.cam1"
    for i, (e, k, s) in enumerate(steps):
        item = ds[i]
        where = f"index {i} (episode {e}, frame {k})"
        if (int(item["episode_index"]), int(item["frame_index"]), int(item["index"])) != (e, k, i):
            return fail(f"{where}: indices {int(item['episode_index'])}, {int(item['frame_index'])}, "
                        f"{int(item['index'])}")
        for key, want in [("observation.state", s["state"]), ("action", s["action"]),
                          ("prosthesis.forces", s["prosthesis"]), ("timestamp", [s["timestamp"]])]:
            got = item[key].reshape(-1).to(torch.float64).numpy()
            if not np.array_equal(got, np.asarray(want, dtype=np.float64)):
                return fail(f"{where}: {key} {got.tolist()} != nti {want}")
        if item["task"] != ds.meta.tasks.index[0]:
            return fail(f"{where}: task {item['task']!r}")
        img = item[image_key]  # float32 [3, H, W] in [0, 1], as LeRobot feeds a policy
        if tuple(img.shape) != (3, ref["height_px"], ref["width_px"]):
            return fail(f"{where}: image shape {tuple(img.shape)}")
        hwc = (img * 255.0).round().to(torch.uint8).permute(1, 2, 0).contiguous().numpy()
        if checksums(hwc) != s["frame"]:
            return fail(f"{where}: image checksums {checksums(hwc)} != nti {s['frame']}")
        png = np.asarray(Image.open(s["frame_path"]).convert("RGB"))
        if not np.array_equal(png, hwc):
            return fail(f"{where}: image differs from the source PNG")
    dt = time.perf_counter() - t0
    print(f"every frame equal to nti's reader: {len(steps)} frames "
          f"(observation.state, action, prosthesis.forces, timestamp bit for bit; "
          f"{image_key} pixel for pixel), {dt:.1f} s")

    # ACT's view: an action chunk per frame, padded past the episode's end.
    fps = ds.fps
    chunked = LeRobotDataset(args.repo_id, root=args.export,
                             delta_timestamps={"action": [j / fps for j in range(args.chunk)]})
    padded = 0
    for i, (e, k, s) in enumerate(steps):
        item = chunked[i]
        ep_steps = ref["episodes"][e]["steps"]
        for j in range(args.chunk):
            pad = k + j >= len(ep_steps)
            if bool(item["action_is_pad"][j]) != pad:
                return fail(f"index {i}: action_is_pad[{j}] is {bool(item['action_is_pad'][j])}")
            want = ep_steps[min(k + j, len(ep_steps) - 1)]["action"]
            got = item["action"][j].to(torch.float64).numpy()
            if not np.array_equal(got, np.asarray(want)):
                return fail(f"index {i}: action chunk step {j} {got.tolist()} != nti {want}")
            padded += pad
    print(f"action chunks of {args.chunk} (delta_timestamps) equal to nti's, "
          f"{padded} padded steps at episode ends")
    print("OK")
    return 0


if __name__ == "__main__":
    sys.exit(main())
