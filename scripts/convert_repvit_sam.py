#!/usr/bin/env python3
"""Convert a RepViT-SAM checkpoint (a PyTorch state dict) to safetensors, same tensor names.

    python scripts/convert_repvit_sam.py repvit_sam.pt repvit_sam.safetensors [--dtype f32|f16]

IN.pt is the official checkpoint of THU-MIG/RepViT's release
(https://github.com/THU-MIG/RepViT/releases/download/v1.0/repvit_sam.pt), or any state dict
that `build_sam_repvit` loads. A dict wrapping the state dict under "model" or "state_dict"
is unwrapped. Every tensor keeps its name ("image_encoder.features.0.0.c.weight", ...);
floating-point tensors are written as `--dtype` (f32 by default; f16 halves the file and
loses precision unless the weights are already f16-representable), integer tensors
(batch norms' `num_batches_tracked`) as they are. Needs torch and safetensors
(`pip install torch safetensors`); nothing is downloaded.
"""
import argparse
import sys

import torch
from safetensors.torch import save_file


def load_state_dict(path):
    obj = torch.load(path, map_location="cpu", weights_only=True)
    for key in ("model", "state_dict"):
        if isinstance(obj, dict) and key in obj and isinstance(obj[key], dict):
            obj = obj[key]
    if not isinstance(obj, dict):
        raise SystemExit(f"{path}: expected a state dict, found {type(obj).__name__}")
    return obj


def convert(state, dtype):
    out = {}
    for name, value in state.items():
        if not isinstance(value, torch.Tensor):
            raise SystemExit(f"tensor {name!r} is a {type(value).__name__}, not a tensor")
        t = value.detach().cpu()
        if t.is_floating_point():
            t = t.to(dtype)
        out[name] = t.contiguous()
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("input", help="state dict (.pt / .pth)")
    parser.add_argument("output", help="safetensors file to write")
    parser.add_argument("--dtype", choices=["f32", "f16"], default="f32")
    args = parser.parse_args(argv)
    dtype = {"f32": torch.float32, "f16": torch.float16}[args.dtype]
    tensors = convert(load_state_dict(args.input), dtype)
    save_file(tensors, args.output, metadata={"format": "pt", "source": "repvit_sam"})
    print(f"{args.output}: {len(tensors)} tensors", file=sys.stderr)


if __name__ == "__main__":
    main()
