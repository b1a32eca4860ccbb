//! The evaluation protocol on disk: a study records its demonstrations on the
//! demonstration seeds, keeps finished trainings and trials, and refuses a directory made
//! with other settings.

use nti::experiment::{
    select_round, validation_score, ActionHistory, DaggerLabel, Group, ProsthesisOracle, Recipe,
    RoundKind, SeedSet, Selection, Study, TakeoverPlan, TakeoverRule,
};
use nti_policy::{Observation, Policy, PolicyAction, PolicyError};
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
        // One round of one rollout, handed over at once: the takeover path end to end.
        takeover: Some(TakeoverPlan {
            rounds: 1,
            rollouts: 1,
            rule: TakeoverRule {
                ee_force_n: f64::INFINITY,
                prosthesis_n: f64::INFINITY,
                latest_step: 1,
            },
            kind: RoundKind::Takeover,
            takeovers_first: 0,
        }),
        // Each round's model is scored on one validation trial and the best one chosen.
        selection: Selection::BestOnValidation { trials: 1 },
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

    // The oracle's training data: each step's state gains the recorded prosthesis forces.
    let perception = nti::perception::Perception::new(nti::perception::PerceptionConfig {
        image_width: 64,
        image_height: 48,
        ..Default::default()
    });
    let plain = nti::system::training_episodes(&demos, &[0], &perception).unwrap();
    let oracle = nti::experiment::oracle_training_episodes(&demos, &[0], &perception).unwrap();
    assert_eq!(
        oracle[0].state_dim(),
        6 + nti::experiment::ORACLE_EXTRA_STATE
    );
    let values = &demos.episode(0).unwrap().values;
    for t in [0, oracle[0].len() / 2, oracle[0].len() - 1] {
        assert_eq!(&oracle[0].state(t)[..6], plain[0].state(t));
        let recorded: Vec<f32> = values[t]
            .prosthesis
            .forces_n
            .iter()
            .map(|&f| f as f32)
            .collect();
        assert_eq!(&oracle[0].state(t)[6..], recorded.as_slice());
    }
    assert_eq!(oracle[0].actions(), plain[0].actions());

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
    // The takeover round's model was trained after the first one on the demonstrations
    // plus the round's recovery.
    let weights = dir.path().join("models/racct-seed7/r1/model.safetensors");
    let written = std::fs::metadata(&weights).unwrap().modified().unwrap();
    let round = std::fs::read_to_string(
        dir.path()
            .join("models/racct-seed7/takeovers/r1/takeover.json"),
    )
    .unwrap();
    let round: serde_json::Value = serde_json::from_str(&round).unwrap();
    assert_eq!(round["rollouts"], 1, "{round}");
    // The finished training's round recording is deleted by default, its report kept.
    assert!(!dir
        .path()
        .join("models/racct-seed7/takeovers/r1/episodes")
        .exists());
    // Both models were scored on the first validation seed, and the study's policy is
    // the one the rule picks from those scores.
    let (chosen, successes) = study.chosen_round(Variant::Racct, 7).unwrap();
    assert_eq!(successes.len(), 2);
    assert_eq!(Some(chosen), select_round(&successes));
    let scored = |p: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(dir.path().join(p)).unwrap();
        serde_json::from_str(&text).unwrap()
    };
    for (k, p) in [
        "models/racct-seed7/validation.json",
        "models/racct-seed7/r1/validation.json",
    ]
    .into_iter()
    .enumerate()
    {
        let v = scored(p);
        assert_eq!(v["trials"], 1, "{v}");
        assert_eq!(v["successes"], successes[k], "{v}");
        assert!(v["ends"][0].as_str().unwrap().starts_with("30000: "), "{v}");
    }
    let validated = std::fs::metadata(dir.path().join("models/racct-seed7/validation.json"))
        .unwrap()
        .modified()
        .unwrap();

    let count = |p: &std::path::Path| {
        std::fs::read_to_string(p.join("trials.jsonl"))
            .unwrap()
            .lines()
            .count()
    };
    assert_eq!(count(dir.path()), 2, "one line per trial of the two groups");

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
    // The validation scores are kept too, not rerun.
    assert_eq!(
        again.chosen_round(Variant::Racct, 7).unwrap(),
        (chosen, successes.clone())
    );
    assert_eq!(
        std::fs::metadata(dir.path().join("models/racct-seed7/validation.json"))
            .unwrap()
            .modified()
            .unwrap(),
        validated
    );
    // A count kept before peaks were recorded serves a choice by successes, but a choice
    // by peaks runs the trials again (and keeps their peaks).
    let kept = dir.path().join("models/racct-seed7/validation.json");
    let mut old = scored("models/racct-seed7/validation.json");
    assert_eq!(old["peaks_recorded"], true, "{old}");
    assert_eq!(old["peak_sum_n"].is_null(), successes[0] == 0, "{old}");
    let fields = old.as_object_mut().unwrap();
    fields.remove("peaks_recorded");
    fields.remove("peak_sum_n");
    let planted = 1 - successes[0]; // a count no trial gave: shows it was read back
    fields.insert("successes".into(), planted.into());
    std::fs::write(&kept, old.to_string()).unwrap();
    let model = dir.path().join("models/racct-seed7");
    let by_count = validation_score(&model, &perception, 1, false).unwrap();
    assert_eq!(by_count.successes, planted);
    let by_peaks = validation_score(&model, &perception, 1, true).unwrap();
    assert_eq!(by_peaks.successes, successes[0]);
    assert_eq!(
        scored("models/racct-seed7/validation.json")["peaks_recorded"],
        true
    );

    // The reopened study's lines are its own: the one group read back, not repeated
    // after the first opening's two.
    let lines = std::fs::read_to_string(dir.path().join("trials.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 1);
    assert!(lines.lines().next().unwrap().contains("\"train_seed\":7"));

    // A kept model that was trained with other settings is not reused.
    let config = dir.path().join("models/racct-seed7/r1/config.json");
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&config, text.replace("\"decay\": 0.3", "\"decay\": 0.5")).unwrap();
    let err = again
        .trials(group, SeedSet::Validation.seeds(2))
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("r1 holds a model trained with other settings"),
        "{err}"
    );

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

