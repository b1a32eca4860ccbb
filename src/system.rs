//! The paper's whole system composed from the crates: collect scripted
//! demonstrations on the phantom into a dataset, turn a dataset into policy
//! training episodes, and run one autonomous intubation over the device
//! traits (so the same loop drives the phantom or the hardware).

use crate::perception::{Perceived, Perception};
use crate::safety_layer::{
    Decision, Fault, HaltReason, LinkObservation, Response, Retractor, SafetyLayer,
    SafetyLayerConfig, SettingRange, StepObservation,
};
use crate::Error;
use image::RgbImage;
use nti_core::{Force3, IncrementLimits, PlanarPose, PoseIncrement, ProsthesisSample, Stamped};
use nti_data::{Dataset, DatasetWriter, EpisodeMeta, EpisodeSource, StepValues};
use nti_forces::ForceSource;
use nti_iiwa::Arm;
use nti_policy::{Policy, TrainingEpisode};
use nti_seg::{CoarseSegmenter, FrameSource};
use nti_sim::{
    run_episode, CameraConfig, Controller, EpisodeOptions, EpisodeRecord, OperatorKind,
    PhantomConfig, ScriptedOperator,
};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Run one scripted operator on the phantom (rendering Camera 1 at every
/// control step) and append the episode to `writer`. The episode reaches
/// the dataset only when complete (the writer's temp-and-rename).
pub fn collect_episode(
    writer: &mut DatasetWriter,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    operator: OperatorKind,
    seed: u64,
) -> Result<(EpisodeMeta, EpisodeRecord), Error> {
    let mut op = ScriptedOperator::new(operator, seed);
    let record = record_episode(phantom, camera, &mut op, seed)?;
    let meta = write_episode(writer, &record, operator.name(), seed)?;
    Ok((meta, record))
}

/// Run any controller (a scripted operator, or a person through
/// [`crate::console::HumanOperator`]) on the phantom of episode `seed`,
/// rendering Camera 1 at every control step.
pub fn record_episode(
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    controller: &mut dyn Controller,
    seed: u64,
) -> Result<EpisodeRecord, Error> {
    let options = EpisodeOptions {
        render: true,
        keep_shapes: false,
        camera: *camera,
    };
    Ok(run_episode(phantom, seed, controller, &options)?)
}

/// Append a rendered episode to `writer` under the operator's name. The
/// episode reaches the dataset only when complete (the writer's
/// temp-and-rename).
pub fn write_episode(
    writer: &mut DatasetWriter,
    record: &EpisodeRecord,
    operator: &str,
    seed: u64,
) -> Result<EpisodeMeta, Error> {
    let mut episode = writer.begin_episode(EpisodeSource {
        operator: operator.to_string(),
        seed: Some(seed),
    })?;
    for step in &record.steps {
        let frame = step
            .frame
            .as_ref()
            .ok_or_else(|| Error::Config("phantom episode rendered no frame".into()))?;
        episode.push(
            StepValues {
                time_s: step.time_s,
                pose: step.pose,
                pose6: None,
                ee_force: step.ee_force,
                action: step.action,
                prosthesis: step.prosthesis,
            },
            frame,
        )?;
    }
    let outcome = if record.outcome.success {
        nti_data::Outcome::Success
    } else {
        nti_data::Outcome::Failure
    };
    Ok(episode.finish(outcome)?)
}

/// The policy training episode of dataset episode `position`: every frame
/// through [`Perception`] (the same path as at run time), the state vector
/// `[x, z, θ, Fx, Fy, Fz]` of the end effector (then the tube-shape features
/// when the perception adds them), and the recorded increment
/// `[dx, dz, dθ]` as the action.
pub fn training_episode(
    dataset: &Dataset,
    position: usize,
    perception: &Perception,
) -> Result<TrainingEpisode, Error> {
    let episode = dataset.load_episode(position)?;
    // Each episode starts as a trial does: a tracking prompt from scratch
    // (a copy, so that episodes perceived on other threads do not share it).
    let perception = perception.clone();
    perception.reset();
    let shape = perception.image_shape();
    let n = episode.steps.len();
    let mut images = Vec::with_capacity(n * shape.iter().product::<usize>());
    let state_dim = perception.config().state_dim();
    let mut states = Vec::with_capacity(n * state_dim);
    let mut actions = Vec::with_capacity(n * 3);
    for step in &episode.steps {
        let perceived = perception.perceive(&step.frame);
        let observation =
            perception.observation(&perceived, &step.values.pose, &step.values.ee_force);
        images.extend(observation.image);
        states.extend(observation.state);
        actions.extend(step.values.action.to_array().iter().map(|&v| v as f32));
    }
    Ok(TrainingEpisode::new(
        shape, images, state_dim, states, 3, actions,
    )?)
}

/// Training episodes of several dataset positions, perceived on two threads.
pub fn training_episodes(
    dataset: &Dataset,
    positions: &[usize],
    perception: &Perception,
) -> Result<Vec<TrainingEpisode>, Error> {
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .clamp(1, 4);
    let chunks: Vec<&[usize]> = positions
        .chunks(positions.len().div_ceil(threads).max(1))
        .collect();
    let results: Vec<Result<Vec<TrainingEpisode>, Error>> = std::thread::scope(|s| {
        let handles: Vec<_> = chunks
            .iter()
            .map(|chunk| {
                s.spawn(move || {
                    chunk
                        .iter()
                        .map(|&p| training_episode(dataset, p, perception))
                        .collect()
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|_| Err(Error::Config("a perception thread panicked".into())))
            })
            .collect()
    });
    let mut out = Vec::with_capacity(positions.len());
    for r in results {
        out.extend(r?);
    }
    Ok(out)
}

/// Settings of one autonomous trial. Validated before the trial starts
/// ([`TrialConfig::validate`], also on deserialisation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "TrialConfigFile")]
pub struct TrialConfig {
    /// Give up after this many control steps, in [`TrialConfig::MAX_STEPS`].
    pub max_steps: usize,
    /// Per-step limits applied to the policy's increment before it is sent:
    /// translation in [`TrialConfig::MAX_TRANSLATION_M`], rotation in
    /// [`TrialConfig::MAX_ROTATION_RAD`].
    pub limits: IncrementLimits,
    /// The always-on safety layer.
    pub safety: SafetyLayerConfig,
    /// Nominal control period, seconds (the loop's clock for link ages), in
    /// [`TrialConfig::CONTROL_PERIOD_S`].
    pub control_period_s: f64,
    /// Most force samples drained from the force source per step, in
    /// [`TrialConfig::MAX_FORCE_SAMPLES`].
    pub max_force_samples_per_step: usize,
    /// Pace the loop to the wall clock: each step, and each retraction
    /// step after the first, starts one `control_period_s` after the
    /// previous one. On for hardware (an arm that takes the latest target
    /// at its own cycle would otherwise see only the last of several
    /// back-to-back commands); off for the lock-stepped phantom, where every
    /// command already advances one period (default).
    pub pace_to_wall_clock: bool,
}

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            max_steps: 250,
            limits: IncrementLimits::default(),
            safety: SafetyLayerConfig::default(),
            control_period_s: 0.1,
            max_force_samples_per_step: 256,
            pace_to_wall_clock: false,
        }
    }
}

