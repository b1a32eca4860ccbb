//! Model, loss and ensemble configuration, with the paper's values as defaults and the
//! two presets (`paper`, `small`).
//!
//! Every field is serialised into a checkpoint's `config.json`, so a checkpoint fully
//! describes the network that reads it.

use serde::{Deserialize, Serialize};

use crate::ensemble::EnsembleConfig;
use crate::loss::LossConfig;
use crate::PolicyError;

/// The four models of the paper's ablation: one network with two switches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Variant {
    /// ACT (Zhao et al. 2023): neither confidence head nor recurrent decoder.
    Act,
    /// ACCT: confidence head only.
    Acct,
    /// RACT: shift-recurrent decoder only.
    Ract,
    /// RACCT: both (the paper's model).
    Racct,
}

impl Variant {
    /// All four variants, in the paper's order.
    pub const ALL: [Variant; 4] = [Variant::Act, Variant::Acct, Variant::Ract, Variant::Racct];

    /// Whether the variant has the sigmoid confidence head.
    pub fn has_confidence_head(self) -> bool {
        matches!(self, Variant::Acct | Variant::Racct)
    }

    /// Whether the variant has the shift-recurrent decoder.
    pub fn is_recurrent(self) -> bool {
        matches!(self, Variant::Ract | Variant::Racct)
    }

    /// The variant with the given switches.
    pub fn from_switches(confidence_head: bool, recurrent_decoder: bool) -> Self {
        match (confidence_head, recurrent_decoder) {
            (false, false) => Variant::Act,
            (true, false) => Variant::Acct,
            (false, true) => Variant::Ract,
            (true, true) => Variant::Racct,
        }
    }
}

impl std::fmt::Display for Variant {
    /// The lower-case name: `act`, `acct`, `ract`, `racct`.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Variant::Act => "act",
            Variant::Acct => "acct",
            Variant::Ract => "ract",
            Variant::Racct => "racct",
        })
    }
}

impl std::str::FromStr for Variant {
    type Err = PolicyError;

    /// Parses a name, any case.
    ///
    /// ```
    /// use nti_policy::Variant;
    /// assert_eq!("RACCT".parse::<Variant>().unwrap(), Variant::Racct);
    /// assert_eq!(Variant::Acct.to_string().parse::<Variant>().unwrap(), Variant::Acct);
    /// assert!("transformer".parse::<Variant>().is_err());
    /// ```
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Variant::ALL
            .into_iter()
            .find(|v| v.to_string().eq_ignore_ascii_case(s))
            .ok_or_else(|| {
                PolicyError::Config(format!("variant `{s}`: expected act, acct, ract or racct"))
            })
    }
}

/// The image feature extractor.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum BackboneConfig {
    /// ResNet-18 (He et al. 2016) with frozen batch norm, returning the last feature map
    /// (stride 32). `base_width` is 64 in the real network; a smaller width keeps the
    /// same structure at a fraction of the size (used by the parity test data).
    ResNet18 {
        /// Channels of the stem and of `layer1` (64 in ResNet-18); layers 2-4 double it.
        base_width: usize,
    },
    /// A small plain CNN for binary masks: 3x3 convolutions of stride 2 with bias and
    /// ReLU, one per entry of `channels` (feature stride `2^len`).
    SmallCnn {
        /// Output channels of each stride-2 convolution.
        channels: Vec<usize>,
    },
}

impl BackboneConfig {
    /// ResNet-18 as published.
    pub fn resnet18() -> Self {
        BackboneConfig::ResNet18 { base_width: 64 }
    }

    /// Channels of the feature map the backbone returns.
    pub fn out_channels(&self) -> usize {
        match self {
            BackboneConfig::ResNet18 { base_width } => base_width * 8,
            BackboneConfig::SmallCnn { channels } => channels.last().copied().unwrap_or(0),
        }
    }