/// Records the states it is given and holds still.
struct Recorder(Vec<Vec<f32>>);

impl Policy for Recorder {
    fn reset(&mut self) {}
    fn act(&mut self, o: &Observation) -> Result<PolicyAction, PolicyError> {
        self.0.push(o.state.clone());
        Ok(PolicyAction {
            action: vec![0.0; 3],
            confidence: 1.0,
        })
    }
}

/// Records the states it is given and pushes forward by 5 mm a step, past the limits.
struct Pusher(Vec<Vec<f32>>);

impl Policy for Pusher {
    fn reset(&mut self) {
        self.0.clear();
    }
    fn act(&mut self, o: &Observation) -> Result<PolicyAction, PolicyError> {
        self.0.push(o.state.clone());
        Ok(PolicyAction {
            action: vec![0.005, -0.0001, 0.0],
            confidence: 1.0,
        })
    }
}

#[test]
fn the_action_history_appends_the_clamped_increments_sent_oldest_first() {
    let limits = nti_core::IncrementLimits::default();
    let sent = nti::system::policy_increment(&[0.005, -0.0001, 0.0])
        .clamped(&limits)
        .to_array()
        .map(|v| v as f32);
    assert!(sent[0] < 0.005, "the push is clamped: {sent:?}");
    let mut inner = Pusher(Vec::new());
    let obs = Observation {
        image_shape: [1, 1, 1],
        image: vec![0.0],
        state: vec![9.0],
    };
    {
        let mut wrapped = ActionHistory::new(&mut inner, 2, limits);
        for _ in 0..3 {
            wrapped.act(&obs).unwrap();
        }
    }
    let mut want = vec![vec![9.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]];
    want.push([&[9.0, 0.0, 0.0, 0.0][..], &sent[..]].concat());
    want.push([&[9.0][..], &sent[..], &sent[..]].concat());
    assert_eq!(inner.0, want);
    let mut wrapped = ActionHistory::new(&mut inner, 2, limits);
    wrapped.act(&obs).unwrap();
    wrapped.reset();
    wrapped.act(&obs).unwrap();
    assert_eq!(inner.0, vec![want[0].clone()], "reset forgets the history");
}

