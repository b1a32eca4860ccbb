//! Behaviour of nti-data end to end: round trips, crash safety, every
//! corruption's error, force filtering, aborted episodes, statistics and
//! the decoded-frame cache.

use image::{Rgb, RgbImage};
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use nti_data::*;
use std::fs;
use std::path::Path;

const W: u32 = 32;
const H: u32 = 24;

/// A frame that encodes the episode and step in its pixels, so a mix-up of
/// frames cannot pass a round trip.
fn frame(episode: usize, step: usize) -> RgbImage {
    RgbImage::from_fn(W, H, |x, y| {
        Rgb([
            (x * 7 + step as u32) as u8,
            (y * 5 + episode as u32 * 31) as u8,
            ((x + y) as u8).wrapping_mul(3),
        ])
    })
}

fn values(step: usize, prosthesis: [f64; 5]) -> StepValues {
    let k = step as f64;
    StepValues {
        time_s: 0.1 * k,
        pose: PlanarPose::new(0.5 + 0.002 * k, 0.3 - 0.001 * k, 0.01 * k),
        pose6: None,
        ee_force: Force3::new(0.1 * k, -0.2, 0.05),
        action: PoseIncrement::new(0.002, -0.001, 0.01 + 0.001 * k),
        prosthesis: ProsthesisSample::new(prosthesis),
    }
}

fn write_episode(w: &mut DatasetWriter, index: usize, steps: usize) -> EpisodeMeta {
    let mut e = w
        .begin_episode(EpisodeSource {
            operator: format!("op{index}"),
            seed: Some(index as u64),
        })
        .unwrap();
    for k in 0..steps {
        e.push(
            values(k, [0.1 * k as f64, 0.0, 0.2, 0.0, 0.3]),
            &frame(index, k),
        )
        .unwrap();
    }
    e.finish(Outcome::Success).unwrap()
}

fn dataset(dir: &Path, episodes: usize, steps: usize) {
    let mut w = DatasetWriter::create(dir, DatasetInfo::new(10.0, W, H, "test")).unwrap();
    for i in 0..episodes {
        write_episode(&mut w, i, steps);
    }
}

fn ep_dir(root: &Path, i: usize) -> std::path::PathBuf {
    root.join(format!("episodes/episode_{i:06}"))
}

mod round_trip {
    use super::*;

    #[test]
    fn every_value_and_frame_comes_back() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "rt")).unwrap();
        write_episode(&mut w, 0, 4);
        // Episode 1 carries the 6-D pose.
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        for k in 0..3 {
            let mut v = values(k, [1.0, 2.0, 3.0, 4.0, 5.0]);
            v.pose6 = Some(Pose6 {
                position_m: [0.1, 0.2, k as f64],
                rotation_vector_rad: [0.0, 0.5, -0.25],
            });
            e.push(v, &frame(1, k)).unwrap();
        }
        e.finish(Outcome::Failure).unwrap();

        let d = Dataset::open(dir.path()).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(d.info(), &DatasetInfo::new(10.0, W, H, "rt"));
        let e0 = d.load_episode(0).unwrap();
        assert_eq!(e0.source.operator, "op0");
        assert_eq!(e0.source.seed, Some(0));
        assert_eq!(e0.outcome, Outcome::Success);
        for (k, s) in e0.steps.iter().enumerate() {
            assert_eq!(s.values, values(k, [0.1 * k as f64, 0.0, 0.2, 0.0, 0.3]));
            assert_eq!(s.frame, frame(0, k));
        }
        let e1 = d.episode(1).unwrap();
        assert!(e1.meta.has_pose6d);
        assert_eq!(e1.meta.outcome, Outcome::Failure);
        assert_eq!(e1.values[2].pose6.unwrap().position_m, [0.1, 0.2, 2.0]);
        assert_eq!(d.read_frame(1, 2).unwrap(), frame(1, 2));
    }

    #[test]
    fn info_json_names_lerobot_features_with_shapes_and_units() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 0, 0);
        let text = fs::read_to_string(dir.path().join("info.json")).unwrap();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert_eq!(v["schema_version"], 1);
        assert_eq!(v["fps"], 10.0);
        assert_eq!(
            v["features"]["observation.state"]["shape"],
            serde_json::json!([3])
        );
        assert_eq!(v["features"]["observation.ee_force"]["unit"], "N");
        assert_eq!(
            v["features"]["observation.images.cam1"]["shape"],
            serde_json::json!([24, 32, 3])
        );
        assert_eq!(
            v["features"]["action"]["names"],
            serde_json::json!(["dx", "dz", "dtheta"])
        );
    }

    #[test]
    fn meta_json_carries_the_recording_time_assessment() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        let meta = write_episode(&mut w, 0, 5);
        let a = meta.assessment.unwrap();
        assert!(a.passes_safety && a.passes_filter);
        let m = meta.metrics.unwrap();
        assert!((m.duration_s - 0.4).abs() < 1e-12);
        let stored = Dataset::open(dir.path())
            .unwrap()
            .episode(0)
            .unwrap()
            .meta
            .clone();
        assert_eq!(
            stored,
            EpisodeMeta {
                assessment: Some(a),
                metrics: Some(m),
                ..meta
            }
        );
    }
}

