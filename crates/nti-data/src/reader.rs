//! The validating loader: [`Dataset::open`].
//!
//! Opening a dataset checks everything but the frames' pixels: the schema
//! version and features of `info.json`; for every episode its `meta.json`,
//! the dtype and shape of every array in `data.safetensors`, that all
//! arrays and the frame files have the episode's length, that times
//! increase and values are finite, and each PNG's header size; and that
//! every episode `manifest.json` lists is there with its length. Only
//! regular files are opened (a FIFO or device in place of a file is an
//! error, not a hang). Frames are decoded on demand ([`Dataset::read_frame`])
//! or once into a [`crate::FrameCache`].

use crate::episode::{Episode, Pose6, Step, StepValues};
use crate::format::{
    episode_dir_name, features, frame_file_name, DatasetInfo, EpisodeMeta, Manifest, CAM1_DIR,
    DATA_FILE, EPISODES_DIR, INFO_FILE, MANIFEST_FILE, META_FILE, TMP_DIR,
};
use crate::DataError;
use image::{ImageFormat, ImageReader, RgbImage};
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use safetensors::tensor::Dtype;
use safetensors::SafeTensors;
use std::fs;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

/// Opens `path` for reading only if it is a regular file (or a link to one):
/// a FIFO, socket or device in its place is an error instead of a read that
/// blocks for ever.
pub(crate) fn open_regular(path: &Path) -> Result<fs::File, DataError> {
    let meta = fs::metadata(path).map_err(DataError::io(path))?;
    if !meta.is_file() {
        return Err(DataError::Invalid {
            path: path.to_path_buf(),
            message: "not a regular file".into(),
        });
    }
    fs::File::open(path).map_err(DataError::io(path))
}

/// The whole content of the regular file `path`.
pub(crate) fn read_regular(path: &Path) -> Result<Vec<u8>, DataError> {
    let mut bytes = Vec::new();
    open_regular(path)?
        .read_to_end(&mut bytes)
        .map_err(DataError::io(path))?;
    Ok(bytes)
}

fn read_regular_text(path: &Path) -> Result<String, DataError> {
    String::from_utf8(read_regular(path)?).map_err(|e| DataError::Json {
        path: path.to_path_buf(),
        message: format!("not UTF-8: {e}"),
    })
}