#[test]
fn the_oracle_appends_the_phantoms_prosthesis_forces_to_the_state() {
    let phantom =
        nti_sim::share(nti_sim::Phantom::new(nti_sim::PhantomConfig::default(), 5).unwrap());
    phantom
        .borrow_mut()
        .step(nti_core::PoseIncrement::new(0.002, 0.0, 0.0))
        .unwrap();
    let mut inner = Recorder(Vec::new());
    let mut oracle = ProsthesisOracle::new(&mut inner, phantom.clone());
    let obs = Observation {
        image_shape: [1, 1, 1],
        image: vec![0.0],
        state: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0],
    };
    oracle.act(&obs).unwrap();
    let want: Vec<f32> = phantom
        .borrow()
        .last_prosthesis()
        .value
        .forces_n
        .iter()
        .map(|&f| f as f32)
        .collect();
    assert_eq!(inner.0[0][..6], obs.state[..]);
    assert_eq!(inner.0[0][6..], want[..]);
}

/// What a rollout collector needs in a test: a fresh dataset in a temporary directory
/// (kept alive by `_dir`), the default perception, phantom and camera.
struct Rollouts {
    _dir: tempfile::TempDir,
    data: std::path::PathBuf,
    writer: nti_data::DatasetWriter,
    perception: nti::perception::Perception,
    phantom: nti_sim::PhantomConfig,
    camera: nti_sim::CameraConfig,
}

fn rollouts(name: &str) -> Rollouts {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join(name);
    let info = nti_data::DatasetInfo::new(10.0, 640, 480, "rollout test");
    let writer = nti_data::DatasetWriter::create(&data, info).unwrap();
    Rollouts {
        _dir: dir,
        data,
        writer,
        perception: nti::perception::Perception::new(Default::default()),
        phantom: nti_sim::PhantomConfig::default(),
        camera: nti_sim::CameraConfig::default(),
    }
}

/// A DAgger rollout of a policy that holds still, on phantom seed 3 for `max_steps`
/// steps: the collector's report, the recorded episode's steps and how often the
/// policy acted.
struct StillDagger {
    report: nti::experiment::TakeoverReport,
    steps: Vec<nti_data::StepValues>,
    outcome: Option<nti_data::Outcome>,
    acted: usize,
}

fn still_dagger(
    max_steps: usize,
    expert_fraction: f64,
    answer: DaggerLabel,
) -> Result<StillDagger, nti::Error> {
    let mut r = rollouts("dagger");
    let config = nti::system::TrialConfig {
        max_steps,
        ..Default::default()
    };
    let mut still = Recorder(Vec::new());
    let report = nti::experiment::collect_dagger(
        &mut r.writer,
        &mut still,
        &r.perception,
        &r.phantom,
        &r.camera,
        3..4,
        &config,
        expert_fraction,
        answer,
    )?;
    let dataset = nti_data::Dataset::open(&r.data).unwrap();
    assert_eq!(dataset.len(), report.recorded);
    let (steps, outcome) = match dataset.len() {
        0 => (Vec::new(), None),
        _ => {
            let entry = dataset.episode(0).unwrap();
            assert_eq!(entry.meta.source.operator, "experienced+dagger");
            (entry.values.clone(), Some(entry.meta.outcome))
        }
    };
    // Every label lies within the loop's limits.
    assert!(steps.iter().all(|v| v.action.within(&config.limits)));
    Ok(StillDagger {
        report,
        steps,
        outcome,
        acted: still.0.len(),
    })
}

/// The expert's first answer on the untouched phantom of seed 3, within the loop's limits.
fn first_expert_label() -> nti_core::PoseIncrement {
    use nti_sim::Controller;
    let fresh = nti_sim::Phantom::new(nti_sim::PhantomConfig::default(), 3).unwrap();
    let mut expert = nti::experiment::dagger_expert(3);
    expert.keep_up_with(fresh.inserted_length_m());
    expert
        .act(&fresh)
        .clamped(&nti::system::TrialConfig::default().limits)
}