mod crash_safety {
    use super::*;

    /// The recording process of the test below: two finished episodes,
    /// then a third in progress when it announces itself and waits to be
    /// killed. Does nothing unless started by that test.
    #[test]
    #[ignore = "helper process of a_killed_recorder_process_leaves_every_finished_episode_loadable"]
    fn recorder_process_to_be_killed() {
        let Ok(root) = std::env::var("NTI_DATA_KILL_DIR") else {
            return;
        };
        let mut w = DatasetWriter::create(&root, DatasetInfo::new(10.0, W, H, "")).unwrap();
        write_episode(&mut w, 0, 3);
        write_episode(&mut w, 1, 4);
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        for k in 0..5 {
            e.push(values(k, [0.0; 5]), &frame(2, k)).unwrap();
        }
        use std::io::Write;
        println!("NTI_DATA_RECORDING");
        std::io::stdout().flush().unwrap();
        loop {
            std::thread::sleep(std::time::Duration::from_secs(1));
        }
    }

    #[test]
    fn a_killed_recorder_process_leaves_every_finished_episode_loadable() {
        use std::io::BufRead;
        use std::process::{Command, Stdio};
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("ds");
        let mut child = Command::new(std::env::current_exe().unwrap())
            .args([
                "--ignored",
                "--exact",
                "crash_safety::recorder_process_to_be_killed",
                "--nocapture",
                "--test-threads=1",
            ])
            .env("NTI_DATA_KILL_DIR", &root)
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let recording = std::io::BufReader::new(stdout)
            .lines()
            .map_while(Result::ok)
            .any(|l| l.contains("NTI_DATA_RECORDING"));
        assert!(recording, "the recorder process ended before recording");
        // SIGKILL mid-episode: no destructor, no flush, no finish.
        child.kill().unwrap();
        child.wait().unwrap();

        let d = Dataset::open(&root).unwrap();
        assert_eq!(d.len(), 2);
        assert_eq!(d.episode(0).unwrap().values.len(), 3);
        assert_eq!(d.episode(1).unwrap().values.len(), 4);
        assert_eq!(d.load_episode(1).unwrap().steps[3].frame, frame(1, 3));
        assert_eq!(d.abandoned().len(), 1);

        // The next recording session takes over the dead writer's lock,
        // recovers the interrupted episode as aborted, and numbers on.
        let mut w = DatasetWriter::open(&root, WriterConfig::default()).unwrap();
        assert_eq!(w.recovered().len(), 1);
        assert_eq!(w.next_index(), 3);
        write_episode(&mut w, 3, 2);
        let d = Dataset::open(&root).unwrap();
        assert_eq!(d.len(), 4);
        assert!(d.abandoned().is_empty());
        let recovered = d.episode(2).unwrap();
        assert_eq!(recovered.meta.outcome, Outcome::Aborted);
        assert!(recovered
            .meta
            .abort_reason
            .as_ref()
            .unwrap()
            .contains("recovered"));
        assert_eq!(recovered.values.len(), 5);
        assert_eq!(recovered.values[4], values(4, [0.0; 5]));
        assert_eq!(d.load_episode(2).unwrap().steps[4].frame, frame(2, 4));
        assert_eq!(d.episode(3).unwrap().meta.episode_index, 3);
        // Never a training demonstration by default.
        let report = filter_dataset(&d, &ForceFilterConfig::default());
        assert!(!report.kept_positions().contains(&2));
    }

