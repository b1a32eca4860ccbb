//! The network: ACT (Zhao et al. 2023) with the paper's two switches, the sigmoid
//! confidence head (ACCT) and the shift-recurrent decoder (RACT); both give RACCT.
//!
//! Tensor names are LeRobot's ACT names under `model.` (e.g.
//! `model.encoder.layers.0.self_attn.in_proj_weight`, `model.decoder_pos_embed.weight`),
//! plus `model.confidence_head` and `model.decoder_cls_embed` for the paper's additions.

use candle_core::{DType, Device, Module, Tensor, D};
use candle_nn::{Init, VarBuilder, VarMap};

use crate::backbone::{is_frozen_batch_norm, Backbone};
use crate::config::PolicyConfig;
use crate::nn::{
    embedding, fast, sinusoidal_1d, sinusoidal_2d, Ctx, DecoderLayer, EncoderLayer, LayerNorm,
    Linear, SeededInit,
};
use crate::PolicyError;

/// Normalised inputs of one step for a batch.
pub struct StepInput<'a> {
    /// Normalised image (B, C, H, W).
    pub image: &'a Tensor,
    /// Normalised state (B, state_dim).
    pub state: &'a Tensor,
    /// Training target: normalised action chunk (B, k, action_dim) and its padding
    /// flags (B, k) as 0/1 f32 (1 = past the end of the episode). With a target the
    /// CVAE encoder runs and gives z; without, z = 0 (ACT's inference).
    pub target: Option<(&'a Tensor, &'a Tensor)>,
}

/// Outputs of one step.
pub struct StepOutput {
    /// Normalised action chunk (B, k, action_dim).
    pub actions: Tensor,
    /// Confidences in (0, 1), (B, k), for the confidence variants.
    pub confidence: Option<Tensor>,
    /// Decoder output (B, k, d_model): the recurrent state fed to the next step.
    pub decoder_out: Tensor,
    /// CVAE posterior mean and log-variance (B, latent), when a target was given.
    pub latent: Option<(Tensor, Tensor)>,
}

struct VaeEncoder {
    cls_embed: Tensor,
    state_proj: Linear,
    action_proj: Linear,
    layers: Vec<EncoderLayer>,
    latent_out_proj: Linear,
    pos: Tensor,
}

/// The action(-confidence) chunking transformer.
pub struct ChunkingModel {
    cfg: PolicyConfig,
    device: Device,
    backbone: Backbone,
    img_proj_weight: Tensor,
    img_proj_bias: Tensor,
    vae: Option<VaeEncoder>,
    encoder_layers: Vec<EncoderLayer>,
    decoder_layers: Vec<DecoderLayer>,
    decoder_norm: LayerNorm,
    state_proj: Linear,
    latent_proj: Linear,
    pos_1d: Tensor,
    decoder_pos: Tensor,
    action_head: Linear,
    confidence_head: Option<Linear>,
    decoder_cls: Option<Tensor>,
    image_pos: Tensor,
}

impl ChunkingModel {
    /// Builds the network with weights drawn from `seed`, stored in `varmap` under
    /// their checkpoint names.
    pub fn new(
        cfg: &PolicyConfig,
        varmap: &VarMap,
        seed: u64,
        device: &Device,
    ) -> Result<Self, PolicyError> {
        cfg.validate()?;
        let vb = SeededInit::builder(varmap, seed, device).pp("model");
        Ok(Self::build(cfg, vb, device)?)
    }

