//! [`export_lerobot`]: an nti dataset as a LeRobotDataset v3.0 directory.

use super::stats::{aggregate, vector_stats, FeatureStats, ImageStatsAccumulator, StatKind};
use super::{
    chunk_file, keys, LeRobotExport, LeRobotExportConfig, LeRobotFloat, NtiInfo, PartialDir,
    CHUNKS_SIZE, CODEBASE_VERSION, DATA_DIR, DATA_FILE_SIZE_MB, DATA_PATH_TEMPLATE, EPISODES_DIR,
    INFO_PATH, STATE_NAMES, STATS_PATH, TASKS_PATH, VIDEO_FILE_SIZE_MB,
};
use crate::episode::StepValues;
use crate::format::features;
use crate::reader::{read_regular, EpisodeEntry};
use crate::{DataError, Dataset};
use arrow_array::builder::{Float64Builder, Int64Builder, ListBuilder, StringBuilder};
use arrow_array::{
    ArrayRef, BinaryArray, FixedSizeListArray, Float32Array, Float64Array, Int64Array, RecordBatch,
    StringArray, StructArray,
};
use arrow_schema::{DataType, Field, Fields, Schema, SchemaRef};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use serde_json::{json, Map, Value};
use std::fs::{self, File};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Rows per record batch written (frames are large; a batch is held in
/// memory until written).
const BATCH_ROWS: usize = 64;

/// A numeric per-frame feature: its name, component names and values.
struct NumericFeature {
    key: &'static str,
    names: Vec<&'static str>,
    values: fn(&StepValues) -> Vec<f64>,
}

fn numeric_features(has_pose6d: bool) -> Vec<NumericFeature> {
    let mut out = vec![NumericFeature {
        key: keys::STATE,
        names: STATE_NAMES.to_vec(),
        values: |v| {
            let mut s = v.pose.to_array().to_vec();
            s.extend(v.ee_force.to_array());
            s
        },
    }];
    if has_pose6d {
        out.push(NumericFeature {
            key: features::POSE6D,
            names: vec!["x", "y", "z", "rx", "ry", "rz"],
            values: |v| v.pose6.unwrap_or_default().to_array().to_vec(),
        });
    }
    out.push(NumericFeature {
        key: features::ACTION,
        names: vec!["dx", "dz", "dtheta"],
        values: |v| v.action.to_array().to_vec(),
    });
    out.push(NumericFeature {
        key: features::PROSTHESIS,
        names: vec!["Fx", "Fy", "Fz", "F1", "F2"],
        values: |v| v.prosthesis.forces_n.to_vec(),
    });
    out
}

/// The integer columns every LeRobot frame has.
const INT_KEYS: [&str; 4] = [
    keys::FRAME_INDEX,
    keys::EPISODE_INDEX,
    keys::INDEX,
    keys::TASK_INDEX,
];

/// What one column of the data table holds.
#[derive(Clone, Copy)]
enum Column<'a> {
    Numeric(&'a NumericFeature),
    Image,
    Timestamp,
    Int(&'static str),
}

fn lerobot_err(path: &Path, message: impl Into<String>) -> DataError {
    DataError::LeRobot {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

fn parquet_err(path: &Path) -> impl Fn(parquet::errors::ParquetError) -> DataError + '_ {
    move |e| DataError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

fn arrow_err(path: &Path) -> impl Fn(arrow_schema::ArrowError) -> DataError + '_ {
    move |e| DataError::Parquet {
        path: path.to_path_buf(),
        message: e.to_string(),
    }
}

/// `info.json` with LeRobot's four-space indentation.
fn write_json(path: &Path, value: &Value) -> Result<(), DataError> {
    let mut bytes = Vec::new();
    let formatter = serde_json::ser::PrettyFormatter::with_indent(b"    ");
    let mut ser = serde_json::Serializer::with_formatter(&mut bytes, formatter);
    serde::Serialize::serialize(value, &mut ser).map_err(|e| DataError::Json {
        path: path.to_path_buf(),
        message: e.to_string(),
    })?;
    fs::write(path, bytes).map_err(DataError::io(path))
}

fn create_parent(path: &Path) -> Result<(), DataError> {
    if let Some(p) = path.parent() {
        fs::create_dir_all(p).map_err(DataError::io(p))?;
    }
    Ok(())
}

fn writer_properties(metadata: Vec<KeyValue>) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_key_value_metadata(Some(metadata))
        .build()
}

/// The data file being written and where the next one goes.
struct DataFiles {
    root: PathBuf,
    schema: SchemaRef,
    hf_metadata: String,
    chunk_index: usize,
    file_index: usize,
    writer: Option<(PathBuf, ArrowWriter<File>)>,
    /// Frames in the current file.
    frames_in_file: usize,
    written: Vec<String>,
}

impl DataFiles {
    /// The writer of the current file (opened on first use).
    fn current(&mut self) -> Result<&mut (PathBuf, ArrowWriter<File>), DataError> {
        if self.writer.is_none() {
            let rel = chunk_file(DATA_DIR, self.chunk_index, self.file_index);
            let path = self.root.join(&rel);
            create_parent(&path)?;
            let file = File::create(&path).map_err(DataError::io(&path))?;
            let props = writer_properties(vec![KeyValue::new(
                "huggingface".to_string(),
                self.hf_metadata.clone(),
            )]);
            let writer = ArrowWriter::try_new(file, self.schema.clone(), Some(props))
                .map_err(parquet_err(&path))?;
            self.written.push(rel);
            self.writer = Some((path, writer));
        }
        Ok(self.writer.as_mut().expect("opened above"))
    }

    /// Close the current file if the next episode, of `next_frames` frames
    /// at the file's average size per frame, would take it to LeRobot's size
    /// limit (LeRobot's rule); that episode then starts the next file (and
    /// chunk, after [`CHUNKS_SIZE`] files), numbered as LeRobot numbers them.
    fn roll_before(&mut self, next_frames: usize) -> Result<(), DataError> {
        let full = self.writer.as_ref().is_some_and(|(_, w)| {
            let written = w.bytes_written() as f64;
            let per_frame = written / self.frames_in_file.max(1) as f64;
            written + per_frame * next_frames as f64 >= (DATA_FILE_SIZE_MB * 1024 * 1024) as f64
        });
        if full {
            self.close()?;
            if self.file_index == CHUNKS_SIZE - 1 {
                self.file_index = 0;
                self.chunk_index += 1;
            } else {
                self.file_index += 1;
            }
        }
        Ok(())
    }

    fn close(&mut self) -> Result<(), DataError> {
        if let Some((path, writer)) = self.writer.take() {
            writer.close().map_err(parquet_err(&path))?;
        }
        self.frames_in_file = 0;
        Ok(())
    }
}

/// One row of the episodes table.
struct EpisodeRow {
    /// LeRobot's `episode_index`: the episode's position in the dataset.
    episode_index: usize,
    length: usize,
    chunk_index: usize,
    file_index: usize,
    from_index: usize,
    stats: Vec<(String, FeatureStats)>,
    entry_meta: crate::EpisodeMeta,
}

/// The arrow type of a vector of `width` floats.
fn vector_type(width: usize, float: LeRobotFloat) -> DataType {
    DataType::FixedSizeList(
        Arc::new(Field::new("item", float_type(float), true)),
        width as i32,
    )
}

fn float_type(float: LeRobotFloat) -> DataType {
    match float {
        LeRobotFloat::Float32 => DataType::Float32,
        LeRobotFloat::Float64 => DataType::Float64,
    }
}

fn image_fields() -> Fields {
    Fields::from(vec![
        Field::new("bytes", DataType::Binary, true),
        Field::new("path", DataType::Utf8, true),
    ])
}

fn float_array(values: Vec<f64>, float: LeRobotFloat) -> ArrayRef {
    match float {
        LeRobotFloat::Float32 => Arc::new(Float32Array::from(
            values.into_iter().map(|x| x as f32).collect::<Vec<_>>(),
        )),
        LeRobotFloat::Float64 => Arc::new(Float64Array::from(values)),
    }
}

/// Write `dataset` as a LeRobotDataset v3.0 at `out` (a new path or an
/// empty directory), episode by episode, atomically (see the
/// [module docs](super)). The dataset's rate must be a whole number of
/// frames per second (LeRobot's `fps` is an integer), and the 6-D pose is
/// exported only if every episode has it (a mix is refused).
pub fn export_lerobot(
    dataset: &Dataset,
    out: impl AsRef<Path>,
    config: &LeRobotExportConfig,
) -> Result<LeRobotExport, DataError> {
    let out = out.as_ref();
    let root = dataset.root();
    let info = dataset.info();
    let fps = info.fps;
    if fps.fract() != 0.0 || !(1.0..=f64::from(u32::MAX)).contains(&fps) {
        return Err(lerobot_err(
            root,
            format!("fps {fps} is not a whole number of frames per second, which LeRobot's info.json needs"),
        ));
    }
    if dataset.is_empty() {
        return Err(lerobot_err(
            root,
            "the dataset has no episode (LeRobot cannot load a dataset without frames)",
        ));
    }
    if config.task.is_empty() {
        return Err(DataError::Config("the LeRobot task string is empty".into()));
    }
    let with_pose6d = dataset
        .episodes()
        .iter()
        .filter(|e| e.meta.has_pose6d)
        .count();
    if with_pose6d != 0 && with_pose6d != dataset.len() {
        return Err(lerobot_err(
            root,
            format!(
                "{with_pose6d} of {} episodes have observation.pose6d; LeRobot features are dataset-wide, so every episode or none must have it",
                dataset.len()
            ),
        ));
    }
    let has_pose6d = with_pose6d != 0;
    let (width_px, height_px) = info.frame_size()?;
    let float = config.float;
    let numeric = numeric_features(has_pose6d);

    // The features in the order info.json lists them; the data columns
    // follow the same order.
    let mut feature_map = Map::new();
    let mut hf_map = Map::new();
    let vector_hf = |width: usize| json!({"feature": {"dtype": float.dtype(), "_type": "Value"}, "length": width, "_type": "List"});
    for f in &numeric {
        feature_map.insert(
            f.key.into(),
            json!({"dtype": float.dtype(), "shape": [f.names.len()], "names": f.names}),
        );
        hf_map.insert(f.key.into(), vector_hf(f.names.len()));
    }
    feature_map.insert(
        features::CAM1.into(),
        json!({"dtype": "image", "shape": [height_px, width_px, 3], "names": ["height", "width", "channels"]}),
    );
    hf_map.insert(features::CAM1.into(), json!({"_type": "Image"}));
    feature_map.insert(
        features::TIMESTAMP.into(),
        json!({"dtype": float.dtype(), "shape": [1], "names": null}),
    );
    hf_map.insert(
        features::TIMESTAMP.into(),
        json!({"dtype": float.dtype(), "_type": "Value"}),
    );
    for k in INT_KEYS {
        feature_map.insert(
            k.into(),
            json!({"dtype": "int64", "shape": [1], "names": null}),
        );
        hf_map.insert(k.into(), json!({"dtype": "int64", "_type": "Value"}));
    }
    let columns: Vec<(String, Column)> = feature_map
        .keys()
        .map(|k| {
            let c = if let Some(f) = numeric.iter().find(|f| f.key == k) {
                Column::Numeric(f)
            } else if k == features::CAM1 {
                Column::Image
            } else if k == features::TIMESTAMP {
                Column::Timestamp
            } else {
                Column::Int(INT_KEYS.into_iter().find(|i| i == k).unwrap_or(keys::INDEX))
            };
            (k.clone(), c)
        })
        .collect();
    let schema: SchemaRef = Arc::new(Schema::new(
        columns
            .iter()
            .map(|(k, c)| {
                let t = match c {
                    Column::Numeric(f) => vector_type(f.names.len(), float),
                    Column::Image => DataType::Struct(image_fields()),
                    Column::Timestamp => float_type(float),
                    Column::Int(_) => DataType::Int64,
                };
                Field::new(k, t, true)
            })
            .collect::<Vec<_>>(),
    ));

    let partial = PartialDir::create(out)?;
    let mut files = DataFiles {
        root: partial.path().to_path_buf(),
        schema: schema.clone(),
        hf_metadata: json!({"info": {"features": Value::Object(hf_map)}}).to_string(),
        chunk_index: 0,
        file_index: 0,
        writer: None,
        frames_in_file: 0,
        written: Vec::new(),
    };
    let mut rows: Vec<EpisodeRow> = Vec::with_capacity(dataset.len());
    let mut total = 0usize;
    for (position, entry) in dataset.episodes().iter().enumerate() {
        files.roll_before(entry.values.len())?;
        let row = export_episode(
            entry,
            position,
            total,
            &columns,
            &schema,
            float,
            (width_px, height_px),
            &mut files,
        )?;
        total += row.length;
        files.frames_in_file += row.length;
        rows.push(row);
    }
    files.close()?;

    let tmp = partial.path();
    write_episodes_table(tmp, &rows, &config.task)?;
    write_tasks_table(tmp, &config.task)?;

    let mut stats = Map::new();
    for (i, (key, _)) in rows[0].stats.iter().enumerate() {
        let per_episode: Vec<&FeatureStats> = rows.iter().map(|r| &r.stats[i].1).collect();
        stats.insert(key.clone(), aggregate(&per_episode).to_json());
    }
    write_json(&tmp.join(STATS_PATH), &Value::Object(stats))?;

    let nti = NtiInfo {
        description: info.description.clone(),
        fps,
    };
    let info_json = json!({
        "codebase_version": CODEBASE_VERSION,
        "robot_type": config.robot_type,
        "total_episodes": rows.len(),
        "total_frames": total,
        "total_tasks": 1,
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": DATA_FILE_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILE_SIZE_MB,
        "fps": fps as u32,
        "splits": {"train": format!("0:{}", rows.len())},
        "data_path": DATA_PATH_TEMPLATE,
        "video_path": null,
        "features": Value::Object(feature_map),
        "nti": nti,
    });
    write_json(&tmp.join(INFO_PATH), &info_json)?;
    let data_files = std::mem::take(&mut files.written);
    let root = partial.commit()?;
    Ok(LeRobotExport {
        root,
        episodes: rows.len(),
        frames: total,
        data_files,
    })
}

/// Write one episode's frames (one row group) and return its episodes-table
/// row with its statistics.
#[allow(clippy::too_many_arguments)]
fn export_episode(
    entry: &EpisodeEntry,
    position: usize,
    from_index: usize,
    columns: &[(String, Column)],
    schema: &SchemaRef,
    float: LeRobotFloat,
    (width_px, height_px): (u32, u32),
    files: &mut DataFiles,
) -> Result<EpisodeRow, DataError> {
    let t = entry.values.len();
    let mut images = ImageStatsAccumulator::new();
    let (chunk_index, file_index) = (files.chunk_index, files.file_index);
    for start in (0..t).step_by(BATCH_ROWS) {
        let end = (start + BATCH_ROWS).min(t);
        let mut pngs = Vec::with_capacity(end - start);
        for k in start..end {
            let path = entry.frame_path(k);
            let bytes = read_regular(&path)?;
            let frame = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png)
                .map_err(|e| DataError::Image {
                    path: path.clone(),
                    message: e.to_string(),
                })?
                .into_rgb8();
            if frame.dimensions() != (width_px, height_px) {
                return Err(DataError::FrameSize {
                    path,
                    expected_w: width_px,
                    expected_h: height_px,
                    found_w: frame.width(),
                    found_h: frame.height(),
                });
            }
            images.add(&frame);
            pngs.push(bytes);
        }
        let steps = &entry.values[start..end];
        let arrays: Vec<ArrayRef> = columns
            .iter()
            .map(|(_, c)| -> Result<ArrayRef, arrow_schema::ArrowError> {
                Ok(match c {
                    Column::Numeric(f) => {
                        let flat: Vec<f64> = steps.iter().flat_map(|v| (f.values)(v)).collect();
                        let field = Arc::new(Field::new("item", float_type(float), true));
                        Arc::new(FixedSizeListArray::try_new(
                            field,
                            f.names.len() as i32,
                            float_array(flat, float),
                            None,
                        )?)
                    }
                    Column::Image => Arc::new(StructArray::try_new(
                        image_fields(),
                        vec![
                            Arc::new(BinaryArray::from_iter_values(pngs.iter())),
                            Arc::new(StringArray::from_iter_values(
                                (start..end).map(|k| format!("frame-{k:06}.png")),
                            )),
                        ],
                        None,
                    )?),
                    Column::Timestamp => {
                        float_array(steps.iter().map(|v| v.time_s).collect(), float)
                    }
                    Column::Int(key) => {
                        let value = |k: usize| -> i64 {
                            (match *key {
                                keys::FRAME_INDEX => k,
                                keys::EPISODE_INDEX => position,
                                keys::INDEX => from_index + k,
                                _ => 0,
                            }) as i64
                        };
                        Arc::new(Int64Array::from_iter_values((start..end).map(value)))
                    }
                })
            })
            .collect::<Result<_, _>>()
            .map_err(arrow_err(entry.dir.as_path()))?;
        let (path, writer) = files.current()?;
        let batch = RecordBatch::try_new(schema.clone(), arrays).map_err(arrow_err(path))?;
        writer.write(&batch).map_err(parquet_err(path))?;
    }
    let (path, writer) = files.current()?;
    writer.flush().map_err(parquet_err(path))?;

    // Statistics of the values as stored, in the data columns' order.
    let mut stats = Vec::with_capacity(columns.len());
    for (key, c) in columns {
        let s = match c {
            Column::Numeric(f) => {
                let comps = (0..f.names.len())
                    .map(|j| {
                        entry
                            .values
                            .iter()
                            .map(|v| float.stored((f.values)(v)[j]))
                            .collect()
                    })
                    .collect::<Vec<Vec<f64>>>();
                vector_stats(&comps, StatKind::Float)
            }
            Column::Image => images.finish(),
            Column::Timestamp => vector_stats(
                &[entry
                    .values
                    .iter()
                    .map(|v| float.stored(v.time_s))
                    .collect()],
                StatKind::Float,
            ),
            Column::Int(k) => {
                let column: Vec<f64> = (0..t)
                    .map(|i| match *k {
                        keys::FRAME_INDEX => i as f64,
                        keys::EPISODE_INDEX => position as f64,
                        keys::INDEX => (from_index + i) as f64,
                        _ => 0.0,
                    })
                    .collect();
                vector_stats(&[column], StatKind::Int)
            }
        };
        stats.push((key.clone(), s));
    }
    Ok(EpisodeRow {
        episode_index: position,
        length: t,
        chunk_index,
        file_index,
        from_index,
        stats,
        entry_meta: entry.meta.clone(),
    })
}

/// One `stats/FEATURE/STAT` column being built.
enum StatColumn {
    Floats(ListBuilder<Float64Builder>),
    Ints(ListBuilder<Int64Builder>),
    Channels(ListBuilder<ListBuilder<ListBuilder<Float64Builder>>>),
}

impl StatColumn {
    fn push(&mut self, name: &str, s: &FeatureStats) {
        let values: Vec<f64> = match name {
            "min" => s.min.clone(),
            "max" => s.max.clone(),
            "mean" => s.mean.clone(),
            "std" => s.std.clone(),
            "count" => vec![s.count as f64],
            q => super::stats::QUANTILES
                .iter()
                .position(|(n, _)| *n == q)
                .map(|i| s.quantiles[i].clone())
                .unwrap_or_default(),
        };
        match self {
            StatColumn::Floats(b) => {
                b.values().append_slice(&values);
                b.append(true);
            }
            StatColumn::Ints(b) => {
                for v in values {
                    b.values().append_value(v as i64);
                }
                b.append(true);
            }
            StatColumn::Channels(b) => {
                for v in values {
                    let rows = b.values();
                    let cells = rows.values();
                    cells.values().append_value(v);
                    cells.append(true);
                    rows.append(true);
                }
                b.append(true);
            }
        }
    }

    fn finish(self) -> ArrayRef {
        match self {
            StatColumn::Floats(mut b) => Arc::new(b.finish()),
            StatColumn::Ints(mut b) => Arc::new(b.finish()),
            StatColumn::Channels(mut b) => Arc::new(b.finish()),
        }
    }
}

fn write_table(path: &Path, batch: &RecordBatch, metadata: Vec<KeyValue>) -> Result<(), DataError> {
    create_parent(path)?;
    let file = File::create(path).map_err(DataError::io(path))?;
    let mut writer = ArrowWriter::try_new(file, batch.schema(), Some(writer_properties(metadata)))
        .map_err(parquet_err(path))?;
    writer.write(batch).map_err(parquet_err(path))?;
    writer.close().map_err(parquet_err(path))?;
    Ok(())
}

/// `meta/episodes/chunk-000/file-000.parquet`: LeRobot's columns in its
/// order, then nti's.
fn write_episodes_table(root: &Path, rows: &[EpisodeRow], task: &str) -> Result<(), DataError> {
    let path = root.join(chunk_file(EPISODES_DIR, 0, 0));
    let ints = |f: &dyn Fn(&EpisodeRow) -> usize| -> ArrayRef {
        Arc::new(Int64Array::from_iter_values(
            rows.iter().map(|r| f(r) as i64),
        ))
    };
    let mut tasks = ListBuilder::new(StringBuilder::new());
    for _ in rows {
        tasks.values().append_value(task);
        tasks.append(true);
    }
    let mut columns: Vec<(String, ArrayRef)> = vec![
        (keys::EPISODE_INDEX.into(), ints(&|r| r.episode_index)),
        ("tasks".into(), Arc::new(tasks.finish())),
        ("length".into(), ints(&|r| r.length)),
        ("data/chunk_index".into(), ints(&|r| r.chunk_index)),
        ("data/file_index".into(), ints(&|r| r.file_index)),
        ("dataset_from_index".into(), ints(&|r| r.from_index)),
        (
            "dataset_to_index".into(),
            ints(&|r| r.from_index + r.length),
        ),
    ];
    for (i, (key, first)) in rows[0].stats.iter().enumerate() {
        for (name, _) in first.named() {
            let mut col = match (first.kind, name) {
                (_, "count") | (StatKind::Int, "min" | "max") => {
                    StatColumn::Ints(ListBuilder::new(Int64Builder::new()))
                }
                (StatKind::Image, _) => StatColumn::Channels(ListBuilder::new(ListBuilder::new(
                    ListBuilder::new(Float64Builder::new()),
                ))),
                _ => StatColumn::Floats(ListBuilder::new(Float64Builder::new())),
            };
            for r in rows {
                col.push(name, &r.stats[i].1);
            }
            columns.push((format!("stats/{key}/{name}"), col.finish()));
        }
    }
    columns.push(("meta/episodes/chunk_index".into(), ints(&|_| 0)));
    columns.push(("meta/episodes/file_index".into(), ints(&|_| 0)));
    columns.push((
        keys::NTI_OPERATOR.into(),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| r.entry_meta.source.operator.as_str()),
        )),
    ));
    columns.push((
        keys::NTI_SEED.into(),
        Arc::new(Int64Array::from_iter(rows.iter().map(|r| {
            r.entry_meta
                .source
                .seed
                .map(|s| i64::from_ne_bytes(s.to_ne_bytes()))
        }))),
    ));
    columns.push((
        keys::NTI_OUTCOME.into(),
        Arc::new(StringArray::from_iter_values(
            rows.iter().map(|r| outcome_name(r.entry_meta.outcome)),
        )),
    ));
    columns.push((
        keys::NTI_ABORT_REASON.into(),
        Arc::new(StringArray::from_iter(
            rows.iter().map(|r| r.entry_meta.abort_reason.as_deref()),
        )),
    ));
    let batch = RecordBatch::try_from_iter(columns).map_err(arrow_err(&path))?;
    write_table(&path, &batch, Vec::new())
}

