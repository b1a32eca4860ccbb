//! [`import_lerobot`]: a LeRobotDataset v3.0 directory (image features) as
//! an nti dataset.

use super::{
    keys, parquet_files, parquet_reader, LeRobotImport, LeRobotImportConfig, NtiInfo, PartialDir,
    DATA_DIR, EPISODES_DIR, INFO_PATH, STATE_NAMES,
};
use crate::episode::{EpisodeSource, Outcome, Pose6, StepValues};
use crate::format::features;
use crate::{DataError, DatasetInfo, DatasetWriter};
use arrow_array::cast::AsArray;
use arrow_array::types::{Float32Type, Float64Type, Int32Type, Int64Type};
use arrow_array::{Array, ArrayRef, RecordBatch};
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use serde_json::Value;
use std::path::{Path, PathBuf};

/// Rows per record batch read (each row holds a frame).
const BATCH_ROWS: usize = 64;

/// The default image feature.
const CAM1: &str = features::CAM1;

fn lerobot_err(path: &Path, message: impl Into<String>) -> DataError {
    DataError::LeRobot {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// A feature as `info.json` declares it.
#[derive(Debug, Clone)]
struct FeatureDecl {
    dtype: String,
    shape: Vec<usize>,
    names: Option<Vec<String>>,
}

/// Which LeRobot features become which nti features.
#[derive(Debug, Clone)]
struct Layout {
    image_key: String,
    width_px: u32,
    height_px: u32,
    /// `observation.state` holds the end-effector force too (6 wide);
    /// otherwise it is 3 wide and `observation.ee_force` holds the force.
    state_has_force: bool,
    has_pose6d: bool,
}

fn parse_features(info: &Value, path: &Path) -> Result<Vec<(String, FeatureDecl)>, DataError> {
    let Some(map) = info.get("features").and_then(Value::as_object) else {
        return Err(lerobot_err(path, "info.json has no 'features' object"));
    };
    let mut out = Vec::with_capacity(map.len());
    for (key, f) in map {
        let dtype = f.get("dtype").and_then(Value::as_str);
        let shape = f.get("shape").and_then(Value::as_array).and_then(|s| {
            s.iter()
                .map(|d| d.as_u64().map(|d| d as usize))
                .collect::<Option<Vec<_>>>()
        });
        let (Some(dtype), Some(shape)) = (dtype, shape) else {
            return Err(lerobot_err(
                path,
                format!("feature '{key}' lacks a dtype string or a shape list of sizes"),
            ));
        };
        let names = f.get("names").and_then(Value::as_array).and_then(|n| {
            n.iter()
                .map(|s| s.as_str().map(str::to_string))
                .collect::<Option<Vec<_>>>()
        });
        out.push((
            key.clone(),
            FeatureDecl {
                dtype: dtype.to_string(),
                shape,
                names,
            },
        ));
    }
    Ok(out)
}

/// Check the features against what nti needs and decide the mapping.
fn layout(
    decls: &[(String, FeatureDecl)],
    config: &LeRobotImportConfig,
    root: &Path,
) -> Result<Layout, DataError> {
    let info_path = root.join(INFO_PATH);
    let videos: Vec<String> = decls
        .iter()
        .filter(|(_, f)| f.dtype == "video")
        .map(|(k, _)| k.clone())
        .collect();
    if !videos.is_empty() {
        return Err(DataError::LeRobotVideo {
            path: root.to_path_buf(),
            features: videos,
        });
    }
    let get = |key: &str| decls.iter().find(|(k, _)| k == key).map(|(_, f)| f);
    let images: Vec<&str> = decls
        .iter()
        .filter(|(_, f)| f.dtype == "image")
        .map(|(k, _)| k.as_str())
        .collect();
    let image_key = match &config.image_key {
        Some(k) => {
            if !images.contains(&k.as_str()) {
                return Err(lerobot_err(
                    &info_path,
                    format!("no image feature '{k}' (image features: {images:?})"),
                ));
            }
            k.clone()
        }
        None if images.contains(&CAM1) => CAM1.to_string(),
        None if images.len() == 1 => images[0].to_string(),
        None if images.is_empty() => {
            return Err(lerobot_err(
                &info_path,
                format!("no image feature: nti needs one as Camera 1 ('{CAM1}')"),
            ))
        }
        None => {
            return Err(lerobot_err(
                &info_path,
                format!(
                "several image features {images:?} and none is '{CAM1}': choose one as Camera 1"
            ),
            ))
        }
    };
    let image = get(&image_key).expect("found above");
    let channel_last = image
        .names
        .as_ref()
        .is_none_or(|n| n.len() == 3 && matches!(n[2].as_str(), "channel" | "channels"));
    let (height_px, width_px) = match image.shape.as_slice() {
        [h, w, 3] if channel_last && *h > 0 && *w > 0 => (*h as u32, *w as u32),
        other => {
            return Err(lerobot_err(
                &info_path,
                format!(
                    "image feature '{image_key}' has shape {other:?} (names {:?}); nti reads [height, width, 3]",
                    image.names
                ),
            ))
        }
    };

    let float_vector = |key: &str,
                        widths: &[usize],
                        names: &[&[&str]]|
     -> Result<usize, DataError> {
        let Some(f) = get(key) else {
            return Err(lerobot_err(
                &info_path,
                format!("missing feature '{key}', which nti needs"),
            ));
        };
        let width = match f.shape.as_slice() {
            [w] if widths.contains(w) => *w,
            other => {
                return Err(lerobot_err(
                    &info_path,
                    format!("feature '{key}' has shape {other:?}, nti reads {widths:?}"),
                ))
            }
        };
        if !matches!(f.dtype.as_str(), "float32" | "float64") {
            return Err(lerobot_err(
                &info_path,
                format!(
                    "feature '{key}' is {}, nti reads float32 or float64",
                    f.dtype
                ),
            ));
        }
        if let Some(n) = &f.names {
            let want = names
                .iter()
                .find(|w| w.len() == width)
                .copied()
                .unwrap_or(&[]);
            if n.iter().map(String::as_str).ne(want.iter().copied()) {
                return Err(lerobot_err(
                    &info_path,
                    format!("feature '{key}' has components {n:?}; nti reads {want:?} (rename them in info.json if they mean that)"),
                ));
            }
        }
        Ok(width)
    };
    let state_width = float_vector(keys::STATE, &[3, 6], &[&STATE_NAMES[..3], &STATE_NAMES])?;
    let state_has_force = state_width == 6;
    if !state_has_force {
        float_vector(keys::EE_FORCE, &[3], &[&STATE_NAMES[3..]])?;
    }
    float_vector(features::ACTION, &[3], &[&["dx", "dz", "dtheta"]])?;
    float_vector(
        features::PROSTHESIS,
        &[5],
        &[&["Fx", "Fy", "Fz", "F1", "F2"]],
    )?;
    let has_pose6d = get(features::POSE6D).is_some();
    if has_pose6d {
        float_vector(
            features::POSE6D,
            &[6],
            &[&["x", "y", "z", "rx", "ry", "rz"]],
        )?;
    }
    for key in [
        features::TIMESTAMP,
        keys::FRAME_INDEX,
        keys::EPISODE_INDEX,
        keys::INDEX,
    ] {
        if get(key).is_none() {
            return Err(lerobot_err(
                &info_path,
                format!("missing feature '{key}', which every LeRobot frame has"),
            ));
        }
    }
    Ok(Layout {
        image_key,
        width_px,
        height_px,
        state_has_force,
        has_pose6d,
    })
}

/// One row of the episodes table, as nti needs it.
#[derive(Debug, Clone)]
struct EpisodeRow {
    length: usize,
    from_index: usize,
    source: EpisodeSource,
    outcome: Outcome,
    abort_reason: Option<String>,
}

fn column<'a>(batch: &'a RecordBatch, key: &str, path: &Path) -> Result<&'a ArrayRef, DataError> {
    batch.column_by_name(key).ok_or_else(|| DataError::Parquet {
        path: path.to_path_buf(),
        message: format!("no column '{key}'"),
    })
}

