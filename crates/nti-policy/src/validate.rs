//! Fail-closed checks on everything a checkpoint or a forward pass can hand the rest of
//! the system: upper bounds on every size of a [`PolicyConfig`] (checked before a single
//! weight is allocated), sane normalisation statistics, and finite outputs.
//!
//! The bounds are far above any network this crate is meant to run (the paper's preset
//! is ~80 M parameters, chunk 80, 300 image tokens) and far below what would exhaust
//! memory or overflow an index: a checkpoint whose `config.json` says `chunk_size`
//! 10⁹ fails here with the field named, instead of aborting on a 256 GB allocation.

use crate::config::{BackboneConfig, PolicyConfig};
use crate::PolicyError;

/// Largest image side, in pixels.
pub const MAX_IMAGE_SIDE: usize = 4096;
/// Largest number of image channels.
pub const MAX_IMAGE_CHANNELS: usize = 16;
/// Largest state or action vector.
pub const MAX_VECTOR_DIM: usize = 1024;
/// Largest action chunk k (paper 80, LeRobot 100): the decoder's attention is k².
pub const MAX_CHUNK_SIZE: usize = 4096;
/// Largest transformer width, feed-forward width or latent dimension.
pub const MAX_WIDTH: usize = 16_384;
/// Largest number of attention heads.
pub const MAX_HEADS: usize = 256;
/// Largest number of layers of any one stack (encoder, CVAE encoder, decoder).
pub const MAX_LAYERS: usize = 64;
/// Largest recurrent unroll window.
pub const MAX_RECURRENT_WINDOW: usize = 1024;
/// Largest number of small-CNN stages.
pub const MAX_CNN_STAGES: usize = 12;
/// Largest backbone width (ResNet-18 `base_width` or a small-CNN stage's channels).
pub const MAX_BACKBONE_WIDTH: usize = 4096;
/// Largest number of image feature tokens (paper: 15·20 = 300): the encoder's attention
/// matrix grows with its square.
pub const MAX_IMAGE_TOKENS: usize = 4096;
/// Largest number of parameters (2³⁰ ≈ 1.07 G, 4 GiB of f32; paper: ~80 M).
pub const MAX_PARAMETERS: u128 = 1 << 30;
/// Largest layer-norm epsilon (PyTorch's default is 1e-5).
pub const MAX_LAYER_NORM_EPS: f64 = 1.0;
/// Largest accepted standard deviation in normalisation statistics.
pub const MAX_STATS_STD: f32 = 1e6;
/// Largest accepted |mean| in normalisation statistics.
pub const MAX_STATS_MEAN: f32 = 1e9;
/// Largest |value| of a normalised input, in standard deviations: nothing this far from
/// the training data can give a meaningful action.
pub const MAX_NORMALISED_INPUT: f32 = 1e6;

fn config_err(msg: String) -> Result<(), PolicyError> {
    Err(PolicyError::Config(msg))
}