fn assert_same_increment(got: nti_core::PoseIncrement, want: nti_core::PoseIncrement) {
    for (g, w) in got.to_array().iter().zip(want.to_array()) {
        assert!((g - w).abs() < 1e-9, "{got:?} vs {want:?}");
    }
}

#[test]
fn the_expert_takes_over_and_only_its_steps_are_recorded() {
    use nti::experiment::{collect_takeovers, TakeoverRule};
    let Rollouts {
        _dir,
        data,
        mut writer,
        perception,
        phantom,
        camera,
    } = rollouts("takeovers");
    // A policy that holds still: the expert must hand over within the first 3 steps and
    // intubate from there.
    let mut still = Recorder(Vec::new());
    let rule = TakeoverRule {
        ee_force_n: f64::INFINITY,
        prosthesis_n: f64::INFINITY,
        latest_step: 3,
    };
    let config = nti::system::TrialConfig::default();
    let report = collect_takeovers(
        &mut writer,
        &mut still,
        &perception,
        &phantom,
        &camera,
        1..2,
        &config,
        OperatorKind::Experienced,
        rule,
    )
    .unwrap();
    assert_eq!((report.rollouts, report.recorded), (1, 1), "{report:?}");
    assert!(
        still.0.len() <= 3,
        "the policy acted {} times",
        still.0.len()
    );
    let dataset = nti_data::Dataset::open(&data).unwrap();
    assert_eq!(dataset.len(), 1);
    let entry = dataset.episode(0).unwrap();
    assert_eq!(entry.meta.source.operator, "experienced+takeover");
    assert_eq!(entry.meta.outcome, nti_data::Outcome::Success);
    assert_eq!(entry.values[0].time_s, 0.0);
    assert!(entry.values.len() > 20, "{} steps", entry.values.len());
    // The recorded actions are the operator's (the policy only ever held still), within
    // the loop's limits; the episode ended in the trachea.
    let moving = entry
        .values
        .iter()
        .filter(|v| v.action.to_array().iter().any(|c| c.abs() > 1e-6))
        .count();
    assert!(moving > entry.values.len() / 2, "{moving} moving steps");
    assert!(entry.values.iter().all(|v| v.action.within(&config.limits)));

    // A rule that never fires leaves the rollout to the policy: nothing is recorded.
    let never = TakeoverRule {
        ee_force_n: f64::INFINITY,
        prosthesis_n: f64::INFINITY,
        latest_step: usize::MAX,
    };
    let short = nti::system::TrialConfig {
        max_steps: 5,
        ..Default::default()
    };
    let report = collect_takeovers(
        &mut writer,
        &mut still,
        &perception,
        &phantom,
        &camera,
        2..3,
        &short,
        OperatorKind::Experienced,
        never,
    )
    .unwrap();
    assert_eq!(
        (report.policy_finished, report.recorded),
        (1, 0),
        "{report:?}"
    );
    assert_eq!(nti_data::Dataset::open(&data).unwrap().len(), 1);
}

#[test]
fn dagger_records_every_step_the_policy_drove_with_the_experts_labels() {
    // A policy that holds still for 12 steps: the rollout ends at the step limit, the
    // policy drove all of it, and every step is kept with the expert's label.
    let run = still_dagger(12, 0.0, DaggerLabel::Plan).unwrap();
    let report = &run.report;
    assert_eq!(
        (report.rollouts, report.recorded, report.policy_finished),
        (1, 1, 0),
        "{report:?}"
    );
    assert_eq!(run.outcome, Some(nti_data::Outcome::Failure));
    assert_eq!(run.acted, run.steps.len(), "one recorded step per action");
    assert_eq!(run.steps.len(), 12);
    // The pose never moved (the policy held still), yet the labels ask to move: they
    // are the expert's.
    let first_pose = run.steps[0].pose;
    assert!(run
        .steps
        .iter()
        .all(|v| (v.pose.x_m - first_pose.x_m).abs() < 1e-3));
    let moving = run
        .steps
        .iter()
        .filter(|v| v.action.to_array().iter().any(|c| c.abs() > 1e-6))
        .count();
    assert!(moving >= 10, "{moving} of 12 labels move");
    // The first label is what the expert says of the untouched phantom of that seed.
    assert_same_increment(run.steps[0].action, first_expert_label());
}