fn bad_value(path: &Path, key: &str, row: usize, what: &str) -> DataError {
    DataError::Parquet {
        path: path.to_path_buf(),
        message: format!("column '{key}' row {row}: {what}"),
    }
}

/// An integer cell (int64 or int32, not null).
fn int_at(col: &ArrayRef, row: usize, key: &str, path: &Path) -> Result<i64, DataError> {
    if col.is_null(row) {
        return Err(bad_value(path, key, row, "null"));
    }
    if let Some(a) = col.as_primitive_opt::<Int64Type>() {
        Ok(a.value(row))
    } else if let Some(a) = col.as_primitive_opt::<Int32Type>() {
        Ok(i64::from(a.value(row)))
    } else {
        Err(bad_value(
            path,
            key,
            row,
            &format!("{} where an integer was expected", col.data_type()),
        ))
    }
}

fn index_at(col: &ArrayRef, row: usize, key: &str, path: &Path) -> Result<usize, DataError> {
    let v = int_at(col, row, key, path)?;
    usize::try_from(v).map_err(|_| bad_value(path, key, row, &format!("{v} is negative")))
}

/// The floats of a primitive array (float32 widened exactly, or float64),
/// none null.
fn floats(values: &dyn Array) -> Option<Vec<f64>> {
    if values.null_count() > 0 {
        return None;
    }
    if let Some(a) = values.as_primitive_opt::<Float32Type>() {
        Some(a.values().iter().map(|x| f64::from(*x)).collect())
    } else {
        values
            .as_primitive_opt::<Float64Type>()
            .map(|a| a.values().to_vec())
    }
}