    #[test]
    fn open_keeps_what_it_cannot_recover_instead_of_deleting_it() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 1, 2);
        let junk = dir.path().join(".tmp").join("episode_000001.123.456");
        fs::create_dir_all(junk.join("cam1")).unwrap();
        fs::write(junk.join("cam1").join("frame_000000.png"), b"half a png").unwrap();
        let w = DatasetWriter::open(dir.path(), WriterConfig::default()).unwrap();
        assert!(w.recovered().is_empty());
        drop(w);
        assert!(junk.join("cam1").join("frame_000000.png").exists());
        let d = Dataset::open(dir.path()).unwrap();
        assert_eq!((d.len(), d.abandoned().len()), (1, 1));
    }

    #[test]
    fn a_second_writer_is_refused_by_the_lock_until_the_first_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        let e = DatasetWriter::open(dir.path(), WriterConfig::default()).unwrap_err();
        assert!(matches!(e, DataError::Locked { .. }), "{e}");
        assert!(e
            .to_string()
            .contains(&format!("pid {}", std::process::id())));
        drop(w);
        let w = DatasetWriter::open(dir.path(), WriterConfig::default()).unwrap();
        drop(w);
        // A lock of a process that does not exist is stale and taken over.
        fs::write(dir.path().join(".lock"), "pid 4294967295\n").unwrap();
        DatasetWriter::open(dir.path(), WriterConfig::default()).unwrap();
    }

    #[test]
    fn a_missing_middle_episode_is_an_error_through_the_manifest() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 3, 2);
        fs::remove_dir_all(ep_dir(dir.path(), 1)).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("manifest.json") && e.contains("episode 1"),
            "{e}"
        );
        let e = DatasetWriter::open(dir.path(), WriterConfig::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("episode 1"), "{e}");
    }

    #[cfg(unix)]
    #[test]
    fn a_fifo_in_place_of_a_frame_is_an_error_not_a_hang() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 1, 2);
        let frame = ep_dir(dir.path(), 0).join("cam1").join("frame_000001.png");
        fs::remove_file(&frame).unwrap();
        let ok = std::process::Command::new("mkfifo")
            .arg(&frame)
            .status()
            .unwrap();
        assert!(ok.success());
        let (tx, rx) = std::sync::mpsc::channel();
        let root = dir.path().to_path_buf();
        std::thread::spawn(move || {
            let _ = tx.send(Dataset::open(&root).map(|_| ()).map_err(|e| e.to_string()));
        });
        let e = rx
            .recv_timeout(std::time::Duration::from_secs(30))
            .expect("Dataset::open hung on a FIFO")
            .unwrap_err();
        assert!(
            e.contains("not a regular file") && e.contains("frame_000001"),
            "{e}"
        );
    }

    #[test]
    fn an_abandoned_episode_leaves_nothing_behind() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        e.push(values(0, [0.0; 5]), &frame(0, 0)).unwrap();
        e.abandon().unwrap();
        write_episode(&mut w, 0, 2);
        let d = Dataset::open(dir.path()).unwrap();
        assert_eq!(d.len(), 1);
        assert_eq!(d.episode(0).unwrap().meta.episode_index, 0);
        assert!(d.abandoned().is_empty());
    }

    #[test]
    fn creating_over_an_existing_dataset_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 1, 2);
        let e = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap_err();
        assert!(e.to_string().contains("non-empty"));
    }
}

mod writer_checks {
    use super::*;

    fn writer(dir: &Path) -> DatasetWriter {
        DatasetWriter::create(dir, DatasetInfo::new(10.0, W, H, "")).unwrap()
    }

    #[test]
    fn non_finite_values_are_refused_with_the_feature_named() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = writer(dir.path());
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        let mut v = values(0, [0.0; 5]);
        v.prosthesis.forces_n[3] = f64::NAN;
        let err = e.push(v, &frame(0, 0)).unwrap_err();
        assert!(err.to_string().contains("prosthesis.forces"), "{err}");
    }

    #[test]
    fn times_must_increase() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = writer(dir.path());
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        e.push(values(1, [0.0; 5]), &frame(0, 0)).unwrap();
        let err = e.push(values(1, [0.0; 5]), &frame(0, 1)).unwrap_err();
        assert!(
            matches!(err, DataError::InvalidStep { step: 1, .. }),
            "{err}"
        );
    }

    #[test]
    fn frames_of_the_wrong_size_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = writer(dir.path());
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        let err = e
            .push(values(0, [0.0; 5]), &RgbImage::new(W + 1, H))
            .unwrap_err();
        assert!(
            matches!(
                err,
                DataError::FrameSize {
                    found_w: 33,
                    expected_w: 32,
                    ..
                }
            ),
            "{err}"
        );
    }

    #[test]
    fn the_six_d_pose_is_for_every_step_or_none() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = writer(dir.path());
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        e.push(values(0, [0.0; 5]), &frame(0, 0)).unwrap();
        let mut v = values(1, [0.0; 5]);
        v.pose6 = Some(Pose6::default());
        let err = e.push(v, &frame(0, 1)).unwrap_err();
        assert!(err.to_string().contains("pose6d"), "{err}");
    }

    #[test]
    fn an_empty_episode_cannot_be_finished() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = writer(dir.path());
        let e = w.begin_episode(EpisodeSource::default()).unwrap();
        assert!(e.finish(Outcome::Success).is_err());
    }
}

