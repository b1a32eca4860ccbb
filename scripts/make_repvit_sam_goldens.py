#!/usr/bin/env python3
"""Goldens for nti-seg's RepViT-SAM from the published Python code, with seeded random weights.

    # a checkout of https://github.com/THU-MIG/RepViT (only sam/repvit_sam/ is used)
    python -m venv /work/venv-sam && /work/venv-sam/bin/pip install torch timm torchvision \
        safetensors pillow numpy
    python scripts/make_repvit_sam_goldens.py --repvit PATH/TO/RepViT            # testdata/repvit_sam/
    python scripts/make_repvit_sam_goldens.py --repvit PATH --full --out DIR      # full size, not committed
    python scripts/make_repvit_sam_goldens.py --repvit PATH --full --out DIR --time 3

The reference model is built from the checkout's own modules (`RepViT`, `PromptEncoder`,
`MaskDecoder`, `TwoWayTransformer`, `Sam`, `SamPredictor`): with `--full` exactly as
`build_sam_repvit` builds it (RepViT's 'repvit' config, 1024x1024 input, 256x64x64
embedding); without, a small config the same classes take (fewer, narrower RepViT blocks,
256x256 input, a narrower decoder MLP) so that the committed weights stay small and the
test runs in seconds. Every parameter and buffer is then drawn from a seeded generator
(batch-norm statistics included, so that no branch is the identity) and, for the small
config, rounded to float16 so that the committed f16 file holds the f32 model exactly.

The state dict is saved as the official checkpoint is (`torch.save(model.state_dict())`),
converted with scripts/convert_repvit_sam.py, loaded back (a check of the converter), and
the predictor is run on a synthetic 160x120 frame (upscaled to the model's input as a
640x480 camera frame would be) with
  case "box":    a box prompt, multimask output (3 masks);
  case "points": a foreground and a background point and the best "box" mask's low-res
                 logits as mask input, single-mask output.
Written to OUT (default testdata/repvit_sam/): frame.png, model.json (the config),
weights.safetensors, goldens.safetensors (resized_image u8 HxWx3, image_embedding,
and per case low_res_logits, iou_predictions, masks u8 0/1; prompts in model.json).
`--time N` also times the image encoder and the decoder (N runs each, median).
"""
import argparse
import json
import os
import subprocess
import sys
import time

import numpy as np
import torch
from PIL import Image
from safetensors.torch import load_file, save_file

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.join(HERE, "..")

# The small config: RepViT's (k, t, c, SE, HS, s) rows, as in repvit.py.
SMALL_CFGS = [
    [3, 2, 16, 1, 0, 1],
    [3, 2, 16, 0, 0, 1],
    [3, 2, 32, 0, 0, 2],
    [3, 2, 32, 1, 0, 1],
    [3, 2, 48, 0, 1, 2],
    [3, 2, 48, 1, 1, 1],
    [3, 2, 48, 0, 1, 1],
]


def build(args):
    sys.path.insert(0, os.path.join(args.repvit, "sam"))
    from repvit_sam.modeling import MaskDecoder, PromptEncoder, Sam, TwoWayTransformer
    from repvit_sam.modeling.repvit import RepViT
    from repvit_sam.modeling import repvit as repvit_module

    if args.full:
        image_size, mlp_dim, iou_hidden = 1024, 2048, 256
        # `repvit()` (the registered timm model build_sam_repvit creates) with its cfgs.
        encoder = repvit_module.repvit()
        cfgs = encoder.cfgs
    else:
        image_size, mlp_dim, iou_hidden = 256, 64, 32
        cfgs = SMALL_CFGS
        encoder = RepViT(cfgs, img_size=image_size)
    embed = image_size // 16
    model = Sam(
        image_encoder=encoder,
        prompt_encoder=PromptEncoder(
            embed_dim=256,
            image_embedding_size=(embed, embed),
            input_image_size=(image_size, image_size),
            mask_in_chans=16,
        ),
        mask_decoder=MaskDecoder(
            num_multimask_outputs=3,
            transformer=TwoWayTransformer(depth=2, embedding_dim=256, mlp_dim=mlp_dim, num_heads=8),
            transformer_dim=256,
            iou_head_depth=3,
            iou_head_hidden_dim=iou_hidden,
        ),
        pixel_mean=[123.675, 116.28, 103.53],
        pixel_std=[58.395, 57.12, 57.375],
    )
    config = {
        "image_size": image_size,
        "encoder_cfgs": [list(map(int, c)) for c in cfgs],
        "decoder_mlp_dim": mlp_dim,
        "iou_head_hidden_dim": iou_hidden,
    }
    return model, config