    /// Spatial size `(height, width)` of the feature map for an input image.
    pub fn feature_size(&self, height: usize, width: usize) -> (usize, usize) {
        // Output size of a convolution with kernel k, stride s, padding p.
        let out = |n: usize, k: usize, s: usize, p: usize| (n + 2 * p).saturating_sub(k) / s + 1;
        match self {
            BackboneConfig::ResNet18 { .. } => {
                // conv1 (7, 2, 3), max-pool (3, 2, 1), then three stride-2 3x3 convs.
                let mut h = out(out(height, 7, 2, 3), 3, 2, 1);
                let mut w = out(out(width, 7, 2, 3), 3, 2, 1);
                for _ in 0..3 {
                    h = out(h, 3, 2, 1);
                    w = out(w, 3, 2, 1);
                }
                (h, w)
            }
            BackboneConfig::SmallCnn { channels } => {
                let (mut h, mut w) = (height, width);
                for _ in channels {
                    h = out(h, 3, 2, 1);
                    w = out(w, 3, 2, 1);
                }
                (h, w)
            }
        }
    }
}

/// The whole network: inputs, sizes of every part and the two variant switches.
///
/// Field names follow LeRobot's `ACTConfig` where one exists.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// ACCT/RACCT: a sigmoid confidence head beside the action head.
    pub confidence_head: bool,
    /// RACT/RACCT: the shift-recurrent decoder.
    pub recurrent_decoder: bool,
    /// Channels of the (segmented Camera-1) image: 1 for a mask, 3 for the tube-only image.
    pub image_channels: usize,
    /// Image height in pixels.
    pub image_height: usize,
    /// Image width in pixels.
    pub image_width: usize,
    /// Length of the state vector (end-effector pose then end-effector 3-D force, then
    /// the tube-shape features when [`PolicyConfig::tube_shape_state`] is set).
    pub state_dim: usize,
    /// **Ours**: the state ends with features of the tube's shape outside the nose, as
    /// Camera 1's tracker measures it (`nti::perception::tube_shape_state`: its visible
    /// length and how far it bows), so that a tube that buckles while the arm
    /// advances can be told from one that slides in. Off in the paper's and the small
    /// presets and in checkpoints written before it existed.
    #[serde(default)]
    pub tube_shape_state: bool,
    /// Length of one action vector.
    pub action_dim: usize,
    /// Actions predicted per step, k (paper: 80).
    pub chunk_size: usize,
    /// Image feature extractor.
    pub backbone: BackboneConfig,
    /// Transformer width (paper/ACT: 512).
    pub dim_model: usize,
    /// Attention heads (ACT: 8).
    pub n_heads: usize,
    /// Feed-forward width (ACT: 3200).
    pub dim_feedforward: usize,
    /// Dropout probability in the transformer (ACT: 0.1).
    pub dropout: f32,
    /// Transformer encoder layers (ACT: 4).
    pub n_encoder_layers: usize,
    /// CVAE encoder layers (ACT: 4).
    pub n_vae_encoder_layers: usize,
    /// Decoder layers that exist (original ACT: 7; LeRobot: 1).
    pub n_decoder_layers: usize,
    /// Decoder layers actually run, from the first (original ACT: 1 of its 7, the known
    /// quirk; LeRobot: all). The unused layers are kept so checkpoints and parameter
    /// counts match, and are not trained.
    pub n_decoder_layers_used: usize,
    /// Whether the CVAE encoder exists (ACT: true).
    pub use_vae: bool,
    /// Dimension of the style variable z (ACT: 32).
    pub latent_dim: usize,
    /// Layer norm epsilon (PyTorch: 1e-5).
    pub layer_norm_eps: f64,
    /// Loss weights.
    pub loss: LossConfig,
    /// Temporal ensemble used by [`crate::ChunkingPolicy`].
    pub ensemble: EnsembleConfig,
    /// Consecutive steps unrolled per training sample for the recurrent decoder
    /// (**ours**; 1 for the non-recurrent variants).
    pub recurrent_window: usize,
    /// Name of the image tensor in input files (LeRobot style).
    pub image_key: String,
    /// Name of the state tensor in input files.
    pub state_key: String,
    /// Name of the action tensor in input/output files.
    pub action_key: String,
}