/// A float cell: a scalar, or one row of a (fixed-size) list of `width`.
fn floats_at(
    col: &ArrayRef,
    row: usize,
    width: usize,
    key: &str,
    path: &Path,
) -> Result<Vec<f64>, DataError> {
    if col.is_null(row) {
        return Err(bad_value(path, key, row, "null"));
    }
    let values: Option<ArrayRef> = if let Some(l) = col.as_fixed_size_list_opt() {
        Some(l.value(row))
    } else if let Some(l) = col.as_list_opt::<i32>() {
        Some(l.value(row))
    } else if let Some(l) = col.as_list_opt::<i64>() {
        Some(l.value(row))
    } else {
        None
    };
    let v = match values {
        Some(v) => floats(v.as_ref()),
        None => floats(&col.slice(row, 1)),
    }
    .ok_or_else(|| {
        bad_value(
            path,
            key,
            row,
            &format!(
                "{} is not float32 or float64 without nulls",
                col.data_type()
            ),
        )
    })?;
    if v.len() != width {
        return Err(bad_value(
            path,
            key,
            row,
            &format!("{} values, expected {width}", v.len()),
        ));
    }
    Ok(v)
}

/// The encoded bytes of an image cell (`{bytes, path}` struct).
fn image_at<'a>(
    col: &'a ArrayRef,
    row: usize,
    key: &str,
    path: &Path,
) -> Result<&'a [u8], DataError> {
    let s = col.as_struct_opt().ok_or_else(|| {
        bad_value(
            path,
            key,
            row,
            &format!(
                "{} where an image struct {{bytes, path}} was expected",
                col.data_type()
            ),
        )
    })?;
    let bytes = s
        .column_by_name("bytes")
        .ok_or_else(|| bad_value(path, key, row, "image struct has no 'bytes'"))?;
    if col.is_null(row) || bytes.is_null(row) {
        return Err(bad_value(
            path,
            key,
            row,
            "no embedded image bytes (LeRobot embeds them in the parquet when videos are off)",
        ));
    }
    if let Some(b) = bytes.as_binary_opt::<i32>() {
        Ok(b.value(row))
    } else if let Some(b) = bytes.as_binary_opt::<i64>() {
        Ok(b.value(row))
    } else {
        Err(bad_value(path, key, row, "image 'bytes' is not binary"))
    }
}