mod corruption {
    use super::*;
    use safetensors::tensor::{Dtype, TensorView};

    fn fresh() -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 2, 3);
        dir
    }

    /// Rewrite episode 1's arrays with `edit` applied to the named tensor's
    /// (shape, bytes).
    fn rewrite(root: &Path, edit: impl Fn(&str, &mut Vec<usize>, &mut Vec<u8>) -> bool) {
        let path = ep_dir(root, 1).join("data.safetensors");
        let bytes = fs::read(&path).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let mut arrays = Vec::new();
        for (name, t) in st.tensors() {
            let mut shape = t.shape().to_vec();
            let mut data = t.data().to_vec();
            if edit(&name, &mut shape, &mut data) {
                arrays.push((name, shape, data));
            }
        }
        let views: Vec<_> = arrays
            .iter()
            .map(|(n, s, d)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::F64, s.clone(), d).unwrap(),
                )
            })
            .collect();
        fs::write(&path, safetensors::serialize(views, None).unwrap()).unwrap();
    }

    #[test]
    fn a_missing_info_json_is_named() {
        let dir = fresh();
        fs::remove_file(dir.path().join("info.json")).unwrap();
        match Dataset::open(dir.path()).unwrap_err() {
            DataError::MissingFile { path } => assert!(path.ends_with("info.json")),
            e => panic!("{e}"),
        }
    }

    #[test]
    fn an_unknown_schema_version_is_reported_as_such() {
        let dir = fresh();
        let p = dir.path().join("info.json");
        let text = fs::read_to_string(&p)
            .unwrap()
            .replace("\"schema_version\": 1", "\"schema_version\": 7");
        fs::write(&p, text).unwrap();
        match Dataset::open(dir.path()).unwrap_err() {
            DataError::UnknownSchemaVersion {
                found: 7,
                supported: 1,
            } => {}
            e => panic!("{e}"),
        }
    }

    #[test]
    fn a_missing_feature_in_info_json_is_a_schema_error() {
        let dir = fresh();
        let p = dir.path().join("info.json");
        let mut v: serde_json::Value =
            serde_json::from_str(&fs::read_to_string(&p).unwrap()).unwrap();
        v["features"].as_object_mut().unwrap().remove("action");
        fs::write(&p, v.to_string()).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err();
        assert!(
            matches!(&e, DataError::Schema(m) if m.contains("'action'")),
            "{e}"
        );
    }

    #[test]
    fn a_missing_array_file_is_named() {
        let dir = fresh();
        fs::remove_file(ep_dir(dir.path(), 1).join("data.safetensors")).unwrap();
        match Dataset::open(dir.path()).unwrap_err() {
            DataError::MissingFile { path } => {
                assert!(path.ends_with("episode_000001/data.safetensors"))
            }
            e => panic!("{e}"),
        }
    }

    #[test]
    fn a_missing_frame_is_named() {
        let dir = fresh();
        fs::remove_file(ep_dir(dir.path(), 0).join("cam1/frame_000002.png")).unwrap();
        match Dataset::open(dir.path()).unwrap_err() {
            DataError::MissingFile { path } => {
                assert!(path.ends_with("episode_000000/cam1/frame_000002.png"))
            }
            e => panic!("{e}"),
        }
    }

    #[test]
    fn an_extra_frame_is_a_length_mismatch() {
        let dir = fresh();
        let cam = ep_dir(dir.path(), 0).join("cam1");
        fs::copy(cam.join("frame_000000.png"), cam.join("frame_000003.png")).unwrap();
        match Dataset::open(dir.path()).unwrap_err() {
            DataError::LengthMismatch {
                feature,
                expected: 3,
                found: 4,
                ..
            } => {
                assert_eq!(feature, "observation.images.cam1")
            }
            e => panic!("{e}"),
        }
    }

    #[test]
    fn arrays_of_disagreeing_length_are_a_length_mismatch() {
        let dir = fresh();
        rewrite(dir.path(), |name, shape, data| {
            if name == "action" {
                shape[0] = 2;
                data.truncate(2 * 3 * 8);
            }
            true
        });
        match Dataset::open(dir.path()).unwrap_err() {
            DataError::LengthMismatch {
                feature,
                expected: 3,
                found: 2,
                path,
            } => {
                assert_eq!(feature, "action");
                assert!(path.ends_with("episode_000001"));
            }
            e => panic!("{e}"),
        }
    }

    #[test]
    fn an_array_of_the_wrong_width_is_a_wrong_shape() {
        let dir = fresh();
        rewrite(dir.path(), |name, shape, data| {
            if name == "observation.ee_force" {
                *shape = vec![3, 2];
                data.truncate(3 * 2 * 8);
            }
            true
        });
        match Dataset::open(dir.path()).unwrap_err() {
            DataError::WrongShape { feature, found, .. } => {
                assert_eq!(feature, "observation.ee_force");
                assert!(found.contains("[3, 2]"), "{found}");
            }
            e => panic!("{e}"),
        }
    }

    #[test]
    fn a_missing_array_is_named() {
        let dir = fresh();
        rewrite(dir.path(), |name, _, _| name != "prosthesis.forces");
        let e = Dataset::open(dir.path()).unwrap_err();
        assert!(
            matches!(&e, DataError::MissingArray { path, feature }
                if feature == "prosthesis.forces" && path.ends_with("episode_000001/data.safetensors")),
            "{e}"
        );
    }

    #[test]
    fn a_truncated_array_file_is_a_safetensors_error() {
        let dir = fresh();
        let p = ep_dir(dir.path(), 1).join("data.safetensors");
        let bytes = fs::read(&p).unwrap();
        fs::write(&p, &bytes[..bytes.len() - 10]).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err();
        assert!(
            matches!(&e, DataError::Safetensors { path, .. } if path == &p),
            "{e}"
        );
    }

    #[test]
    fn a_meta_length_that_disagrees_with_the_arrays_is_a_length_mismatch() {
        let dir = fresh();
        let p = ep_dir(dir.path(), 0).join("meta.json");
        let text = fs::read_to_string(&p)
            .unwrap()
            .replace("\"length\": 3", "\"length\": 4");
        fs::write(&p, text).unwrap();
        let e = Dataset::open(dir.path()).unwrap_err();
        assert!(
            matches!(&e, DataError::LengthMismatch { feature, expected: 4, found: 3, .. } if feature == "timestamp"),
            "{e}"
        );
    }

    #[test]
    fn malformed_meta_json_is_named() {
        let dir = fresh();
        let p = ep_dir(dir.path(), 0).join("meta.json");
        fs::write(&p, "{\"episode_index\": 0").unwrap();
        let e = Dataset::open(dir.path()).unwrap_err();
        assert!(
            matches!(&e, DataError::Json { path, .. } if path == &p),
            "{e}"
        );
    }

    #[test]
    fn a_corrupt_png_is_an_image_error() {
        let dir = fresh();
        let p = ep_dir(dir.path(), 1).join("cam1/frame_000001.png");
        fs::write(&p, b"not a png at all").unwrap();
        let e = Dataset::open(dir.path()).unwrap_err();
        assert!(
            matches!(&e, DataError::Image { path, .. } if path == &p),
            "{e}"
        );
    }

    #[test]
    fn a_frame_of_the_wrong_size_is_named() {
        let dir = fresh();
        let p = ep_dir(dir.path(), 1).join("cam1/frame_000000.png");
        RgbImage::new(16, 16).save(&p).unwrap();
        match Dataset::open(dir.path()).unwrap_err() {
            DataError::FrameSize {
                path,
                found_w: 16,
                found_h: 16,
                expected_w: W,
                expected_h: H,
            } => assert_eq!(path, p),
            e => panic!("{e}"),
        }
    }

    #[test]
    fn a_non_finite_stored_value_is_located() {
        let dir = fresh();
        rewrite(dir.path(), |name, _, data| {
            if name == "observation.state" {
                // Step 2, component 1.
                data[(2 * 3 + 1) * 8..(2 * 3 + 2) * 8].copy_from_slice(&f64::NAN.to_le_bytes());
            }
            true
        });
        let e = Dataset::open(dir.path()).unwrap_err();
        assert!(e.to_string().contains("step 2 component 1"), "{e}");
    }
}

