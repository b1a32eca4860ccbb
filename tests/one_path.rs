//! One path from episode to training example: the training example that
//! `nti::system::training_episode` builds for a recorded frame is exactly the
//! observation the autonomous loop hands the policy for that frame (the same
//! perception of the same pixels, the same state vector), bit for bit.

use nti::perception::{state_vector, Perception, PerceptionConfig, STATE_DIM, TUBE_SHAPE_STATE};
use nti::system::{
    record_episode, run_shared_phantom_trial, training_episode, write_episode, StepLog, TrialConfig,
};
use nti_data::{Dataset, DatasetInfo, DatasetWriter, EpisodeSource, Outcome, StepValues};
use nti_policy::{Observation, Policy, PolicyAction, PolicyError, TrainingEpisode};
use nti_sim::{
    CameraConfig, Controller, OperatorKind, Phantom, PhantomConfig, ScriptedOperator, SharedPhantom,
};
use std::cell::RefCell;
use std::rc::Rc;

const SEED: u64 = 11;
/// Control steps of each episode (kept short: every frame is perceived twice).
const STEPS: usize = 8;

/// A phantom whose episodes end after [`STEPS`] control steps.
fn short_phantom() -> PhantomConfig {
    let mut phantom = PhantomConfig::default();
    phantom.control.timeout_s = STEPS as f64 / phantom.control.control_rate_hz;
    phantom
}

/// Asserts that step `k` of `episode` is `observation`, exactly.
fn assert_same(episode: &TrainingEpisode, k: usize, observation: &Observation) {
    assert_eq!(episode.image_shape(), observation.image_shape, "step {k}");
    let (image, state) = (episode.image(k), episode.state(k));
    assert!(
        image
            .iter()
            .map(|v| v.to_bits())
            .eq(observation.image.iter().map(|v| v.to_bits())),
        "step {k}: the training image differs from the loop's"
    );
    assert!(
        state
            .iter()
            .map(|v| v.to_bits())
            .eq(observation.state.iter().map(|v| v.to_bits())),
        "step {k}: training state {state:?}, loop state {:?}",
        observation.state
    );
}

/// The experienced scripted operator as the policy (it reads the phantom),
/// keeping every observation the loop hands it.
struct WatchingPolicy {
    phantom: SharedPhantom,
    operator: ScriptedOperator,
    seen: Rc<RefCell<Vec<Observation>>>,
}

impl Policy for WatchingPolicy {
    fn reset(&mut self) {}
    fn act(&mut self, observation: &Observation) -> Result<PolicyAction, PolicyError> {
        self.seen.borrow_mut().push(observation.clone());
        let increment = self.operator.act(&self.phantom.borrow());
        Ok(PolicyAction {
            action: increment.to_array().iter().map(|&v| v as f32).collect(),
            confidence: 1.0,
        })
    }
}

#[test]
fn the_training_example_of_a_frame_the_loop_saw_is_the_observation_it_fed_the_policy() {
    the_loop_and_the_training_example_agree(PerceptionConfig::default());
}

#[test]
fn with_the_tube_shape_in_the_state_the_loop_and_the_training_example_agree() {
    let config = PerceptionConfig {
        tube_shape_state: true,
        ..PerceptionConfig::default()
    };
    assert_eq!(config.state_dim(), STATE_DIM + TUBE_SHAPE_STATE);
    let seen = the_loop_and_the_training_example_agree(config);
    // The state carries a real tube: its visible length is that of the tube outside
    // the nose (hundreds of pixels), and it is the tracker's measure of the frame.
    for o in &seen {
        assert_eq!(o.state.len(), STATE_DIM + TUBE_SHAPE_STATE);
        assert!(o.state[STATE_DIM] > 1.0, "visible length {:?}", o.state);
    }
}

/// Runs the experienced operator through the autonomous loop with `config`'s
/// perception, records what the loop saw as a dataset episode, and checks that its
/// training example is, step by step, the observation the loop handed the policy.
/// Returns those observations.
fn the_loop_and_the_training_example_agree(config: PerceptionConfig) -> Vec<Observation> {
    let perception = Perception::new(config);
    let camera = CameraConfig::default();
    let phantom = nti_sim::share(Phantom::new(PhantomConfig::default(), SEED).unwrap());
    let seen = Rc::new(RefCell::new(Vec::new()));
    let mut policy = WatchingPolicy {
        phantom: phantom.clone(),
        operator: ScriptedOperator::new(OperatorKind::Experienced, SEED),
        seen: seen.clone(),
    };
    let mut config = TrialConfig {
        max_steps: STEPS,
        ..TrialConfig::default()
    };
    config.safety.lost_tube_patience_steps = 1000;
    config.safety.min_confidence = 0.0;
    // Record what the loop logs and shows of each step: its frame, pose,
    // force and the increment it sent.
    let mut recorded: Vec<(StepLog, image::RgbImage)> = Vec::new();
    let log = run_shared_phantom_trial(
        phantom,
        &mut policy,
        &perception,
        &camera,
        &config,
        &mut |step, frame, _| recorded.push((*step, frame.clone())),
    )
    .unwrap();
    assert!(
        log.steps.len() >= 3,
        "the trial ran {} steps",
        log.steps.len()
    );
    let seen = seen.borrow();
    assert_eq!(seen.len(), recorded.len());

    // Those steps as a dataset episode, as a recorder would store them.
    let dir = tempfile::tempdir().unwrap();
    let mut writer = DatasetWriter::create(
        dir.path(),
        DatasetInfo::new(10.0, camera.width, camera.height, "one path"),
    )
    .unwrap();
    let mut episode = writer.begin_episode(EpisodeSource::default()).unwrap();
    for (step, frame) in &recorded {
        let values = StepValues {
            time_s: step.time_s,
            pose: step.pose,
            pose6: None,
            ee_force: step.ee_force,
            action: step.action,
            prosthesis: nti_core::ProsthesisSample::zero(),
        };
        episode.push(values, frame).unwrap();
    }
    episode.finish(Outcome::Success).unwrap();

    let dataset = Dataset::open(dir.path()).unwrap();
    let training = training_episode(&dataset, 0, &perception).unwrap();
    assert_eq!(training.len(), seen.len());
    for (k, observation) in seen.iter().enumerate() {
        assert_same(&training, k, observation);
        // The action of the example is the increment the loop sent.
        let sent = recorded[k].0.action.to_array().map(|v| v as f32);
        assert_eq!(&training.actions()[3 * k..3 * k + 3], &sent, "step {k}");
    }
    // The mask image is not blank: the comparison is of real perception.
    assert!(seen.iter().any(|o| o.image.iter().any(|&v| v > 0.0)));
    seen.clone()
}