/// The size a PNG file's header declares (the file must be a regular file).
pub(crate) fn png_size(path: &Path) -> Result<(u32, u32), DataError> {
    let reader = ImageReader::with_format(BufReader::new(open_regular(path)?), ImageFormat::Png);
    reader.into_dimensions().map_err(|e| DataError::Image {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Read `manifest.json` of the dataset at `root`; `None` for a dataset
/// written before manifests existed.
pub fn read_manifest(root: &Path) -> Result<Option<Manifest>, DataError> {
    let path = root.join(MANIFEST_FILE);
    if !path.exists() {
        return Ok(None);
    }
    let text = read_regular_text(&path)?;
    serde_json::from_str(&text)
        .map(Some)
        .map_err(|e| DataError::Json {
            path,
            message: e.to_string(),
        })
}

/// Read an episode directory's `meta.json`.
pub(crate) fn read_meta(dir: &Path) -> Result<EpisodeMeta, DataError> {
    let meta_path = dir.join(META_FILE);
    let text = read_regular_text(&meta_path)?;
    serde_json::from_str(&text).map_err(|e| DataError::Json {
        path: meta_path,
        message: e.to_string(),
    })
}

/// Read and validate `info.json` of the dataset at `root`.
pub fn read_info(root: &Path) -> Result<DatasetInfo, DataError> {
    let path = root.join(INFO_FILE);
    let text = read_regular_text(&path)?;
    // The version is checked before the rest, so a future schema with other
    // fields reports its version rather than a missing field.
    let raw: serde_json::Value = serde_json::from_str(&text).map_err(|e| DataError::Json {
        path: path.clone(),
        message: e.to_string(),
    })?;
    if let Some(v) = raw
        .get("schema_version")
        .and_then(serde_json::Value::as_u64)
    {
        if v != u64::from(crate::SCHEMA_VERSION) {
            return Err(DataError::UnknownSchemaVersion {
                found: u32::try_from(v).unwrap_or(u32::MAX),
                supported: crate::SCHEMA_VERSION,
            });
        }
    }
    let info: DatasetInfo = serde_json::from_value(raw).map_err(|e| DataError::Json {
        path: path.clone(),
        message: e.to_string(),
    })?;
    info.validate()?;
    Ok(info)
}

/// The finished episodes under `root/episodes`, as (index, directory),
/// sorted by index. Entries that are not `episode_NNNNNN` directories are
/// ignored.
pub fn episode_indices(root: &Path) -> Result<Vec<(usize, PathBuf)>, DataError> {
    let dir = root.join(EPISODES_DIR);
    let mut out = Vec::new();
    for entry in fs::read_dir(&dir).map_err(DataError::io(&dir))? {
        let entry = entry.map_err(DataError::io(&dir))?;
        let name = entry.file_name();
        let Some(name) = name.to_str() else { continue };
        let Some(num) = name.strip_prefix("episode_") else {
            continue;
        };
        let Ok(index) = num.parse::<usize>() else {
            continue;
        };
        if entry.path().is_dir() && name == episode_dir_name(index) {
            out.push((index, entry.path()));
        }
    }
    out.sort();
    Ok(out)
}

/// One validated episode: its metadata, directory and numeric values.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeEntry {
    /// The episode's `meta.json`.
    pub meta: EpisodeMeta,
    /// The episode's directory.
    pub dir: PathBuf,
    /// The numeric values of every step.
    pub values: Vec<StepValues>,
}

impl EpisodeEntry {
    /// The path of frame `step`.
    pub fn frame_path(&self, step: usize) -> PathBuf {
        self.dir.join(CAM1_DIR).join(frame_file_name(step))
    }
}

/// A validated dataset; see the module docs for what is checked.
#[derive(Debug, Clone)]
pub struct Dataset {
    root: PathBuf,
    info: DatasetInfo,
    episodes: Vec<EpisodeEntry>,
    abandoned: Vec<PathBuf>,
}

fn read_f64_rows(
    st: &SafeTensors<'_>,
    path: &Path,
    name: &str,
    length: usize,
    width: usize,
) -> Result<Vec<f64>, DataError> {
    let view = st.tensor(name).map_err(|_| DataError::MissingArray {
        path: path.to_path_buf(),
        feature: name.into(),
    })?;
    let want_shape: Vec<usize> = if width == 0 {
        vec![length]
    } else {
        vec![length, width]
    };
    let shape = view.shape().to_vec();
    let width_ok = if width == 0 {
        shape.len() == 1
    } else {
        shape.len() == 2 && shape[1] == width
    };
    if view.dtype() != Dtype::F64 || !width_ok {
        return Err(DataError::WrongShape {
            path: path.to_path_buf(),
            feature: name.into(),
            expected: format!(
                "F64 [T{}]",
                if width == 0 {
                    String::new()
                } else {
                    format!(", {width}")
                }
            ),
            found: format!("{:?} {:?}", view.dtype(), shape),
        });
    }
    if shape[0] != length {
        return Err(DataError::LengthMismatch {
            path: path.parent().unwrap_or(path).to_path_buf(),
            feature: name.into(),
            expected: length,
            found: shape[0],
        });
    }
    debug_assert_eq!(shape, want_shape);
    let values: Vec<f64> = view
        .data()
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]]))
        .collect();
    if let Some(i) = values.iter().position(|v| !v.is_finite()) {
        let w = width.max(1);
        return Err(DataError::Invalid {
            path: path.to_path_buf(),
            message: format!(
                "feature '{name}' step {} component {} is {} (not finite)",
                i / w,
                i % w,
                values[i]
            ),
        });
    }
    Ok(values)
}