mod filtering {
    use super::*;

    /// An episode of `steps` steps at 10 Hz whose prosthesis channel
    /// `channel` follows `f(t)`, the others zero.
    fn force_episode(
        w: &mut DatasetWriter,
        steps: usize,
        channel: usize,
        outcome: Outcome,
        f: impl Fn(f64) -> f64,
    ) {
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        for k in 0..steps {
            let mut p = [0.0; 5];
            p[channel] = f(0.1 * k as f64);
            e.push(values(k, p), &frame(0, k)).unwrap();
        }
        e.finish(outcome).unwrap();
    }

    #[test]
    fn exactly_the_episodes_below_seventy_percent_are_kept() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        // 0: quiet, 5 s: kept.
        force_episode(&mut w, 51, 0, Outcome::Success, |_| 0.5);
        // 1: F2 holds 3.6 N (>= 3.5 N, 70 % of 5 N) for one sample: rejected on peak.
        force_episode(&mut w, 51, 4, Outcome::Success, |t| {
            if (t - 2.0).abs() < 1e-9 {
                3.6
            } else {
                0.0
            }
        });
        // 2: F1 holds 3.4 N at the samples 0.1..=4.9 s: peak fine. Impulse
        //    above 1.5 N: the plateau 1.9 N * 4.8 s, plus two linear ramps
        //    (0 <-> 3.4 N in 0.1 s) that spend 0.1 * 1.9 / 3.4 s above the
        //    threshold, triangles of area 0.5 * 1.9 * that:
        //    9.12 + 1.9^2 * 0.1 / 3.4 = 9.2262 N s; ln(1 + I) = 2.33 >= 0.7:
        //    rejected on log-impulse only.
        force_episode(&mut w, 51, 3, Outcome::Success, |t| {
            if t > 0.05 && t < 4.95 {
                3.4
            } else {
                0.0
            }
        });
        // 3: quiet but 15 s long (>= 14 s): rejected on time.
        force_episode(&mut w, 151, 1, Outcome::Success, |_| 0.2);
        // 4: quiet but failed: rejected on outcome.
        force_episode(&mut w, 20, 1, Outcome::Failure, |_| 0.2);
        // 5: Fx at 1.7 N at the samples 1.1..=1.5 s: impulse 0.2 * 0.4
        //    + 0.2^2 * 0.1 / 1.7 = 0.08235 N s, ln(1 + I) = 0.079 < 0.7,
        //    peak 1.7 < 3.5: kept.
        force_episode(&mut w, 51, 0, Outcome::Success, |t| {
            if t > 1.05 && t < 1.55 {
                1.7
            } else {
                0.0
            }
        });

