"""PyTorch (CPU) timings of the same models as `cargo run --release --example policy_bench`:
inference per control step at batch 1 and one training step (confidence loss + 10 KL,
AdamW), for the small and paper RACCT presets.

Run: python scripts/policy_bench.py [paper_batch] [steps] [--threads N] [--only small|paper]
[--no-train] [--json]; --json prints one object with small_infer_ms, small_train_ms,
paper_infer_ms, paper_train_ms (null where not run) and the same with _cpu_ms (CPU time
of the process per step, all threads), as policy_bench --json does."""

import json
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
from policy_model import Model  # noqa: E402


def preset(name):
    cfg = {
        "confidence_head": True, "recurrent_decoder": True, "image_channels": 3,
        "image_height": 480, "image_width": 640, "state_dim": 6, "action_dim": 3,
        "chunk_size": 80, "backbone": {"ResNet18": {"base_width": 64}}, "dim_model": 512,
        "n_heads": 8, "dim_feedforward": 3200, "dropout": 0.1, "n_encoder_layers": 4,
        "n_vae_encoder_layers": 4, "n_decoder_layers": 7, "n_decoder_layers_used": 1,
        "latent_dim": 32,
    }
    if name == "small":
        cfg.update({"image_channels": 1, "image_height": 48, "image_width": 64, "chunk_size": 20,
                    "backbone": {"SmallCnn": {"channels": [16, 32, 64]}}, "dim_model": 64,
                    "n_heads": 4, "dim_feedforward": 256, "n_encoder_layers": 2,
                    "n_vae_encoder_layers": 2, "n_decoder_layers": 1, "latent_dim": 16})
    return cfg


def loss_fn(a, c, target, mu, log_var, eps=0.2, lam=0.1, kl_w=10.0):
    err = (a - target).abs().sum(-1)
    k = a.shape[1]
    first = (c * err / (k * (eps + 1 - c))).sum(1)
    second = lam * torch.log(c.mean(1))
    kl = (-0.5 * (1 + log_var - mu.pow(2) - log_var.exp())).sum(-1).mean()
    return (first - second).mean() + kl_w * kl


def bench(name, batch, steps, train_too=True, quiet=False):
    cfg = preset(name)
    model = Model(cfg)
    n = sum(v.numel() for v in model.state_dict().values())
    c, h, w = cfg["image_channels"], cfg["image_height"], cfg["image_width"]
    image, state = torch.rand(1, c, h, w), torch.randn(1, 6)
    model.eval()
    with torch.no_grad():
        _, _, prev, _, _ = model(image, state)
        reps = max(steps, 1) * 2
        c0 = time.process_time()
        t = time.perf_counter()
        for _ in range(reps):
            _, _, prev, _, _ = model(image, state, prev=prev)
        infer = (time.perf_counter() - t) / reps
        infer_cpu = (time.process_time() - c0) / reps
    if not quiet:
        print(f"{name}: {n} parameters; torch inference per control step (batch 1): {infer * 1e3:.1f} ms")
    if not train_too:
        return infer * 1e3, None, infer_cpu * 1e3, None
    model.train()
    backbone = [p for k, p in model.named_parameters() if k.startswith("backbone.")]
    rest = [p for k, p in model.named_parameters() if not k.startswith("backbone.")]
    opt = torch.optim.AdamW([{"params": rest}, {"params": backbone}], lr=1e-5, weight_decay=1e-4)
    k = cfg["chunk_size"]
    images, states = torch.rand(batch, c, h, w), torch.randn(batch, 6)
    target, pad = torch.randn(batch, k, 3), torch.zeros(batch, k)

    def step():
        a, conf, _, mu, log_var = model(images, states, target=target, is_pad=pad)
        loss = loss_fn(a, conf, target, mu, log_var)
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
        opt.step()

    step()
    c0 = time.process_time()
    t = time.perf_counter()
    for _ in range(steps):
        step()
    train = (time.perf_counter() - t) / steps
    train_cpu = (time.process_time() - c0) / steps
    if not quiet:
        print(f"{name}: torch training step (batch {batch}, one unrolled step): {train * 1e3:.1f} ms")
    return infer * 1e3, train * 1e3, infer_cpu * 1e3, train_cpu * 1e3


def main(argv):
    args, flags = [], {"--json": False, "--no-train": False}
    threads, only = 2, None
    it = iter(argv)
    for a in it:
        if a in flags:
            flags[a] = True
        elif a == "--threads":
            threads = int(next(it))
        elif a == "--only":
            only = next(it)
        else:
            args.append(a)
    paper_batch = int(args[0]) if len(args) > 0 else 2
    steps = int(args[1]) if len(args) > 1 else 3
    torch.set_num_threads(threads)
    quiet = flags["--json"]
    train_too = not flags["--no-train"]
    if not quiet:
        print("torch", torch.__version__, "threads", torch.get_num_threads())
    out = {"small_infer_ms": None, "small_train_ms": None, "paper_infer_ms": None,
           "paper_train_ms": None, "paper_batch": paper_batch, "threads": torch.get_num_threads(),
           "torch": torch.__version__}
    for name, batch, n in (("small", 8, steps * 4), ("paper", paper_batch, steps)):
        if only in (None, name):
            r = bench(name, batch, n, train_too, quiet)
            out[f"{name}_infer_ms"], out[f"{name}_train_ms"] = r[0], r[1]
            out[f"{name}_infer_cpu_ms"], out[f"{name}_train_cpu_ms"] = r[2], r[3]
    out["loadavg"] = os.getloadavg()[0]
    if quiet:
        print(json.dumps(out))


if __name__ == "__main__":
    main(sys.argv[1:])