/// A string cell of an optional column (`None` where the column is absent
/// or the cell null).
fn optional_string(batch: &RecordBatch, key: &str, row: usize) -> Option<String> {
    let col = batch.column_by_name(key)?;
    if col.is_null(row) {
        return None;
    }
    if let Some(s) = col.as_string_opt::<i32>() {
        Some(s.value(row).to_string())
    } else {
        col.as_string_opt::<i64>().map(|s| s.value(row).to_string())
    }
}

/// The episodes tables under `meta/episodes`, checked: episodes numbered
/// 0, 1, … in order, each row range following the previous one.
fn read_episodes(root: &Path) -> Result<Vec<EpisodeRow>, DataError> {
    let files = parquet_files(root, EPISODES_DIR)?;
    if files.is_empty() {
        return Err(lerobot_err(
            &root.join(EPISODES_DIR),
            "no episodes table (meta/episodes/chunk-*/file-*.parquet)",
        ));
    }
    let mut rows = Vec::new();
    for path in &files {
        for batch in parquet_reader(path, 1024)? {
            let batch = batch.map_err(|e| DataError::Parquet {
                path: path.clone(),
                message: e.to_string(),
            })?;
            let index = column(&batch, keys::EPISODE_INDEX, path)?;
            let length = column(&batch, "length", path)?;
            let from = column(&batch, "dataset_from_index", path)?;
            let to = column(&batch, "dataset_to_index", path)?;
            for r in 0..batch.num_rows() {
                let i = index_at(index, r, keys::EPISODE_INDEX, path)?;
                let length = index_at(length, r, "length", path)?;
                let from_index = index_at(from, r, "dataset_from_index", path)?;
                let to_index = index_at(to, r, "dataset_to_index", path)?;
                let expected_from = rows
                    .last()
                    .map_or(0, |e: &EpisodeRow| e.from_index + e.length);
                let problem = if i != rows.len() {
                    Some(format!("episode_index {i} where {} was expected (episodes must be numbered 0, 1, … in order)", rows.len()))
                } else if length == 0 {
                    Some(format!("episode {i} has length 0"))
                } else if from_index != expected_from || to_index != from_index + length {
                    Some(format!("episode {i} covers rows {from_index}..{to_index} with length {length}; expected {expected_from}..{}", expected_from + length))
                } else {
                    None
                };
                if let Some(message) = problem {
                    return Err(lerobot_err(path, message));
                }
                let seed = match batch.column_by_name(keys::NTI_SEED) {
                    Some(c) if !c.is_null(r) => Some(u64::from_ne_bytes(
                        int_at(c, r, keys::NTI_SEED, path)?.to_ne_bytes(),
                    )),
                    _ => None,
                };
                let outcome = match optional_string(&batch, keys::NTI_OUTCOME, r).as_deref() {
                    None | Some("Success") => Outcome::Success,
                    Some("Failure") => Outcome::Failure,
                    Some("Aborted") => Outcome::Aborted,
                    Some(other) => {
                        return Err(lerobot_err(
                            path,
                            format!(
                            "episode {i}: nti/outcome '{other}' is not Success, Failure or Aborted"
                        ),
                        ))
                    }
                };
                rows.push(EpisodeRow {
                    length,
                    from_index,
                    source: EpisodeSource {
                        operator: optional_string(&batch, keys::NTI_OPERATOR, r)
                            .unwrap_or_else(|| "lerobot".into()),
                        seed,
                    },
                    outcome,
                    abort_reason: optional_string(&batch, keys::NTI_ABORT_REASON, r),
                });
            }
        }
    }
    Ok(rows)
}