        let d = Dataset::open(dir.path()).unwrap();
        let report = filter_dataset(&d, &ForceFilterConfig::default());
        assert_eq!(report.kept_positions(), vec![0, 5]);
        let v = &report.verdicts;
        use nti_forces::Rule;
        let rules = |i: usize| {
            v[i].failures
                .iter()
                .map(|f| (f.rule, f.channel))
                .collect::<Vec<_>>()
        };
        assert_eq!(rules(1), vec![(Rule::Peak, Some(nti_core::Channel::F2))]);
        assert_eq!(
            rules(2),
            vec![(Rule::LogImpulse, Some(nti_core::Channel::F1))]
        );
        let f1 = v[2]
            .metrics
            .as_ref()
            .unwrap()
            .channel(nti_core::Channel::F1);
        assert!(
            (f1.impulse_ns - (9.12 + 1.9 * 1.9 * 0.1 / 3.4)).abs() < 1e-9,
            "{}",
            f1.impulse_ns
        );
        assert_eq!(rules(3), vec![(Rule::Time, None)]);
        assert!(v[4].failures.is_empty());
        assert_eq!(
            v[4].reasons,
            vec!["outcome Failure is not Success".to_string()]
        );
        let fx = v[5]
            .metrics
            .as_ref()
            .unwrap()
            .channel(nti_core::Channel::Fx);
        assert!(
            (fx.impulse_ns - (0.08 + 0.2 * 0.2 * 0.1 / 1.7)).abs() < 1e-9,
            "{}",
            fx.impulse_ns
        );
        let text = report.to_string();
        assert!(text.starts_with("kept 2 of 6 episodes"), "{text}");
        assert!(
            text.contains("F2 peak 3.600 N is not below 3.500 N"),
            "{text}"
        );
    }

    #[test]
    fn failed_attempts_pass_when_success_is_not_required() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        force_episode(&mut w, 10, 0, Outcome::Failure, |_| 0.0);
        let d = Dataset::open(dir.path()).unwrap();
        let cfg = ForceFilterConfig {
            require_success: false,
            ..ForceFilterConfig::default()
        };
        assert_eq!(filter_dataset(&d, &cfg).kept_positions(), vec![0]);
    }
}

mod aborted {
    use super::*;

