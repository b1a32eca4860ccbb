//! Crash-safe writing: [`DatasetWriter`] and [`EpisodeWriter`].
//!
//! An episode is written into `.tmp/` under the dataset root while it is
//! recorded (frames as they arrive, so memory stays flat), and on
//! [`EpisodeWriter::finish`] its numeric arrays and `meta.json` are written,
//! every file and directory is fsynced, and the directory is renamed into
//! `episodes/` — an atomic step on POSIX file systems. A process killed at
//! any moment therefore leaves every finished episode intact and at most
//! one interrupted directory in `.tmp/`, which loaders ignore. Every step's
//! values are also appended to a journal (`steps.jsonl`) in that directory
//! as they are pushed, so the next [`DatasetWriter::open`] recovers the
//! interrupted episode (the steps whose values and frame were both written)
//! as an [`Outcome::Aborted`] episode; a directory it cannot recover is kept
//! where it is, never deleted.
//!
//! After each finished episode `manifest.json` (the finished episodes and
//! their lengths) is rewritten atomically: an episode that later disappears
//! is an error when the dataset is opened. A lock file (`.lock`, holding the
//! writer's process id) keeps a second writer off the dataset; a lock left
//! by a process that no longer exists is taken over.

use crate::episode::{EpisodeSource, Outcome, StepValues};
use crate::format::{
    episode_dir_name, features, frame_file_name, DatasetInfo, EpisodeMeta, Manifest, CAM1_DIR,
    DATA_FILE, EPISODES_DIR, INFO_FILE, JOURNAL_FILE, LOCK_FILE, MANIFEST_FILE, META_FILE, TMP_DIR,
};
use crate::DataError;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ImageEncoder, RgbImage};
use nti_core::Stamped;
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};
use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// How hard PNG frames are compressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum PngCompression {
    /// The fastest deflate with the `Up` filter (default: recording must
    /// keep pace with the control loop).
    #[default]
    Fast,
    /// Balanced deflate with adaptive filtering (smaller, slower).
    Balanced,
    /// Stored without compression (largest, fastest to write and read).
    Uncompressed,
}

/// Whether finished episodes are fsynced before being renamed into place.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Durability {
    /// fsync every file and directory (default: survives power loss).
    #[default]
    Fsync,
    /// Rely on the rename only (survives a killed process, not a power
    /// cut; for benchmarks and scratch data).
    RenameOnly,
}

/// Options of a [`DatasetWriter`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct WriterConfig {
    /// PNG compression of frames.
    pub png: PngCompression,
    /// fsync policy.
    pub durability: Durability,
}

/// Writes episodes into a dataset directory, one at a time. One writer per
/// dataset, enforced by the lock file [`LOCK_FILE`] (released on drop).
#[derive(Debug)]
pub struct DatasetWriter {
    root: PathBuf,
    info: DatasetInfo,
    config: WriterConfig,
    next_index: usize,
    manifest: Manifest,
    recovered: Vec<EpisodeMeta>,
    _lock: DatasetLock,
}

/// The held lock file of a dataset; removed on drop.
#[derive(Debug)]
struct DatasetLock {
    path: PathBuf,
}

/// Whether process `pid` exists (a lock of a process that is gone is stale).
fn process_alive(pid: u32) -> bool {
    #[cfg(unix)]
    {
        let Ok(pid) = libc::pid_t::try_from(pid) else {
            return false;
        };
        // SAFETY: kill with signal 0 only checks that the process exists and
        // may be signalled; it sends nothing.
        let r = unsafe { libc::kill(pid, 0) };
        r == 0 || std::io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
        true
    }
}

impl DatasetLock {
    fn acquire(root: &Path) -> Result<Self, DataError> {
        let path = root.join(LOCK_FILE);
        for _ in 0..2 {
            match fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut f) => {
                    let line = format!("pid {}\n", std::process::id());
                    f.write_all(line.as_bytes()).map_err(DataError::io(&path))?;
                    return Ok(Self { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let text = fs::read_to_string(&path).unwrap_or_default();
                    let pid = text
                        .trim()
                        .strip_prefix("pid ")
                        .and_then(|p| p.parse::<u32>().ok());
                    match pid {
                        Some(pid) if !process_alive(pid) => {
                            // Stale: its writer was killed. Take it over.
                            fs::remove_file(&path).map_err(DataError::io(&path))?;
                        }
                        _ => {
                            return Err(DataError::Locked {
                                path,
                                holder: if text.trim().is_empty() {
                                    "unreadable lock file".into()
                                } else {
                                    text.trim().to_string()
                                },
                            })
                        }
                    }
                }
                Err(e) => return Err(DataError::io(&path)(e)),
            }
        }
        Err(DataError::Locked {
            path,
            holder: "a writer that keeps re-taking it".into(),
        })
    }
}

