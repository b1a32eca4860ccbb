//! LeRobotDataset v3.0 export and import: the round trip bit for bit, the
//! layout LeRobot reads, and every bad input a clear error that leaves
//! nothing at the output.

use image::{Rgb, RgbImage};
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use nti_data::*;
use parquet::file::reader::{FileReader, SerializedFileReader};
use std::fs;
use std::path::{Path, PathBuf};

const W: u32 = 32;
const H: u32 = 24;

/// A frame that encodes the episode and step in its pixels.
fn frame(episode: usize, step: usize) -> RgbImage {
    RgbImage::from_fn(W, H, |x, y| {
        Rgb([
            (x * 7 + step as u32) as u8,
            (y * 5 + episode as u32 * 31) as u8,
            ((x + y) as u8).wrapping_mul(3),
        ])
    })
}

/// Values no f32 holds exactly (0.1 steps, thirds), so a lossy path shows.
fn values(episode: usize, step: usize, pose6: bool) -> StepValues {
    let k = step as f64;
    let e = episode as f64;
    StepValues {
        time_s: 0.1 * k,
        pose: PlanarPose::new(0.5 + 0.002 * k, 0.3 - e / 3.0, 0.01 * k),
        pose6: pose6.then(|| Pose6 {
            position_m: [0.4 + k / 7.0, 0.1, 0.3 - e / 9.0],
            rotation_vector_rad: [0.0, 1.0 / 3.0, -0.2 * k],
        }),
        ee_force: Force3::new(0.1 * k, -0.2 - e / 11.0, 0.05),
        action: PoseIncrement::new(0.002, -0.001 * e, 0.01 + 0.001 * k),
        prosthesis: ProsthesisSample::new([0.1 * k, e / 3.0, 0.2, 0.0, 0.3 + 0.07 * k]),
    }
}

/// Three episodes of 5, 3 and 4 steps: a success with a seed, an aborted
/// one with a reason and no seed, a failure.
fn nti_dataset(dir: &Path, pose6: bool) -> Dataset {
    let mut w = DatasetWriter::create_with(
        dir,
        DatasetInfo::new(10.0, W, H, "lerobot test"),
        WriterConfig {
            durability: Durability::RenameOnly,
            ..Default::default()
        },
    )
    .unwrap();
    for (i, steps) in [5usize, 3, 4].into_iter().enumerate() {
        let mut e = w
            .begin_episode(EpisodeSource {
                operator: format!("op{i}"),
                seed: (i != 1).then_some(1000 + i as u64),
            })
            .unwrap();
        for k in 0..steps {
            e.push(values(i, k, pose6), &frame(i, k)).unwrap();
        }
        match i {
            0 => e.finish(Outcome::Success).unwrap(),
            1 => e.finish_aborted("force monitor unplugged").unwrap(),
            _ => e.finish(Outcome::Failure).unwrap(),
        };
    }
    drop(w);
    Dataset::open(dir).unwrap()
}

fn lossless() -> LeRobotExportConfig {
    LeRobotExportConfig {
        float: LeRobotFloat::Float64,
        ..Default::default()
    }
}

fn bits(v: &StepValues) -> Vec<u64> {
    let mut out = vec![v.time_s.to_bits()];
    for x in v
        .pose
        .to_array()
        .into_iter()
        .chain(v.ee_force.to_array())
        .chain(v.action.to_array())
        .chain(v.prosthesis.forces_n)
        .chain(v.pose6.map(|p| p.to_array()).into_iter().flatten())
    {
        out.push(x.to_bits());
    }
    out
}