    fn build(cfg: &PolicyConfig, vb: VarBuilder, device: &Device) -> candle_core::Result<Self> {
        let d = cfg.dim_model;
        let layer = |vb: VarBuilder| {
            EncoderLayer::new(
                d,
                cfg.n_heads,
                cfg.dim_feedforward,
                cfg.dropout,
                cfg.layer_norm_eps,
                vb,
            )
        };
        let backbone = Backbone::new(&cfg.backbone, cfg.image_channels, vb.pp("backbone"))?;
        let vae = if cfg.use_vae {
            let evb = vb.pp("vae_encoder");
            Some(VaeEncoder {
                cls_embed: embedding(1, d, vb.pp("vae_encoder_cls_embed"))?,
                state_proj: Linear::new(
                    cfg.state_dim,
                    d,
                    vb.pp("vae_encoder_robot_state_input_proj"),
                )?,
                action_proj: Linear::new(
                    cfg.action_dim,
                    d,
                    vb.pp("vae_encoder_action_input_proj"),
                )?,
                layers: (0..cfg.n_vae_encoder_layers)
                    .map(|i| layer(evb.pp(format!("layers.{i}"))))
                    .collect::<candle_core::Result<_>>()?,
                latent_out_proj: Linear::new(
                    d,
                    2 * cfg.latent_dim,
                    vb.pp("vae_encoder_latent_output_proj"),
                )?,
                pos: sinusoidal_1d(cfg.chunk_size + 2, d, device)?,
            })
        } else {
            None
        };
        let bc = cfg.backbone.out_channels();
        let pvb = vb.pp("encoder_img_feat_input_proj");
        let bound = 1.0 / (bc as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let img_proj_weight = pvb.get_with_hints((d, bc, 1, 1), "weight", init)?;
        let img_proj_bias = pvb.get_with_hints(d, "bias", init)?;
        let encoder_layers = (0..cfg.n_encoder_layers)
            .map(|i| layer(vb.pp(format!("encoder.layers.{i}"))))
            .collect::<candle_core::Result<_>>()?;
        let decoder_layers = (0..cfg.n_decoder_layers)
            .map(|i| {
                DecoderLayer::new(
                    d,
                    cfg.n_heads,
                    cfg.dim_feedforward,
                    cfg.dropout,
                    cfg.layer_norm_eps,
                    vb.pp(format!("decoder.layers.{i}")),
                )
            })
            .collect::<candle_core::Result<_>>()?;
        let decoder_norm = LayerNorm::new(d, cfg.layer_norm_eps, vb.pp("decoder.norm"))?;
        let state_proj = Linear::new(cfg.state_dim, d, vb.pp("encoder_robot_state_input_proj"))?;
        let latent_proj = Linear::new(cfg.latent_dim, d, vb.pp("encoder_latent_input_proj"))?;
        let pos_1d = embedding(2, d, vb.pp("encoder_1d_feature_pos_embed"))?;
        let decoder_pos = embedding(cfg.chunk_size, d, vb.pp("decoder_pos_embed"))?;
        let action_head = Linear::new(d, cfg.action_dim, vb.pp("action_head"))?;
        let confidence_head = if cfg.confidence_head {
            Some(Linear::new(d, 1, vb.pp("confidence_head"))?)
        } else {
            None
        };
        let decoder_cls = if cfg.recurrent_decoder {
            Some(embedding(1, d, vb.pp("decoder_cls_embed"))?)
        } else {
            None
        };
        let (fh, fw) = cfg.backbone.feature_size(cfg.image_height, cfg.image_width);
        let image_pos = sinusoidal_2d(fh, fw, d, device)?;
        Ok(ChunkingModel {
            cfg: cfg.clone(),
            device: device.clone(),
            backbone,
            img_proj_weight,
            img_proj_bias,
            vae,
            encoder_layers,
            decoder_layers,
            decoder_norm,
            state_proj,
            latent_proj,
            pos_1d,
            decoder_pos,
            action_head,
            confidence_head,
            decoder_cls,
            image_pos,
        })
    }

    /// The configuration the model was built from.
    pub fn config(&self) -> &PolicyConfig {
        &self.cfg
    }

    /// The device the weights live on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Replaces the run-time ensemble setting of the configuration (no weights depend on it).
    pub(crate) fn set_ensemble(&mut self, ensemble: crate::EnsembleConfig) {
        self.cfg.ensemble = ensemble;
    }

    /// One forward step (ACT's forward, with the paper's switches).
    ///
    /// `previous` is the decoder output of the previous step (RACT/RACCT); `None` at
    /// the first step, where the decoder gets ACT's zero queries. Ignored by the
    /// non-recurrent variants.
    pub fn forward_step(
        &self,
        input: &StepInput,
        previous: Option<&Tensor>,
    ) -> Result<StepOutput, PolicyError> {
        // On a rayon worker: the kernels' parallel loops then split without a hand-off.
        Ok(fast::in_pool(self.keeps_pool_warm(), || {
            self.forward_impl(input, previous, &mut Ctx::eval())
        })?)
    }

    /// Whether this model's steps keep rayon's other workers awake while they run
    /// (large input images on the CPU: see `fast::in_pool`; on a GPU the CPU threads
    /// only queue work).
    pub(crate) fn keeps_pool_warm(&self) -> bool {
        let cfg = self.config();
        self.device.is_cpu() && cfg.image_height * cfg.image_width >= fast::WARM_POOL_PIXELS
    }

    pub(crate) fn forward_impl(
        &self,
        input: &StepInput,
        previous: Option<&Tensor>,
        ctx: &mut Ctx,
    ) -> candle_core::Result<StepOutput> {
        let cfg = &self.cfg;
        let d = cfg.dim_model;
        let k = cfg.chunk_size;
        let (b, _, _, _) = input.image.dims4()?;

        // CVAE encoder over [CLS, state, action chunk] gives the style variable z.
        let (z, latent) = match (&self.vae, input.target) {
            (Some(vae), Some((actions, is_pad))) => {
                let cls = vae.cls_embed.unsqueeze(0)?.broadcast_as((b, 1, d))?;
                let state = vae.state_proj.forward(input.state)?.unsqueeze(1)?;
                let acts = vae.action_proj.forward(actions)?;
                let mut x = Tensor::cat(&[&cls, &state, &acts], 1)?;
                // Padded actions are masked out as keys.
                let keep = Tensor::zeros((b, 2), DType::F32, &self.device)?;
                let bias = (Tensor::cat(&[&keep, is_pad], 1)? * -1e9)?.reshape((b, 1, 1, k + 2))?;
                for l in &vae.layers {
                    x = l.forward(&x, &vae.pos, Some(&bias), ctx)?;
                }
                let params = vae
                    .latent_out_proj
                    .forward(&x.narrow(1, 0, 1)?.squeeze(1)?)?;
                let mu = params.narrow(1, 0, cfg.latent_dim)?;
                let log_var = params.narrow(1, cfg.latent_dim, cfg.latent_dim)?;
                let z = if ctx.is_train() {
                    let eps = ctx.randn(mu.shape(), &self.device)?;
                    (&mu + (log_var.clone() * 0.5)?.exp()?.mul(&eps)?)?
                } else {
                    mu.clone()
                };
                (z, Some((mu, log_var)))
            }
            _ => (
                Tensor::zeros((b, cfg.latent_dim), DType::F32, &self.device)?,
                None,
            ),
        };

        // Encoder tokens: [z, state, image features (row-major)].
        let feat = self.backbone.forward(input.image)?;
        let feat = fast::conv2d_bias_act(
            &feat,
            &self.img_proj_weight,
            &self.img_proj_bias,
            1,
            0,
            false,
        )?;
        let (_, _, fh, fw) = feat.dims4()?;
        if fh * fw != self.image_pos.dim(0)? {
            candle_core::bail!("feature map {fh}x{fw} does not match the configured image size");
        }
        let img_tokens = feat.flatten_from(2)?.transpose(1, 2)?;
        let z_tok = self.latent_proj.forward(&z)?.unsqueeze(1)?;
        let s_tok = self.state_proj.forward(input.state)?.unsqueeze(1)?;
        let mut memory = Tensor::cat(&[&z_tok, &s_tok, &img_tokens], 1)?;
        let memory_pos = Tensor::cat(&[&self.pos_1d, &self.image_pos], 0)?;
        for l in &self.encoder_layers {
            memory = l.forward(&memory, &memory_pos, None, ctx)?;
        }

        // Decoder queries: zeros (ACT), or the shifted previous output (paper, Sec.
        // III-B2): drop the leftmost token, append the learned CLS on the right, add
        // the position embeddings (s_k^{t−1} = s_{k−1}^t).
        let mut x = match (&self.decoder_cls, previous) {
            (Some(cls), Some(prev)) => {
                let shifted = prev.narrow(1, 1, k - 1)?;
                let cls = cls.unsqueeze(0)?.broadcast_as((b, 1, d))?;
                Tensor::cat(&[&shifted, &cls], 1)?.broadcast_add(&self.decoder_pos)?
            }
            _ => Tensor::zeros((b, k, d), DType::F32, &self.device)?,
        };
        for l in self.decoder_layers.iter().take(cfg.n_decoder_layers_used) {
            x = l.forward(&x, &memory, &self.decoder_pos, &memory_pos, ctx)?;
        }
        let decoder_out = self.decoder_norm.forward(&x)?;
        let actions = self.action_head.forward(&decoder_out)?;
        let confidence = match &self.confidence_head {
            Some(head) => Some(candle_nn::ops::sigmoid(
                &head.forward(&decoder_out)?.squeeze(D::Minus1)?,
            )?),
            None => None,
        };
        Ok(StepOutput {
            actions,
            confidence,
            decoder_out,
            latent,
        })
    }
}

/// Whether the tensor of this checkpoint name is trained: not a frozen batch-norm
/// buffer and not one of the original ACT's unused decoder layers.
pub fn is_trainable(name: &str, cfg: &PolicyConfig) -> bool {
    if is_frozen_batch_norm(name) {
        return false;
    }
    if let Some(rest) = name.strip_prefix("model.decoder.layers.") {
        if let Some(idx) = rest.split('.').next().and_then(|s| s.parse::<usize>().ok()) {
            return idx < cfg.n_decoder_layers_used;
        }
    }
    true
}

/// Number of parameters of a model (every tensor of its checkpoint, frozen included).
pub fn parameter_count(varmap: &VarMap) -> usize {
    varmap.all_vars().iter().map(|v| v.elem_count()).sum()
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor};
    use candle_nn::VarMap;

