//! LeRobotDataset v3.0 in and out: [`export_lerobot`] writes an nti dataset
//! as the directory LeRobot 0.4 reads with
//! `LeRobotDataset(repo_id, root=OUT)`, and [`import_lerobot`] reads such a
//! directory (image features only) back into an nti dataset, so a dataset
//! recorded here trains in LeRobot and one recorded in LeRobot's format
//! trains here.
//!
//! The layout is LeRobot's with videos off:
//!
//! ```text
//! OUT/meta/info.json                            codebase_version "v3.0", fps, features
//! OUT/meta/stats.json                           per-feature min/max/mean/std/count/q01..q99
//! OUT/meta/tasks.parquet                        the task string and its task_index
//! OUT/meta/episodes/chunk-000/file-000.parquet  one row per episode: length, rows, stats
//! OUT/data/chunk-000/file-000.parquet           one row per frame, one row group per episode
//! ```
//!
//! | nti feature | LeRobot feature | shape | names |
//! |---|---|---|---|
//! | `observation.state` + `observation.ee_force` | `observation.state` | `[6]` | `x, z, theta, fx, fy, fz` |
//! | `observation.pose6d` (if every episode has it) | `observation.pose6d` | `[6]` | `x, y, z, rx, ry, rz` |
//! | `action` | `action` | `[3]` | `dx, dz, dtheta` |
//! | `observation.images.cam1` (PNG bytes, copied) | `observation.images.cam1`, dtype `image` | `[H, W, 3]` | `height, width, channels` |
//! | `prosthesis.forces` | `prosthesis.forces` | `[5]` | `Fx, Fy, Fz, F1, F2` |
//! | `timestamp` | `timestamp` | `[1]` | |
//! | step, episode position, running row | `frame_index`, `episode_index`, `index`, `task_index` | `[1]` int64 | |
//! | operator, seed, outcome, abort reason | episodes columns `nti/operator`, `nti/seed`, `nti/outcome`, `nti/abort_reason` | | |
//! | `info.json` description and fps | `info.json` key `nti` | | |
//!
//! Numbers are `float32` by default ([`LeRobotFloat::Float32`], what
//! LeRobot records and its policies train on) or `float64`
//! ([`LeRobotFloat::Float64`], lossless: export then import gives back every
//! value bit for bit). Frames are always lossless (the PNG files are copied).
//!
//! Both directions are atomic: the output is built in a hidden sibling
//! directory (`.NAME.partial-PID`) and renamed into place only when complete,
//! so a killed or failed run leaves no directory at `OUT` that looks whole,
//! and an input rejected before writing leaves nothing at all.
//!
//! ```
//! use nti_data::{export_lerobot, import_lerobot, Dataset, LeRobotExportConfig, LeRobotFloat, LeRobotImportConfig};
//! # use image::RgbImage;
//! # use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
//! # use nti_data::{DatasetInfo, DatasetWriter, EpisodeSource, Outcome, StepValues};
//! let dir = tempfile::tempdir()?;
//! # let mut w = DatasetWriter::create(dir.path().join("nti"), DatasetInfo::new(10.0, 8, 6, "doc"))?;
//! # let mut e = w.begin_episode(EpisodeSource { operator: "novice".into(), seed: Some(1) })?;
//! # for k in 0..3 {
//! #     let v = StepValues { time_s: 0.1 * k as f64, pose: PlanarPose::new(0.5, 0.3, 0.0), pose6: None,
//! #         ee_force: Force3::new(0.1, 0.0, 0.0), action: PoseIncrement::new(0.002, 0.0, 0.0),
//! #         prosthesis: ProsthesisSample::zero() };
//! #     e.push(v, &RgbImage::new(8, 6))?;
//! # }
//! # e.finish(Outcome::Success)?;
//! # drop(w);
//! // An nti dataset at dir/nti, exported losslessly and imported again.
//! let source = Dataset::open(dir.path().join("nti"))?;
//! let config = LeRobotExportConfig { float: LeRobotFloat::Float64, ..Default::default() };
//! let export = export_lerobot(&source, dir.path().join("lerobot"), &config)?;
//! assert_eq!(export.frames, 3);
//! import_lerobot(dir.path().join("lerobot"), dir.path().join("back"), &LeRobotImportConfig::default())?;
//! let back = Dataset::open(dir.path().join("back"))?;
//! assert_eq!(back.episode(0)?.values, source.episode(0)?.values);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

mod export;
mod import;
mod reference;
mod stats;

pub use export::export_lerobot;
pub use import::import_lerobot;
pub use reference::{pixel_checksums, reference_reading};

use crate::DataError;
use parquet::arrow::arrow_reader::{ParquetRecordBatchReader, ParquetRecordBatchReaderBuilder};
use serde::{Deserialize, Serialize};
use std::fs;
use std::path::{Path, PathBuf};