#[test]
fn a_watching_operator_plans_from_a_tube_pushed_further_in_than_it_planned() {
    use nti_sim::{Controller, OperatorKind, Phantom, PhantomConfig, ScriptedOperator};
    // The operator drives for 40 steps; then a copy of it drives on for 20 steps while
    // the original only watches (no act), so the tube ends further in than it planned.
    let mut phantom = Phantom::new(PhantomConfig::default(), 5).unwrap();
    let kind = OperatorKind::Experienced;
    let mut op = ScriptedOperator::with_profile(kind, kind.profile().steady(), 5);
    for _ in 0..40 {
        let inc = op.act(&phantom);
        phantom.step(inc).unwrap();
    }
    let before = phantom.inserted_length_m();
    let mut other = op.clone();
    for _ in 0..20 {
        let inc = other.act(&phantom);
        phantom.step(inc).unwrap();
    }
    let pushed = phantom.inserted_length_m();
    assert!(pushed > before + 0.01, "{before} -> {pushed}");
    // Along the feed path at the tube's insertion, +1 mm of insertion:
    let (a, b) = (phantom.feed_pose(pushed), phantom.feed_pose(pushed + 0.001));
    let feed = [b.x_m - a.x_m, b.z_m - a.z_m];
    let along = |inc: nti_core::PoseIncrement| inc.dx_m * feed[0] + inc.dz_m * feed[1];
    // Left behind, its plan asks to pull the tube back; keeping up, it does not.
    let behind = op.clone().act(&phantom);
    let mut watching = op.clone();
    watching.keep_up_with(pushed);
    let kept_up = watching.act(&phantom);
    assert!(along(behind) < 0.0, "{behind:?}");
    assert!(along(kept_up) > along(behind), "{kept_up:?} vs {behind:?}");
}

#[test]
fn a_plan_written_before_dagger_rounds_reads_as_takeover() {
    let plan = TakeoverPlan {
        rounds: 2,
        rollouts: 80,
        rule: TakeoverRule::default(),
        kind: RoundKind::Dagger {
            expert_fraction: 0.5,
            label: DaggerLabel::Correction { rate_per_step: 0.2 },
        },
        takeovers_first: 1,
    };
    let mut value = serde_json::to_value(plan).unwrap();
    assert_eq!(value["kind"]["Dagger"]["expert_fraction"], 0.5);
    // A DAgger plan written before the label was a choice labels by the plan.
    let mut older = value.clone();
    older["kind"]["Dagger"]
        .as_object_mut()
        .unwrap()
        .remove("label");
    let older: TakeoverPlan = serde_json::from_value(older).unwrap();
    assert_eq!(
        older.kind,
        RoundKind::Dagger {
            expert_fraction: 0.5,
            label: DaggerLabel::Plan
        }
    );
    assert_eq!(older.takeovers_first, 1);
    value.as_object_mut().unwrap().remove("kind");
    value.as_object_mut().unwrap().remove("takeovers_first");
    let old: TakeoverPlan = serde_json::from_value(value).unwrap();
    assert_eq!(old.kind, RoundKind::Takeover);
    assert_eq!(old.takeovers_first, 0);
    // Reports name the rounds by kind.
    assert_eq!(
        plan.describe(),
        "1 expert-takeover round, then 1 DAgger round"
    );
    assert_eq!(old.describe(), "2 expert-takeover rounds");
    assert_eq!((old.rounds, old.rollouts), (2, 80));
}