/// The fields of [`TrialConfig`] as a file holds them, before validation
/// (missing fields take the defaults).
#[derive(Deserialize)]
#[serde(default)]
struct TrialConfigFile {
    max_steps: usize,
    limits: IncrementLimits,
    safety: SafetyLayerConfig,
    control_period_s: f64,
    max_force_samples_per_step: usize,
    pace_to_wall_clock: bool,
}

impl Default for TrialConfigFile {
    fn default() -> Self {
        let d = TrialConfig::default();
        Self {
            max_steps: d.max_steps,
            limits: d.limits,
            safety: d.safety,
            control_period_s: d.control_period_s,
            max_force_samples_per_step: d.max_force_samples_per_step,
            pace_to_wall_clock: d.pace_to_wall_clock,
        }
    }
}

/// Validated on load, like [`SafetyLayerConfig`].
impl TryFrom<TrialConfigFile> for TrialConfig {
    type Error = Error;
    fn try_from(file: TrialConfigFile) -> Result<Self, Self::Error> {
        let config = Self {
            max_steps: file.max_steps,
            limits: file.limits,
            safety: file.safety,
            control_period_s: file.control_period_s,
            max_force_samples_per_step: file.max_force_samples_per_step,
            pace_to_wall_clock: file.pace_to_wall_clock,
        };
        config.validate()?;
        Ok(config)
    }
}

impl TrialConfig {
    /// Range of `max_steps`: [1, 1000000].
    pub const MAX_STEPS: SettingRange = SettingRange::closed(1.0, 1e6, "steps");
    /// Range of `limits.max_translation_m`: (0, 0.01] m per step.
    pub const MAX_TRANSLATION_M: SettingRange = SettingRange::open_closed(0.0, 0.01, "m");
    /// Range of `limits.max_rotation_rad`: (0, 0.1] rad per step.
    pub const MAX_ROTATION_RAD: SettingRange = SettingRange::open_closed(0.0, 0.1, "rad");
    /// Range of `control_period_s`: (0, 1] s.
    pub const CONTROL_PERIOD_S: SettingRange = SettingRange::open_closed(0.0, 1.0, "s");
    /// Range of `max_force_samples_per_step`: [1, 1000000].
    pub const MAX_FORCE_SAMPLES: SettingRange = SettingRange::closed(1.0, 1e6, "samples");

    /// Check every setting, the safety layer's included (its fields named
    /// `safety.…`); the error names the first one out of range.
    pub fn validate(&self) -> Result<(), Error> {
        Self::MAX_STEPS.check_count("max_steps", self.max_steps)?;
        Self::MAX_TRANSLATION_M.check("limits.max_translation_m", self.limits.max_translation_m)?;
        Self::MAX_ROTATION_RAD.check("limits.max_rotation_rad", self.limits.max_rotation_rad)?;
        Self::CONTROL_PERIOD_S.check("control_period_s", self.control_period_s)?;
        Self::MAX_FORCE_SAMPLES.check_count(
            "max_force_samples_per_step",
            self.max_force_samples_per_step,
        )?;
        self.safety.validate().map_err(|e| match e {
            Error::Setting {
                field,
                value,
                range,
            } => Error::Setting {
                field: format!("safety.{field}"),
                value,
                range,
            },
            other => other,
        })
    }
}