/// The `codebase_version` of the datasets this module writes and reads.
pub const CODEBASE_VERSION: &str = "v3.0";
/// The dataset description, relative to the root.
pub const INFO_PATH: &str = "meta/info.json";
/// The dataset-wide statistics, relative to the root.
pub const STATS_PATH: &str = "meta/stats.json";
/// The task table, relative to the root.
pub const TASKS_PATH: &str = "meta/tasks.parquet";
/// The directory of the per-episode tables, relative to the root.
pub const EPISODES_DIR: &str = "meta/episodes";
/// The directory of the per-frame tables, relative to the root.
pub const DATA_DIR: &str = "data";
/// LeRobot's `data_path` template (`info.json`).
pub const DATA_PATH_TEMPLATE: &str = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet";
/// Files per chunk directory (LeRobot's `chunks_size`).
pub const CHUNKS_SIZE: usize = 1000;
/// A data file is closed once it reaches this size (LeRobot's
/// `data_files_size_in_mb`).
pub const DATA_FILE_SIZE_MB: usize = 100;
/// LeRobot's `video_files_size_in_mb` (unused: nti writes no video).
pub const VIDEO_FILE_SIZE_MB: usize = 200;

/// The task of every exported frame unless [`LeRobotExportConfig::task`]
/// says otherwise.
pub const DEFAULT_TASK: &str = "nasotracheal intubation";

/// LeRobot feature names beyond nti's own (which keep their names).
pub mod keys {
    /// Pose and end-effector force, `[6]`.
    pub const STATE: &str = "observation.state";
    /// The end-effector force where a dataset keeps it apart from the
    /// pose (import only; nti's export folds it into [`STATE`]).
    pub const EE_FORCE: &str = "observation.ee_force";
    /// Frame number within its episode.
    pub const FRAME_INDEX: &str = "frame_index";
    /// Episode number.
    pub const EPISODE_INDEX: &str = "episode_index";
    /// Row number in the whole dataset.
    pub const INDEX: &str = "index";
    /// Row of `meta/tasks.parquet`.
    pub const TASK_INDEX: &str = "task_index";
    /// Episodes column: the operator.
    pub const NTI_OPERATOR: &str = "nti/operator";
    /// Episodes column: the seed (null where none).
    pub const NTI_SEED: &str = "nti/seed";
    /// Episodes column: `Success`, `Failure` or `Aborted`.
    pub const NTI_OUTCOME: &str = "nti/outcome";
    /// Episodes column: why an aborted recording stopped (null otherwise).
    pub const NTI_ABORT_REASON: &str = "nti/abort_reason";
}

/// Component names of the exported `observation.state`: nti's pose and
/// end-effector force names in that order.
pub const STATE_NAMES: [&str; 6] = ["x", "z", "theta", "fx", "fy", "fz"];

/// The floating-point type of exported numbers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum LeRobotFloat {
    /// `float32`, as LeRobot records (its policies expect it); every value
    /// is rounded to the nearest `f32`.
    #[default]
    Float32,
    /// `float64`: lossless.
    Float64,
}

impl LeRobotFloat {
    /// The dtype name in `info.json`.
    pub fn dtype(self) -> &'static str {
        match self {
            LeRobotFloat::Float32 => "float32",
            LeRobotFloat::Float64 => "float64",
        }
    }

    /// `x` as it is stored.
    pub(crate) fn stored(self, x: f64) -> f64 {
        match self {
            LeRobotFloat::Float32 => f64::from(x as f32),
            LeRobotFloat::Float64 => x,
        }
    }
}

/// Options of [`export_lerobot`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LeRobotExportConfig {
    /// The task string of every frame (`meta/tasks.parquet`).
    pub task: String,
    /// `robot_type` in `info.json` (`null` where `None`).
    pub robot_type: Option<String>,
    /// The floating-point type of the numeric features.
    pub float: LeRobotFloat,
}

impl Default for LeRobotExportConfig {
    fn default() -> Self {
        Self {
            task: DEFAULT_TASK.into(),
            robot_type: Some("kuka_lbr_iiwa".into()),
            float: LeRobotFloat::Float32,
        }
    }
}

/// What [`export_lerobot`] wrote.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LeRobotExport {
    /// The dataset directory.
    pub root: PathBuf,
    /// Episodes written.
    pub episodes: usize,
    /// Frames (rows) written.
    pub frames: usize,
    /// The data files written, relative to the root.
    pub data_files: Vec<String>,
}

/// Options of [`import_lerobot`].
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct LeRobotImportConfig {
    /// The image feature that becomes Camera 1. `None`:
    /// `observation.images.cam1` if present, otherwise the only image
    /// feature.
    pub image_key: Option<String>,
    /// The writer's options for the nti dataset.
    pub writer: crate::WriterConfig,
}

/// What [`import_lerobot`] read.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LeRobotImport {
    /// The nti dataset directory.
    pub root: PathBuf,
    /// Episodes imported.
    pub episodes: usize,
    /// Frames imported.
    pub frames: usize,
    /// The image feature used as Camera 1.
    pub image_key: String,
}