impl Drop for DatasetLock {
    fn drop(&mut self) {
        let _ = fs::remove_file(&self.path);
    }
}

fn write_file_atomically(
    path: &Path,
    bytes: &[u8],
    durability: Durability,
) -> Result<(), DataError> {
    let tmp = path.with_extension("json.tmp");
    {
        let mut f = File::create(&tmp).map_err(DataError::io(&tmp))?;
        f.write_all(bytes).map_err(DataError::io(&tmp))?;
        if durability == Durability::Fsync {
            f.sync_all().map_err(DataError::io(&tmp))?;
        }
    }
    fs::rename(&tmp, path).map_err(DataError::io(path))
}

fn sync_dir(path: &Path, durability: Durability) -> Result<(), DataError> {
    if durability == Durability::Fsync {
        // Directories can be opened and fsynced on Unix; elsewhere this is a
        // no-op that may fail, which is not an error for the data.
        if let Ok(d) = File::open(path) {
            #[cfg(unix)]
            d.sync_all().map_err(DataError::io(path))?;
            #[cfg(not(unix))]
            drop(d);
        }
    }
    Ok(())
}

impl DatasetWriter {
    /// Create a dataset at `root` (a new or empty directory), writing its
    /// `info.json`.
    pub fn create(root: impl AsRef<Path>, info: DatasetInfo) -> Result<Self, DataError> {
        Self::create_with(root, info, WriterConfig::default())
    }

    /// [`DatasetWriter::create`] with explicit options.
    pub fn create_with(
        root: impl AsRef<Path>,
        info: DatasetInfo,
        config: WriterConfig,
    ) -> Result<Self, DataError> {
        let root = root.as_ref().to_path_buf();
        info.validate()?;
        fs::create_dir_all(&root).map_err(DataError::io(&root))?;
        let not_empty = fs::read_dir(&root)
            .map_err(DataError::io(&root))?
            .next()
            .is_some();
        if not_empty {
            return Err(DataError::Invalid {
                path: root,
                message: "cannot create a dataset in a non-empty directory (use DatasetWriter::open to add episodes)".into(),
            });
        }
        let lock = DatasetLock::acquire(&root)?;
        for d in [EPISODES_DIR, TMP_DIR] {
            let p = root.join(d);
            fs::create_dir_all(&p).map_err(DataError::io(&p))?;
        }
        let json = serde_json::to_vec_pretty(&info).map_err(|e| DataError::Json {
            path: root.join(INFO_FILE),
            message: e.to_string(),
        })?;
        write_file_atomically(&root.join(INFO_FILE), &json, config.durability)?;
        let writer = Self {
            root,
            info,
            config,
            next_index: 0,
            manifest: Manifest::default(),
            recovered: Vec::new(),
            _lock: lock,
        };
        writer.write_manifest()?;
        sync_dir(&writer.root, config.durability)?;
        Ok(writer)
    }

    /// Open an existing dataset to add episodes: takes the lock, validates
    /// `info.json`, checks the manifest against `episodes/` (a listed episode
    /// that is missing is an error), and recovers each episode interrupted in
    /// `.tmp/` by a crashed recorder as an [`Outcome::Aborted`] episode
    /// ([`DatasetWriter::recovered`]); a directory that holds no recoverable
    /// step is left in place. Numbering continues after the last episode.
    pub fn open(root: impl AsRef<Path>, config: WriterConfig) -> Result<Self, DataError> {
        let root = root.as_ref().to_path_buf();
        let info = crate::reader::read_info(&root)?;
        let lock = DatasetLock::acquire(&root)?;
        let indices = crate::reader::episode_indices(&root)?;
        let listed = crate::reader::read_manifest(&root)?.unwrap_or_default();
        let present: Vec<usize> = indices.iter().map(|(i, _)| *i).collect();
        if let Some((missing, _)) = listed.episodes.iter().find(|(i, _)| !present.contains(i)) {
            return Err(DataError::Invalid {
                path: root.join(MANIFEST_FILE),
                message: format!(
                    "episode {missing} is listed but missing from {EPISODES_DIR}/ (deleted?)"
                ),
            });
        }
        // Episodes finished after the manifest was last written (a crash
        // between the rename and the manifest) join it with their stored length.
        let mut manifest = listed;
        for (index, dir) in &indices {
            if !manifest.episodes.iter().any(|(i, _)| i == index) {
                let meta = crate::reader::read_meta(dir)?;
                manifest.episodes.push((*index, meta.length));
            }
        }
        manifest.episodes.sort_unstable();
        let tmp = root.join(TMP_DIR);
        fs::create_dir_all(&tmp).map_err(DataError::io(&tmp))?;
        let mut writer = Self {
            root,
            info,
            config,
            next_index: indices.last().map_or(0, |(i, _)| i + 1),
            manifest,
            recovered: Vec::new(),
            _lock: lock,
        };
        writer.write_manifest()?;
        writer.recover_interrupted()?;
        Ok(writer)
    }