impl PolicyConfig {
    /// The paper's size (about 80 M parameters): ResNet-18 on one 480x640 RGB camera,
    /// d_model 512, 8 heads, FF 3200, 4 encoder layers, 4 CVAE layers, the original
    /// ACT decoder (7 layers configured, the first used), chunk 80, z of dimension 32.
    pub fn paper(variant: Variant) -> Self {
        PolicyConfig {
            confidence_head: variant.has_confidence_head(),
            recurrent_decoder: variant.is_recurrent(),
            image_channels: 3,
            image_height: 480,
            image_width: 640,
            state_dim: 6,
            action_dim: 3,
            chunk_size: 80,
            backbone: BackboneConfig::resnet18(),
            dim_model: 512,
            n_heads: 8,
            dim_feedforward: 3200,
            dropout: 0.1,
            n_encoder_layers: 4,
            n_vae_encoder_layers: 4,
            n_decoder_layers: 7,
            n_decoder_layers_used: 1,
            use_vae: true,
            latent_dim: 32,
            layer_norm_eps: 1e-5,
            loss: LossConfig::default(),
            ensemble: if variant.has_confidence_head() {
                EnsembleConfig::confidence_weighted()
            } else {
                EnsembleConfig::act()
            },
            recurrent_window: if variant.is_recurrent() { 4 } else { 1 },
            tube_shape_state: false,
            image_key: "observation.images.cam1".into(),
            state_key: "observation.state".into(),
            action_key: "action".into(),
        }
    }

    /// A size that trains on a 2-core CPU in minutes: a 1-channel 48x64 mask through a
    /// 3-layer small CNN (6x8 feature tokens), d_model 64, 4 heads, FF 256, 2 encoder and
    /// 2 CVAE layers, LeRobot's single decoder layer, chunk 20, z of dimension 16.
    pub fn small(variant: Variant) -> Self {
        PolicyConfig {
            image_channels: 1,
            image_height: 48,
            image_width: 64,
            chunk_size: 20,
            backbone: BackboneConfig::SmallCnn {
                channels: vec![16, 32, 64],
            },
            dim_model: 64,
            n_heads: 4,
            dim_feedforward: 256,
            n_encoder_layers: 2,
            n_vae_encoder_layers: 2,
            n_decoder_layers: 1,
            n_decoder_layers_used: 1,
            latent_dim: 16,
            recurrent_window: if variant.is_recurrent() { 3 } else { 1 },
            tube_shape_state: false,
            ..PolicyConfig::paper(variant)
        }
    }

    /// Which of the four models this is.
    pub fn variant(&self) -> Variant {
        Variant::from_switches(self.confidence_head, self.recurrent_decoder)
    }

    /// Number of image feature tokens the encoder sees.
    pub fn n_image_tokens(&self) -> usize {
        let (h, w) = self
            .backbone
            .feature_size(self.image_height, self.image_width);
        h * w
    }