/// How a trial ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum TrialEnd {
    /// The judge declared success.
    Success,
    /// The judge declared failure (the reason in words).
    Failure(String),
    /// The safety layer halted, for a limit or a device fault, and put the
    /// arm in the reason's safe state ([`HaltReason::response`]).
    Halted(HaltReason),
    /// `max_steps` passed.
    StepLimit,
}

impl TrialEnd {
    /// Whether the trial succeeded.
    pub fn is_success(&self) -> bool {
        matches!(self, TrialEnd::Success)
    }
}

/// In words, for logs and reports: `success`, `failure: Oesophagus`,
/// `halted by the safety layer: …`, `step limit`.
impl std::fmt::Display for TrialEnd {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Padded as a whole, so `{:<40}` lines up a table of trials.
        let text = match self {
            TrialEnd::Success => "success".to_string(),
            TrialEnd::Failure(r) => format!("failure: {r}"),
            TrialEnd::Halted(r) => format!("halted by the safety layer: {r}"),
            TrialEnd::StepLimit => "step limit".to_string(),
        };
        f.pad(&text)
    }
}

/// How the loop left the arm after a halt.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ArmLeft {
    /// Held where the retraction ended ([`Arm::hold`]).
    Held,
    /// Stopped in place ([`Arm::stop`]: held, further targets refused).
    Stopped,
}

/// One control step of a trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StepLog {
    /// The arm's time at the start of the step, seconds.
    pub time_s: f64,
    /// Measured end-effector pose.
    pub pose: PlanarPose,
    /// Measured end-effector force.
    pub ee_force: Force3,
    /// The increment sent (after clamping; zero when halted).
    pub action: PoseIncrement,
    /// The policy's ensembled confidence.
    pub confidence: f32,
    /// Whether perception found the tube.
    pub tube_found: bool,
    /// Frame in hand to command ready (perception + policy), seconds.
    pub decide_s: f64,
}

/// Everything a trial produced.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialLog {
    /// How it ended.
    pub end: TrialEnd,
    /// One entry per control step that reached the safety check (a step cut
    /// short by a device fault has none).
    pub steps: Vec<StepLog>,
    /// Every prosthesis sample read (for metrics; never a policy input).
    pub samples: Vec<Stamped<ProsthesisSample>>,
    /// Retraction increments executed after a halt.
    pub retract_steps: usize,
    /// Why the retraction ended before its distance, if it did (a check of
    /// [`SafetyLayer::check_retraction`] failed or a device erred); the arm
    /// was then stopped where it was.
    pub retract_aborted: Option<HaltReason>,
    /// How the arm was left after a halt; `None` when the trial ended
    /// without one (the judge, or the step limit).
    pub arm_left: Option<ArmLeft>,
    /// Wall-clock time from the halt's detection to the first safe-state
    /// command (stop, hold, or the first retraction step, which takes the
    /// target back behind the last one sent), seconds.
    pub halt_to_command_s: Option<f64>,
    /// Errors of the safe-state commands themselves and of the force reads
    /// after them, in words (the arm may not have obeyed).
    pub safe_state_errors: Vec<String>,
}

/// Called after every command: `Some(Ok(()))` ends the trial in success,
/// `Some(Err(reason))` in failure, `None` goes on. On the phantom this is
/// `nti_sim::termination`; on hardware, the operator's verdict.
pub type Judge<'a> = dyn FnMut() -> Option<Result<(), String>> + 'a;

/// Called once per step with the log entry, the frame and the step's
/// [`StepDetail`] (for live progress, overlay pictures and recordings).
pub type StepHook<'a> = dyn FnMut(&StepLog, &RgbImage, &StepDetail<'_>) + 'a;

/// What a control step saw and decided beyond its [`StepLog`], for the
/// [`StepHook`]: perception's result, the safety layer's verdict, the chunk
/// behind the action and the latest prosthesis sample.
#[derive(Debug, Clone, Copy)]
pub struct StepDetail<'a> {
    /// What perception made of the frame.
    pub perceived: &'a Perceived,
    /// `[C, H, W]` of the policy's image ([`Perception::image_shape`]);
    /// `perceived.image` is its one `H × W` channel.
    pub image_shape: [usize; 3],
    /// The safety layer's verdict on the step.
    pub verdict: &'a Decision,
    /// The chunk the policy predicted at this step ([`Policy::last_chunk`]).
    pub chunk: Option<&'a nti_policy::ChunkPrediction>,
    /// The newest prosthesis sample read before the step (never a policy
    /// input).
    pub prosthesis: Option<&'a Stamped<ProsthesisSample>>,
}