/// nti's own keys in `info.json` (LeRobot ignores them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct NtiInfo {
    /// The nti dataset's description.
    pub description: String,
    /// The nti dataset's rate (LeRobot's `fps` is an integer).
    pub fps: f64,
}

/// `data/chunk-CCC/file-FFF.parquet` (or under `meta/episodes`).
pub(crate) fn chunk_file(dir: &str, chunk_index: usize, file_index: usize) -> String {
    format!("{dir}/chunk-{chunk_index:03}/file-{file_index:03}.parquet")
}

/// The parquet files under `root/dir/*/`, sorted as LeRobot sorts them.
pub(crate) fn parquet_files(root: &Path, dir: &str) -> Result<Vec<PathBuf>, DataError> {
    let base = root.join(dir);
    let mut out = Vec::new();
    let entries = fs::read_dir(&base).map_err(DataError::io(&base))?;
    for chunk in entries.filter_map(Result::ok) {
        if !chunk.path().is_dir() {
            continue;
        }
        let files = fs::read_dir(chunk.path()).map_err(DataError::io(chunk.path()))?;
        for f in files.filter_map(Result::ok) {
            let p = f.path();
            if p.extension().is_some_and(|e| e == "parquet") {
                out.push(p);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// A reader over the parquet file `path` in batches of `batch_rows`; a file
/// that is not parquet (or is truncated) is a [`DataError::Parquet`].
pub(crate) fn parquet_reader(
    path: &Path,
    batch_rows: usize,
) -> Result<ParquetRecordBatchReader, DataError> {
    let file = crate::reader::open_regular(path)?;
    let err = |e: parquet::errors::ParquetError| DataError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    ParquetRecordBatchReaderBuilder::try_new(file)
        .map_err(err)?
        .with_batch_size(batch_rows)
        .build()
        .map_err(err)
}

/// An output directory being built beside its final place; removed on drop
/// unless [`PartialDir::commit`] renamed it into place.
pub(crate) struct PartialDir {
    path: PathBuf,
    target: PathBuf,
    committed: bool,
}

impl PartialDir {
    /// Check that `target` does not exist (or is an empty directory) and
    /// create the hidden sibling `.NAME.partial-PID` to build it in.
    pub(crate) fn create(target: &Path) -> Result<Self, DataError> {
        if target.exists() {
            let empty = target.is_dir()
                && fs::read_dir(target)
                    .map_err(DataError::io(target))?
                    .next()
                    .is_none();
            if !empty {
                return Err(DataError::Invalid {
                    path: target.to_path_buf(),
                    message: "the output exists and is not an empty directory (choose a new path or remove it)".into(),
                });
            }
        }
        let name =
            target
                .file_name()
                .and_then(|n| n.to_str())
                .ok_or_else(|| DataError::Invalid {
                    path: target.to_path_buf(),
                    message: "the output path has no usable file name".into(),
                })?;
        let parent = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        fs::create_dir_all(&parent).map_err(DataError::io(&parent))?;
        let path = parent.join(format!(".{name}.partial-{}", std::process::id()));
        if path.exists() {
            fs::remove_dir_all(&path).map_err(DataError::io(&path))?;
        }
        fs::create_dir(&path).map_err(DataError::io(&path))?;
        Ok(Self {
            path,
            target: target.to_path_buf(),
            committed: false,
        })
    }

    /// The directory being built.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// fsync every file and directory, then rename the directory into place
    /// (an empty directory at the target is replaced).
    pub(crate) fn commit(mut self) -> Result<PathBuf, DataError> {
        sync_tree(&self.path)?;
        if self.target.is_dir() {
            fs::remove_dir(&self.target).map_err(DataError::io(&self.target))?;
        }
        fs::rename(&self.path, &self.target).map_err(DataError::io(&self.target))?;
        if let Some(parent) = self.target.parent() {
            if let Ok(d) = fs::File::open(if parent.as_os_str().is_empty() {
                Path::new(".")
            } else {
                parent
            }) {
                let _ = d.sync_all();
            }
        }
        self.committed = true;
        Ok(self.target.clone())
    }
}

impl Drop for PartialDir {
    fn drop(&mut self) {
        if !self.committed {
            let _ = fs::remove_dir_all(&self.path);
        }
    }
}

/// fsync every regular file and directory under `dir` (files first).
fn sync_tree(dir: &Path) -> Result<(), DataError> {
    for entry in fs::read_dir(dir).map_err(DataError::io(dir))? {
        let p = entry.map_err(DataError::io(dir))?.path();
        if p.is_dir() {
            sync_tree(&p)?;
        } else {
            fs::File::open(&p)
                .and_then(|f| f.sync_all())
                .map_err(DataError::io(&p))?;
        }
    }
    #[cfg(unix)]
    fs::File::open(dir)
        .and_then(|d| d.sync_all())
        .map_err(DataError::io(dir))?;
    Ok(())
}
