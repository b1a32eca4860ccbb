//! The on-disk schema: the directory layout (file and directory names),
//! feature names, `info.json`, and per-episode `meta.json`. See `docs/data-format.md` in the repository for the layout.

use crate::episode::{EpisodeSource, Outcome};
use crate::DataError;
use nti_forces::{Assessment, TraceMetrics};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

/// The `format` field of every nti dataset's `info.json`.
pub const FORMAT_NAME: &str = "nti-dataset";
/// The schema version this crate writes and reads.
pub const SCHEMA_VERSION: u32 = 1;

// The directory layout (docs/data-format.md): one place that the writer
// and the reader both name.

/// Name of the dataset description file.
pub const INFO_FILE: &str = "info.json";
/// Directory of finished episodes.
pub const EPISODES_DIR: &str = "episodes";
/// Directory of episodes being written.
pub const TMP_DIR: &str = ".tmp";
/// Per-episode metadata file.
pub const META_FILE: &str = "meta.json";
/// Per-episode numeric arrays.
pub const DATA_FILE: &str = "data.safetensors";
/// Per-episode frame directory.
pub const CAM1_DIR: &str = "cam1";
/// The list of finished episodes.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The writer's lock file.
pub const LOCK_FILE: &str = ".lock";
/// The step journal of an episode being written (in its `.tmp/` directory).
pub const JOURNAL_FILE: &str = "steps.jsonl";

/// The directory name of episode `index`.
pub fn episode_dir_name(index: usize) -> String {
    format!("episode_{index:06}")
}

/// The file name of frame `step` in an episode's `cam1/`.
pub fn frame_file_name(step: usize) -> String {
    format!("frame_{step:06}.png")
}

/// Feature names, LeRobot style.
pub mod features {
    /// Time since the episode's start, seconds, `[T]` float64.
    pub const TIMESTAMP: &str = "timestamp";
    /// Planar end-effector pose `[x_m, z_m, theta_rad]`, `[T, 3]` float64.
    pub const STATE: &str = "observation.state";
    /// Full 6-D pose `[x, y, z, rx, ry, rz]` (metres, rotation vector in
    /// radians), `[T, 6]` float64; present only in episodes that have it.
    pub const POSE6D: &str = "observation.pose6d";
    /// End-effector force `[x_n, y_n, z_n]`, `[T, 3]` float64.
    pub const EE_FORCE: &str = "observation.ee_force";
    /// Camera-1 frames, one PNG per step, `[H, W, 3]` uint8.
    pub const CAM1: &str = "observation.images.cam1";
    /// Commanded increment `[dx_m, dz_m, dtheta_rad]`, `[T, 3]` float64.
    pub const ACTION: &str = "action";
    /// Prosthesis channels `[Fx, Fy, Fz, F1, F2]` newtons, `[T, 5]` float64
    /// (never a model input).
    pub const PROSTHESIS: &str = "prosthesis.forces";
}

/// One feature's type, per-step shape, component names and unit.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct FeatureSpec {
    /// `float64` for numbers, `image` for PNG frames.
    pub dtype: String,
    /// Shape of one step's value (`[3]`, or `[H, W, 3]` for images).
    pub shape: Vec<usize>,
    /// The name of each component (or of each image dimension).
    pub names: Vec<String>,
    /// Units of the components (`m, m, rad`, `N`, `s`, `rgb8`).
    pub unit: String,
}

/// The dataset-wide description stored as `info.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DatasetInfo {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// The schema version ([`SCHEMA_VERSION`] for datasets this crate writes).
    pub schema_version: u32,
    /// Recording rate, steps per second.
    pub fps: f64,
    /// Free text: rig, phantom, camera.
    pub description: String,
    /// Every feature by name.
    pub features: BTreeMap<String, FeatureSpec>,
}

fn spec(dtype: &str, shape: &[usize], names: &[&str], unit: &str) -> FeatureSpec {
    FeatureSpec {
        dtype: dtype.into(),
        shape: shape.to_vec(),
        names: names.iter().map(|s| s.to_string()).collect(),
        unit: unit.into(),
    }
}