/// The name of an outcome in the `nti/outcome` column.
pub(crate) fn outcome_name(o: crate::Outcome) -> &'static str {
    match o {
        crate::Outcome::Success => "Success",
        crate::Outcome::Failure => "Failure",
        crate::Outcome::Aborted => "Aborted",
    }
}

/// `meta/tasks.parquet`: the task string as the pandas index (as LeRobot's
/// `DataFrame.to_parquet` writes it) and its `task_index`.
fn write_tasks_table(root: &Path, task: &str) -> Result<(), DataError> {
    let path = root.join(TASKS_PATH);
    let index = "__index_level_0__";
    let batch = RecordBatch::try_from_iter(vec![
        (
            keys::TASK_INDEX,
            Arc::new(Int64Array::from(vec![0i64])) as ArrayRef,
        ),
        (index, Arc::new(StringArray::from(vec![task])) as ArrayRef),
    ])
    .map_err(arrow_err(&path))?;
    let pandas = json!({
        "index_columns": [index],
        "column_indexes": [{"name": null, "field_name": null, "pandas_type": "unicode", "numpy_type": "object", "metadata": {"encoding": "UTF-8"}}],
        "columns": [
            {"name": keys::TASK_INDEX, "field_name": keys::TASK_INDEX, "pandas_type": "int64", "numpy_type": "int64", "metadata": null},
            {"name": null, "field_name": index, "pandas_type": "unicode", "numpy_type": "object", "metadata": null}
        ],
        "creator": {"library": "nti-data", "version": env!("CARGO_PKG_VERSION")},
        "pandas_version": "2.2.0"
    });
    write_table(
        &path,
        &batch,
        vec![KeyValue::new("pandas".to_string(), pandas.to_string())],
    )
}