/// Checks every size of `cfg` against its upper bound, `layer_norm_eps` and `dropout`
/// for range, and the estimated parameter count and attention sizes, all with checked
/// arithmetic. The error names the field. Cheap and allocation-free: call it before
/// anything is built from the configuration.
pub fn config_bounds(cfg: &PolicyConfig) -> Result<(), PolicyError> {
    for (name, value, max) in [
        ("image_channels", cfg.image_channels, MAX_IMAGE_CHANNELS),
        ("image_height", cfg.image_height, MAX_IMAGE_SIDE),
        ("image_width", cfg.image_width, MAX_IMAGE_SIDE),
        ("state_dim", cfg.state_dim, MAX_VECTOR_DIM),
        ("action_dim", cfg.action_dim, MAX_VECTOR_DIM),
        ("chunk_size", cfg.chunk_size, MAX_CHUNK_SIZE),
        ("dim_model", cfg.dim_model, MAX_WIDTH),
        ("n_heads", cfg.n_heads, MAX_HEADS),
        ("dim_feedforward", cfg.dim_feedforward, MAX_WIDTH),
        ("n_encoder_layers", cfg.n_encoder_layers, MAX_LAYERS),
        ("n_vae_encoder_layers", cfg.n_vae_encoder_layers, MAX_LAYERS),
        ("n_decoder_layers", cfg.n_decoder_layers, MAX_LAYERS),
        (
            "n_decoder_layers_used",
            cfg.n_decoder_layers_used,
            MAX_LAYERS,
        ),
        ("latent_dim", cfg.latent_dim, MAX_WIDTH),
        (
            "recurrent_window",
            cfg.recurrent_window,
            MAX_RECURRENT_WINDOW,
        ),
    ] {
        if value > max {
            return config_err(format!(
                "`{name}` {value} exceeds the limit {max} (corrupt or foreign config?)"
            ));
        }
    }
    match &cfg.backbone {
        BackboneConfig::ResNet18 { base_width } => {
            if *base_width > MAX_BACKBONE_WIDTH {
                return config_err(format!(
                    "ResNet-18 `base_width` {base_width} exceeds the limit {MAX_BACKBONE_WIDTH}"
                ));
            }
        }
        BackboneConfig::SmallCnn { channels } => {
            if channels.len() > MAX_CNN_STAGES {
                return config_err(format!(
                    "small CNN `channels` has {} stages, the limit is {MAX_CNN_STAGES}",
                    channels.len()
                ));
            }
            if let Some(c) = channels.iter().find(|&&c| c > MAX_BACKBONE_WIDTH) {
                return config_err(format!(
                    "small CNN `channels` entry {c} exceeds the limit {MAX_BACKBONE_WIDTH}"
                ));
            }
        }
    }
    if !(cfg.layer_norm_eps.is_finite()
        && cfg.layer_norm_eps > 0.0
        && cfg.layer_norm_eps <= MAX_LAYER_NORM_EPS)
    {
        return config_err(format!(
            "`layer_norm_eps` {} must be finite and in (0, {MAX_LAYER_NORM_EPS}]",
            cfg.layer_norm_eps
        ));
    }
    if !(cfg.dropout.is_finite() && (0.0..1.0).contains(&cfg.dropout)) {
        return config_err(format!("`dropout` {} must lie in [0, 1)", cfg.dropout));
    }
    // Every size is now small, so these products cannot overflow u128.
    let tokens = cfg.n_image_tokens();
    if tokens > MAX_IMAGE_TOKENS {
        return config_err(format!(
            "`image_height` x `image_width` {}x{} gives {tokens} image tokens, the limit is \
             {MAX_IMAGE_TOKENS}",
            cfg.image_height, cfg.image_width
        ));
    }
    let params = estimated_parameters(cfg);
    if params > MAX_PARAMETERS {
        return config_err(format!(
            "the sizes (`dim_model` {}, `dim_feedforward` {}, layers {}+{}+{}, backbone) give \
             about {params} parameters, the limit is {MAX_PARAMETERS}",
            cfg.dim_model,
            cfg.dim_feedforward,
            cfg.n_encoder_layers,
            cfg.n_vae_encoder_layers,
            cfg.n_decoder_layers
        ));
    }
    Ok(())
}

/// An upper estimate of the number of parameters of the network `cfg` describes.
/// Callers must have checked the per-field bounds (then nothing overflows).
fn estimated_parameters(cfg: &PolicyConfig) -> u128 {
    let u = |v: usize| v as u128;
    let d = u(cfg.dim_model);
    let ff = u(cfg.dim_feedforward);
    // Attention (4 d² + 4 d), feed-forward (2 d ff + d + ff), two or three layer norms.
    let encoder_layer = 4 * d * d + 4 * d + 2 * d * ff + d + ff + 4 * d;
    let decoder_layer = encoder_layer + 4 * d * d + 4 * d + 2 * d;
    let backbone = match &cfg.backbone {
        // ResNet-18 is ~2740 b² weights for base width b (11.2 M at b = 64), plus the stem.
        BackboneConfig::ResNet18 { base_width } => {
            let b = u(*base_width);
            2800 * b * b + 49 * u(cfg.image_channels) * b
        }
        BackboneConfig::SmallCnn { channels } => {
            let mut c_in = u(cfg.image_channels);
            let mut sum = 0;
            for &c in channels {
                sum += 9 * c_in * u(c) + u(c);
                c_in = u(c);
            }
            sum
        }
    };
    let io = d
        * (u(cfg.state_dim)
            + u(cfg.action_dim)
            + u(cfg.latent_dim)
            + u(cfg.chunk_size)
            + u(cfg.backbone.out_channels())
            + 8)
        + 2 * d * u(cfg.latent_dim);
    backbone
        + io
        + u(cfg.n_encoder_layers
            + if cfg.use_vae {
                cfg.n_vae_encoder_layers
            } else {
                0
            })
            * encoder_layer
        + u(cfg.n_decoder_layers) * decoder_layer
}