/// The three devices of an autonomous trial behind their traits: the
/// phantom's ([`run_phantom_trial`]) or the hardware's
/// ([`crate::hardware::HardwareDevices`]).
pub struct Devices<'a> {
    /// The arm.
    pub arm: &'a mut dyn Arm,
    /// Camera 1.
    pub camera: &'a mut dyn FrameSource,
    /// The prosthesis force monitor ([`crate::hardware::NoProsthesis`] on
    /// a setup without one).
    pub forces: &'a mut dyn ForceSource,
}

/// What one control step starts from: the frame in hand and the arm's state
/// read before it.
#[derive(Debug, Clone, Copy)]
pub struct ControlInput<'a> {
    /// The Camera-1 frame.
    pub frame: &'a RgbImage,
    /// Measured end-effector pose.
    pub pose: PlanarPose,
    /// Measured end-effector force.
    pub ee_force: Force3,
    /// The pose last commanded: the step's target is this pose moved by the
    /// step's increment.
    pub commanded_pose: PlanarPose,
    /// Age of the arm state on the loop's clock, seconds.
    pub state_age_s: f64,
}

/// Wall-clock times of one control step's stages, seconds.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepTiming {
    /// Segmentation and tube tracking.
    pub perception_s: f64,
    /// The policy (chunk prediction, confidence, ensemble).
    pub policy_s: f64,
    /// Frame in hand to the policy's action ([`StepLog::decide_s`]).
    pub decide_s: f64,
    /// Frame in hand to the command ready (the safety check and the target
    /// included).
    pub total_s: f64,
}

/// What one control step decided.
#[derive(Debug, Clone)]
pub struct ControlDecision {
    /// What perception made of the frame.
    pub perceived: Perceived,
    /// The policy's ensembled confidence.
    pub confidence: f32,
    /// The safety layer's verdict on the step.
    pub verdict: Decision,
    /// The increment to send: the policy's action clamped to the limits,
    /// zero when the verdict is a halt.
    pub increment: PoseIncrement,
    /// The target to command: `commanded_pose` moved by `increment`.
    pub target: PlanarPose,
    /// How long the stages took.
    pub timing: StepTiming,
}

/// One control step, frame in hand to command ready: perceive the frame,
/// build the observation, ask the policy, let the safety layer judge the
/// step, clamp the action and compose the target. The autonomous loop
/// ([`run_autonomous_trial`]) and the step benchmark
/// ([`crate::benchmark`]) both run this function.
///
/// A panic in perception or in the policy, a policy error and a non-finite
/// action or confidence are faults: `Err` with the [`HaltReason`] the layer
/// recorded, before any verdict. A verdict of [`Decision::Halt`] comes with
/// a zero increment; the caller must not command it.
pub fn control_step<S: CoarseSegmenter>(
    input: &ControlInput<'_>,
    perception: &Perception<S>,
    policy: &mut dyn Policy,
    layer: &mut SafetyLayer,
    limits: &IncrementLimits,
) -> Result<ControlDecision, HaltReason> {
    let started = Instant::now();
    let perceived = unwind_as_error("perception", || perception.perceive(input.frame))
        .map_err(|why| layer.fault(Fault::Camera(why)))?;
    let perceived_at = Instant::now();
    let observation = perception.observation(&perceived, &input.pose, &input.ee_force);
    let act = match unwind_as_error("the policy", || policy.act(&observation)) {
        Ok(Ok(a)) => a,
        Ok(Err(e)) => return Err(layer.fault(Fault::Policy(e.to_string()))),
        Err(why) => return Err(layer.fault(Fault::Policy(why))),
    };
    if !(act.action.iter().all(|v| v.is_finite()) && act.confidence.is_finite()) {
        let why = format!(
            "non-finite output: action {:?}, confidence {}",
            act.action, act.confidence
        );
        return Err(layer.fault(Fault::Policy(why)));
    }
    let decided = Instant::now();
    let verdict = layer.check(&StepObservation {
        ee_force: input.ee_force,
        confidence: Some(f64::from(act.confidence)),
        tube_found: perceived.tube_found(),
        state_age_s: input.state_age_s,
    });
    let increment = match verdict {
        Decision::Continue => policy_increment(&act.action).clamped(limits),
        Decision::Halt(_) => PoseIncrement::ZERO,
    };
    let target = input.commanded_pose.compose(&increment);
    let timing = StepTiming {
        perception_s: (perceived_at - started).as_secs_f64(),
        policy_s: (decided - perceived_at).as_secs_f64(),
        decide_s: (decided - started).as_secs_f64(),
        total_s: started.elapsed().as_secs_f64(),
    };
    Ok(ControlDecision {
        perceived,
        confidence: act.confidence,
        verdict,
        increment,
        target,
        timing,
    })
}

