"""PyTorch reference of nti-policy's network (ACT with the paper's confidence head and
shift-recurrent decoder), written from the ACT/LeRobot description with LeRobot's
parameter names. Used by policy_parity.py (golden files) and policy_bench.py.

Not a copy of LeRobot: an independent implementation of the same architecture."""

import math

import torch
import torch.nn as nn
import torch.nn.functional as F


class FrozenBatchNorm2d(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.register_buffer("weight", torch.ones(c))
        self.register_buffer("bias", torch.zeros(c))
        self.register_buffer("running_mean", torch.zeros(c))
        self.register_buffer("running_var", torch.ones(c))

    def forward(self, x):
        scale = self.weight * (self.running_var + 1e-5).rsqrt()
        shift = self.bias - self.running_mean * scale
        return x * scale[None, :, None, None] + shift[None, :, None, None]


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.bn1 = FrozenBatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.bn2 = FrozenBatchNorm2d(cout)
        self.downsample = None
        if stride != 1 or cin != cout:
            self.downsample = nn.Sequential(
                nn.Conv2d(cin, cout, 1, stride, 0, bias=False), FrozenBatchNorm2d(cout)
            )

    def forward(self, x):
        y = F.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        s = x if self.downsample is None else self.downsample(x)
        return F.relu(y + s)


class ResNet18(nn.Module):
    def __init__(self, in_c, w):
        super().__init__()
        self.conv1 = nn.Conv2d(in_c, w, 7, 2, 3, bias=False)
        self.bn1 = FrozenBatchNorm2d(w)
        cin = w
        for i, (cout, s) in enumerate([(w, 1), (2 * w, 2), (4 * w, 2), (8 * w, 2)]):
            setattr(self, f"layer{i + 1}", nn.Sequential(BasicBlock(cin, cout, s), BasicBlock(cout, cout, 1)))
            cin = cout

    def forward(self, x):
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 3, 2, 1)
        for i in range(4):
            x = getattr(self, f"layer{i + 1}")(x)
        return x


class SmallCnn(nn.Module):
    def __init__(self, in_c, channels):
        super().__init__()
        for i, c in enumerate(channels):
            setattr(self, f"conv{i}", nn.Conv2d(in_c, c, 3, 2, 1))
            in_c = c
        self.n = len(channels)

    def forward(self, x):
        for i in range(self.n):
            x = F.relu(getattr(self, f"conv{i}")(x))
        return x