    #[test]
    fn an_aborted_episode_keeps_its_steps_and_reason_and_is_never_used_for_training_by_default() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        for k in 0..4 {
            e.push(values(k, [0.0; 5]), &frame(0, k)).unwrap();
        }
        let meta = e
            .finish_aborted("robot failed at step 4: FRI connection lost")
            .unwrap();
        assert_eq!((meta.length, meta.outcome), (4, Outcome::Aborted));
        let d = Dataset::open(dir.path()).unwrap();
        assert_eq!(d.len(), 1);
        assert!(d.abandoned().is_empty());
        let kept = d.episode(0).unwrap();
        assert_eq!(
            (kept.values.len(), kept.meta.outcome),
            (4, Outcome::Aborted)
        );
        let reason = kept.meta.abort_reason.as_deref().unwrap();
        assert!(
            reason.contains("robot") && reason.contains("FRI"),
            "{reason}"
        );
        // Never used for training by default, even when failures are allowed.
        for cfg in [
            ForceFilterConfig::default(),
            ForceFilterConfig {
                require_success: false,
                ..ForceFilterConfig::default()
            },
        ] {
            let report = filter_dataset(&d, &cfg);
            assert!(report.kept_positions().is_empty());
            assert!(report.verdicts[0].reasons[0].contains("aborted"));
        }
        let cfg = ForceFilterConfig {
            require_success: false,
            include_aborted: true,
            ..ForceFilterConfig::default()
        };
        let report = filter_dataset(&d, &cfg);
        assert!(report.verdicts[0]
            .reasons
            .iter()
            .all(|r| !r.contains("aborted")));
    }
}

mod statistics {
    use super::*;

    #[test]
    fn stats_match_the_closed_form_of_the_ramps() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 2, 5);
        let d = Dataset::open(dir.path()).unwrap();
        let s = DatasetStats::compute(&d, &[0, 1]).unwrap();
        let st = s.get("observation.state").unwrap();
        // x = 0.5 + 0.002 k, k = 0..5 twice: mean 0.504, population std 0.002 * sqrt(2).
        assert!((st.mean[0] - 0.504).abs() < 1e-12);
        assert!((st.std[0] - 0.002 * 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(st.min[0], 0.5);
        assert!((st.max[0] - 0.508).abs() < 1e-12);
        assert!(s.get("observation.ee_force").unwrap().std[1] < 1e-15);
        assert_eq!(s.get("action").unwrap().count, 10);
        assert!(s.get("observation.pose6d").is_err());
    }
}

mod frame_cache {
    use super::*;

    fn at(size_px: Option<(u32, u32)>) -> FrameCacheConfig {
        FrameCacheConfig {
            size_px,
            ..FrameCacheConfig::default()
        }
    }