/// One autonomous intubation: per control step read the arm, check that its
/// state and the prosthesis forces are fresh, grab a frame, run the
/// [`control_step`] (perceive, ask the policy, let the safety layer
/// decide), command the arm, drain the force source, and ask the judge.
///
/// Every fault ends in a safe state: a safety limit, and any error of the
/// arm's state, a command, the camera, the policy (a non-finite action or
/// confidence included) or the force source, goes through the
/// [`SafetyLayer`] as a [`HaltReason`], and the arm goes straight to that
/// reason's [`Response`]: stopped in place, or retracted along the executed
/// path (every step checked by [`SafetyLayer::check_retraction`]) and
/// held. The trial then ends [`TrialEnd::Halted`] with the reason. Only a
/// configuration that fails [`TrialConfig::validate`] is an `Err`, before
/// anything moves.
pub fn run_autonomous_trial(
    devices: Devices<'_>,
    policy: &mut dyn Policy,
    perception: &Perception,
    config: &TrialConfig,
    judge: &mut Judge<'_>,
    on_step: &mut StepHook<'_>,
) -> Result<TrialLog, Error> {
    config.validate()?;
    let Devices {
        arm,
        camera,
        forces,
    } = devices;
    let mut layer = SafetyLayer::new(config.safety)?;
    policy.reset();
    perception.reset();
    let mut retractor = Retractor::new(config.safety.retract_distance_m, config.limits);
    let mut steps = Vec::new();
    let mut samples: Vec<Stamped<ProsthesisSample>> = Vec::new();
    let mut clock = LoopClock::default();
    let mut pacer = Pacer::new(config);
    let max_samples = config.max_force_samples_per_step;
    let mut end = TrialEnd::StepLimit;
    let halt: Option<HaltReason> = 'trial: {
        match drain_forces(forces, &mut samples, max_samples) {
            Ok(n) => clock.forces_read(n),
            Err(e) => break 'trial Some(layer.fault(Fault::ForceSource(e.to_string()))),
        }
        for _ in 0..config.max_steps {
            pacer.wait();
            let state = match arm.state() {
                Ok(s) => s,
                Err(e) => break 'trial Some(layer.fault(Fault::ArmState(e.to_string()))),
            };
            let state_age_s = clock.state_age_s(state.time_s);
            // Stale links and a failed force sensor halt before the slow
            // part of the step.
            if let Decision::Halt(r) = layer.check_links(&LinkObservation {
                ee_force: state.ee_force,
                state_age_s,
                prosthesis_age_s: Some(clock.prosthesis_age_s()),
            }) {
                break 'trial Some(r);
            }
            let frame = match unwind_as_error("the camera", || camera.next_frame()) {
                Ok(Ok(Some(f))) => f,
                Ok(Ok(None)) => {
                    let why = "the camera stopped delivering frames".to_string();
                    break 'trial Some(layer.fault(Fault::Camera(why)));
                }
                Ok(Err(e)) => break 'trial Some(layer.fault(Fault::Camera(e.to_string()))),
                Err(why) => break 'trial Some(layer.fault(Fault::Camera(why))),
            };
            let input = ControlInput {
                frame: &frame.value,
                pose: state.pose,
                ee_force: state.ee_force,
                commanded_pose: state.commanded_pose,
                state_age_s,
            };
            let step = match control_step(&input, perception, policy, &mut layer, &config.limits) {
                Ok(step) => step,
                Err(r) => break 'trial Some(r),
            };
            let log = StepLog {
                time_s: frame.time_s,
                pose: state.pose,
                ee_force: state.ee_force,
                action: step.increment,
                confidence: step.confidence,
                tube_found: step.perceived.tube_found(),
                decide_s: step.timing.decide_s,
            };
            let detail = StepDetail {
                perceived: &step.perceived,
                image_shape: perception.image_shape(),
                verdict: &step.verdict,
                chunk: policy.last_chunk(),
                prosthesis: samples.last(),
            };
            on_step(&log, &frame.value, &detail);
            steps.push(log);
            if let Decision::Halt(r) = step.verdict {
                break 'trial Some(r);
            }
            if let Err(e) = arm.command(step.target) {
                break 'trial Some(layer.fault(Fault::Command(e.to_string())));
            }
            retractor.record(step.increment);
            clock.tick(config.control_period_s);
            match drain_forces(forces, &mut samples, max_samples) {
                Ok(n) => clock.forces_read(n),
                Err(e) => break 'trial Some(layer.fault(Fault::ForceSource(e.to_string()))),
            }
            match judge() {
                Some(Ok(())) => {
                    end = TrialEnd::Success;
                    break;
                }
                Some(Err(reason)) => {
                    end = TrialEnd::Failure(reason);
                    break;
                }
                None => {}
            }
        }
        None
    };
    let mut log = TrialLog {
        end,
        steps,
        samples,
        retract_steps: 0,
        retract_aborted: None,
        arm_left: None,
        halt_to_command_s: None,
        safe_state_errors: Vec::new(),
    };
    if let Some(reason) = halt {
        // A failed or stale prosthesis is not read again: the way out is
        // then checked on the arm's own state and force.
        let prosthesis_failed = matches!(
            reason,
            HaltReason::StaleProsthesis { .. } | HaltReason::Fault(Fault::ForceSource(_))
        );
        let mut devices = SafeStateDevices {
            arm,
            forces: (!prosthesis_failed).then_some(forces),
            samples: &mut log.samples,
            clock: &mut clock,
            max_samples,
            control_period_s: config.control_period_s,
            pacer: &mut pacer,
        };
        let safe = devices.go_to_safe_state(&reason, &layer, &mut retractor);
        log.retract_steps = safe.retract_steps;
        log.retract_aborted = safe.retract_aborted;
        log.arm_left = Some(safe.arm_left);
        log.halt_to_command_s = Some(safe.halt_to_command_s);
        log.safe_state_errors = safe.errors;
        log.end = TrialEnd::Halted(reason);
    }
    Ok(log)
}