class EncoderLayer(nn.Module):
    def __init__(self, d, h, ff, p):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, h, dropout=p, batch_first=True)
        self.linear1 = nn.Linear(d, ff)
        self.linear2 = nn.Linear(ff, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.drop = nn.Dropout(p)

    def forward(self, x, pos, key_padding_mask=None):
        q = k = x + pos
        a = self.self_attn(q, k, value=x, key_padding_mask=key_padding_mask, need_weights=False)[0]
        x = self.norm1(x + self.drop(a))
        f = self.linear2(self.drop(F.relu(self.linear1(x))))
        return self.norm2(x + self.drop(f))


class DecoderLayer(nn.Module):
    def __init__(self, d, h, ff, p):
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, h, dropout=p, batch_first=True)
        self.multihead_attn = nn.MultiheadAttention(d, h, dropout=p, batch_first=True)
        self.linear1 = nn.Linear(d, ff)
        self.linear2 = nn.Linear(ff, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.norm3 = nn.LayerNorm(d)
        self.drop = nn.Dropout(p)

    def forward(self, x, memory, qpos, mpos):
        q = k = x + qpos
        a = self.self_attn(q, k, value=x, need_weights=False)[0]
        x = self.norm1(x + self.drop(a))
        a = self.multihead_attn(x + qpos, memory + mpos, value=memory, need_weights=False)[0]
        x = self.norm2(x + self.drop(a))
        f = self.linear2(self.drop(F.relu(self.linear1(x))))
        return self.norm3(x + self.drop(f))


def sinusoidal_1d(n, d):
    pos = torch.arange(n, dtype=torch.float64)[:, None]
    j = torch.arange(d)
    angle = pos / torch.pow(10000.0, 2 * (j // 2).double() / d)
    out = torch.where(j % 2 == 0, torch.sin(angle), torch.cos(angle))
    return out.float()


def sinusoidal_2d(h, w, d):
    """DETR/ACT: first d/2 channels encode y, last d/2 x; normalised to (0, 2pi]."""
    half = d // 2
    eps, scale = 1e-6, 2 * math.pi
    ones = torch.ones(1, h, w)
    y = ones.cumsum(1)
    x = ones.cumsum(2)
    y = y / (y[:, -1:, :] + eps) * scale
    x = x / (x[:, :, -1:] + eps) * scale
    freq = 10000.0 ** (2 * (torch.arange(half) // 2) / half)
    x = x[..., None] / freq
    y = y[..., None] / freq
    x = torch.stack((x[..., 0::2].sin(), x[..., 1::2].cos()), dim=-1).flatten(3)
    y = torch.stack((y[..., 0::2].sin(), y[..., 1::2].cos()), dim=-1).flatten(3)
    return torch.cat((y, x), dim=3)[0].reshape(h * w, d)


class Model(nn.Module):
    """cfg: dict with the fields of nti-policy's PolicyConfig."""

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        d, h, ff, p = cfg["dim_model"], cfg["n_heads"], cfg["dim_feedforward"], cfg["dropout"]
        bb = cfg["backbone"]
        if "ResNet18" in bb:
            self.backbone = ResNet18(cfg["image_channels"], bb["ResNet18"]["base_width"])
            bc = 8 * bb["ResNet18"]["base_width"]
        else:
            self.backbone = SmallCnn(cfg["image_channels"], bb["SmallCnn"]["channels"])
            bc = bb["SmallCnn"]["channels"][-1]
        k = cfg["chunk_size"]
        self.vae_encoder_cls_embed = nn.Embedding(1, d)
        self.vae_encoder_robot_state_input_proj = nn.Linear(cfg["state_dim"], d)
        self.vae_encoder_action_input_proj = nn.Linear(cfg["action_dim"], d)
        self.vae_encoder = nn.Module()
        self.vae_encoder.layers = nn.ModuleList(EncoderLayer(d, h, ff, p) for _ in range(cfg["n_vae_encoder_layers"]))
        self.vae_encoder_latent_output_proj = nn.Linear(d, 2 * cfg["latent_dim"])
        self.encoder_img_feat_input_proj = nn.Conv2d(bc, d, 1)
        self.encoder = nn.Module()
        self.encoder.layers = nn.ModuleList(EncoderLayer(d, h, ff, p) for _ in range(cfg["n_encoder_layers"]))
        self.decoder = nn.Module()
        self.decoder.layers = nn.ModuleList(DecoderLayer(d, h, ff, p) for _ in range(cfg["n_decoder_layers"]))
        self.decoder.norm = nn.LayerNorm(d)
        self.encoder_robot_state_input_proj = nn.Linear(cfg["state_dim"], d)
        self.encoder_latent_input_proj = nn.Linear(cfg["latent_dim"], d)
        self.encoder_1d_feature_pos_embed = nn.Embedding(2, d)
        self.decoder_pos_embed = nn.Embedding(k, d)
        self.action_head = nn.Linear(d, cfg["action_dim"])
        if cfg["confidence_head"]:
            self.confidence_head = nn.Linear(d, 1)
        if cfg["recurrent_decoder"]:
            self.decoder_cls_embed = nn.Embedding(1, d)

    def forward(self, image, state, target=None, is_pad=None, prev=None):
        cfg = self.cfg
        b, d, k, L = image.shape[0], cfg["dim_model"], cfg["chunk_size"], cfg["latent_dim"]
        mu = log_var = None
        if target is not None:
            cls = self.vae_encoder_cls_embed.weight[None].expand(b, 1, d)
            s = self.vae_encoder_robot_state_input_proj(state)[:, None]
            a = self.vae_encoder_action_input_proj(target)
            x = torch.cat([cls, s, a], 1)
            mask = torch.cat([torch.zeros(b, 2, dtype=torch.bool), is_pad.bool()], 1)
            pos = sinusoidal_1d(k + 2, d)
            for layer in self.vae_encoder.layers:
                x = layer(x, pos, key_padding_mask=mask)
            params = self.vae_encoder_latent_output_proj(x[:, 0])
            mu, log_var = params[:, :L], params[:, L:]
            z = mu
        else:
            z = torch.zeros(b, L)
        feat = self.encoder_img_feat_input_proj(self.backbone(image))
        fh, fw = feat.shape[2], feat.shape[3]
        tokens = feat.flatten(2).transpose(1, 2)
        memory = torch.cat([self.encoder_latent_input_proj(z)[:, None],
                            self.encoder_robot_state_input_proj(state)[:, None], tokens], 1)
        mpos = torch.cat([self.encoder_1d_feature_pos_embed.weight, sinusoidal_2d(fh, fw, d)], 0)
        for layer in self.encoder.layers:
            memory = layer(memory, mpos)
        qpos = self.decoder_pos_embed.weight
        if prev is not None and cfg["recurrent_decoder"]:
            cls = self.decoder_cls_embed.weight[None].expand(b, 1, d)
            x = torch.cat([prev[:, 1:], cls], 1) + qpos
        else:
            x = torch.zeros(b, k, d)
        for layer in list(self.decoder.layers)[: cfg["n_decoder_layers_used"]]:
            x = layer(x, memory, qpos, mpos)
        out = self.decoder.norm(x)
        actions = self.action_head(out)
        conf = torch.sigmoid(self.confidence_head(out)).squeeze(-1) if cfg["confidence_head"] else None
        return actions, conf, out, mu, log_var


def randomise_buffers_and_norms(model, gen):
    """Gives batch-norm buffers and layer norms non-trivial values so parity tests them."""
    for name, buf in model.named_buffers():
        if name.endswith("running_var"):
            buf.copy_(0.5 + torch.rand(buf.shape, generator=gen))
        else:
            buf.copy_(0.2 * torch.randn(buf.shape, generator=gen) + (1.0 if name.endswith("weight") else 0.0))
    for m in model.modules():
        if isinstance(m, nn.LayerNorm):
            m.weight.data.copy_(1.0 + 0.1 * torch.randn(m.weight.shape, generator=gen))
            m.bias.data.copy_(0.1 * torch.randn(m.bias.shape, generator=gen))
        if isinstance(m, nn.MultiheadAttention):
            m.in_proj_bias.data.copy_(0.05 * torch.randn(m.in_proj_bias.shape, generator=gen))


def state_dict_with_prefix(model):
    return {f"model.{k}": v.detach().contiguous().clone() for k, v in model.state_dict().items()}