fn assert_same_dataset(a: &Dataset, b: &Dataset) {
    assert_eq!(a.info(), b.info());
    assert_eq!(a.len(), b.len());
    for i in 0..a.len() {
        let (ea, eb) = (a.episode(i).unwrap(), b.episode(i).unwrap());
        assert_eq!(ea.meta, eb.meta, "episode {i} metadata");
        assert_eq!(ea.values.len(), eb.values.len());
        for (k, (va, vb)) in ea.values.iter().zip(&eb.values).enumerate() {
            assert_eq!(bits(va), bits(vb), "episode {i} step {k}");
            assert_eq!(
                a.read_frame(i, k).unwrap(),
                b.read_frame(i, k).unwrap(),
                "episode {i} frame {k}"
            );
        }
    }
}

mod round_trip {
    use super::*;

    #[test]
    fn float64_export_then_import_is_bit_for_bit() {
        let dir = tempfile::tempdir().unwrap();
        let source = nti_dataset(&dir.path().join("nti"), false);
        let out = dir.path().join("lerobot");
        let export = export_lerobot(&source, &out, &lossless()).unwrap();
        assert_eq!((export.episodes, export.frames), (3, 12));
        assert_eq!(export.data_files, vec!["data/chunk-000/file-000.parquet"]);
        let back = dir.path().join("back");
        let import = import_lerobot(&out, &back, &LeRobotImportConfig::default()).unwrap();
        assert_eq!((import.episodes, import.frames), (3, 12));
        assert_eq!(import.image_key, "observation.images.cam1");
        assert_same_dataset(&source, &Dataset::open(&back).unwrap());
    }

    #[test]
    fn the_six_d_pose_survives_the_trip() {
        let dir = tempfile::tempdir().unwrap();
        let source = nti_dataset(&dir.path().join("nti"), true);
        let out = dir.path().join("lerobot");
        export_lerobot(&source, &out, &lossless()).unwrap();
        let back = dir.path().join("back");
        import_lerobot(&out, &back, &LeRobotImportConfig::default()).unwrap();
        let back = Dataset::open(&back).unwrap();
        assert!(back.episode(0).unwrap().meta.has_pose6d);
        assert_same_dataset(&source, &back);
    }

    #[test]
    fn float32_export_rounds_every_value_to_the_nearest_f32() {
        let dir = tempfile::tempdir().unwrap();
        let source = nti_dataset(&dir.path().join("nti"), false);
        let out = dir.path().join("lerobot");
        export_lerobot(&source, &out, &LeRobotExportConfig::default()).unwrap();
        let back = dir.path().join("back");
        import_lerobot(&out, &back, &LeRobotImportConfig::default()).unwrap();
        let back = Dataset::open(&back).unwrap();
        let r = |x: f64| f64::from(x as f32);
        for i in 0..source.len() {
            for (a, b) in source
                .episode(i)
                .unwrap()
                .values
                .iter()
                .zip(&back.episode(i).unwrap().values)
            {
                assert_eq!(b.time_s, r(a.time_s));
                assert_eq!(b.pose.to_array(), a.pose.to_array().map(r));
                assert_eq!(b.ee_force.to_array(), a.ee_force.to_array().map(r));
                assert_eq!(b.action.to_array(), a.action.to_array().map(r));
                assert_eq!(b.prosthesis.forces_n, a.prosthesis.forces_n.map(r));
            }
            assert_eq!(
                back.read_frame(i, 0).unwrap(),
                source.read_frame(i, 0).unwrap()
            );
        }
        assert_ne!(
            back.episode(0).unwrap().values[1].time_s,
            0.1,
            "0.1 s has no exact f32"
        );
    }
}

mod layout {
    use super::*;

    fn exported(dir: &Path) -> (Dataset, PathBuf) {
        let source = nti_dataset(&dir.join("nti"), false);
        let out = dir.join("lerobot");
        export_lerobot(&source, &out, &LeRobotExportConfig::default()).unwrap();
        (source, out)
    }

    fn json(path: &Path) -> serde_json::Value {
        serde_json::from_str(&fs::read_to_string(path).unwrap()).unwrap()
    }

