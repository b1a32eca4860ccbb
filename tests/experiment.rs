//! The evaluation protocol on disk: a study records its demonstrations on the
//! demonstration seeds, keeps finished trainings and trials, and refuses a directory made
//! with other settings.

use nti::experiment::{Group, Recipe, SeedSet, Study};
use nti_policy::{TrainConfig, Variant};
use nti_sim::OperatorKind;

fn tiny() -> Recipe {
    Recipe {
        demonstrations: 3,
        train: TrainConfig {
            steps: 2,
            batch_size: 2,
            validate_every: 0,
            checkpoint_every: 0,
            ..TrainConfig::small()
        },
        ..Recipe::nti()
    }
}

#[test]
fn a_study_keeps_what_it_finished_and_refuses_other_settings() {
    let dir = tempfile::tempdir().unwrap();
    let recipe = tiny();
    // The filter at 100 % keeps every demonstration that passes safety.
    let mut study = Study::open(dir.path(), &recipe, 1.0).unwrap();
    assert!(study.kept() >= 2);
    let demos = nti_data::Dataset::open(dir.path().join("demos")).unwrap();
    let seeds: Vec<u64> = (0..demos.len())
        .map(|i| demos.episode(i).unwrap().meta.source.seed.unwrap())
        .collect();
    assert_eq!(seeds, SeedSet::Demonstration.seeds(3).collect::<Vec<_>>());

    let val = SeedSet::Validation.seeds(1);
    let group = Group::Policy {
        variant: Variant::Racct,
        train_seed: 7,
    };
    let first = study.trials(group, val.clone()).unwrap();
    let operators = study
        .trials(Group::Operator(OperatorKind::Experienced), val.clone())
        .unwrap();
    assert_eq!(operators.len(), 1);
    assert_eq!(operators[0].group, "experienced");
    let weights = dir.path().join("models/racct-seed7/model.safetensors");
    let written = std::fs::metadata(&weights).unwrap().modified().unwrap();

    // Reopened, the study reuses the demonstrations, the model and the trials.
    let mut again = Study::open(dir.path(), &recipe, 1.0).unwrap();
    let second = again.trials(group, val).unwrap();
    assert_eq!(first.len(), second.len());
    for (a, b) in first.iter().zip(&second) {
        assert_eq!((a.group.as_str(), a.success), (b.group.as_str(), b.success));
        assert!((a.metrics.duration_s - b.metrics.duration_s).abs() < 1e-12);
    }
    assert_eq!(
        std::fs::metadata(&weights).unwrap().modified().unwrap(),
        written
    );
    let lines = std::fs::read_to_string(dir.path().join("trials.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 3);
    assert!(lines.lines().next().unwrap().contains("\"train_seed\":7"));

    // Other settings in the same directory are refused, naming the directory.
    let other = Recipe {
        demonstrations: 4,
        ..tiny()
    };
    let err = Study::open(dir.path(), &other, 1.0)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("other settings"), "{err}");
}
