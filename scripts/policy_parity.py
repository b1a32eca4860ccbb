"""Golden files for nti-policy's PyTorch parity tests (run: python scripts/policy_parity.py).

Writes under testdata/policy/:
- parity_config.json, parity_weights.safetensors, parity_io.safetensors: a reduced RACCT
  (ResNet-18 structure at base width 8, d_model 32, 3x64x96 image; 2 decoder layers of
  which 1 is used, ACT's quirk) with fixed weights, its normalised inputs and outputs:
  step 1 from zero queries (actions, confidences, decoder output), step 2 recurrent
  (previous decoder output shifted), and the CVAE posterior for a padded target chunk.
- lerobot_act/: a LeRobot-format ACT checkpoint (config.json, model.safetensors with
  LeRobot's names and the vae_encoder_pos_enc buffer, the normaliser processor files),
  with raw inputs and unnormalised outputs in lerobot_io.safetensors. Its ResNet-18 is
  also at base width 8 to keep the files small (LeRobot's real one is width 64; the
  loader reads the width from the weights).
"""

import json
import os
import sys

import torch
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(__file__))
from policy_model import Model, randomise_buffers_and_norms, sinusoidal_1d, state_dict_with_prefix  # noqa: E402

OUT = os.path.join(os.path.dirname(__file__), "..", "testdata", "policy")


def base_config(confidence, recurrent, n_dec, used):
    return {
        "confidence_head": confidence,
        "recurrent_decoder": recurrent,
        "image_channels": 3,
        "image_height": 64,
        "image_width": 96,
        "state_dim": 6,
        "action_dim": 3,
        "chunk_size": 6,
        "backbone": {"ResNet18": {"base_width": 8}},
        "dim_model": 32,
        "n_heads": 4,
        "dim_feedforward": 64,
        "dropout": 0.1,
        "n_encoder_layers": 2,
        "n_vae_encoder_layers": 2,
        "n_decoder_layers": n_dec,
        "n_decoder_layers_used": used,
        "use_vae": True,
        "latent_dim": 4,
        "layer_norm_eps": 1e-5,
        "loss": {"epsilon": 0.2, "lambda": 0.1, "kl_weight": 10.0},
        "ensemble": {"decay": 0.95, "order": "OldestFirst", "weighting": "Confidence"},
        "recurrent_window": 2,
        "image_key": "observation.images.cam1",
        "state_key": "observation.state",
        "action_key": "action",
    }


def contiguous(d):
    return {k: v.detach().contiguous().clone() for k, v in d.items()}