    fn columns(path: &Path) -> Vec<String> {
        let r = SerializedFileReader::new(fs::File::open(path).unwrap()).unwrap();
        r.metadata()
            .file_metadata()
            .schema_descr()
            .root_schema()
            .get_fields()
            .iter()
            .map(|f| f.name().to_string())
            .collect()
    }

    #[test]
    fn the_files_are_where_lerobot_looks() {
        let dir = tempfile::tempdir().unwrap();
        let (_, out) = exported(dir.path());
        for f in [
            "meta/info.json",
            "meta/stats.json",
            "meta/tasks.parquet",
            "meta/episodes/chunk-000/file-000.parquet",
            "data/chunk-000/file-000.parquet",
        ] {
            assert!(out.join(f).is_file(), "{f}");
        }
        let leftovers: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .filter(|n| n.to_string_lossy().contains("partial"))
            .collect();
        assert!(leftovers.is_empty(), "{leftovers:?}");
    }

    #[test]
    fn info_json_declares_v3_features_with_names() {
        let dir = tempfile::tempdir().unwrap();
        let (_, out) = exported(dir.path());
        let info = json(&out.join("meta/info.json"));
        assert_eq!(info["codebase_version"], "v3.0");
        assert_eq!(info["fps"], 10);
        assert_eq!(info["total_episodes"], 3);
        assert_eq!(info["total_frames"], 12);
        assert_eq!(info["splits"]["train"], "0:3");
        assert_eq!(
            info["data_path"],
            "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
        );
        let f = &info["features"];
        assert_eq!(
            f["observation.state"]["names"],
            serde_json::json!(["x", "z", "theta", "fx", "fy", "fz"])
        );
        assert_eq!(f["observation.state"]["shape"], serde_json::json!([6]));
        assert_eq!(f["observation.state"]["dtype"], "float32");
        assert_eq!(
            f["action"]["names"],
            serde_json::json!(["dx", "dz", "dtheta"])
        );
        assert_eq!(
            f["prosthesis.forces"]["names"],
            serde_json::json!(["Fx", "Fy", "Fz", "F1", "F2"])
        );
        assert_eq!(f["observation.images.cam1"]["dtype"], "image");
        assert_eq!(
            f["observation.images.cam1"]["shape"],
            serde_json::json!([H, W, 3])
        );
        for k in ["frame_index", "episode_index", "index", "task_index"] {
            assert_eq!(f[k]["dtype"], "int64", "{k}");
        }
    }

    #[test]
    fn stats_json_has_lerobot_statistics_for_every_feature() {
        let dir = tempfile::tempdir().unwrap();
        let (_, out) = exported(dir.path());
        let stats = json(&out.join("meta/stats.json"));
        let info = json(&out.join("meta/info.json"));
        for key in info["features"].as_object().unwrap().keys() {
            for s in [
                "min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99",
            ] {
                assert!(stats[key][s].is_array(), "{key}/{s}");
            }
            assert_eq!(stats[key]["count"], serde_json::json!([12]), "{key}");
        }
        // frame_index over 5 + 3 + 4 steps: 0..=4.
        assert_eq!(stats["frame_index"]["min"], serde_json::json!([0]));
        assert_eq!(stats["frame_index"]["max"], serde_json::json!([4]));
        // Images: per channel, [3, 1, 1], in [0, 1].
        let img = &stats["observation.images.cam1"]["max"];
        assert_eq!(img.as_array().unwrap().len(), 3);
        assert!(img[0][0][0].as_f64().unwrap() <= 1.0);
        // Every recorded prosthesis Fz is 0.2 (as an f32).
        assert_eq!(
            stats["prosthesis.forces"]["mean"][2].as_f64().unwrap(),
            f64::from(0.2f32)
        );
    }

