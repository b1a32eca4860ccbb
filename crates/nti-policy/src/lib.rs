//! RACCT and its ablations (ACT, ACCT, RACT): action-chunking transformer policies for
//! learned, low-contact robotic nasotracheal intubation, trained and run in Candle.
//!
//! The crate knows nothing of a particular robot: observations (the segmented Camera-1
//! image and a state vector, e.g. end-effector pose and 3-D force) go in, action
//! vectors and confidences come out, so a lab can train it on its own episodes.
//!
//! - [`PolicyConfig`]: one network with two switches, a sigmoid confidence head and
//!   the shift-recurrent decoder; [`Variant`] names the four combinations, presets
//!   [`PolicyConfig::paper`] (about 80 M parameters) and [`PolicyConfig::small`].
//! - [`ChunkingModel`]: ACT's CVAE + transformer (Zhao et al. 2023) with tensor names
//!   of LeRobot's ACT; [`lerobot`] loads LeRobot ACT checkpoints.
//! - [`loss`]: ACT's L1 + KL and the paper's confidence loss; [`ensemble`]: ACT's and
//!   the paper's online temporal ensembles.
//! - [`Trainer`], [`train_policy`], [`load_policy`]; the [`Policy`] trait and
//!   [`ChunkingPolicy`].
//! - [`device`]: the CPU, or a CUDA GPU with the `cuda` feature ([`DeviceChoice`],
//!   [`Trainer::new_on`], [`ChunkingPolicy::load_on`]).
//!
//! ```
//! use nti_policy::{Observation, Policy, PolicyConfig, TrainConfig, Trainer, TrainingEpisode, Variant};
//!
//! // A tiny RACCT trained for two steps on a synthetic 30-step episode.
//! let mut cfg = PolicyConfig::small(Variant::Racct);
//! cfg.chunk_size = 5;
//! let (c, h, w) = (cfg.image_channels, cfg.image_height, cfg.image_width);
//! let len = 30;
//! let episode = TrainingEpisode::new(
//!     [c, h, w],
//!     vec![0.5; len * c * h * w],
//!     cfg.state_dim,
//!     (0..len * cfg.state_dim).map(|i| (i as f32 * 0.01).sin()).collect(),
//!     cfg.action_dim,
//!     (0..len * cfg.action_dim).map(|i| (i as f32 * 0.1).cos()).collect(),
//! )?;
//! let train = TrainConfig { steps: 2, batch_size: 2, validation_episodes: 0, progress: false, ..TrainConfig::small() };
//! let mut trainer = Trainer::new(&cfg, &train, vec![episode])?;
//! trainer.run(None)?;
//! let mut policy = trainer.into_policy()?;
//! policy.reset();
//! let step = policy.act(&Observation {
//!     image_shape: [c, h, w],
//!     image: vec![0.5; c * h * w],
//!     state: vec![0.0; cfg.state_dim],
//! })?;
//! assert_eq!(step.action.len(), cfg.action_dim);
//! assert!(step.confidence > 0.0 && step.confidence < 1.0);
//! # Ok::<(), nti_policy::PolicyError>(())
//! ```

use std::path::PathBuf;

#[cfg(feature = "mimalloc")]
pub mod allocator;
mod backbone;
pub mod bench;
pub mod checkpoint;
pub mod committee;
pub mod config;
pub mod data;
pub mod device;
pub mod ensemble;
pub mod lerobot;
pub mod loss;
pub mod model;
mod nn;
pub mod normalise;
pub mod policy;
pub mod threads;
pub mod train;
pub mod validate;

pub use committee::Committee;
pub use config::{BackboneConfig, LrSchedule, PolicyConfig, TrainConfig, Variant};
pub use data::TrainingEpisode;
pub use device::DeviceChoice;
pub use ensemble::{EnsembleConfig, EnsembledAction, IndexOrder, OnlineEnsemble, Weighting};
pub use lerobot::{load_lerobot, load_lerobot_on};
pub use loss::{LossConfig, LossForm};
pub use model::{is_trainable, parameter_count, ChunkingModel, StepInput, StepOutput};
pub use normalise::{FeatureStats, NormStats};
pub use policy::{ChunkPrediction, ChunkingPolicy, Observation, Policy, PolicyAction};
pub use train::{load_policy, train_policy, ChunkDiagnostics, StepRecord, TrainReport, Trainer};

/// Everything that can go wrong in this crate.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid policy configuration: {0}")]
    Config(String),
    /// An input tensor or observation is malformed.
    #[error("invalid input `{name}`: {reason}")]
    Input {
        /// The input's name (e.g. `observation.state`).
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// The network produced an output that must not be acted on (NaN or infinite).
    #[error("invalid output `{name}`: {reason}")]
    Output {
        /// The output's name (e.g. `action`).
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint file is missing, truncated or of another configuration.
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The offending file.
        path: PathBuf,
        /// What is wrong with it.
        reason: String,
    },
    /// The asked-for device cannot be had (a GPU from a build without the `cuda`
    /// feature, no usable GPU, a malformed device name).
    #[error("device: {0}")]
    Device(String),
    /// Training data are malformed or insufficient.
    #[error("training data: {0}")]
    Data(String),
    /// The ensemble got a malformed chunk.
    #[error("ensemble: {0}")]
    Ensemble(String),
    /// Reading or writing a file failed.
    #[error("I/O error on {path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A tensor operation failed.
    #[error("tensor computation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// JSON (de)serialisation failed.
    #[error("JSON error: {0}")]
    Json(#[from] serde_json::Error),
}