def main():
    os.makedirs(OUT, exist_ok=True)
    gen = torch.Generator().manual_seed(7)
    torch.manual_seed(7)

    # --- RACCT parity -------------------------------------------------------------
    cfg = base_config(True, True, 2, 1)
    model = Model(cfg).eval()
    with torch.no_grad():
        randomise_buffers_and_norms(model, gen)
    b, k = 2, cfg["chunk_size"]
    image = torch.randn(b, 3, 64, 96, generator=gen)
    state = torch.randn(b, 6, generator=gen)
    target = torch.randn(b, k, 3, generator=gen)
    is_pad = torch.zeros(b, k)
    is_pad[1, 4:] = 1.0
    image2 = torch.randn(b, 3, 64, 96, generator=gen)
    state2 = torch.randn(b, 6, generator=gen)
    with torch.no_grad():
        a1, c1, d1, _, _ = model(image, state)
        a2, c2, d2, _, _ = model(image2, state2, prev=d1)
        at, ct, _, mu, log_var = model(image, state, target=target, is_pad=is_pad)
    with open(os.path.join(OUT, "parity_config.json"), "w") as f:
        json.dump({"format": "nti-policy/1", "policy": cfg}, f, indent=1)
    save_file(state_dict_with_prefix(model), os.path.join(OUT, "parity_weights.safetensors"))
    save_file(
        contiguous({
            "image": image, "state": state, "target": target, "is_pad": is_pad,
            "image2": image2, "state2": state2,
            "step1.actions": a1, "step1.confidence": c1, "step1.decoder_out": d1,
            "step2.actions": a2, "step2.confidence": c2,
            "vae.mu": mu, "vae.log_var": log_var, "vae.actions": at,
        }),
        os.path.join(OUT, "parity_io.safetensors"),
    )

    # --- LeRobot-format ACT checkpoint ---------------------------------------------
    lcfg = base_config(False, False, 1, 1)
    act = Model(lcfg).eval()
    with torch.no_grad():
        randomise_buffers_and_norms(act, gen)
    d = os.path.join(OUT, "lerobot_act")
    os.makedirs(d, exist_ok=True)
    weights = state_dict_with_prefix(act)
    # LeRobot keeps the CVAE encoder's fixed sinusoidal table as a persistent buffer.
    weights["model.vae_encoder_pos_enc"] = sinusoidal_1d(k + 2, 32)[None].contiguous()
    save_file(weights, os.path.join(d, "model.safetensors"))
    config = {
        "type": "act",
        "n_obs_steps": 1,
        "normalization_mapping": {"VISUAL": "MEAN_STD", "STATE": "MEAN_STD", "ACTION": "MEAN_STD"},
        "input_features": {
            "observation.images.cam1": {"type": "VISUAL", "shape": [3, 64, 96]},
            "observation.state": {"type": "STATE", "shape": [6]},
        },
        "output_features": {"action": {"type": "ACTION", "shape": [3]}},
        "device": "cpu",
        "chunk_size": k,
        "n_action_steps": k,
        "vision_backbone": "resnet18",
        "pretrained_backbone_weights": None,
        "replace_final_stride_with_dilation": False,
        "pre_norm": False,
        "dim_model": 32,
        "n_heads": 4,
        "dim_feedforward": 64,
        "feedforward_activation": "relu",
        "n_encoder_layers": 2,
        "n_decoder_layers": 1,
        "use_vae": True,
        "latent_dim": 4,
        "n_vae_encoder_layers": 2,
        "temporal_ensemble_coeff": None,
        "dropout": 0.1,
        "kl_weight": 10.0,
        "optimizer_lr": 1e-5,
        "optimizer_weight_decay": 1e-4,
        "optimizer_lr_backbone": 1e-5,
    }
    with open(os.path.join(d, "config.json"), "w") as f:
        json.dump(config, f, indent=1)
    stats = {
        "observation.images.cam1.mean": torch.tensor([0.485, 0.456, 0.406]).reshape(3, 1, 1),
        "observation.images.cam1.std": torch.tensor([0.229, 0.224, 0.225]).reshape(3, 1, 1),
        "observation.state.mean": 0.3 * torch.randn(6, generator=gen),
        "observation.state.std": 0.5 + torch.rand(6, generator=gen),
        "action.mean": 0.3 * torch.randn(3, generator=gen),
        "action.std": 0.5 + torch.rand(3, generator=gen),
    }
    save_file(contiguous(stats), os.path.join(d, "policy_preprocessor_step_3_normalizer_processor.safetensors"))
    save_file(contiguous({kk: v for kk, v in stats.items() if kk.startswith("action")}),
              os.path.join(d, "policy_postprocessor_step_0_unnormalizer_processor.safetensors"))
    raw_image = torch.rand(b, 3, 64, 96, generator=gen)
    raw_state = torch.randn(b, 6, generator=gen)
    n_image = (raw_image - stats["observation.images.cam1.mean"]) / (stats["observation.images.cam1.std"] + 1e-8)
    n_state = (raw_state - stats["observation.state.mean"]) / (stats["observation.state.std"] + 1e-8)
    with torch.no_grad():
        a, _, _, _, _ = act(n_image, n_state)
    action = a * (stats["action.std"] + 1e-8) + stats["action.mean"]
    save_file(
        contiguous({"observation.images.cam1": raw_image, "observation.state": raw_state, "action": action}),
        os.path.join(OUT, "lerobot_io.safetensors"),
    )
    print("parameters (parity RACCT):", sum(v.numel() for v in model.state_dict().values()))


if __name__ == "__main__":
    main()