/// The loop's own clock (nominal control periods, so the lock-stepped
/// phantom and the hardware age links alike) and how fresh the arm's state
/// and the prosthesis forces are on it.
#[derive(Debug, Clone, Copy, Default)]
struct LoopClock {
    now_s: f64,
    /// The arm state's own time and the loop time when it last changed.
    state_changed: Option<(f64, f64)>,
    /// Loop time of the last new prosthesis sample (the trial's start
    /// before any arrived).
    forces_arrived_s: f64,
}

impl LoopClock {
    fn tick(&mut self, period_s: f64) {
        self.now_s += period_s;
    }

    /// Age of an arm state stamped `time_s`: zero when its time changed,
    /// otherwise the loop time since it last did.
    fn state_age_s(&mut self, time_s: f64) -> f64 {
        match self.state_changed {
            Some((t, since)) if time_s == t => self.now_s - since,
            _ => {
                self.state_changed = Some((time_s, self.now_s));
                0.0
            }
        }
    }

    fn forces_read(&mut self, new_samples: usize) {
        if new_samples > 0 {
            self.forces_arrived_s = self.now_s;
        }
    }

    fn prosthesis_age_s(&self) -> f64 {
        self.now_s - self.forces_arrived_s
    }
}

/// Sleeps so that consecutive steps start one control period apart (when
/// [`TrialConfig::pace_to_wall_clock`] is on; otherwise never).
#[derive(Debug)]
struct Pacer {
    period: Option<std::time::Duration>,
    next: Option<Instant>,
}

impl Pacer {
    fn new(config: &TrialConfig) -> Self {
        Self {
            period: config
                .pace_to_wall_clock
                .then(|| std::time::Duration::from_secs_f64(config.control_period_s)),
            next: None,
        }
    }

    /// The next `wait` returns at once.
    fn restart(&mut self) {
        self.next = None;
    }

    /// Wait for the start of the next period (at once the first time).
    fn wait(&mut self) {
        let Some(period) = self.period else { return };
        let now = Instant::now();
        if let Some(next) = self.next {
            if next > now {
                std::thread::sleep(next - now);
            }
        }
        // A late step starts the next period from now, never a burst.
        self.next = Some(self.next.map_or(now, |n| n.max(now)) + period);
    }
}

/// What [`SafeStateDevices::go_to_safe_state`] did.
struct SafeState {
    retract_steps: usize,
    retract_aborted: Option<HaltReason>,
    arm_left: ArmLeft,
    halt_to_command_s: f64,
    errors: Vec<String>,
}

/// The devices a halted loop still drives.
struct SafeStateDevices<'a, 'b> {
    arm: &'a mut dyn Arm,
    /// `None` once the prosthesis itself failed.
    forces: Option<&'a mut dyn ForceSource>,
    samples: &'b mut Vec<Stamped<ProsthesisSample>>,
    clock: &'b mut LoopClock,
    max_samples: usize,
    control_period_s: f64,
    pacer: &'b mut Pacer,
}

impl SafeStateDevices<'_, '_> {
    /// Put the arm in the safe state of `reason`, at once: stop in place,
    /// or retract (each step checked like any motion; a failed check or a
    /// device error stops the arm where it is) and hold.
    fn go_to_safe_state(
        &mut self,
        reason: &HaltReason,
        layer: &SafetyLayer,
        retractor: &mut Retractor,
    ) -> SafeState {
        let detected = Instant::now();
        let mut safe = SafeState {
            retract_steps: 0,
            retract_aborted: None,
            arm_left: ArmLeft::Stopped,
            halt_to_command_s: 0.0,
            errors: Vec::new(),
        };
        let mut first_command_s = None;
        if reason.response() == Response::RetractAndHold {
            // The first retraction step goes at once; the rest are paced.
            self.pacer.restart();
            while let Some(step) = retractor.next_retract_step() {
                self.pacer.wait();
                if let Err(r) = self.retraction_step(step, layer, detected, &mut first_command_s) {
                    safe.retract_aborted = Some(r);
                    break;
                }
                safe.retract_steps += 1;
            }
        }
        safe.halt_to_command_s =
            first_command_s.unwrap_or_else(|| detected.elapsed().as_secs_f64());
        let retracted =
            reason.response() == Response::RetractAndHold && safe.retract_aborted.is_none();
        if retracted {
            // Let the last retraction step reach the arm before holding.
            self.pacer.wait();
            match self.arm.hold() {
                Ok(()) => safe.arm_left = ArmLeft::Held,
                Err(e) => safe.errors.push(format!("hold: {e}")),
            }
        }
        if safe.arm_left == ArmLeft::Stopped {
            if let Err(e) = self.arm.stop() {
                safe.errors.push(format!("stop: {e}"));
            }
        }
        if let Some(forces) = self.forces.as_deref_mut() {
            if let Err(e) = drain_forces(forces, self.samples, self.max_samples) {
                safe.errors.push(format!("force source: {e}"));
            }
        }
        safe
    }

