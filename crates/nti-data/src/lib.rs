//! Crash-safe demonstration episodes on disk for learned robotic
//! intubation: the episode model, a LeRobot-style dataset directory
//! (versioned `info.json`, numeric arrays in safetensors, Camera-1 frames as
//! PNG), a validating loader, force filtering with nti-forces (the paper's
//! 70 % rule), per-feature statistics, and an optional [`FrameCache`] of
//! decoded frames. Nothing here is shaped around one policy: turning an
//! episode into a model's training example is the application's job (the
//! nti umbrella does it with the same perception as at run time).
//!
//! ```
//! use image::RgbImage;
//! use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
//! use nti_data::{Dataset, DatasetInfo, DatasetWriter, EpisodeSource, Outcome, StepValues};
//!
//! let dir = tempfile::tempdir()?;
//! let mut writer = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, 32, 24, "doc test"))?;
//! let mut episode = writer.begin_episode(EpisodeSource { operator: "novice".into(), seed: Some(7) })?;
//! for k in 0..5 {
//!     let values = StepValues {
//!         time_s: k as f64 * 0.1,
//!         pose: PlanarPose::new(0.5 + 0.002 * k as f64, 0.3, 0.0),
//!         pose6: None,
//!         ee_force: Force3::new(0.1, 0.0, 0.0),
//!         action: PoseIncrement::new(0.002, 0.0, 0.0),
//!         prosthesis: ProsthesisSample::zero(),
//!     };
//!     episode.push(values, &RgbImage::new(32, 24))?;
//! }
//! let meta = episode.finish(Outcome::Success)?;
//! assert_eq!(meta.length, 5);
//!
//! let dataset = Dataset::open(dir.path())?;
//! assert_eq!(dataset.len(), 1);
//! assert_eq!(dataset.episode(0)?.values.len(), 5);
//! assert_eq!(dataset.read_frame(0, 4)?.dimensions(), (32, 24));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! The on-disk format is described in `docs/data-format.md` and in the
//! [`format`](mod@format) module.

pub mod bench;
pub mod cache;
pub mod episode;
pub mod filter;
pub mod format;
pub mod lerobot;
pub mod reader;
pub mod stats;
pub mod writer;

pub use cache::{FrameCache, FrameCacheConfig};
pub use episode::{Episode, EpisodeSource, Outcome, Pose6, Step, StepValues};
pub use filter::{filter_dataset, EpisodeVerdict, FilterReport, ForceFilterConfig};
pub use format::{
    features, DatasetInfo, EpisodeMeta, FeatureSpec, Manifest, FORMAT_NAME, SCHEMA_VERSION,
};
pub use lerobot::{
    export_lerobot, import_lerobot, LeRobotExport, LeRobotExportConfig, LeRobotFloat,
    LeRobotImport, LeRobotImportConfig,
};
pub use reader::{Dataset, EpisodeEntry};
pub use stats::{DatasetStats, FeatureSummary};
pub use writer::{DatasetWriter, Durability, EpisodeWriter, PngCompression, WriterConfig};

use std::path::PathBuf;