    #[test]
    fn frames_come_back_exactly_at_the_dataset_resolution() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 2, 5);
        let d = Dataset::open(dir.path()).unwrap();
        let cache = FrameCache::build(&d, &[1], &at(None)).unwrap();
        assert_eq!(cache.frame_shape(), [H as usize, W as usize, 3]);
        assert_eq!(cache.frame_count(), 5);
        assert_eq!(cache.positions(), vec![1]);
        assert_eq!(cache.frame(1, 3).unwrap(), frame(1, 3).as_raw().as_slice());
        assert_eq!(cache.frame_image(1, 4).unwrap(), frame(1, 4));
        assert_eq!(
            cache.episode_frames(1).unwrap().len(),
            5 * (W * H * 3) as usize
        );
        assert!(matches!(
            cache.frame(1, 5),
            Err(DataError::NoSuchFrame {
                position: 1,
                step: 5,
                len: 5
            })
        ));
        let err = cache.frame(0, 2).unwrap_err();
        assert!(matches!(
            err,
            DataError::NoSuchFrame {
                position: 0,
                step: 2,
                len: 0
            }
        ));
        assert!(err.to_string().contains("episode 0"), "{err}");
    }

    #[test]
    fn frames_are_downsampled_to_the_requested_resolution() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        // Left half red, right half blue.
        let img = RgbImage::from_fn(W, H, |x, _| {
            if x < W / 2 {
                Rgb([255, 0, 0])
            } else {
                Rgb([0, 0, 255])
            }
        });
        e.push(values(0, [0.0; 5]), &img).unwrap();
        e.finish(Outcome::Success).unwrap();
        let d = Dataset::open(dir.path()).unwrap();
        // 32 x 24 to 7 x 5 is not an integer factor: the general filter.
        let cache = FrameCache::build(&d, &[0], &at(Some((7, 5)))).unwrap();
        assert_eq!(cache.frame_shape(), [5, 7, 3]);
        let f = cache.frame_image(0, 0).unwrap();
        // Far from the edge the colours are pure.
        assert_eq!(f.get_pixel(0, 0), &Rgb([255, 0, 0]));
        assert_eq!(f.get_pixel(6, 0), &Rgb([0, 0, 255]));
    }

    #[test]
    fn integer_factor_downsampling_averages_each_block() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        // A 2x2 checker of 0 and 100 in red: every 4x4 block averages to 50.
        let img = RgbImage::from_fn(W, H, |x, y| {
            Rgb([if (x + y) % 2 == 0 { 100 } else { 0 }, 7, 255])
        });
        e.push(values(0, [0.0; 5]), &img).unwrap();
        e.finish(Outcome::Success).unwrap();
        let d = Dataset::open(dir.path()).unwrap();
        let cache = FrameCache::build(&d, &[0], &at(Some((W / 4, H / 4)))).unwrap();
        let f = cache.frame(0, 0).unwrap();
        assert_eq!(f.len(), 8 * 6 * 3);
        assert!(f.chunks_exact(3).all(|p| p == [50, 7, 255]));
    }

    #[test]
    fn a_zero_size_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 1, 2);
        let d = Dataset::open(dir.path()).unwrap();
        assert!(matches!(
            FrameCache::build(&d, &[0], &at(Some((0, 4)))),
            Err(DataError::Config(_))
        ));
    }

    #[test]
    fn channel_stats_are_per_channel_over_every_cached_pixel() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        let mut e = w.begin_episode(EpisodeSource::default()).unwrap();
        // Red 0 in one frame and 255 in the other; green constant 51; blue 255.
        e.push(
            values(0, [0.0; 5]),
            &RgbImage::from_pixel(W, H, Rgb([0, 51, 255])),
        )
        .unwrap();
        e.push(
            values(1, [0.0; 5]),
            &RgbImage::from_pixel(W, H, Rgb([255, 51, 255])),
        )
        .unwrap();
        e.finish(Outcome::Success).unwrap();
        let d = Dataset::open(dir.path()).unwrap();
        let s = FrameCache::build(&d, &[0], &at(None))
            .unwrap()
            .channel_stats();
        assert_eq!(s.count, 2 * (W * H) as usize);
        assert_eq!(s.mean, vec![0.5, 0.2, 1.0]);
        assert_eq!(s.std, vec![0.5, 0.0, 0.0]);
        assert_eq!(s.min, vec![0.0, 0.2, 1.0]);
        assert_eq!(s.max, vec![1.0, 0.2, 1.0]);
    }

    #[test]
    fn episodes_are_cached_in_the_order_given() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = DatasetWriter::create(dir.path(), DatasetInfo::new(10.0, W, H, "")).unwrap();
        write_episode(&mut w, 0, 2);
        write_episode(&mut w, 1, 4);
        write_episode(&mut w, 2, 3);
        let d = Dataset::open(dir.path()).unwrap();
        let cache = FrameCache::build(&d, &[2, 0], &at(None)).unwrap();
        assert_eq!(cache.positions(), vec![2, 0]);
        assert_eq!(cache.frame_count(), 5);
        assert_eq!(cache.frame_image(0, 1).unwrap(), frame(0, 1));
        assert_eq!(cache.frame_image(2, 2).unwrap(), frame(2, 2));
    }

    #[test]
    fn the_disk_cache_is_reused_and_invalidated_when_a_frame_changes() {
        let dir = tempfile::tempdir().unwrap();
        dataset(dir.path(), 2, 3);
        let cfg = FrameCacheConfig {
            cache_dir: Some(dir.path().join("cache")),
            threads: 2,
            ..FrameCacheConfig::default()
        };
        let d = Dataset::open(dir.path()).unwrap();
        let first = FrameCache::build(&d, &[0, 1], &cfg).unwrap();
        assert_eq!(first.cache_hits(), 0);
        let second = FrameCache::build(&d, &[0, 1], &cfg).unwrap();
        assert_eq!(second.cache_hits(), 2);
        assert_eq!(second.frame(1, 1).unwrap(), first.frame(1, 1).unwrap());
        // Replace one frame of episode 1 with a different picture.
        let p = ep_dir(dir.path(), 1).join("cam1/frame_000001.png");
        std::thread::sleep(std::time::Duration::from_millis(20));
        RgbImage::from_pixel(W, H, Rgb([9, 9, 9])).save(&p).unwrap();
        let d = Dataset::open(dir.path()).unwrap();
        let third = FrameCache::build(&d, &[0, 1], &cfg).unwrap();
        assert_eq!(third.cache_hits(), 1);
        assert_eq!(&third.frame(1, 1).unwrap()[..3], &[9, 9, 9]);
    }
}
