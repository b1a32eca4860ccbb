//! The paper's whole system composed from the crates: collect scripted
//! demonstrations on the phantom into a dataset, turn a dataset into policy
//! training episodes, and run one autonomous intubation over the device
//! traits (so the same loop drives the phantom or the hardware).

use crate::perception::{state_vector, Perceived, Perception};
use crate::safety_layer::{
    Decision, HaltReason, Retractor, SafetyLayer, SafetyLayerConfig, StepObservation,
};
use crate::Error;
use image::RgbImage;
use nti_core::{Force3, IncrementLimits, PlanarPose, PoseIncrement, ProsthesisSample, Stamped};
use nti_data::{Dataset, DatasetWriter, EpisodeMeta, EpisodeSource, StepValues};
use nti_forces::ForceSource;
use nti_iiwa::Arm;
use nti_policy::{Observation, Policy, TrainingEpisode};
use nti_seg::FrameSource;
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
/// `[x, z, θ, Fx, Fy, Fz]` of the end effector, and the recorded increment
/// `[dx, dz, dθ]` as the action.
pub fn training_episode(
    dataset: &Dataset,
    position: usize,
    perception: &Perception,
) -> Result<TrainingEpisode, Error> {
    let episode = dataset.load_episode(position)?;
    let shape = perception.image_shape();
    let n = episode.steps.len();
    let mut images = Vec::with_capacity(n * shape.iter().product::<usize>());
    let mut states = Vec::with_capacity(n * 6);
    let mut actions = Vec::with_capacity(n * 3);
    for step in &episode.steps {
        images.extend(perception.perceive(&step.frame).image);
        states.extend(state_vector(&step.values.pose, &step.values.ee_force));
        actions.extend(step.values.action.to_array().iter().map(|&v| v as f32));
    }
    Ok(TrainingEpisode::new(shape, images, 6, states, 3, actions)?)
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

/// Settings of one autonomous trial.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrialConfig {
    /// Give up after this many control steps.
    pub max_steps: usize,
    /// Per-step limits applied to the policy's increment before it is sent.
    pub limits: IncrementLimits,
    /// The always-on safety layer.
    pub safety: SafetyLayerConfig,
    /// Nominal control period, seconds (the loop's clock for link ages).
    pub control_period_s: f64,
    /// Most force samples drained from the force source per step.
    pub max_force_samples_per_step: usize,
}

impl Default for TrialConfig {
    fn default() -> Self {
        Self {
            max_steps: 250,
            limits: IncrementLimits::default(),
            safety: SafetyLayerConfig::default(),
            control_period_s: 0.1,
            max_force_samples_per_step: 256,
        }
    }
}

/// How a trial ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum TrialEnd {
    /// The judge declared success.
    Success,
    /// The judge declared failure (the reason in words).
    Failure(String),
    /// The safety layer halted (and retracted, unless the link stalled).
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
    /// One entry per control step.
    pub steps: Vec<StepLog>,
    /// Every prosthesis sample read (for metrics; never a policy input).
    pub samples: Vec<Stamped<ProsthesisSample>>,
    /// Retraction increments executed after a halt.
    pub retract_steps: usize,
}

/// Called after every command: `Some(Ok(()))` ends the trial in success,
/// `Some(Err(reason))` in failure, `None` goes on. On the phantom this is
/// `nti_sim::termination`; on hardware, the operator's verdict.
pub type Judge<'a> = dyn FnMut() -> Option<Result<(), String>> + 'a;

/// Called once per step with the log entry, the frame and what perception
/// made of it (for live progress and overlay pictures).
pub type StepHook<'a> = dyn FnMut(&StepLog, &RgbImage, &Perceived) + 'a;