/// Errors of nti-data. Every variant names the file or episode it is about.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// A file or directory could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A file the format requires is not there.
    #[error("{path}: missing")]
    MissingFile {
        /// The path that should exist.
        path: PathBuf,
    },
    /// A JSON file does not parse or lacks fields.
    #[error("{path}: invalid JSON: {message}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A safetensors file does not parse.
    #[error("{path}: invalid safetensors: {message}")]
    Safetensors {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// `info.json` names a schema version this crate does not read.
    #[error(
        "unknown schema version {found} in info.json (this nti-data reads version {supported})"
    )]
    UnknownSchemaVersion {
        /// The version in the file.
        found: u32,
        /// The version this crate reads.
        supported: u32,
    },
    /// `info.json` does not describe the features this crate writes.
    #[error("dataset schema: {0}")]
    Schema(String),
    /// A feature of an episode has the wrong number of steps.
    #[error("{path}: feature '{feature}' has {found} steps, expected {expected}")]
    LengthMismatch {
        /// The episode directory.
        path: PathBuf,
        /// The feature.
        feature: String,
        /// The episode's length (from `meta.json`).
        expected: usize,
        /// What was found.
        found: usize,
    },
    /// An array the format requires is not in `data.safetensors`.
    #[error("{path}: no array '{feature}'")]
    MissingArray {
        /// The safetensors file.
        path: PathBuf,
        /// The feature whose array is missing.
        feature: String,
    },
    /// A stored array has the wrong shape or type.
    #[error("{path}: feature '{feature}' is {found}, expected {expected}")]
    WrongShape {
        /// The file.
        path: PathBuf,
        /// The feature.
        feature: String,
        /// The expected dtype and shape.
        expected: String,
        /// The dtype and shape found.
        found: String,
    },
    /// A stored value or its metadata is inconsistent (bad index, times
    /// that do not increase, a NaN).
    #[error("{path}: {message}")]
    Invalid {
        /// The file or episode.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A frame could not be decoded or encoded.
    #[error("{path}: image: {message}")]
    Image {
        /// The frame file.
        path: PathBuf,
        /// The codec's message.
        message: String,
    },
    /// A frame has the wrong size.
    #[error("{path}: frame is {found_w}x{found_h} px, the dataset's frames are {expected_w}x{expected_h} px")]
    FrameSize {
        /// The frame file (or `<memory>` for a frame being written).
        path: PathBuf,
        /// Width from `info.json`.
        expected_w: u32,
        /// Height from `info.json`.
        expected_h: u32,
        /// Width found.
        found_w: u32,
        /// Height found.
        found_h: u32,
    },
    /// A step handed to the writer is unusable.
    #[error("step {step}: {message}")]
    InvalidStep {
        /// The step's index in its episode.
        step: usize,
        /// What is wrong.
        message: String,
    },
    /// There is no episode with this position in the dataset.
    #[error("episode {0} is not in the dataset")]
    NoSuchEpisode(usize),
    /// A [`FrameCache`] has no such frame (`len` is 0 for an episode that
    /// was not cached).
    #[error(
        "frame {step} of episode {position} is not cached (the cache holds {len} frames of it)"
    )]
    NoSuchFrame {
        /// The episode's position in the dataset.
        position: usize,
        /// The step asked for.
        step: usize,
        /// The number of cached frames of that episode.
        len: usize,
    },
    /// A configuration value is unusable.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A parquet file cannot be read or written (truncated, not parquet, or
    /// a column of another type).
    #[error("{path}: parquet: {message}")]
    Parquet {
        /// The parquet file.
        path: PathBuf,
        /// The parquet or arrow library's message, or what is wrong.
        message: String,
    },
    /// A directory is not a LeRobotDataset v3.0 that nti can import, or a
    /// dataset cannot be exported as one; the message says what to change.
    #[error("{path}: LeRobot dataset: {message}")]
    LeRobot {
        /// The dataset directory or the file concerned.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A LeRobot dataset stores its cameras as video, which nti does not
    /// decode.
    #[error("{path}: LeRobot dataset stores {features:?} as video; nti imports image features only (record or convert the dataset with LeRobot's `use_videos=False`)")]
    LeRobotVideo {
        /// The dataset directory.
        path: PathBuf,
        /// The features of dtype `video`.
        features: Vec<String>,
    },
    /// Another writer holds the dataset's lock file.
    #[error("{path}: the dataset is locked by another writer ({holder}); remove the file only if that writer is gone")]
    Locked {
        /// The lock file.
        path: PathBuf,
        /// What the lock file says about its holder.
        holder: String,
    },
}

impl DataError {
    pub(crate) fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> DataError {
        let path = path.into();
        move |source| {
            if source.kind() == std::io::ErrorKind::NotFound {
                DataError::MissingFile { path }
            } else {
                DataError::Io { path, source }
            }
        }
    }
}