    #[test]
    fn the_tables_have_lerobots_columns_and_one_row_group_per_episode() {
        let dir = tempfile::tempdir().unwrap();
        let (_, out) = exported(dir.path());
        let data = out.join("data/chunk-000/file-000.parquet");
        let cols = columns(&data);
        for c in [
            "observation.state",
            "action",
            "observation.images.cam1",
            "prosthesis.forces",
            "timestamp",
            "frame_index",
            "episode_index",
            "index",
            "task_index",
        ] {
            assert!(cols.iter().any(|x| x == c), "data lacks {c}: {cols:?}");
        }
        let r = SerializedFileReader::new(fs::File::open(&data).unwrap()).unwrap();
        let groups: Vec<i64> = r
            .metadata()
            .row_groups()
            .iter()
            .map(|g| g.num_rows())
            .collect();
        assert_eq!(groups, vec![5, 3, 4]);
        let episodes = columns(&out.join("meta/episodes/chunk-000/file-000.parquet"));
        for c in [
            "episode_index",
            "tasks",
            "length",
            "data/chunk_index",
            "data/file_index",
            "dataset_from_index",
            "dataset_to_index",
            "stats/action/mean",
            "stats/observation.images.cam1/q50",
            "meta/episodes/chunk_index",
            "meta/episodes/file_index",
            "nti/operator",
            "nti/outcome",
        ] {
            assert!(episodes.iter().any(|x| x == c), "episodes lack {c}");
        }
        let tasks = columns(&out.join("meta/tasks.parquet"));
        assert_eq!(tasks, vec!["task_index", "__index_level_0__"]);
    }

    #[test]
    fn frames_are_the_recorded_png_files_byte_for_byte() {
        use arrow_array::cast::AsArray;
        use arrow_array::Array;
        let dir = tempfile::tempdir().unwrap();
        let (source, out) = exported(dir.path());
        let file = fs::File::open(out.join("data/chunk-000/file-000.parquet")).unwrap();
        let reader = parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(file)
            .unwrap()
            .build()
            .unwrap();
        let mut pngs = Vec::new();
        for batch in reader {
            let batch = batch.unwrap();
            let images = batch.column_by_name("observation.images.cam1").unwrap();
            let bytes = images.as_struct().column_by_name("bytes").unwrap();
            let bytes = bytes.as_binary::<i32>();
            pngs.extend((0..bytes.len()).map(|i| bytes.value(i).to_vec()));
        }
        let mut k = 0;
        for e in source.episodes() {
            for step in 0..e.values.len() {
                assert_eq!(pngs[k], fs::read(e.frame_path(step)).unwrap());
                k += 1;
            }
        }
        assert_eq!(k, pngs.len());
    }
}

mod bad_input {
    use super::*;

    fn exported(dir: &Path) -> PathBuf {
        let source = nti_dataset(&dir.join("nti"), false);
        let out = dir.join("lerobot");
        export_lerobot(&source, &out, &LeRobotExportConfig::default()).unwrap();
        out
    }

    /// The import error of `src`, checking that nothing was left at the
    /// output or beside it.
    fn import_error(src: &Path, dir: &Path) -> DataError {
        let back = dir.join("back");
        let err = import_lerobot(src, &back, &LeRobotImportConfig::default()).unwrap_err();
        assert!(!back.exists(), "{err}: output written");
        let partial = fs::read_dir(dir)
            .unwrap()
            .filter_map(Result::ok)
            .any(|e| e.file_name().to_string_lossy().contains("partial"));
        assert!(!partial, "{err}: partial directory left");
        err
    }