/// Read the LeRobotDataset v3.0 at `src` (image features only) into a new
/// nti dataset at `out` (a new path or an empty directory), atomically: the
/// whole input is checked as far as it can be before anything is written
/// (info.json, features, the episodes table, every data file's footer), and
/// the nti dataset is built beside `out` and renamed into place only when
/// every episode is in. A dataset whose cameras are videos is refused with
/// [`DataError::LeRobotVideo`].
///
/// Mapping (the inverse of [`super::export_lerobot`]): a 6-wide
/// `observation.state` is pose then end-effector force (a 3-wide one is
/// the pose, with the force in `observation.ee_force`); `action`,
/// `prosthesis.forces`, `timestamp` and the optional `observation.pose6d`
/// keep their names; the episodes' `nti/*` columns give operator, seed,
/// outcome and abort reason (without them: operator `lerobot`, no seed,
/// [`Outcome::Success`]); `info.json`'s `nti` key gives the description and
/// exact rate. Rows must be stored in `index` order, as LeRobot writes them.
pub fn import_lerobot(
    src: impl AsRef<Path>,
    out: impl AsRef<Path>,
    config: &LeRobotImportConfig,
) -> Result<LeRobotImport, DataError> {
    let root = src.as_ref();
    let info_path = root.join(INFO_PATH);
    if !info_path.is_file() {
        return Err(lerobot_err(
            root,
            if root.join("meta/episodes.jsonl").is_file() {
                "no meta/info.json but meta/episodes.jsonl: an older LeRobot layout? (nti imports v3.0)".to_string()
            } else {
                "no meta/info.json: not a LeRobotDataset v3.0 directory".to_string()
            },
        ));
    }
    let text = String::from_utf8(crate::reader::read_regular(&info_path)?).map_err(|e| {
        DataError::Json {
            path: info_path.clone(),
            message: format!("not UTF-8: {e}"),
        }
    })?;
    let info: Value = serde_json::from_str(&text).map_err(|e| DataError::Json {
        path: info_path.clone(),
        message: e.to_string(),
    })?;
    match info.get("codebase_version").and_then(Value::as_str) {
        Some(v) if v.starts_with("v3.") => {}
        other => {
            return Err(lerobot_err(
                &info_path,
                format!("codebase_version {other:?}: nti imports LeRobotDataset v3.0 (convert older datasets with LeRobot's converter first)"),
            ))
        }
    }
    let nti: Option<NtiInfo> = info
        .get("nti")
        .and_then(|v| serde_json::from_value(v.clone()).ok());
    let fps = match (&nti, info.get("fps").and_then(Value::as_f64)) {
        (Some(n), _) if n.fps.is_finite() && n.fps > 0.0 => n.fps,
        (_, Some(f)) if f.is_finite() && f > 0.0 => f,
        _ => return Err(lerobot_err(&info_path, "no positive 'fps'")),
    };
    let decls = parse_features(&info, &info_path)?;
    let layout = layout(&decls, config, root)?;
    let episodes = read_episodes(root)?;
    let total: usize = episodes.iter().map(|e| e.length).sum();
    for (key, have) in [("total_episodes", episodes.len()), ("total_frames", total)] {
        if let Some(n) = info.get(key).and_then(Value::as_u64) {
            if n as usize != have {
                return Err(lerobot_err(
                    &info_path,
                    format!("{key} is {n} but the episodes table has {have}"),
                ));
            }
        }
    }
    let data_files = parquet_files(root, DATA_DIR)?;
    if data_files.is_empty() {
        return Err(lerobot_err(
            &root.join(DATA_DIR),
            "no data files (data/chunk-*/file-*.parquet)",
        ));
    }
    // Every footer before anything is written: a truncated file fails here.
    let mut rows_in_files = 0usize;
    for path in &data_files {
        let file = crate::reader::open_regular(path)?;
        let meta =
            parquet::arrow::arrow_reader::ArrowReaderMetadata::load(&file, Default::default())
                .map_err(|e| DataError::Parquet {
                    path: path.clone(),
                    message: e.to_string(),
                })?;
        rows_in_files += meta.metadata().file_metadata().num_rows() as usize;
        let schema = meta.schema();
        let mut needed = vec![
            layout.image_key.as_str(),
            keys::STATE,
            features::ACTION,
            features::PROSTHESIS,
            features::TIMESTAMP,
            keys::FRAME_INDEX,
            keys::EPISODE_INDEX,
            keys::INDEX,
        ];
        if !layout.state_has_force {
            needed.push(keys::EE_FORCE);
        }
        if layout.has_pose6d {
            needed.push(features::POSE6D);
        }
        if let Some(missing) = needed.iter().find(|k| schema.field_with_name(k).is_err()) {
            return Err(DataError::Parquet {
                path: path.clone(),
                message: format!("no column '{missing}' (declared in info.json)"),
            });
        }
    }
    if rows_in_files != total {
        return Err(lerobot_err(
            root,
            format!("the data files hold {rows_in_files} rows but the episodes table {total}"),
        ));
    }

    let description = nti.map(|n| n.description).unwrap_or_else(|| {
        format!(
            "imported from the LeRobot dataset '{}'",
            root.file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default()
        )
    });
    let nti_info = DatasetInfo::new(fps, layout.width_px, layout.height_px, &description);
    let partial = PartialDir::create(out.as_ref())?;
    {
        let mut writer = DatasetWriter::create_with(partial.path(), nti_info, config.writer)?;
        let mut rows = RowStream {
            layout: &layout,
            episodes: &episodes,
            files: &data_files,
            next_file: 0,
            reader: None,
            batch: None,
            row: 0,
            position: 0,
            step: 0,
            index: 0,
        };
        for episode in &episodes {
            let mut e = writer.begin_episode(episode.source.clone())?;
            for _ in 0..episode.length {
                let (values, frame) = rows.next_row()?.ok_or_else(|| {
                    lerobot_err(
                        root,
                        format!(
                            "the data files end in episode {} of {}",
                            rows.position,
                            episodes.len()
                        ),
                    )
                })?;
                e.push(values, &frame)?;
            }
            match (episode.outcome, &episode.abort_reason) {
                (Outcome::Aborted, Some(reason)) => e.finish_aborted(reason)?,
                (outcome, _) => e.finish(outcome)?,
            };
        }
        if rows.next_row()?.is_some() {
            return Err(lerobot_err(
                root,
                "the data files hold more rows than the episodes table lists",
            ));
        }
    }
    let root_out: PathBuf = partial.commit()?;
    Ok(LeRobotImport {
        root: root_out,
        episodes: episodes.len(),
        frames: total,
        image_key: layout.image_key,
    })
}