impl DatasetInfo {
    /// The description of a dataset recorded at `fps` with frames of
    /// `width_px × height_px`.
    pub fn new(fps: f64, width_px: u32, height_px: u32, description: &str) -> Self {
        let (w, h) = (width_px as usize, height_px as usize);
        let f = |s: &str| s.to_string();
        let features = BTreeMap::from([
            (f(features::TIMESTAMP), spec("float64", &[1], &["t"], "s")),
            (
                f(features::STATE),
                spec("float64", &[3], &["x", "z", "theta"], "m, m, rad"),
            ),
            (
                f(features::POSE6D),
                spec(
                    "float64",
                    &[6],
                    &["x", "y", "z", "rx", "ry", "rz"],
                    "m, m, m, rad, rad, rad (rotation vector)",
                ),
            ),
            (
                f(features::EE_FORCE),
                spec("float64", &[3], &["fx", "fy", "fz"], "N"),
            ),
            (
                f(features::CAM1),
                spec("image", &[h, w, 3], &["height", "width", "channel"], "rgb8"),
            ),
            (
                f(features::ACTION),
                spec("float64", &[3], &["dx", "dz", "dtheta"], "m, m, rad"),
            ),
            (
                f(features::PROSTHESIS),
                spec("float64", &[5], &["Fx", "Fy", "Fz", "F1", "F2"], "N"),
            ),
        ]);
        Self {
            format: FORMAT_NAME.into(),
            schema_version: SCHEMA_VERSION,
            fps,
            description: description.into(),
            features,
        }
    }

    /// Frame width and height in pixels, from the image feature's shape.
    pub fn frame_size(&self) -> Result<(u32, u32), DataError> {
        let s = self.features.get(features::CAM1).ok_or_else(|| {
            DataError::Schema(format!("info.json lacks feature '{}'", features::CAM1))
        })?;
        match s.shape.as_slice() {
            [h, w, 3] if *w > 0 && *h > 0 => Ok((*w as u32, *h as u32)),
            other => Err(DataError::Schema(format!(
                "feature '{}' has shape {other:?}, expected [height, width, 3]",
                features::CAM1
            ))),
        }
    }

    /// The control period, seconds.
    pub fn period_s(&self) -> f64 {
        1.0 / self.fps
    }

    /// Check the format name, schema version, rate and every feature
    /// against what this crate writes.
    pub fn validate(&self) -> Result<(), DataError> {
        if self.format != FORMAT_NAME {
            return Err(DataError::Schema(format!(
                "info.json format is '{}', expected '{FORMAT_NAME}'",
                self.format
            )));
        }
        if self.schema_version != SCHEMA_VERSION {
            return Err(DataError::UnknownSchemaVersion {
                found: self.schema_version,
                supported: SCHEMA_VERSION,
            });
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(DataError::Schema(format!(
                "fps {} must be positive",
                self.fps
            )));
        }
        let (w, h) = self.frame_size()?;
        let expected = DatasetInfo::new(self.fps, w, h, "");
        for (name, want) in &expected.features {
            match self.features.get(name) {
                None => {
                    return Err(DataError::Schema(format!(
                        "info.json lacks feature '{name}'"
                    )))
                }
                Some(got) if got.dtype != want.dtype || got.shape != want.shape => {
                    return Err(DataError::Schema(format!(
                        "feature '{name}' is {} {:?} in info.json, expected {} {:?}",
                        got.dtype, got.shape, want.dtype, want.shape
                    )))
                }
                Some(_) => {}
            }
        }
        if let Some(extra) = self
            .features
            .keys()
            .find(|k| !expected.features.contains_key(*k))
        {
            return Err(DataError::Schema(format!(
                "info.json has unknown feature '{extra}'"
            )));
        }
        Ok(())
    }
}

/// The per-episode description stored as `meta.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMeta {
    /// The episode's index in the dataset (its directory name's number).
    pub episode_index: usize,
    /// Operator and seed.
    #[serde(flatten)]
    pub source: EpisodeSource,
    /// How it ended.
    pub outcome: Outcome,
    /// Number of steps.
    pub length: usize,
    /// Whether `observation.pose6d` is stored.
    pub has_pose6d: bool,
    /// Force metrics of the prosthesis channels at recording time (paper
    /// defaults), where the trace could be assessed.
    pub metrics: Option<TraceMetrics>,
    /// The nti-forces assessment at recording time (paper thresholds).
    pub assessment: Option<Assessment>,
    /// Why the recording was interrupted (a device error), for
    /// [`Outcome::Aborted`] episodes kept by [`crate::EpisodeWriter::finish_aborted`]
    /// or recovered by [`crate::DatasetWriter::open`]. Aborted episodes are never
    /// used for training by default ([`crate::ForceFilterConfig::include_aborted`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub abort_reason: Option<String>,
}

/// The list of finished episodes stored as `manifest.json`: written atomically
/// after every finished episode, so an episode that disappears from
/// `episodes/` is an error when the dataset is opened, not a silent gap.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Manifest {
    /// `(episode index, length in steps)` of every finished episode, by index.
    pub episodes: Vec<(usize, usize)>,
}