    /// One retraction step: read the arm, check, command, read the forces.
    fn retraction_step(
        &mut self,
        step: PoseIncrement,
        layer: &SafetyLayer,
        detected: Instant,
        first_command_s: &mut Option<f64>,
    ) -> Result<(), HaltReason> {
        let state = self
            .arm
            .state()
            .map_err(|e| HaltReason::Fault(Fault::ArmState(e.to_string())))?;
        layer.check_retraction(&LinkObservation {
            ee_force: state.ee_force,
            state_age_s: self.clock.state_age_s(state.time_s),
            prosthesis_age_s: self.forces.is_some().then(|| self.clock.prosthesis_age_s()),
        })?;
        let target = state.commanded_pose.compose(&step);
        if !target.is_finite() {
            let why = format!("retraction target {target:?} is not finite");
            return Err(HaltReason::Fault(Fault::Command(why)));
        }
        first_command_s.get_or_insert_with(|| detected.elapsed().as_secs_f64());
        self.arm
            .command(target)
            .map_err(|e| HaltReason::Fault(Fault::Command(e.to_string())))?;
        self.clock.tick(self.control_period_s);
        if let Some(forces) = self.forces.as_deref_mut() {
            let n = drain_forces(forces, self.samples, self.max_samples)
                .map_err(|e| HaltReason::Fault(Fault::ForceSource(e.to_string())))?;
            self.clock.forces_read(n);
        }
        Ok(())
    }
}

/// Run `f`; a panic inside it (a bug in a device driver or a model) becomes
/// an error in words, so that the loop can still put the arm in a safe
/// state. The device is not used again after it.
fn unwind_as_error<T>(what: &str, f: impl FnOnce() -> T) -> Result<T, String> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(f)).map_err(|payload| {
        let message = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".to_string());
        format!("{what} panicked: {message}")
    })
}

/// The policy's action `[dx, dz, dθ]` (metres, radians) as an increment;
/// missing components are zero. Not yet clamped.
pub fn policy_increment(action: &[f32]) -> PoseIncrement {
    let component = |i: usize| f64::from(action.get(i).copied().unwrap_or(0.0));
    PoseIncrement::new(component(0), component(1), component(2))
}

/// Read the samples that arrived since the last call: stop at the end of
/// the source, at a sample that is not newer than the last one kept (a
/// polled source repeating its latest reading), or after `max` samples.
/// Returns how many were new.
fn drain_forces(
    forces: &mut dyn ForceSource,
    samples: &mut Vec<Stamped<ProsthesisSample>>,
    max: usize,
) -> Result<usize, nti_forces::ForceError> {
    let mut n = 0;
    for _ in 0..max {
        let read = unwind_as_error("the force source", || forces.read_sample())
            .map_err(nti_forces::ForceError::Source)?;
        match read? {
            None => break,
            Some(s) => {
                if samples.last().is_some_and(|l| s.time_s <= l.time_s) {
                    break;
                }
                samples.push(s);
                n += 1;
            }
        }
    }
    Ok(n)
}

/// One autonomous trial on a fresh phantom of episode `seed`: the phantom's
/// arm, camera and force sensor behind the device traits, and
/// [`nti_sim::termination`] as the judge (success in the trachea; failure in
/// the oesophagus, by timeout, by the phantom's force abort or a solver
/// failure).
pub fn run_phantom_trial(
    policy: &mut dyn Policy,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seed: u64,
    config: &TrialConfig,
    on_step: &mut StepHook<'_>,
) -> Result<TrialLog, Error> {
    let shared = nti_sim::share(nti_sim::Phantom::new(*phantom, seed)?);
    run_shared_phantom_trial(shared, policy, perception, camera, config, on_step)
}

/// [`run_phantom_trial`] on a phantom the caller already holds (to read its privileged
/// state from a policy wrapper, for instance): its arm, camera and force sensor behind
/// the device traits, and [`nti_sim::termination`] as the judge.
pub fn run_shared_phantom_trial(
    shared: nti_sim::SharedPhantom,
    policy: &mut dyn Policy,
    perception: &Perception,
    camera: &CameraConfig,
    config: &TrialConfig,
    on_step: &mut StepHook<'_>,
) -> Result<TrialLog, Error> {
    let mut arm = nti_sim::PhantomArm::new(shared.clone());
    let mut cam = nti_sim::PhantomCamera::new(shared.clone(), *camera);
    let mut forces = nti_sim::PhantomForceSensor::new(shared.clone());
    let mut judge =
        || nti_sim::termination(&shared.borrow()).map(|r| r.map_err(|m| format!("{m:?}")));
    let devices = Devices {
        arm: &mut arm,
        camera: &mut cam,
        forces: &mut forces,
    };
    run_autonomous_trial(devices, policy, perception, config, &mut judge, on_step)
}