/// The rows of the data files in order, each checked to be the next one
/// expected and turned into a step.
struct RowStream<'a> {
    layout: &'a Layout,
    episodes: &'a [EpisodeRow],
    files: &'a [PathBuf],
    /// The next file to open.
    next_file: usize,
    reader: Option<(
        PathBuf,
        parquet::arrow::arrow_reader::ParquetRecordBatchReader,
    )>,
    /// The batch being read and its next row.
    batch: Option<RecordBatch>,
    row: usize,
    /// The episode the next row belongs to.
    position: usize,
    /// The next row's frame_index.
    step: usize,
    /// The next row's index.
    index: usize,
}

impl RowStream<'_> {
    /// The next row as a step; `None` after the last row of the last file.
    fn next_row(&mut self) -> Result<Option<(StepValues, image::RgbImage)>, DataError> {
        loop {
            if let Some(batch) = &self.batch {
                if self.row < batch.num_rows() {
                    let path = &self.reader.as_ref().expect("a batch has its reader").0;
                    let step = self.row_at(batch, self.row, path)?;
                    self.row += 1;
                    self.advance();
                    return Ok(Some(step));
                }
                self.batch = None;
            }
            if let Some((path, reader)) = &mut self.reader {
                match reader.next() {
                    Some(batch) => {
                        self.batch = Some(batch.map_err(|e| DataError::Parquet {
                            path: path.clone(),
                            message: e.to_string(),
                        })?);
                        self.row = 0;
                        continue;
                    }
                    None => self.reader = None,
                }
            }
            let Some(path) = self.files.get(self.next_file) else {
                return Ok(None);
            };
            self.next_file += 1;
            self.reader = Some((path.clone(), parquet_reader(path, BATCH_ROWS)?));
        }
    }

    fn advance(&mut self) {
        self.step += 1;
        self.index += 1;
        if self.step == self.episodes[self.position].length {
            self.position += 1;
            self.step = 0;
        }
    }

    /// Row `r` of `batch` as a step, checked to be the next row expected.
    fn row_at(
        &self,
        batch: &RecordBatch,
        r: usize,
        path: &Path,
    ) -> Result<(StepValues, image::RgbImage), DataError> {
        let col = |k: &str| column(batch, k, path);
        if self.position >= self.episodes.len() {
            return Err(lerobot_err(path, "more rows than the episodes table lists"));
        }
        let found = (
            index_at(col(keys::EPISODE_INDEX)?, r, keys::EPISODE_INDEX, path)?,
            index_at(col(keys::FRAME_INDEX)?, r, keys::FRAME_INDEX, path)?,
            index_at(col(keys::INDEX)?, r, keys::INDEX, path)?,
        );
        if found != (self.position, self.step, self.index) {
            return Err(lerobot_err(
                path,
                format!(
                    "row with (episode_index, frame_index, index) = {found:?} where {:?} was expected (rows must be stored in order)",
                    (self.position, self.step, self.index)
                ),
            ));
        }
        let vec3 = |v: &[f64]| [v[0], v[1], v[2]];
        let state_width = if self.layout.state_has_force { 6 } else { 3 };
        let state = floats_at(col(keys::STATE)?, r, state_width, keys::STATE, path)?;
        let force = if self.layout.state_has_force {
            state[3..6].to_vec()
        } else {
            floats_at(col(keys::EE_FORCE)?, r, 3, keys::EE_FORCE, path)?
        };
        let action = floats_at(col(features::ACTION)?, r, 3, features::ACTION, path)?;
        let prosthesis = floats_at(col(features::PROSTHESIS)?, r, 5, features::PROSTHESIS, path)?;
        let time = floats_at(col(features::TIMESTAMP)?, r, 1, features::TIMESTAMP, path)?;
        let pose6 = if self.layout.has_pose6d {
            let p = floats_at(col(features::POSE6D)?, r, 6, features::POSE6D, path)?;
            Some(Pose6::from_array([p[0], p[1], p[2], p[3], p[4], p[5]]))
        } else {
            None
        };
        let values = StepValues {
            time_s: time[0],
            pose: PlanarPose::from_array(vec3(&state)),
            pose6,
            ee_force: Force3::from_array(vec3(&force)),
            action: PoseIncrement::from_array(vec3(&action)),
            prosthesis: ProsthesisSample::new([
                prosthesis[0],
                prosthesis[1],
                prosthesis[2],
                prosthesis[3],
                prosthesis[4],
            ]),
        };
        let key = self.layout.image_key.as_str();
        let bytes = image_at(col(key)?, r, key, path)?;
        let frame = image::load_from_memory(bytes)
            .map_err(|e| DataError::Image {
                path: PathBuf::from(format!("{}#{key}[row {}]", path.display(), self.index)),
                message: e.to_string(),
            })?
            .into_rgb8();
        if frame.dimensions() != (self.layout.width_px, self.layout.height_px) {
            return Err(DataError::FrameSize {
                path: PathBuf::from(format!("{}#{key}[row {}]", path.display(), self.index)),
                expected_w: self.layout.width_px,
                expected_h: self.layout.height_px,
                found_w: frame.width(),
                found_h: frame.height(),
            });
        }
        Ok((values, frame))
    }
}