def randomise(model, seed, round_f16):
    """Seeded values for every parameter and buffer (in state-dict order)."""
    norms = {}
    for mname, m in model.named_modules():
        kind = type(m).__name__
        if kind.startswith("BatchNorm"):
            norms[mname] = "bn"
        elif kind in ("LayerNorm", "LayerNorm2d"):
            norms[mname] = "ln"
    g = torch.Generator().manual_seed(seed)
    new = {}
    for name, t in model.state_dict().items():
        if not t.is_floating_point():
            new[name] = t
            continue
        shape = t.shape
        owner, leaf = name.rsplit(".", 1)
        if owner in norms and leaf == "running_var":
            v = 0.5 + torch.rand(shape, generator=g)
        elif owner in norms and leaf == "weight":
            # The last batch norm of a residual channel mixer starts small, as
            # RepViT's bn_weight_init=0 intends, so that 50 blocks stay bounded.
            if owner.endswith("channel_mixer.m.2.bn"):
                v = 0.05 + 0.15 * torch.rand(shape, generator=g)
            else:
                v = 0.5 + torch.rand(shape, generator=g)
        elif owner in norms or leaf == "bias":
            # shifts, running means, biases
            v = 0.1 * torch.randn(shape, generator=g)
        elif t.dim() >= 2 and leaf == "weight" and "embed" not in name and "tokens" not in name:
            # linear and convolution weights (ConvTranspose2d's fan-in is its dim 0)
            fan_in = shape[0] * int(np.prod(shape[2:])) if "output_upscaling" in name else int(
                np.prod(shape[1:]))
            v = torch.randn(shape, generator=g) / np.sqrt(fan_in)
        else:
            # embeddings, tokens, the positional Gaussian matrix
            v = torch.randn(shape, generator=g)
        if round_f16:
            v = v.half().float()
        new[name] = v.to(t.dtype)
    model.load_state_dict(new)
    return model