    /// Checks that the sizes fit together; says which field is wrong.
    pub fn validate(&self) -> Result<(), PolicyError> {
        crate::validate::config_bounds(self)?;
        let bad = |msg: String| Err(PolicyError::Config(msg));
        for (name, v) in [
            ("image_channels", self.image_channels),
            ("image_height", self.image_height),
            ("image_width", self.image_width),
            ("state_dim", self.state_dim),
            ("action_dim", self.action_dim),
            ("chunk_size", self.chunk_size),
            ("dim_model", self.dim_model),
            ("n_heads", self.n_heads),
            ("dim_feedforward", self.dim_feedforward),
            ("latent_dim", self.latent_dim),
            ("n_decoder_layers_used", self.n_decoder_layers_used),
            ("recurrent_window", self.recurrent_window),
        ] {
            if v == 0 {
                return bad(format!("`{name}` must be positive"));
            }
        }
        if !self.dim_model.is_multiple_of(self.n_heads) {
            return bad(format!(
                "`dim_model` {} is not divisible by `n_heads` {}",
                self.dim_model, self.n_heads
            ));
        }
        if !self.dim_model.is_multiple_of(4) {
            return bad(format!(
                "`dim_model` {} must be a multiple of 4 (2-D sinusoidal encoding)",
                self.dim_model
            ));
        }
        if self.n_decoder_layers_used > self.n_decoder_layers {
            return bad(format!(
                "`n_decoder_layers_used` {} exceeds `n_decoder_layers` {}",
                self.n_decoder_layers_used, self.n_decoder_layers
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return bad(format!("`dropout` {} must lie in [0, 1)", self.dropout));
        }
        if let BackboneConfig::SmallCnn { channels } = &self.backbone {
            if channels.is_empty() || channels.contains(&0) {
                return bad("small CNN `channels` must be non-empty and positive".into());
            }
        }
        if let BackboneConfig::ResNet18 { base_width } = &self.backbone {
            if *base_width == 0 {
                return bad("ResNet-18 `base_width` must be positive".into());
            }
        }
        if self.n_image_tokens() == 0 {
            return bad(format!(
                "image {}x{} is too small for the backbone",
                self.image_height, self.image_width
            ));
        }
        if self.recurrent_decoder && self.chunk_size < 2 {
            return bad("the recurrent decoder needs `chunk_size` >= 2".into());
        }
        self.loss.validate()?;
        self.ensemble.validate()?;
        Ok(())
    }
}

/// How the learning rate changes over a run (after the linear warm-up).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum LrSchedule {
    /// The configured rate throughout (ACT, the paper).
    #[default]
    Constant,
    /// Half a cosine from the configured rate down to zero at the last step (**ours**).
    Cosine,
}

/// Optimiser and schedule of a training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Optimiser steps (paper: 20 000).
    pub steps: usize,
    /// Samples per step (paper: 8).
    pub batch_size: usize,
    /// AdamW learning rate of everything but the backbone (paper: 1e-5).
    pub lr: f64,
    /// AdamW learning rate of the backbone (ACT: 1e-5).
    pub lr_backbone: f64,
    /// AdamW decoupled weight decay (ACT: 1e-4).
    pub weight_decay: f64,
    /// Global gradient-norm clip (**ours**: 10).
    pub grad_clip_norm: f64,
    /// Seed of initialisation, shuffling, dropout and z sampling.
    pub seed: u64,
    /// Episodes held out for validation (taken from the end of the episode list).
    pub validation_episodes: usize,
    /// Validate every this many steps (0: never).
    pub validate_every: usize,
    /// Write a checkpoint every this many steps (0: only at the end).
    pub checkpoint_every: usize,
    /// Draw a progress bar on stderr.
    pub progress: bool,
    /// Steps of linear learning-rate warm-up from zero (0: none).
    #[serde(default)]
    pub warmup_steps: usize,
    /// The learning-rate schedule after the warm-up.
    #[serde(default)]
    pub schedule: LrSchedule,
}

impl TrainConfig {
    /// The factor on the configured learning rates for update number `step` (1-based).
    ///
    /// ```
    /// use nti_policy::{LrSchedule, TrainConfig};
    /// let train = TrainConfig { steps: 100, warmup_steps: 10, schedule: LrSchedule::Cosine, ..TrainConfig::small() };
    /// assert!((train.lr_factor(5) - 0.5).abs() < 1e-12);
    /// assert!((train.lr_factor(10) - 1.0).abs() < 1e-12);
    /// assert!(train.lr_factor(100) < 1e-3);
    /// ```
    pub fn lr_factor(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return step as f64 / self.warmup_steps as f64;
        }
        match self.schedule {
            LrSchedule::Constant => 1.0,
            LrSchedule::Cosine => {
                let span = self.steps.saturating_sub(self.warmup_steps).max(1) as f64;
                let done = (step - self.warmup_steps) as f64 / span;
                0.5 * (1.0 + (std::f64::consts::PI * done.min(1.0)).cos())
            }
        }
    }
}

impl TrainConfig {
    /// The paper's schedule: 20 000 steps of batch 8 at lr 1e-5.
    pub fn paper() -> Self {
        TrainConfig {
            steps: 20_000,
            batch_size: 8,
            lr: 1e-5,
            lr_backbone: 1e-5,
            weight_decay: 1e-4,
            grad_clip_norm: 10.0,
            seed: 0,
            validation_episodes: 5,
            validate_every: 1000,
            checkpoint_every: 2000,
            progress: true,
            warmup_steps: 0,
            schedule: LrSchedule::Constant,
        }
    }

    /// A CPU schedule for the `small` preset: 2000 steps of batch 8 at lr 1e-3.
    pub fn small() -> Self {
        TrainConfig {
            steps: 2000,
            lr: 1e-3,
            lr_backbone: 1e-3,
            validation_episodes: 1,
            validate_every: 200,
            checkpoint_every: 500,
            ..TrainConfig::paper()
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig::paper()
    }
}