    /// The episodes [`DatasetWriter::open`] recovered from `.tmp/`, each
    /// [`Outcome::Aborted`] with its `abort_reason`.
    pub fn recovered(&self) -> &[EpisodeMeta] {
        &self.recovered
    }

    fn write_manifest(&self) -> Result<(), DataError> {
        let path = self.root.join(MANIFEST_FILE);
        let json = serde_json::to_vec_pretty(&self.manifest).map_err(|e| DataError::Json {
            path: path.clone(),
            message: e.to_string(),
        })?;
        write_file_atomically(&path, &json, self.config.durability)
    }

    /// Turns every interrupted episode directory in `.tmp/` with a journal
    /// into an aborted episode of the steps whose values and frame were both
    /// written; directories without a recoverable step are left as they are.
    fn recover_interrupted(&mut self) -> Result<(), DataError> {
        let tmp = self.root.join(TMP_DIR);
        let mut dirs: Vec<PathBuf> = fs::read_dir(&tmp)
            .map_err(DataError::io(&tmp))?
            .filter_map(Result::ok)
            .map(|e| e.path())
            .filter(|p| p.is_dir() && p.join(JOURNAL_FILE).is_file())
            .collect();
        dirs.sort();
        let (width_px, height_px) = self.info.frame_size()?;
        for dir in dirs {
            let (source, values) = read_journal(&dir, width_px, height_px);
            if values.is_empty() {
                continue;
            }
            let steps = values.len();
            // Frames past the recovered steps (one written just before the
            // crash, or a torn one) would break the one-frame-per-step rule.
            let cam = dir.join(CAM1_DIR);
            if let Ok(entries) = fs::read_dir(&cam) {
                for e in entries.filter_map(Result::ok) {
                    let name = e.file_name();
                    let keep = (0..steps).any(|k| name.to_str() == Some(&frame_file_name(k)));
                    if !keep {
                        let _ = fs::remove_file(e.path());
                    }
                }
            }
            let _ = fs::remove_file(dir.join(JOURNAL_FILE));
            let index = self.next_index;
            let episode = EpisodeWriter {
                dataset: self,
                index,
                tmp_dir: dir,
                source,
                values,
                width_px,
                height_px,
                journal: None,
            };
            let meta = episode.finish_with(
                Outcome::Aborted,
                Some(format!(
                    "recovered after an interrupted recording ({steps} steps kept)"
                )),
            )?;
            self.recovered.push(meta);
        }
        Ok(())
    }

    /// The dataset's description.
    pub fn info(&self) -> &DatasetInfo {
        &self.info
    }

    /// The dataset's root directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The index the next finished episode will get.
    pub fn next_index(&self) -> usize {
        self.next_index
    }

    /// Start an episode in a fresh temporary directory.
    pub fn begin_episode(&mut self, source: EpisodeSource) -> Result<EpisodeWriter<'_>, DataError> {
        let index = self.next_index;
        let nonce = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.as_nanos());
        let tmp_dir = self.root.join(TMP_DIR).join(format!(
            "{}.{}.{nonce}",
            episode_dir_name(index),
            std::process::id()
        ));
        let cam = tmp_dir.join(CAM1_DIR);
        fs::create_dir_all(&cam).map_err(DataError::io(&cam))?;
        let (width_px, height_px) = self.info.frame_size()?;
        let journal_path = tmp_dir.join(JOURNAL_FILE);
        let mut journal = File::create(&journal_path).map_err(DataError::io(&journal_path))?;
        let mut header = serde_json::to_vec(&source).map_err(|e| DataError::Json {
            path: journal_path.clone(),
            message: e.to_string(),
        })?;
        header.push(b'\n');
        journal
            .write_all(&header)
            .map_err(DataError::io(&journal_path))?;
        Ok(EpisodeWriter {
            dataset: self,
            index,
            tmp_dir,
            source,
            values: Vec::new(),
            width_px,
            height_px,
            journal: Some(journal),
        })
    }
}