/// The shipped small RACCT checkpoint, `testdata/models/racct-small` of this
/// crate (regenerated by `scripts/make_shipped_model.sh`).
pub fn shipped_checkpoint() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/models/racct-small")
}

/// The force metrics of a trial's prosthesis trace (paper defaults), when
/// it has at least one sample.
pub fn trial_metrics(log: &TrialLog) -> Option<nti_forces::TraceMetrics> {
    nti_forces::ForceTrace::from_samples(&log.samples)
        .ok()
        .map(|t| t.metrics(&nti_forces::MetricsConfig::default()))
}

/// The `q`-quantile (0..=1) of `values` by nearest rank; NaN when empty.
pub fn quantile(values: &[f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let rank = ((q.clamp(0.0, 1.0) * v.len() as f64).ceil() as usize).clamp(1, v.len());
    v[rank - 1]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::PerceptionConfig;
    use nti_policy::{Observation, PolicyAction, PolicyError};

    /// A policy that answers every observation with one action.
    struct Fixed(Vec<f32>, f32);

    impl Policy for Fixed {
        fn reset(&mut self) {}
        fn act(&mut self, _: &Observation) -> Result<PolicyAction, PolicyError> {
            Ok(PolicyAction {
                action: self.0.clone(),
                confidence: self.1,
            })
        }
    }

    fn input(frame: &RgbImage) -> ControlInput<'_> {
        ControlInput {
            frame,
            pose: PlanarPose::new(0.5, 0.3, 0.0),
            ee_force: Force3::new(0.5, 0.0, 0.0),
            commanded_pose: PlanarPose::new(0.5, 0.31, 0.0),
            state_age_s: 0.0,
        }
    }

    #[test]
    fn a_step_the_layer_lets_through_sends_the_clamped_action_from_the_commanded_pose() {
        let frame = RgbImage::from_pixel(64, 48, image::Rgb([20, 20, 20]));
        let perception = Perception::new(PerceptionConfig::default());
        let mut layer = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        let limits = IncrementLimits::default();
        let mut policy = Fixed(vec![1.0, -0.0005, 0.0], 0.5);
        let step = control_step(
            &input(&frame),
            &perception,
            &mut policy,
            &mut layer,
            &limits,
        )
        .unwrap();
        assert_eq!(step.verdict, Decision::Continue);
        let expected = policy_increment(&[1.0, -0.0005, 0.0]).clamped(&limits);
        assert_eq!(
            expected.dx_m, limits.max_translation_m,
            "the action was clamped"
        );
        assert_eq!(step.increment, expected);
        assert_eq!(
            step.target,
            PlanarPose::new(0.5, 0.31, 0.0).compose(&expected)
        );
        assert!(!step.perceived.tube_found());
        assert!(step.timing.decide_s <= step.timing.total_s);
    }

    #[test]
    fn a_step_the_layer_halts_sends_nothing() {
        let frame = RgbImage::from_pixel(64, 48, image::Rgb([20, 20, 20]));
        let perception = Perception::new(PerceptionConfig::default());
        let mut layer = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        let limits = IncrementLimits::default();
        let mut policy = Fixed(vec![0.001, 0.0, 0.0], 0.5);
        let mut at = input(&frame);
        at.ee_force = Force3::new(9.5, 0.0, 0.0);
        let step = control_step(&at, &perception, &mut policy, &mut layer, &limits).unwrap();
        assert!(
            matches!(step.verdict, Decision::Halt(_)),
            "{:?}",
            step.verdict
        );
        assert_eq!(step.increment, PoseIncrement::ZERO);
        assert_eq!(step.target, at.commanded_pose);
    }

    #[test]
    fn a_non_finite_action_is_a_policy_fault_before_any_verdict() {
        let frame = RgbImage::from_pixel(64, 48, image::Rgb([20, 20, 20]));
        let perception = Perception::new(PerceptionConfig::default());
        let mut layer = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        let mut policy = Fixed(vec![f32::NAN, 0.0, 0.0], 0.5);
        let reason = control_step(
            &input(&frame),
            &perception,
            &mut policy,
            &mut layer,
            &IncrementLimits::default(),
        )
        .unwrap_err();
        assert!(
            matches!(&reason, HaltReason::Fault(Fault::Policy(why)) if why.contains("non-finite")),
            "{reason:?}"
        );
    }

    #[test]
    fn a_trial_end_reads_as_words_and_pads_as_a_whole() {
        assert_eq!(TrialEnd::Success.to_string(), "success");
        assert_eq!(
            TrialEnd::Failure("Oesophagus".into()).to_string(),
            "failure: Oesophagus"
        );
        assert_eq!(format!("{:<12}|", TrialEnd::StepLimit), "step limit  |");
        assert_eq!(format!("{:>9}", TrialEnd::Success), "  success");
    }
}