def make_frame():
    """A 160x120 scene: textured background, a white box, a blue curved tube."""
    rng = np.random.default_rng(18)
    h, w = 120, 160
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack(
        [90 + 30 * np.sin(xx / 11.0), 70 + 25 * np.cos(yy / 7.0), 60 + 0.2 * xx], axis=-1
    )
    img += rng.normal(0, 6, img.shape)
    img[10:40, 110:150] = [235, 235, 230]
    yc = 0.006 * (xx - 70.0) ** 2 + 45
    tube = (np.abs(yy - yc) <= 4) & (xx > 15) & (xx < 140)
    img[tube] = [40, 90, 200]
    return np.clip(img, 0, 255).astype(np.uint8)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repvit", required=True, help="checkout of THU-MIG/RepViT")
    parser.add_argument("--full", action="store_true", help="the official size (not committed)")
    parser.add_argument("--out", default=os.path.join(ROOT, "testdata", "repvit_sam"))
    parser.add_argument("--seed", type=int, default=18)
    parser.add_argument("--time", type=int, default=0, help="time encoder and decoder N times")
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    torch.set_grad_enabled(False)
    os.makedirs(args.out, exist_ok=True)

    model, config = build(args)
    model = randomise(model, args.seed, round_f16=not args.full)
    model.eval()

    # Save as the official checkpoint is, then convert with the committed script.
    pt_path = os.path.join(args.out, "weights.pt")
    st_path = os.path.join(args.out, "weights.safetensors")
    torch.save(model.state_dict(), pt_path)
    dtype = "f32" if args.full else "f16"
    subprocess.run(
        [sys.executable, os.path.join(HERE, "convert_repvit_sam.py"), pt_path, st_path,
         "--dtype", dtype],
        check=True,
    )
    os.remove(pt_path)
    # The converted file loads back into the reference model to the same values.
    back = {k: v.float() if v.is_floating_point() else v for k, v in load_file(st_path).items()}
    sd = model.state_dict()
    assert set(back) == set(sd), set(back) ^ set(sd)
    for k, v in sd.items():
        assert torch.equal(back[k], v), k

    from repvit_sam.predictor import SamPredictor

    frame = make_frame()
    Image.fromarray(frame).save(os.path.join(args.out, "frame.png"))
    predictor = SamPredictor(model)
    predictor.set_image(frame)
    resized = predictor.transform.apply_image(frame)
    embedding = predictor.get_image_embedding()[0]

    box = np.array([12.0, 30.0, 145.0, 90.0])
    masks_b, iou_b, low_b = predictor.predict(box=box, multimask_output=True)
    best = int(np.argmax(iou_b))
    points = np.array([[70.0, 46.0], [130.0, 20.0]])
    labels = np.array([1, 0])
    masks_p, iou_p, low_p = predictor.predict(
        point_coords=points, point_labels=labels, mask_input=low_b[best : best + 1],
        multimask_output=False,
    )
    goldens = {
        "resized_image": torch.from_numpy(np.ascontiguousarray(resized)),
        "image_embedding": embedding.contiguous(),
        "box.low_res_logits": torch.from_numpy(low_b),
        "box.iou_predictions": torch.from_numpy(iou_b),
        "box.masks": torch.from_numpy(masks_b.astype(np.uint8)),
        "points.mask_input": torch.from_numpy(np.ascontiguousarray(low_b[best : best + 1])),
        "points.low_res_logits": torch.from_numpy(low_p),
        "points.iou_predictions": torch.from_numpy(iou_p),
        "points.masks": torch.from_numpy(masks_p.astype(np.uint8)),
    }
    save_file(goldens, os.path.join(args.out, "goldens.safetensors"))
    config.update(
        {
            "seed": args.seed,
            "weights_dtype": dtype,
            "box": box.tolist(),
            "points": points.tolist(),
            "point_labels": labels.tolist(),
            "mask_input_from_box_mask": best,
            "torch": torch.__version__,
        }
    )
    with open(os.path.join(args.out, "model.json"), "w") as f:
        json.dump(config, f, indent=1)
        f.write("\n")
    emb = embedding.abs().max().item()
    print(f"{args.out}: embedding max |x| {emb:.3g}, box IoU {iou_b}, "
          f"box mask pixels {masks_b.reshape(3, -1).sum(1)}, points IoU {iou_p}", file=sys.stderr)

    if args.time:
        x = predictor.model.preprocess(
            torch.as_tensor(resized).permute(2, 0, 1).contiguous()[None].float())
        sparse, dense = model.prompt_encoder(
            points=None, boxes=torch.as_tensor(predictor.transform.apply_boxes(
                box, frame.shape[:2]), dtype=torch.float)[None], masks=None)
        pe = model.prompt_encoder.get_dense_pe()
        feats = predictor.features

        def median_s(f):
            f()
            ts = []
            for _ in range(args.time):
                t0 = time.perf_counter()
                f()
                ts.append(time.perf_counter() - t0)
            return float(np.median(ts))

        enc = median_s(lambda: model.image_encoder(x))
        dec = median_s(lambda: model.mask_decoder(feats, pe, sparse, dense, True))
        with open("/proc/loadavg") as f:
            load = f.read().strip()
        print(f"pytorch {torch.__version__} threads {torch.get_num_threads()}: image encoder "
              f"{enc * 1e3:.1f} ms, prompt+mask decoder {dec * 1e3:.1f} ms at "
              f"{config['image_size']}x{config['image_size']} (median of {args.time}); "
              f"loadavg {load}")


if __name__ == "__main__":
    main()