fn load_entry(dir: &Path, index: usize, info: &DatasetInfo) -> Result<EpisodeEntry, DataError> {
    let meta_path = dir.join(META_FILE);
    let meta = read_meta(dir)?;
    if meta.episode_index != index {
        return Err(DataError::Invalid {
            path: meta_path,
            message: format!(
                "episode_index {} does not match the directory's {index}",
                meta.episode_index
            ),
        });
    }
    if meta.length == 0 {
        return Err(DataError::Invalid {
            path: meta_path,
            message: "length is 0 (an episode has at least one step)".into(),
        });
    }
    let t = meta.length;
    let data_path = dir.join(DATA_FILE);
    let bytes = read_regular(&data_path)?;
    let st = SafeTensors::deserialize(&bytes).map_err(|e| DataError::Safetensors {
        path: data_path.clone(),
        message: e.to_string(),
    })?;
    let time = read_f64_rows(&st, &data_path, features::TIMESTAMP, t, 0)?;
    let state = read_f64_rows(&st, &data_path, features::STATE, t, 3)?;
    let force = read_f64_rows(&st, &data_path, features::EE_FORCE, t, 3)?;
    let action = read_f64_rows(&st, &data_path, features::ACTION, t, 3)?;
    let prosthesis = read_f64_rows(&st, &data_path, features::PROSTHESIS, t, 5)?;
    let stored_pose6d = st.names().contains(&features::POSE6D);
    if stored_pose6d != meta.has_pose6d {
        return Err(DataError::Invalid {
            path: data_path,
            message: format!(
                "meta.json has_pose6d is {} but '{}' is {}",
                meta.has_pose6d,
                features::POSE6D,
                if stored_pose6d { "stored" } else { "absent" }
            ),
        });
    }
    let pose6 = if meta.has_pose6d {
        Some(read_f64_rows(&st, &data_path, features::POSE6D, t, 6)?)
    } else {
        None
    };
    if let Some(k) = (1..t).find(|&k| time[k] <= time[k - 1]) {
        return Err(DataError::Invalid {
            path: data_path,
            message: format!(
                "timestamp of step {k} ({} s) does not follow step {} ({} s)",
                time[k],
                k - 1,
                time[k - 1]
            ),
        });
    }
    let row3 = |v: &[f64], k: usize| [v[3 * k], v[3 * k + 1], v[3 * k + 2]];
    let values = (0..t)
        .map(|k| StepValues {
            time_s: time[k],
            pose: PlanarPose::from_array(row3(&state, k)),
            pose6: pose6.as_ref().map(|p| {
                let mut a = [0.0; 6];
                a.copy_from_slice(&p[6 * k..6 * k + 6]);
                Pose6::from_array(a)
            }),
            ee_force: Force3::from_array(row3(&force, k)),
            action: PoseIncrement::from_array(row3(&action, k)),
            prosthesis: {
                let mut a = [0.0; 5];
                a.copy_from_slice(&prosthesis[5 * k..5 * k + 5]);
                ProsthesisSample::new(a)
            },
        })
        .collect();

    // Frames: exactly one per step, each of the dataset's size.
    let cam = dir.join(CAM1_DIR);
    let frames = fs::read_dir(&cam)
        .map_err(DataError::io(&cam))?
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_str().is_some_and(|n| n.ends_with(".png")))
        .count();
    let (w, h) = info.frame_size()?;
    for k in 0..t {
        let p = cam.join(frame_file_name(k));
        let (fw, fh) = png_size(&p)?;
        if (fw, fh) != (w, h) {
            return Err(DataError::FrameSize {
                path: p,
                expected_w: w,
                expected_h: h,
                found_w: fw,
                found_h: fh,
            });
        }
    }
    if frames != t {
        return Err(DataError::LengthMismatch {
            path: dir.to_path_buf(),
            feature: features::CAM1.into(),
            expected: t,
            found: frames,
        });
    }
    Ok(EpisodeEntry {
        meta,
        dir: dir.to_path_buf(),
        values,
    })
}