/// The source and the recoverable steps of an interrupted episode directory:
/// the journal's complete lines, up to the first step whose values do not
/// parse or whose frame is not a regular PNG file of the dataset's size.
fn read_journal(dir: &Path, width_px: u32, height_px: u32) -> (EpisodeSource, Vec<StepValues>) {
    let Ok(text) = fs::read_to_string(dir.join(JOURNAL_FILE)) else {
        return (EpisodeSource::default(), Vec::new());
    };
    let mut lines = text.split_inclusive('\n').filter(|l| l.ends_with('\n'));
    let source = lines
        .next()
        .and_then(|l| serde_json::from_str::<EpisodeSource>(l).ok())
        .unwrap_or_default();
    let mut values: Vec<StepValues> = Vec::new();
    for line in lines {
        let Ok(v) = serde_json::from_str::<StepValues>(line) else {
            break;
        };
        if check_step(values.len(), &v, values.last()).is_err() {
            break;
        }
        let frame = dir.join(CAM1_DIR).join(frame_file_name(values.len()));
        if crate::reader::png_size(&frame).ok() != Some((width_px, height_px)) {
            break;
        }
        values.push(v);
    }
    (source, values)
}

/// An episode being written; see the module docs for the crash-safety
/// protocol. Dropping it without [`EpisodeWriter::finish`] leaves the
/// temporary directory behind, exactly as a crash would.
#[derive(Debug)]
pub struct EpisodeWriter<'a> {
    dataset: &'a mut DatasetWriter,
    index: usize,
    tmp_dir: PathBuf,
    source: EpisodeSource,
    values: Vec<StepValues>,
    width_px: u32,
    height_px: u32,
    journal: Option<File>,
}

fn check_step(step: usize, v: &StepValues, previous: Option<&StepValues>) -> Result<(), DataError> {
    let bad = |message: String| Err(DataError::InvalidStep { step, message });
    let finite = |xs: &[f64]| xs.iter().all(|x| x.is_finite());
    if !v.time_s.is_finite() {
        return bad(format!("time {} s is not finite", v.time_s));
    }
    if let Some(p) = previous {
        if v.time_s <= p.time_s {
            return bad(format!(
                "time {} s does not follow the previous step's {} s",
                v.time_s, p.time_s
            ));
        }
        if v.pose6.is_some() != p.pose6.is_some() {
            return bad(
                "observation.pose6d must be given for every step of an episode or for none".into(),
            );
        }
    }
    for (name, ok) in [
        (features::STATE, finite(&v.pose.to_array())),
        (features::EE_FORCE, finite(&v.ee_force.to_array())),
        (features::ACTION, finite(&v.action.to_array())),
        (features::PROSTHESIS, finite(&v.prosthesis.forces_n)),
        (
            features::POSE6D,
            v.pose6.is_none_or(|p| finite(&p.to_array())),
        ),
    ] {
        if !ok {
            return bad(format!("{name} has a non-finite value"));
        }
    }
    Ok(())
}