    fn edit_info(out: &Path, edit: impl Fn(&mut serde_json::Value)) {
        let p = out.join("meta/info.json");
        let mut v: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(&p).unwrap()).unwrap();
        edit(&mut v);
        fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    }

    #[test]
    fn a_folder_without_meta_info_json_is_not_a_lerobot_dataset() {
        let dir = tempfile::tempdir().unwrap();
        let out = exported(dir.path());
        fs::remove_file(out.join("meta/info.json")).unwrap();
        let err = import_error(&out, dir.path());
        assert!(matches!(err, DataError::LeRobot { .. }), "{err:?}");
        assert!(err.to_string().contains("meta/info.json"), "{err}");
    }

    #[test]
    fn an_nti_dataset_is_not_a_lerobot_dataset() {
        let dir = tempfile::tempdir().unwrap();
        nti_dataset(&dir.path().join("nti"), false);
        let err = import_error(&dir.path().join("nti"), dir.path());
        assert!(
            err.to_string().contains("not a LeRobotDataset v3.0"),
            "{err}"
        );
    }

    #[test]
    fn a_truncated_data_parquet_is_a_parquet_error() {
        let dir = tempfile::tempdir().unwrap();
        let out = exported(dir.path());
        let data = out.join("data/chunk-000/file-000.parquet");
        let bytes = fs::read(&data).unwrap();
        fs::write(&data, &bytes[..bytes.len() / 2]).unwrap();
        let err = import_error(&out, dir.path());
        assert!(matches!(err, DataError::Parquet { .. }), "{err:?}");
        assert!(err.to_string().contains("file-000.parquet"), "{err}");
    }

    #[test]
    fn a_truncated_episodes_parquet_is_a_parquet_error() {
        let dir = tempfile::tempdir().unwrap();
        let out = exported(dir.path());
        let p = out.join("meta/episodes/chunk-000/file-000.parquet");
        let bytes = fs::read(&p).unwrap();
        fs::write(&p, &bytes[..bytes.len() - 9]).unwrap();
        let err = import_error(&out, dir.path());
        assert!(matches!(err, DataError::Parquet { .. }), "{err:?}");
    }

    #[test]
    fn a_video_feature_is_refused_with_a_message_that_says_so() {
        let dir = tempfile::tempdir().unwrap();
        let out = exported(dir.path());
        edit_info(&out, |v| {
            v["features"]["observation.images.cam1"]["dtype"] = "video".into();
        });
        let err = import_error(&out, dir.path());
        match &err {
            DataError::LeRobotVideo { features, .. } => {
                assert_eq!(features, &vec!["observation.images.cam1".to_string()])
            }
            other => panic!("{other:?}"),
        }
        assert!(err.to_string().contains("video"), "{err}");
    }

    #[test]
    fn a_missing_feature_is_named() {
        let dir = tempfile::tempdir().unwrap();
        let out = exported(dir.path());
        edit_info(&out, |v| {
            v["features"]
                .as_object_mut()
                .unwrap()
                .remove("prosthesis.forces");
        });
        let err = import_error(&out, dir.path());
        assert!(
            err.to_string()
                .contains("missing feature 'prosthesis.forces'"),
            "{err}"
        );
    }

    #[test]
    fn a_state_of_other_components_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let out = exported(dir.path());
        edit_info(&out, |v| {
            v["features"]["observation.state"]["names"] =
                serde_json::json!(["j1", "j2", "j3", "j4", "j5", "j6"]);
        });
        let err = import_error(&out, dir.path());
        assert!(err.to_string().contains("observation.state"), "{err}");
    }

    #[test]
    fn an_older_codebase_version_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let out = exported(dir.path());
        edit_info(&out, |v| v["codebase_version"] = "v2.1".into());
        let err = import_error(&out, dir.path());
        assert!(err.to_string().contains("v2.1"), "{err}");
    }

    #[test]
    fn a_frame_count_that_disagrees_with_the_episodes_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let out = exported(dir.path());
        edit_info(&out, |v| v["total_frames"] = 13.into());
        let err = import_error(&out, dir.path());
        assert!(err.to_string().contains("total_frames"), "{err}");
    }

    #[test]
    fn a_corrupt_frame_fails_the_export_and_leaves_nothing_at_out() {
        let dir = tempfile::tempdir().unwrap();
        let source = nti_dataset(&dir.path().join("nti"), false);
        // The header stays (open checks it), the pixel data goes.
        let frame = source.episode(2).unwrap().frame_path(1);
        let bytes = fs::read(&frame).unwrap();
        fs::write(&frame, &bytes[..40]).unwrap();
        let out = dir.path().join("lerobot");
        let err = export_lerobot(&source, &out, &LeRobotExportConfig::default()).unwrap_err();
        assert!(matches!(err, DataError::Image { .. }), "{err:?}");
        assert!(!out.exists());
        let names: Vec<_> = fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names, vec!["nti".to_string()]);
    }

    #[test]
    fn export_refuses_a_non_empty_output_and_a_fractional_rate() {
        let dir = tempfile::tempdir().unwrap();
        let source = nti_dataset(&dir.path().join("nti"), false);
        fs::create_dir(dir.path().join("full")).unwrap();
        fs::write(dir.path().join("full/keep.txt"), "mine").unwrap();
        let err = export_lerobot(
            &source,
            dir.path().join("full"),
            &LeRobotExportConfig::default(),
        )
        .unwrap_err();
        assert!(err.to_string().contains("not an empty directory"), "{err}");
        assert_eq!(
            fs::read_to_string(dir.path().join("full/keep.txt")).unwrap(),
            "mine"
        );

        let mut w = DatasetWriter::create(
            dir.path().join("slow"),
            DatasetInfo::new(7.5, W, H, "fractional"),
        )
        .unwrap();
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        e.push(values(0, 0, false), &frame(0, 0)).unwrap();
        e.finish(Outcome::Success).unwrap();
        drop(w);
        let slow = Dataset::open(dir.path().join("slow")).unwrap();
        let err = export_lerobot(&slow, dir.path().join("x"), &LeRobotExportConfig::default())
            .unwrap_err();
        assert!(err.to_string().contains("fps 7.5"), "{err}");
        assert!(!dir.path().join("x").exists());
    }
}