#[test]
fn with_the_expert_fraction_at_one_the_expert_drives_and_the_policy_still_acts() {
    let bad = still_dagger(30, 1.5, DaggerLabel::Plan).err().unwrap();
    assert!(bad.to_string().contains("[0, 1]"), "{bad}");
    let run = still_dagger(30, 1.0, DaggerLabel::Plan).unwrap();
    assert_eq!(run.report.recorded, 1, "{:?}", run.report);
    // The policy acted on every step (its state stays current) ...
    assert_eq!(run.acted, run.steps.len());
    // ... but the expert's labels were executed: the arm moved, the way the labels said.
    let (first, last) = (run.steps[0].pose, run.steps.last().unwrap().pose);
    let moved = (last.x_m - first.x_m).hypot(last.z_m - first.z_m);
    assert!(moved > 0.01, "moved {moved} m");
    let sum_dx: f64 = run.steps.iter().map(|v| v.action.dx_m).sum();
    assert!(
        sum_dx.signum() == (last.x_m - first.x_m).signum(),
        "{sum_dx}"
    );
}

#[test]
fn a_correction_label_closes_the_gap_to_a_still_plan_geometrically() {
    use nti_core::PlanarPose;
    // A plan that has stopped at `target`: each label closes a share `rate` of the
    // remaining gap, so after k executed labels the gap is (1 - rate)^k of the first.
    let rate = 0.2;
    let answer = DaggerLabel::Correction {
        rate_per_step: rate,
    };
    let target = PlanarPose::new(0.40, 0.10, 0.05);
    let mut commanded = PlanarPose::new(0.37, 0.12, 0.0);
    let gap0 = commanded.increment_to(&target);
    for k in 1..=10 {
        let step = answer.label(&commanded, &target, Some(&target));
        commanded = PlanarPose::new(
            commanded.x_m + step.dx_m,
            commanded.z_m + step.dz_m,
            commanded.theta_rad + step.dtheta_rad,
        );
        let gap = commanded.increment_to(&target);
        let want = (1.0 - rate).powi(k);
        for (g, g0) in gap.to_array().iter().zip(gap0.to_array()) {
            assert!((g - want * g0).abs() < 1e-12, "step {k}: {gap:?}");
        }
    }
    // On the plan (commanded at the last target), the label is the plan's own step.
    let next = PlanarPose::new(0.402, 0.099, 0.051);
    let on_plan = answer.label(&target, &next, Some(&target));
    let plan = DaggerLabel::Plan.label(&target, &next, Some(&target));
    for (a, b) in on_plan.to_array().iter().zip(plan.to_array()) {
        assert!((a - b).abs() < 1e-15);
    }
    // Rates outside (0, 1] are refused.
    for bad in [0.0, -0.1, 1.5, f64::NAN] {
        let e = DaggerLabel::Correction { rate_per_step: bad }
            .validate()
            .unwrap_err();
        assert!(e.to_string().contains("(0, 1]"), "{e}");
    }
    assert!(DaggerLabel::Correction { rate_per_step: 1.0 }
        .validate()
        .is_ok());
}

#[test]
fn correction_labels_of_a_still_policy_stay_below_the_plans_jump() {
    // A policy holding still falls behind the expert's plan: labelled by the plan, the
    // gap is asked for at once (the labels grow to the limits); labelled by a
    // correction at 0.2 a step, each label is the plan's step plus a fifth of the gap.
    let mut labels = Vec::new();
    for answer in [
        DaggerLabel::Plan,
        DaggerLabel::Correction { rate_per_step: 0.2 },
    ] {
        let run = still_dagger(30, 0.0, answer).unwrap();
        assert_eq!(run.report.recorded, 1, "{:?}", run.report);
        // The first label is the expert's own, whatever the answer.
        assert_same_increment(run.steps[0].action, first_expert_label());
        labels.push(run.steps.iter().map(|v| v.action).collect::<Vec<_>>());
    }
    let size = |inc: &nti_core::PoseIncrement| inc.dx_m.hypot(inc.dz_m);
    let (plan, corr) = (&labels[0], &labels[1]);
    assert_eq!(plan.len(), corr.len());
    // Late in the rollout the plan is far ahead of the still arm.
    let late = plan.len() - 5..plan.len();
    let plan_late: f64 = plan[late.clone()].iter().map(size).sum();
    let corr_late: f64 = corr[late].iter().map(size).sum();
    assert!(
        corr_late < 0.8 * plan_late,
        "correction {corr_late} m vs plan {plan_late} m over the last 5 labels"
    );
    assert!(corr_late > 0.0);
}