/// Checks, before the network is built, that a weights file holding
/// `stored_parameters` values can be the network of `cfg`: a file with under a
/// quarter of the estimated parameter count is of another configuration. This bounds
/// what building the model allocates by the size of the file that was read.
pub fn weights_cover(cfg: &PolicyConfig, stored_parameters: usize) -> Result<(), PolicyError> {
    let needed = estimated_parameters(cfg);
    if (stored_parameters as u128).saturating_mul(4) < needed {
        return config_err(format!(
            "the weights hold {stored_parameters} values, the configuration needs about \
             {needed} (checkpoint of another configuration?)"
        ));
    }
    Ok(())
}

/// Checks one set of normalisation statistics: every mean finite with |mean| ≤
/// [`MAX_STATS_MEAN`], every deviation finite with 0 < std ≤ [`MAX_STATS_STD`]
/// (`what` names the feature in the error).
pub fn feature_stats(what: &str, mean: &[f32], std: &[f32]) -> Result<(), PolicyError> {
    if let Some((i, m)) = mean
        .iter()
        .enumerate()
        .find(|(_, m)| !(m.is_finite() && m.abs() <= MAX_STATS_MEAN))
    {
        return config_err(format!(
            "{what} statistics: mean {i} is {m}, it must be finite with |mean| <= {MAX_STATS_MEAN}"
        ));
    }
    if let Some((i, s)) = std
        .iter()
        .enumerate()
        .find(|(_, s)| !(s.is_finite() && **s > 0.0 && **s <= MAX_STATS_STD))
    {
        return config_err(format!(
            "{what} statistics: std {i} is {s}, it must be finite and in (0, {MAX_STATS_STD}]"
        ));
    }
    Ok(())
}

/// Checks a normalised input: every value finite and within
/// [`MAX_NORMALISED_INPUT`] standard deviations of the training mean.
pub fn normalised_input(name: &str, values: &[f32]) -> Result<(), PolicyError> {
    match values
        .iter()
        .position(|v| !(v.is_finite() && v.abs() <= MAX_NORMALISED_INPUT))
    {
        None => Ok(()),
        Some(i) => Err(PolicyError::Input {
            name: name.to_string(),
            reason: format!(
                "value {i} is {} standard deviations from the training data (limit \
                 {MAX_NORMALISED_INPUT}): refusing to act on it",
                values[i]
            ),
        }),
    }
}

/// Checks a network output: every value must be finite, or it is an error, never an
/// action.
pub fn finite_output(name: &str, values: &[f32]) -> Result<(), PolicyError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(i) => Err(PolicyError::Output {
            name: name.to_string(),
            reason: format!("value {i} is {} (not finite)", values[i]),
        }),
    }
}

/// [`finite_output`] on a chunk predicted by the network of `cfg`: its actions (named
/// `cfg.action_key`) and, for the confidence variants, its confidences.
pub fn finite_chunk(
    cfg: &PolicyConfig,
    actions: &[f32],
    confidence: Option<&[f32]>,
) -> Result<(), PolicyError> {
    finite_output(&cfg.action_key, actions)?;
    match confidence {
        Some(c) => finite_output("confidence", c),
        None => Ok(()),
    }
}