#[test]
fn the_reference_reading_holds_every_value_as_the_export_stores_it() {
    let dir = tempfile::tempdir().unwrap();
    let dataset = nti_dataset(&dir.path().join("nti"), false);
    for float in [LeRobotFloat::Float32, LeRobotFloat::Float64] {
        let r = lerobot::reference_reading(&dataset, float).unwrap();
        assert_eq!(
            (r["fps"].as_f64(), r["width_px"].as_u64()),
            (Some(10.0), Some(32))
        );
        assert_eq!(r["height_px"], 24);
        let episodes = r["episodes"].as_array().unwrap();
        assert_eq!(episodes.len(), 3);
        assert_eq!(episodes[1]["seed"], serde_json::Value::Null);
        assert_eq!(episodes[2]["operator"], "op2");
        // Episode 2, step 3: the values of `values(2, 3)`, rounded as stored.
        let step = &episodes[2]["steps"][3];
        let v = values(2, 3, false);
        let stored = |x: f64| match float {
            LeRobotFloat::Float32 => f64::from(x as f32),
            LeRobotFloat::Float64 => x,
        };
        assert_eq!(step["timestamp"].as_f64(), Some(stored(0.1 * 3.0)));
        let state: Vec<f64> = step["state"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let mut expected = v.pose.to_array().to_vec();
        expected.extend(v.ee_force.to_array());
        assert_eq!(state, expected.into_iter().map(stored).collect::<Vec<_>>());
        assert_eq!(step["prosthesis"][1].as_f64(), Some(stored(2.0 / 3.0)));
        assert_eq!(step["frame"], lerobot::pixel_checksums(&frame(2, 3)));
    }
    // The f32 rounding shows: 0.3 s is no f32.
    let r = lerobot::reference_reading(&dataset, LeRobotFloat::Float32).unwrap();
    assert_ne!(
        r["episodes"][0]["steps"][3]["timestamp"].as_f64(),
        Some(0.1 * 3.0)
    );
}