#[test]
fn takeover_rounds_first_then_dagger_rounds_each_collect_their_own() {
    // Two rounds of one rollout: round 1 a takeover (handed over at once), round 2 a
    // DAgger round with correction labels, each kept under its own kind's directory
    // and each trained into its round's model.
    let dir = tempfile::tempdir().unwrap();
    let mut recipe = tiny();
    let plan = recipe.takeover.as_mut().unwrap();
    plan.rounds = 2;
    plan.takeovers_first = 1;
    plan.kind = RoundKind::Dagger {
        expert_fraction: 0.0,
        label: DaggerLabel::Correction { rate_per_step: 0.2 },
    };
    let mut study = Study::open(dir.path(), &recipe, 1.0).unwrap();
    study.keep_round_recordings(true);
    let (_, successes) = study.chosen_round(Variant::Racct, 7).unwrap();
    assert_eq!(successes.len(), 3, "rounds 0, 1 and 2 scored");
    let report = |p: &str| -> serde_json::Value {
        let text = std::fs::read_to_string(dir.path().join("models/racct-seed7").join(p))
            .unwrap_or_else(|e| panic!("{p}: {e}"));
        serde_json::from_str(&text).unwrap()
    };
    let takeover = report("takeovers/r1/takeover.json");
    let dagger = report("dagger/r2/takeover.json");
    assert_eq!(
        (takeover["rollouts"].as_u64(), dagger["rollouts"].as_u64()),
        (Some(1), Some(1))
    );
    // Each round's data is of its own kind.
    let description = |p: &str| {
        let data = nti_data::Dataset::open(dir.path().join("models/racct-seed7").join(p)).unwrap();
        data.info().description.clone()
    };
    assert_eq!(description("takeovers/r1/episodes"), "nti expert takeover");
    assert_eq!(description("dagger/r2/episodes"), "nti DAgger");
    assert!(!dir.path().join("models/racct-seed7/dagger/r1").exists());
    assert!(!dir.path().join("models/racct-seed7/takeovers/r2").exists());
    for r in ["r1", "r2"] {
        assert!(dir
            .path()
            .join("models/racct-seed7")
            .join(r)
            .join("model.safetensors")
            .exists());
    }
}

#[test]
fn a_finished_trainings_recordings_are_deleted_and_a_lost_round_is_recorded_again() {
    // The recipe's kind of round (DAgger, correction labels, the mixture), one rollout.
    let dir = tempfile::tempdir().unwrap();
    let mut recipe = tiny();
    recipe.takeover.as_mut().unwrap().kind = RoundKind::Dagger {
        expert_fraction: 0.5,
        label: DaggerLabel::Correction { rate_per_step: 0.2 },
    };
    let chain = dir.path().join("models/racct-seed7");
    let recording = chain.join("dagger/r1/episodes");
    let read = |p: &str| std::fs::read(chain.join(p)).unwrap_or_else(|e| panic!("{p}: {e}"));

    let mut study = Study::open(dir.path(), &recipe, 1.0).unwrap();
    study.keep_round_recordings(true);
    let chosen = study.chosen_round(Variant::Racct, 7).unwrap();
    assert!(recording.is_dir(), "kept when asked");
    let episodes = nti_data::Dataset::open(&recording).unwrap().len();
    let (report, weights) = (
        read("dagger/r1/takeover.json"),
        read("r1/model.safetensors"),
    );

    // Reopened with the default, the finished training is reused as it is and its
    // recording deleted; the models and the round's report stay.
    let mut again = Study::open(dir.path(), &recipe, 1.0).unwrap();
    assert_eq!(again.chosen_round(Variant::Racct, 7).unwrap(), chosen);
    assert!(!recording.exists());
    assert_eq!(read("dagger/r1/takeover.json"), report);
    assert_eq!(read("r1/model.safetensors"), weights);

    // With the round's model gone, the round is recorded again from the kept first
    // model: the same rollout, so the same retrained model, bit for bit.
    std::fs::remove_dir_all(chain.join("r1")).unwrap();
    let mut third = Study::open(dir.path(), &recipe, 1.0).unwrap();
    third.keep_round_recordings(true);
    assert_eq!(third.chosen_round(Variant::Racct, 7).unwrap(), chosen);
    assert_eq!(nti_data::Dataset::open(&recording).unwrap().len(), episodes);
    assert_eq!(read("dagger/r1/takeover.json"), report);
    assert_eq!(read("r1/model.safetensors"), weights);
}