impl Dataset {
    /// Open and validate the dataset at `root`. The first problem found is
    /// returned, naming its file.
    pub fn open(root: impl AsRef<Path>) -> Result<Self, DataError> {
        let root = root.as_ref().to_path_buf();
        let info = read_info(&root)?;
        let mut episodes: Vec<EpisodeEntry> = Vec::new();
        for (index, dir) in episode_indices(&root)? {
            episodes.push(load_entry(&dir, index, &info)?);
        }
        if let Some(manifest) = read_manifest(&root)? {
            for &(index, length) in &manifest.episodes {
                let found = episodes.iter().find(|e| e.meta.episode_index == index);
                let message = match found {
                    None => format!(
                        "episode {index} ({length} steps) is listed but missing from {EPISODES_DIR}/ (deleted?)"
                    ),
                    Some(e) if e.values.len() != length => format!(
                        "episode {index} is listed with {length} steps but has {}",
                        e.values.len()
                    ),
                    Some(_) => continue,
                };
                return Err(DataError::Invalid {
                    path: root.join(MANIFEST_FILE),
                    message,
                });
            }
        }
        let tmp = root.join(TMP_DIR);
        let mut abandoned: Vec<PathBuf> = match fs::read_dir(&tmp) {
            Ok(entries) => entries.filter_map(Result::ok).map(|e| e.path()).collect(),
            Err(_) => Vec::new(),
        };
        abandoned.sort();
        Ok(Self {
            root,
            info,
            episodes,
            abandoned,
        })
    }

    /// The dataset's root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The dataset's description.
    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    /// Number of finished episodes.
    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    /// Whether there is no finished episode.
    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    /// All finished episodes in index order.
    pub fn episodes(&self) -> &[EpisodeEntry] {
        &self.episodes
    }

    /// The episode at position `i` (not necessarily index `i` if episodes
    /// were removed by hand).
    pub fn episode(&self, i: usize) -> Result<&EpisodeEntry, DataError> {
        self.episodes.get(i).ok_or(DataError::NoSuchEpisode(i))
    }

    /// Temporary directories of episodes that were never finished (a
    /// recorder that crashed); they are not part of the dataset.
    pub fn abandoned(&self) -> &[PathBuf] {
        &self.abandoned
    }

    /// Decode frame `step` of the episode at position `i`.
    pub fn read_frame(&self, i: usize, step: usize) -> Result<RgbImage, DataError> {
        let e = self.episode(i)?;
        if step >= e.values.len() {
            return Err(DataError::Invalid {
                path: e.dir.clone(),
                message: format!("step {step} is past the episode's {} steps", e.values.len()),
            });
        }
        let p = e.frame_path(step);
        let file = open_regular(&p)?;
        let img = ImageReader::with_format(BufReader::new(file), ImageFormat::Png)
            .decode()
            .map_err(|e| DataError::Image {
                path: p.clone(),
                message: e.to_string(),
            })?;
        let img = img.into_rgb8();
        let (w, h) = self.info.frame_size()?;
        if img.dimensions() != (w, h) {
            return Err(DataError::FrameSize {
                path: p,
                expected_w: w,
                expected_h: h,
                found_w: img.width(),
                found_h: img.height(),
            });
        }
        Ok(img)
    }

    /// Load the episode at position `i` with every frame decoded.
    pub fn load_episode(&self, i: usize) -> Result<Episode, DataError> {
        let e = self.episode(i)?;
        let mut steps = Vec::with_capacity(e.values.len());
        for (k, v) in e.values.iter().enumerate() {
            steps.push(Step {
                values: *v,
                frame: self.read_frame(i, k)?,
            });
        }
        Ok(Episode {
            source: e.meta.source.clone(),
            outcome: e.meta.outcome,
            steps,
        })
    }
}
