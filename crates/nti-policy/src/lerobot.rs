//! Loading a LeRobot ACT checkpoint directory into the ACT variant.
//!
//! A LeRobot (0.4) `pretrained_model/` directory holds `config.json` (its `ACTConfig`),
//! `model.safetensors` (the policy's state dict: `model.backbone.*`,
//! `model.encoder.layers.*`, … — the names [`crate::ChunkingModel`] uses) and the
//! normaliser files of its processor pipeline
//! (`policy_preprocessor_step_*_normalizer_processor.safetensors`, keys
//! `<feature>.mean` / `<feature>.std`). Older checkpoints keep the statistics inside
//! `model.safetensors` as `normalize_inputs.buffer_<feature>.mean` etc.; both are read.
//! Only single-camera, post-norm, ReLU, ResNet-18 ACT models map onto this crate.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::Deserialize;

use crate::checkpoint::{assign, load_tensors, read_json};
use crate::config::{BackboneConfig, PolicyConfig, Variant};
use crate::ensemble::EnsembleConfig;
use crate::model::ChunkingModel;
use crate::normalise::{FeatureStats, NormStats};
use crate::policy::ChunkingPolicy;
use crate::PolicyError;

#[derive(Deserialize)]
struct Feature {
    #[serde(rename = "type")]
    kind: String,
    shape: Vec<usize>,
}

#[derive(Deserialize)]
struct ActConfig {
    #[serde(rename = "type", default)]
    kind: Option<String>,
    input_features: HashMap<String, Feature>,
    output_features: HashMap<String, Feature>,
    chunk_size: usize,
    #[serde(default = "default_backbone")]
    vision_backbone: String,
    #[serde(default)]
    replace_final_stride_with_dilation: bool,
    #[serde(default)]
    pre_norm: bool,
    dim_model: usize,
    n_heads: usize,
    dim_feedforward: usize,
    #[serde(default = "default_activation")]
    feedforward_activation: String,
    n_encoder_layers: usize,
    n_decoder_layers: usize,
    #[serde(default = "default_true")]
    use_vae: bool,
    latent_dim: usize,
    n_vae_encoder_layers: usize,
    #[serde(default)]
    temporal_ensemble_coeff: Option<f64>,
    #[serde(default)]
    dropout: f32,
    #[serde(default = "default_kl")]
    kl_weight: f64,
}

fn default_backbone() -> String {
    "resnet18".into()
}
fn default_activation() -> String {
    "relu".into()
}
fn default_true() -> bool {
    true
}
fn default_kl() -> f64 {
    10.0
}

fn err(path: &Path, reason: impl Into<String>) -> PolicyError {
    PolicyError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn feature_of<'a>(
    features: &'a HashMap<String, Feature>,
    kind: &str,
    path: &Path,
) -> Result<(&'a String, &'a Feature), PolicyError> {
    let mut found: Vec<(&String, &Feature)> =
        features.iter().filter(|(_, f)| f.kind == kind).collect();
    found.sort_by(|a, b| a.0.cmp(b.0));
    match found.len() {
        1 => Ok(found[0]),
        0 => Err(err(path, format!("no {kind} feature in the config"))),
        n => Err(err(
            path,
            format!("{n} {kind} features; nti-policy supports exactly one"),
        )),
    }
}

/// Reads a LeRobot ACT `config.json` into a [`PolicyConfig`] of the ACT variant.
/// `base_width` is the ResNet-18 width read from the weights (64 for LeRobot's).
fn config_from_lerobot(
    path: &Path,
    act: &ActConfig,
    base_width: usize,
) -> Result<PolicyConfig, PolicyError> {
    if let Some(kind) = &act.kind {
        if kind != "act" {
            return Err(err(path, format!("policy type `{kind}` is not `act`")));
        }
    }
    if act.vision_backbone != "resnet18" {
        return Err(err(
            path,
            format!(
                "vision backbone `{}` is not supported (resnet18 only)",
                act.vision_backbone
            ),
        ));
    }
    if act.replace_final_stride_with_dilation
        || act.pre_norm
        || act.feedforward_activation != "relu"
    {
        return Err(err(
            path,
            "only post-norm, ReLU, undilated ACT models are supported",
        ));
    }
    let (image_key, image) = feature_of(&act.input_features, "VISUAL", path)?;
    let (state_key, state) = feature_of(&act.input_features, "STATE", path)?;
    let (action_key, action) = feature_of(&act.output_features, "ACTION", path)?;
    let [c, h, w] = image.shape[..] else {
        return Err(err(
            path,
            format!(
                "image feature `{image_key}` shape {:?} is not [C, H, W]",
                image.shape
            ),
        ));
    };
    let (&[s], &[a]) = (&state.shape[..], &action.shape[..]) else {
        return Err(err(path, "state and action features must be 1-D"));
    };
    let mut cfg = PolicyConfig::paper(Variant::Act);
    cfg.image_channels = c;
    cfg.image_height = h;
    cfg.image_width = w;
    cfg.state_dim = s;
    cfg.action_dim = a;
    cfg.chunk_size = act.chunk_size;
    cfg.backbone = BackboneConfig::ResNet18 { base_width };
    cfg.dim_model = act.dim_model;
    cfg.n_heads = act.n_heads;
    cfg.dim_feedforward = act.dim_feedforward;
    cfg.dropout = act.dropout;
    cfg.n_encoder_layers = act.n_encoder_layers;
    cfg.n_vae_encoder_layers = act.n_vae_encoder_layers;
    cfg.n_decoder_layers = act.n_decoder_layers;
    cfg.n_decoder_layers_used = act.n_decoder_layers;
    cfg.use_vae = act.use_vae;
    cfg.latent_dim = act.latent_dim;
    cfg.loss.kl_weight = act.kl_weight;
    cfg.ensemble = match act.temporal_ensemble_coeff {
        Some(m) => EnsembleConfig {
            decay: m,
            ..EnsembleConfig::act()
        },
        None => EnsembleConfig::act(),
    };
    cfg.image_key = image_key.clone();
    cfg.state_key = state_key.clone();
    cfg.action_key = action_key.clone();
    cfg.validate()?;
    Ok(cfg)
}