#[test]
fn a_diagnosed_trial_ends_as_the_plain_one_and_says_where_the_tube_was_pressed() {
    use nti::system::TrialEnd;
    let (phantom, camera) = (
        nti_sim::PhantomConfig::default(),
        nti_sim::CameraConfig::default(),
    );
    let perception = nti::perception::Perception::new(Default::default());
    let config = nti::system::TrialConfig::default();
    let mut pusher = Pusher(Vec::new());
    let plain =
        nti::experiment::run_trials(&mut pusher, &perception, &phantom, &camera, 3..4, &config)
            .unwrap();
    let probed = nti::diagnosis::run_diagnosed_trials(
        &mut pusher,
        &perception,
        &phantom,
        &camera,
        3..4,
        &config,
    )
    .unwrap();
    let ((_, plain), (seed, log, diagnosis)) = (&plain[0], &probed[0]);
    assert_eq!(*seed, 3);
    // The probe only reads: the same end and the same steps, timing aside.
    assert_eq!(log.end, plain.end);
    assert_eq!(log.steps.len(), plain.steps.len());
    for (a, b) in log.steps.iter().zip(&plain.steps) {
        assert_eq!(
            (a.pose, a.ee_force, a.action),
            (b.pose, b.ee_force, b.action)
        );
    }
    let d = diagnosis.as_ref().unwrap();
    assert_eq!(d.last.step + 1, log.steps.len());
    let last = log.steps.last().unwrap();
    assert_eq!(d.last.ee_force_n, last.ee_force.norm_n());
    let peak = log
        .steps
        .iter()
        .map(|s| s.ee_force.norm_n())
        .fold(0.0, f64::max);
    assert_eq!(d.at_peak_ee_force.ee_force_n, peak);
    assert!(d.deepest_progress_m >= d.last.tip_progress_m);
    assert_eq!(d.progress_m.len(), log.steps.len());
    for (sent, step) in d.sent.iter().zip(&log.steps) {
        assert_eq!(*sent, step.action.to_array());
    }
    // Pushing straight along x at the full rate jams the tube in the nostril ring for
    // the whole trial, where the experienced operator would have backed off and turned.
    assert_eq!(log.end, TrialEnd::Failure("Timeout".into()));
    assert_eq!(d.last.region, nti_sim::Region::Nasal);
    let largest = d.last.loads.largest.unwrap();
    assert_eq!(largest.kind, nti_sim::WallKind::Nostril);
    assert!(largest.normal_n <= d.last.loads.nostril_n);
    assert!((1..=largest.nodes).contains(&largest.node));
    assert!(
        d.last.action[0] > 0.0,
        "the pusher pushed: {:?}",
        d.last.action
    );
    // It asked for 5 mm; the loop's limits sent less.
    assert_eq!(d.last.wanted[0] as f32, 0.005);
    assert!(d.last.action[0] < 0.005);
    assert!(
        d.last.expert[0] < 0.0,
        "the expert backs off: {:?}",
        d.last.expert
    );
    // Where the nostril was loaded: every sample filed, so the overall peaks are the
    // trial's own (the evaluation's), and a tube jammed in the nose loaded it there.
    let metrics = nti::system::trial_metrics(log).unwrap();
    let peaks = d.nostril_peaks.as_ref().unwrap();
    for (c, channel) in nti_core::Channel::ALL[..3].iter().enumerate() {
        assert_eq!(peaks.overall[c].peak_n, metrics.channel(*channel).peak_n);
    }
    assert!(peaks
        .by_region
        .iter()
        .all(|r| r.region == nti_sim::Region::Nasal || r.region == nti_sim::Region::Outside));
    assert_eq!(peaks.overall[0].region, nti_sim::Region::Nasal);
    assert_eq!(d.last.time_s, log.steps.last().unwrap().time_s);
}