/// A dataset in `dir` holding `record` alone, as `operator`'s episode of phantom `seed`.
fn dataset_of(
    dir: &std::path::Path,
    camera: &CameraConfig,
    record: &nti_sim::EpisodeRecord,
    operator: &str,
    seed: u64,
) -> Dataset {
    let info = DatasetInfo::new(10.0, camera.width, camera.height, "one path");
    let mut writer = DatasetWriter::create(dir, info).unwrap();
    write_episode(&mut writer, record, operator, seed).unwrap();
    Dataset::open(dir).unwrap()
}

#[test]
fn a_recorded_demonstration_becomes_the_observations_the_loop_would_build() {
    let perception = Perception::new(PerceptionConfig::default());
    let camera = CameraConfig::default();
    let mut operator = ScriptedOperator::new(OperatorKind::Novice, SEED);
    let record = record_episode(&short_phantom(), &camera, &mut operator, SEED).unwrap();
    assert!(record.steps.len() >= 3);
    let dir = tempfile::tempdir().unwrap();
    let dataset = dataset_of(dir.path(), &camera, &record, "novice", SEED);
    let training = training_episode(&dataset, 0, &perception).unwrap();
    assert_eq!(training.len(), record.steps.len());
    for (k, step) in record.steps.iter().enumerate() {
        // What the loop builds from this frame and this arm state.
        let frame = step.frame.as_ref().unwrap();
        let observation = Observation {
            image_shape: perception.image_shape(),
            image: perception.perceive(frame).image,
            state: state_vector(&step.pose, &step.ee_force),
        };
        assert_same(&training, k, &observation);
        let action = step.action.to_array().map(|v| v as f32);
        assert_eq!(&training.actions()[3 * k..3 * k + 3], &action, "step {k}");
    }
}

#[test]
fn the_tip_oracle_replays_a_recording_to_the_hidden_state_the_live_phantom_had() {
    use nti::experiment::{tip_oracle_training_episodes, TIP_ORACLE_EXTRA_STATE};
    let perception = Perception::new(PerceptionConfig::default());
    let camera = CameraConfig::default();
    let mut phantom_config = short_phantom();
    phantom_config.control.timeout_s = 4.0;
    let mut operator = ScriptedOperator::new(OperatorKind::Experienced, SEED);
    let record = record_episode(&phantom_config, &camera, &mut operator, SEED).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let dataset = dataset_of(dir.path(), &camera, &record, "experienced", SEED);
    let eps = tip_oracle_training_episodes(&dataset, &[0], &perception, &phantom_config).unwrap();
    let ep = &eps[0];
    assert_eq!(ep.state_dim(), 6 + TIP_ORACLE_EXTRA_STATE);
    // The live phantom, driven by the same operator, read at the same moments.
    let mut live = Phantom::new(phantom_config, SEED).unwrap();
    let mut operator = ScriptedOperator::new(OperatorKind::Experienced, SEED);
    for k in 0..ep.len() {
        let extra = &ep.state(k)[6..];
        assert_eq!(extra[0], live.inserted_length_m() as f32, "step {k}");
        assert_eq!(
            extra[1],
            live.privileged().tip_progress_m as f32,
            "step {k}"
        );
        live.ee_force();
        let increment = operator.act(&live);
        live.step(increment).unwrap();
        live.drain_samples();
    }
    let first = ep.state(0)[6];
    let last = ep.state(ep.len() - 1)[6];
    assert!(
        last > first + 0.01,
        "four seconds of insertion push the tube in: {first} -> {last} m"
    );
    // Another phantom (another seed's anatomy) does not replay: a clear error.
    let other = dataset_of(
        &dir.path().join("other"),
        &camera,
        &record,
        "experienced",
        SEED + 1,
    );
    let e = tip_oracle_training_episodes(&other, &[0], &perception, &phantom_config)
        .map(|eps| eps.len())
        .expect_err("the recording does not replay on another seed's phantom")
        .to_string();
    assert!(e.contains("replay"), "{e}");
}