    use super::*;
    use crate::config::BackboneConfig;
    use crate::nn::fast::testing::max_diff;
    use crate::nn::fast::{with_stock_ops, with_winograd_mode, WinogradMode};
    use crate::Variant;

    fn pattern(shape: &[usize], seed: f32) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n)
            .map(|i| (i as f32 * 0.37 + seed).sin() * 0.8)
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    /// Forward outputs of the fast kernels and of Candle's stock ops, and the gradient
    /// of every trained tensor, agree (ResNet with frozen batch norm and the small CNN).
    #[test]
    fn fast_kernels_match_stock_candle_in_outputs_and_gradients() {
        for backbone in [
            BackboneConfig::ResNet18 { base_width: 4 },
            BackboneConfig::SmallCnn {
                channels: vec![4, 8, 8],
            },
        ] {
            let cfg = PolicyConfig {
                image_channels: 3,
                image_height: 64,
                image_width: 64,
                chunk_size: 4,
                backbone,
                dim_model: 16,
                n_heads: 2,
                dim_feedforward: 32,
                latent_dim: 4,
                ..PolicyConfig::small(Variant::Racct)
            };
            let varmap = VarMap::new();
            let model = ChunkingModel::new(&cfg, &varmap, 3, &Device::Cpu).unwrap();
            // Non-trivial frozen batch-norm statistics.
            for (name, var) in varmap.data().lock().unwrap().iter() {
                if is_frozen_batch_norm(name) {
                    let n = var.elem_count();
                    let v = if name.ends_with("running_var") {
                        (pattern(&[n], 1.0).abs().unwrap() + 0.5).unwrap()
                    } else {
                        pattern(&[n], name.len() as f32)
                    };
                    var.set(&v).unwrap();
                }
            }
            let image = pattern(&[2, 3, 64, 64], 0.5).relu().unwrap();
            let state = pattern(&[2, cfg.state_dim], 2.0);
            let actions = pattern(&[2, 4, cfg.action_dim], 3.0);
            let pad = Tensor::zeros((2, 4), DType::F32, &Device::Cpu).unwrap();
            let run = || {
                let input = StepInput {
                    image: &image,
                    state: &state,
                    target: Some((&actions, &pad)),
                };
                let out = model.forward_impl(&input, None, &mut Ctx::eval()).unwrap();
                let loss = (out.actions.sqr().unwrap().sum_all().unwrap()
                    + out.confidence.clone().unwrap().sum_all().unwrap())
                .unwrap();
                (out, loss.backward().unwrap())
            };
            let (fast, fast_grads) = run();
            let (stock, stock_grads) = with_stock_ops(run);
            assert!(max_diff(&fast.actions, &stock.actions) < 1e-5);
            assert!(max_diff(&fast.decoder_out, &stock.decoder_out) < 1e-5);
            let vars = varmap.data().lock().unwrap();
            let mut compared = 0;
            for (name, var) in vars.iter() {
                let (Some(f), Some(s)) = (fast_grads.get(var), stock_grads.get(var)) else {
                    assert!(
                        fast_grads.get(var).is_none() && stock_grads.get(var).is_none(),
                        "{name}: a gradient on one path only"
                    );
                    continue;
                };
                let scale = s.abs().unwrap().max_keepdim(0).unwrap();
                let scale = scale.flatten_all().unwrap().max(0).unwrap();
                let scale = scale.to_scalar::<f32>().unwrap().max(1.0);
                assert!(max_diff(f, s) < 1e-4 * scale, "{name}");
                compared += 1;
            }
            assert!(compared > 20);
        }
    }

    /// The shipped small RACCT (testdata/models/racct-small).
    fn shipped_policy() -> crate::ChunkingPolicy {
        let dir = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../testdata/models/racct-small"
        );
        crate::ChunkingPolicy::load(std::path::Path::new(dir)).unwrap()
    }

    /// The shipped small RACCT gives the same outputs with the fast kernels as with
    /// Candle's stock ops.
    #[test]
    fn shipped_model_outputs_are_unchanged_by_the_fast_kernels() {
        let policy = shipped_policy();
        let model = policy.model();
        let cfg = model.config();
        let image = pattern(
            &[1, cfg.image_channels, cfg.image_height, cfg.image_width],
            0.1,
        )
        .gt(0.3)
        .unwrap()
        .to_dtype(DType::F32)
        .unwrap();
        let state = pattern(&[1, cfg.state_dim], 0.7);
        let run = || {
            let input = StepInput {
                image: &image,
                state: &state,
                target: None,
            };
            let first = model.forward_step(&input, None).unwrap();
            let second = model
                .forward_step(&input, Some(&first.decoder_out))
                .unwrap();
            (first, second)
        };
        let (f1, f2) = run();
        let (s1, s2) = with_stock_ops(run);
        assert!(max_diff(&f1.actions, &s1.actions) < 1e-5);
        assert!(max_diff(&f2.actions, &s2.actions) < 1e-5);
        assert!(
            max_diff(
                f2.confidence.as_ref().unwrap(),
                s2.confidence.as_ref().unwrap()
            ) < 1e-5
        );
    }

    /// The shipped small RACCT's outputs are bit for bit the same with the Winograd
    /// convolutions on (the default) as off: its CNN has no stride-1 3x3 convolution,
    /// so its closed-loop results do not change.
    #[test]
    fn shipped_model_outputs_are_untouched_by_the_winograd_convolutions() {
        let policy = shipped_policy();
        let model = policy.model();
        let cfg = model.config();
        let image = pattern(
            &[1, cfg.image_channels, cfg.image_height, cfg.image_width],
            0.1,
        );
        let state = pattern(&[1, cfg.state_dim], 0.7);
        let bits = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let run = |mode| {
            with_winograd_mode(mode, || {
                let input = StepInput {
                    image: &image,
                    state: &state,
                    target: None,
                };
                let out = model.forward_step(&input, None).unwrap();
                (bits(&out.actions), bits(&out.decoder_out))
            })
        };
        assert_eq!(run(WinogradMode::Auto(4)), run(WinogradMode::Off));
        assert_eq!(run(WinogradMode::Auto(2)), run(WinogradMode::Off));
    }

    /// The PyTorch parity model (ResNet-18 structure at width 8) with every 3x3 stride-1
    /// convolution as a Winograd one, F(2x2) and F(4x4), still within tests/parity.rs's
    /// 1e-4 of PyTorch's outputs (by default its convolutions are too small for them).
    #[test]
    fn winograd_convolutions_keep_the_pytorch_parity() {
        let data = |name: &str| {
            std::path::Path::new(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../testdata/policy"
            ))
            .join(name)
        };
        let text = std::fs::read_to_string(data("parity_config.json")).unwrap();
        let value: serde_json::Value = serde_json::from_str(&text).unwrap();
        let cfg: PolicyConfig = serde_json::from_value(value["policy"].clone()).unwrap();
        let varmap = VarMap::new();
        let model = ChunkingModel::new(&cfg, &varmap, 0, &Device::Cpu).unwrap();
        crate::checkpoint::load_weights(&varmap, &data("parity_weights.safetensors"), &Device::Cpu)
            .unwrap();
        let t =
            candle_core::safetensors::load(data("parity_io.safetensors"), &Device::Cpu).unwrap();
        for m in [2, 4] {
            with_winograd_mode(WinogradMode::Always(m), || {
                let input = StepInput {
                    image: &t["image"],
                    state: &t["state"],
                    target: None,
                };
                let first = model.forward_step(&input, None).unwrap();
                let input2 = StepInput {
                    image: &t["image2"],
                    state: &t["state2"],
                    target: None,
                };
                let second = model
                    .forward_step(&input2, Some(&first.decoder_out))
                    .unwrap();
                for (name, out, golden) in [
                    ("actions", &first.actions, "step1.actions"),
                    (
                        "confidence",
                        first.confidence.as_ref().unwrap(),
                        "step1.confidence",
                    ),
                    ("decoder output", &first.decoder_out, "step1.decoder_out"),
                    ("second actions", &second.actions, "step2.actions"),
                    (
                        "second confidence",
                        second.confidence.as_ref().unwrap(),
                        "step2.confidence",
                    ),
                ] {
                    let d = max_diff(out, &t[golden]);
                    assert!(d < 1e-4, "F({m}x{m}) {name}: {d}");
                    println!("F({m}x{m}) {name}: {d:.1e}");
                }
            });
        }
    }
}