/// The statistics of `key`, from the processor files or old-style buffers.
fn stats_for(
    stats: &HashMap<String, Tensor>,
    key: &str,
    n: usize,
    path: &Path,
) -> Result<FeatureStats, PolicyError> {
    let buffer = format!("buffer_{}", key.replace('.', "_"));
    let find = |what: &str| -> Option<&Tensor> {
        stats.get(&format!("{key}.{what}")).or_else(|| {
            stats
                .iter()
                .find(|(k, _)| k.contains(&buffer) && k.ends_with(&format!(".{what}")))
                .map(|(_, v)| v)
        })
    };
    match (find("mean"), find("std")) {
        (Some(m), Some(s)) => {
            let mean = m.flatten_all()?.to_vec1::<f32>()?;
            let std = s.flatten_all()?.to_vec1::<f32>()?;
            if mean.len() != n || std.len() != n {
                return Err(err(
                    path,
                    format!(
                        "statistics of `{key}` have {} entries, expected {n}",
                        mean.len()
                    ),
                ));
            }
            Ok(FeatureStats { mean, std })
        }
        _ => Err(err(
            path,
            format!("no mean/std statistics for `{key}` (normaliser processor file missing?)"),
        )),
    }
}

/// Loads a LeRobot ACT checkpoint directory (config, weights, normaliser) as an ACT
/// [`ChunkingPolicy`] with ACT's temporal ensemble, on the CPU.
pub fn load_lerobot(dir: &Path) -> Result<ChunkingPolicy, PolicyError> {
    load_lerobot_on(dir, &Device::Cpu)
}

/// [`load_lerobot`] onto a given device (e.g. a GPU from
/// [`crate::DeviceChoice::open`]).
pub fn load_lerobot_on(dir: &Path, device: &Device) -> Result<ChunkingPolicy, PolicyError> {
    let device = device.clone();
    let cpath = dir.join("config.json");
    let act: ActConfig = read_json(&cpath)?;
    let wpath = dir.join("model.safetensors");
    let tensors = load_tensors(&wpath, &device)?;
    let base_width = tensors
        .get("model.backbone.conv1.weight")
        .ok_or_else(|| err(&wpath, "tensor `model.backbone.conv1.weight` is missing"))?
        .dim(0)?;
    let cfg = config_from_lerobot(&cpath, &act, base_width)?;

    let mut stats_tensors: HashMap<String, Tensor> = tensors
        .iter()
        .filter(|(k, _)| k.contains("normalize"))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    let entries = std::fs::read_dir(dir).map_err(|source| PolicyError::Io {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut files: Vec<_> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.ends_with("normalizer_processor.safetensors"))
        })
        .collect();
    files.sort();
    for f in &files {
        stats_tensors.extend(load_tensors(f, &device)?);
    }
    let stats = NormStats {
        image: stats_for(&stats_tensors, &cfg.image_key, cfg.image_channels, dir)?,
        state: stats_for(&stats_tensors, &cfg.state_key, cfg.state_dim, dir)?,
        action: stats_for(&stats_tensors, &cfg.action_key, cfg.action_dim, dir)?,
    };

    crate::validate::weights_cover(&cfg, tensors.values().map(|t| t.elem_count()).sum())?;
    let varmap = VarMap::new();
    let model = ChunkingModel::new(&cfg, &varmap, 0, &device)?;
    // LeRobot stores the fixed CVAE position table and (old versions) the normaliser
    // buffers in the state dict; the model recomputes the former.
    assign(&varmap, tensors, &wpath, &|k| {
        k == "model.vae_encoder_pos_enc" || k.contains("normalize")
    })?;
    ChunkingPolicy::new(model, varmap, stats)
}
