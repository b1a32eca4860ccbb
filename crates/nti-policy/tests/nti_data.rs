//! The nti-data adapter and the one-call small-RACCT training entry point.

use image::{Rgb, RgbImage};
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use nti_data::{
    Dataset, DatasetInfo, DatasetWriter, EpisodeSource, Outcome, StepValues, TrainingConfig,
    TrainingSet,
};
use nti_policy::{episodes_from_training_set, load_policy, train_small_racct, Observation, Policy};

fn write_dataset(dir: &std::path::Path) {
    let mut w = DatasetWriter::create(dir, DatasetInfo::new(10.0, 32, 24, "policy test")).unwrap();
    for e in 0..2 {
        let mut ep = w
            .begin_episode(EpisodeSource {
                operator: "test".into(),
                seed: Some(e),
            })
            .unwrap();
        for k in 0..8 {
            let kf = k as f64;
            let values = StepValues {
                time_s: 0.1 * kf,
                pose: PlanarPose::new(0.5 + 0.002 * kf, 0.3, 0.01 * kf),
                pose6: None,
                ee_force: Force3::new(0.1 * kf, -0.2, 0.05),
                action: PoseIncrement::new(0.002, -0.001, 0.001 * kf),
                prosthesis: ProsthesisSample::zero(),
            };
            let v = if k % 2 == 0 { 255 } else { 0 };
            ep.push(values, &RgbImage::from_pixel(32, 24, Rgb([v, v, v])))
                .unwrap();
        }
        ep.finish(Outcome::Success).unwrap();
    }
}

fn raw_set(dir: &std::path::Path, normalize: bool) -> TrainingSet {
    let ds = Dataset::open(dir).unwrap();
    TrainingSet::build(
        &ds,
        &[0, 1],
        TrainingConfig {
            chunk_size: 4,
            image_width_px: 32,
            image_height_px: 24,
            normalize,
            cache_dir: None,
            threads: 1,
        },
    )
    .unwrap()
}

#[test]
fn training_set_steps_become_episodes_with_pose_force_state_and_step_action() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let eps = episodes_from_training_set(&raw_set(dir.path(), false), true).unwrap();
    assert_eq!(eps.len(), 2);
    assert_eq!(eps[0].len(), 8);
    assert_eq!(eps[0].image_shape(), [1, 24, 32]);
    let s = eps[1].state(3);
    let want = [0.506, 0.3, 0.03, 0.3, -0.2, 0.05];
    for (g, w) in s.iter().zip(want) {
        assert!((f64::from(*g) - w).abs() < 1e-6, "{s:?}");
    }
    let a = &eps[1].actions()[3 * 3..3 * 3 + 3];
    assert!(
        (a[2] - 0.003).abs() < 1e-7 && (a[0] - 0.002).abs() < 1e-7,
        "{a:?}"
    );
    // Even steps are white frames, odd steps black.
    assert!(eps[0].image(2).iter().all(|v| (*v - 1.0).abs() < 1e-6));
    assert!(eps[0].image(3).iter().all(|v| *v == 0.0));
}

#[test]
fn normalised_training_sets_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let err = episodes_from_training_set(&raw_set(dir.path(), true), true)
        .unwrap_err()
        .to_string();
    assert!(err.contains("normalize = false"), "{err}");
}

#[test]
fn small_racct_trains_from_nti_data_and_loads_as_a_policy() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let out = tempfile::tempdir().unwrap();
    let report = train_small_racct(&raw_set(dir.path(), false), 2, out.path()).unwrap();
    assert_eq!(report.steps, 2);
    let mut policy = load_policy(out.path()).unwrap();
    let a = policy
        .act(&Observation {
            image_shape: [1, 24, 32],
            image: vec![1.0; 24 * 32],
            state: vec![0.5, 0.3, 0.0, 0.0, 0.0, 0.0],
        })
        .unwrap();
    assert_eq!(a.action.len(), 3);
    assert!(a.action.iter().all(|v| v.is_finite()));
}