/// Encode `frame` as PNG into `path`.
pub(crate) fn write_png(
    path: &Path,
    frame: &RgbImage,
    png: PngCompression,
) -> Result<(), DataError> {
    let (compression, filter) = match png {
        PngCompression::Fast => (CompressionType::Fast, FilterType::Up),
        PngCompression::Balanced => (CompressionType::Default, FilterType::Adaptive),
        PngCompression::Uncompressed => (CompressionType::Uncompressed, FilterType::NoFilter),
    };
    let file = File::create(path).map_err(DataError::io(path))?;
    let mut w = BufWriter::with_capacity(1 << 16, file);
    PngEncoder::new_with_quality(&mut w, compression, filter)
        .write_image(
            frame.as_raw(),
            frame.width(),
            frame.height(),
            image::ExtendedColorType::Rgb8,
        )
        .map_err(|e| DataError::Image {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
    w.into_inner().map_err(|e| DataError::Io {
        path: path.to_path_buf(),
        source: e.into_error(),
    })?;
    Ok(())
}

/// Make the `count` frames in `cam_dir` durable: one `syncfs` of their file
/// system on Linux, an fsync per frame elsewhere (or if `syncfs` fails).
fn sync_frames(cam_dir: &Path, count: usize) -> Result<(), DataError> {
    #[cfg(target_os = "linux")]
    {
        use std::os::fd::AsRawFd;
        let dir = File::open(cam_dir).map_err(DataError::io(cam_dir))?;
        // SAFETY: `dir` is an open descriptor for the whole call; syncfs
        // only reads it.
        if unsafe { libc::syncfs(dir.as_raw_fd()) } == 0 {
            return Ok(());
        }
    }
    for k in 0..count {
        let p = cam_dir.join(frame_file_name(k));
        File::open(&p)
            .and_then(|f| f.sync_all())
            .map_err(DataError::io(&p))?;
    }
    Ok(())
}

fn f64_bytes<const N: usize>(rows: impl Iterator<Item = [f64; N]>) -> Vec<u8> {
    rows.flat_map(|r| r.into_iter().flat_map(f64::to_le_bytes))
        .collect()
}

impl EpisodeWriter<'_> {
    /// The index this episode will have once finished.
    pub fn index(&self) -> usize {
        self.index
    }

    /// The dataset's recording rate, steps per second.
    pub fn fps(&self) -> f64 {
        self.dataset.info.fps
    }

    /// Steps written so far.
    pub fn len(&self) -> usize {
        self.values.len()
    }

    /// Whether no step has been written.
    pub fn is_empty(&self) -> bool {
        self.values.is_empty()
    }

    /// The temporary directory being written.
    pub fn temp_dir(&self) -> &Path {
        &self.tmp_dir
    }

    /// Append a step: checks its values (finite, times increasing, 6-D pose
    /// for all steps or none) and the frame size, and writes the frame.
    pub fn push(&mut self, values: StepValues, frame: &RgbImage) -> Result<(), DataError> {
        let step = self.values.len();
        check_step(step, &values, self.values.last())?;
        if frame.dimensions() != (self.width_px, self.height_px) {
            return Err(DataError::FrameSize {
                path: PathBuf::from(format!("<step {step} frame>")),
                expected_w: self.width_px,
                expected_h: self.height_px,
                found_w: frame.width(),
                found_h: frame.height(),
            });
        }
        let path = self.tmp_dir.join(CAM1_DIR).join(frame_file_name(step));
        // Frames are made durable together in `finish` (one syncfs instead
        // of an fsync per frame).
        write_png(&path, frame, self.dataset.config.png)?;
        // The journal line after the frame: a journalled step always has its
        // frame (one write, no fsync: it is for a killed process, not for a
        // power cut, which `finish`'s fsyncs cover).
        if let Some(journal) = &mut self.journal {
            let journal_path = self.tmp_dir.join(JOURNAL_FILE);
            let mut line = serde_json::to_vec(&values).map_err(|e| DataError::Json {
                path: journal_path.clone(),
                message: e.to_string(),
            })?;
            line.push(b'\n');
            journal
                .write_all(&line)
                .map_err(DataError::io(&journal_path))?;
        }
        self.values.push(values);
        Ok(())
    }

    /// Keep the steps recorded so far as an [`Outcome::Aborted`] episode whose
    /// `meta.json` says why (`reason`, e.g. the device error that ended the
    /// recording). Aborted episodes are never used for training by default.
    pub fn finish_aborted(self, reason: &str) -> Result<EpisodeMeta, DataError> {
        self.finish_with(Outcome::Aborted, Some(reason.to_string()))
    }

    /// Finish with `outcome`: assess the prosthesis forces with the paper's
    /// defaults, write the arrays and `meta.json`, fsync, and rename the
    /// episode into the dataset. Returns the episode's metadata.
    pub fn finish(self, outcome: Outcome) -> Result<EpisodeMeta, DataError> {
        self.finish_with(outcome, None)
    }

    fn finish_with(
        mut self,
        outcome: Outcome,
        abort_reason: Option<String>,
    ) -> Result<EpisodeMeta, DataError> {
        self.journal = None;
        if self.values.is_empty() {
            return Err(DataError::InvalidStep {
                step: 0,
                message: "an episode needs at least one step".into(),
            });
        }
        let v = &self.values;
        let t = v.len();
        let has_pose6d = v[0].pose6.is_some();
        let samples: Vec<_> = v
            .iter()
            .map(|s| Stamped::new(s.time_s, s.prosthesis))
            .collect();
        let (metrics, assessment) = match nti_forces::assess_samples(
            &samples,
            &nti_forces::MetricsConfig::default(),
            &nti_forces::SafetyThresholds::default(),
        ) {
            Ok((m, a)) => (Some(m), Some(a)),
            Err(_) => (None, None),
        };
        let meta = EpisodeMeta {
            episode_index: self.index,
            source: self.source.clone(),
            outcome,
            length: t,
            has_pose6d,
            metrics,
            assessment,
            abort_reason,
        };

        let mut arrays: Vec<(&str, Vec<usize>, Vec<u8>)> = vec![
            (
                features::TIMESTAMP,
                vec![t],
                f64_bytes(v.iter().map(|s| [s.time_s])),
            ),
            (
                features::STATE,
                vec![t, 3],
                f64_bytes(v.iter().map(|s| s.pose.to_array())),
            ),
            (
                features::EE_FORCE,
                vec![t, 3],
                f64_bytes(v.iter().map(|s| s.ee_force.to_array())),
            ),
            (
                features::ACTION,
                vec![t, 3],
                f64_bytes(v.iter().map(|s| s.action.to_array())),
            ),
            (
                features::PROSTHESIS,
                vec![t, 5],
                f64_bytes(v.iter().map(|s| s.prosthesis.forces_n)),
            ),
        ];
        if has_pose6d {
            arrays.push((
                features::POSE6D,
                vec![t, 6],
                f64_bytes(v.iter().map(|s| s.pose6.unwrap_or_default().to_array())),
            ));
        }
        let data_path = self.tmp_dir.join(DATA_FILE);
        let st_err = |e: safetensors::SafeTensorError| DataError::Safetensors {
            path: data_path.clone(),
            message: e.to_string(),
        };
        let mut views = Vec::with_capacity(arrays.len());
        for (name, shape, bytes) in &arrays {
            views.push((
                *name,
                TensorView::new(Dtype::F64, shape.clone(), bytes).map_err(st_err)?,
            ));
        }
        let bytes = safetensors::serialize(views, None).map_err(st_err)?;
        let durability = self.dataset.config.durability;
        if durability == Durability::Fsync {
            sync_frames(&self.tmp_dir.join(CAM1_DIR), t)?;
        }
        {
            let mut f = File::create(&data_path).map_err(DataError::io(&data_path))?;
            f.write_all(&bytes).map_err(DataError::io(&data_path))?;
            if durability == Durability::Fsync {
                f.sync_all().map_err(DataError::io(&data_path))?;
            }
        }
        let meta_path = self.tmp_dir.join(META_FILE);
        let json = serde_json::to_vec_pretty(&meta).map_err(|e| DataError::Json {
            path: meta_path.clone(),
            message: e.to_string(),
        })?;
        {
            let mut f = File::create(&meta_path).map_err(DataError::io(&meta_path))?;
            f.write_all(&json).map_err(DataError::io(&meta_path))?;
            if durability == Durability::Fsync {
                f.sync_all().map_err(DataError::io(&meta_path))?;
            }
        }
        sync_dir(&self.tmp_dir.join(CAM1_DIR), durability)?;
        sync_dir(&self.tmp_dir, durability)?;
        let episodes = self.dataset.root.join(EPISODES_DIR);
        let final_dir = episodes.join(episode_dir_name(self.index));
        if final_dir.exists() {
            return Err(DataError::Invalid {
                path: final_dir,
                message: "an episode with this index already exists (is another writer open on this dataset?)".into(),
            });
        }
        let _ = fs::remove_file(self.tmp_dir.join(JOURNAL_FILE));
        fs::rename(&self.tmp_dir, &final_dir).map_err(DataError::io(&final_dir))?;
        sync_dir(&episodes, durability)?;
        self.dataset.next_index = self.index + 1;
        self.dataset.manifest.episodes.push((self.index, t));
        self.dataset.write_manifest()?;
        Ok(meta)
    }

    /// Give up on this episode and delete its temporary directory.
    pub fn abandon(self) -> Result<(), DataError> {
        fs::remove_dir_all(&self.tmp_dir).map_err(DataError::io(&self.tmp_dir))
    }
}