/// One autonomous intubation: per control step read the arm, grab a frame,
/// perceive, ask the policy, let the safety layer decide, command the arm,
/// drain the force source, and ask the judge. On a halt the executed path
/// is retracted (unless the robot link itself stalled) and the arm held.
#[allow(clippy::too_many_arguments)]
pub fn run_autonomous_trial(
    arm: &mut dyn Arm,
    camera: &mut dyn FrameSource,
    forces: &mut dyn ForceSource,
    policy: &mut dyn Policy,
    perception: &Perception,
    config: &TrialConfig,
    judge: &mut Judge<'_>,
    on_step: &mut StepHook<'_>,
) -> Result<TrialLog, Error> {
    policy.reset();
    let mut layer = SafetyLayer::new(config.safety);
    let mut retractor = Retractor::new(config.safety.retract_distance_m, config.limits);
    let mut steps = Vec::new();
    let mut samples: Vec<Stamped<ProsthesisSample>> = Vec::new();
    drain_forces(forces, &mut samples, config.max_force_samples_per_step)?;
    // The loop's own clock, for the age of the arm's state.
    let mut loop_time_s = 0.0;
    let mut last_state_time: Option<(f64, f64)> = None; // (state time, loop time when it changed)
    let mut end = TrialEnd::StepLimit;
    for _ in 0..config.max_steps {
        let state = arm.state();
        let (state, state_age_s) = match state {
            Ok(s) => {
                let age = match last_state_time {
                    Some((t, since)) if s.time_s == t => loop_time_s - since,
                    _ => {
                        last_state_time = Some((s.time_s, loop_time_s));
                        0.0
                    }
                };
                (Some(s), age)
            }
            Err(_) => (None, f64::INFINITY),
        };
        let Some(frame) = camera.next_frame()? else {
            end = TrialEnd::Failure("the camera stopped delivering frames".into());
            break;
        };
        let started = Instant::now();
        let perceived = perception.perceive(&frame.value);
        let (pose, ee_force, commanded) = state.map_or(
            (PlanarPose::default(), Force3::ZERO, PlanarPose::default()),
            |s| (s.pose, s.ee_force, s.commanded_pose),
        );
        let observation = Observation {
            image_shape: perception.image_shape(),
            image: perceived.image.clone(),
            state: state_vector(&pose, &ee_force),
        };
        let act = policy.act(&observation)?;
        let decide_s = started.elapsed().as_secs_f64();
        let check = StepObservation {
            ee_force,
            confidence: Some(f64::from(act.confidence)),
            tube_found: perceived.tube_found(),
            state_age_s,
        };
        let decision = layer.check(&check);
        let increment = match decision {
            Decision::Continue => policy_increment(&act.action).clamped(&config.limits),
            Decision::Halt(_) => PoseIncrement::ZERO,
        };
        let log = StepLog {
            time_s: frame.time_s,
            pose,
            ee_force,
            action: increment,
            confidence: act.confidence,
            tube_found: perceived.tube_found(),
            decide_s,
        };
        on_step(&log, &frame.value, &perceived);
        steps.push(log);
        if let Decision::Halt(reason) = decision {
            let retract_steps = if matches!(reason, HaltReason::StalledLink { .. }) {
                let _ = arm.stop();
                0
            } else {
                retract(arm, &mut retractor, forces, &mut samples, config)?
            };
            return Ok(TrialLog {
                end: TrialEnd::Halted(reason),
                steps,
                samples,
                retract_steps,
            });
        }
        if let Err(e) = arm.command(commanded.compose(&increment)) {
            end = TrialEnd::Failure(format!("the arm refused the command: {e}"));
            drain_forces(forces, &mut samples, config.max_force_samples_per_step)?;
            break;
        }
        retractor.record(increment);
        loop_time_s += config.control_period_s;
        drain_forces(forces, &mut samples, config.max_force_samples_per_step)?;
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
    Ok(TrialLog {
        end,
        steps,
        samples,
        retract_steps: 0,
    })
}

fn retract(
    arm: &mut dyn Arm,
    retractor: &mut Retractor,
    forces: &mut dyn ForceSource,
    samples: &mut Vec<Stamped<ProsthesisSample>>,
    config: &TrialConfig,
) -> Result<usize, Error> {
    let mut n = 0;
    while let Some(step) = retractor.next_retract_step() {
        let Ok(state) = arm.state() else { break };
        if arm.command(state.commanded_pose.compose(&step)).is_err() {
            break;
        }
        drain_forces(forces, samples, config.max_force_samples_per_step)?;
        n += 1;
    }
    let _ = arm.hold();
    drain_forces(forces, samples, config.max_force_samples_per_step)?;
    Ok(n)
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
fn drain_forces(
    forces: &mut dyn ForceSource,
    samples: &mut Vec<Stamped<ProsthesisSample>>,
    max: usize,
) -> Result<(), Error> {
    for _ in 0..max {
        match forces.read_sample()? {
            None => break,
            Some(s) => {
                if samples.last().is_some_and(|l| s.time_s <= l.time_s) {
                    break;
                }
                samples.push(s);
            }
        }
    }
    Ok(())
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
    let mut arm = nti_sim::PhantomArm::new(shared.clone());
    let mut cam = nti_sim::PhantomCamera::new(shared.clone(), *camera);
    let mut forces = nti_sim::PhantomForceSensor::new(shared.clone());
    let mut judge =
        || nti_sim::termination(&shared.borrow()).map(|r| r.map_err(|m| format!("{m:?}")));
    run_autonomous_trial(
        &mut arm,
        &mut cam,
        &mut forces,
        policy,
        perception,
        config,
        &mut judge,
        on_step,
    )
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
