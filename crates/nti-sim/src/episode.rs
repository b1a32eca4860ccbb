//! Episodes: run a controller on the phantom until success or failure, and
//! record what a dataset needs (per step: frame, planar pose, end-effector
//! force, prosthesis sample, action) plus the outcome and its assessment.

use crate::airway::Region;
use crate::operator::Controller;
use crate::phantom::{Phantom, PhantomConfig};
use crate::render::{Camera, CameraConfig};
use crate::SimError;
use image::{GrayImage, RgbImage};
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample, Stamped};
use nti_forces::{assess_samples, Assessment, MetricsConfig, SafetyThresholds, TraceMetrics};
use serde::{Deserialize, Serialize};

/// Why an episode ended without success.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FailureMode {
    /// The tip went down the oesophagus.
    Oesophagus,
    /// The time limit passed.
    Timeout,
    /// A prosthesis channel passed the hard abort force.
    ForceAbort,
    /// The rod solver did not converge.
    SolverFailure,
}

/// How an episode ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOutcome {
    /// Tip at least `success_depth_m` past the glottis inside the trachea.
    pub success: bool,
    /// The failure, when not a success.
    pub failure: Option<FailureMode>,
    /// Episode length, seconds.
    pub duration_s: f64,
    /// Force metrics of the prosthesis trace (nti-forces, paper defaults).
    pub metrics: TraceMetrics,
    /// Safety and training-filter verdict (nti-forces, paper thresholds).
    pub assessment: Assessment,
    /// The solver's message for [`FailureMode::SolverFailure`].
    pub message: Option<String>,
}

/// What the robot side sees at one control step (the policy's inputs and
/// the recorded action), plus the prosthesis sample for filtering.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeStep {
    /// Time at the start of the step, seconds.
    pub time_s: f64,
    /// Camera-1 frame at the start of the step (when rendering).
    pub frame: Option<RgbImage>,
    /// Its ground-truth tube mask (when rendering).
    pub mask: Option<GrayImage>,
    /// Measured end-effector pose (base frame).
    pub pose: PlanarPose,
    /// End-effector force in the end-effector frame (noisy, drifting).
    pub ee_force: Force3,
    /// Latest prosthesis sample (never a policy input).
    pub prosthesis: ProsthesisSample,
    /// The increment applied in this step (after clamping and the guard).
    pub action: PoseIncrement,
}

/// Episode options.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOptions {
    /// Render Camera 1 at every control step.
    pub render: bool,
    /// Keep the tube shape of every step (for schematic pictures).
    pub keep_shapes: bool,
    /// Camera settings.
    pub camera: CameraConfig,
}

impl Default for EpisodeOptions {
    fn default() -> Self {
        Self {
            render: true,
            keep_shapes: false,
            camera: CameraConfig::default(),
        }
    }
}

/// A finished episode.
#[derive(Debug, Clone)]
pub struct EpisodeRecord {
    /// The episode's seed.
    pub seed: u64,
    /// The outcome.
    pub outcome: EpisodeOutcome,
    /// One entry per control step.
    pub steps: Vec<EpisodeStep>,
    /// Every prosthesis sample (100 Hz by default).
    pub samples: Vec<Stamped<ProsthesisSample>>,
    /// Tube node positions (phantom frame) per step, if kept.
    pub shapes: Vec<Vec<[f64; 2]>>,
}

/// Whether the episode is over, checked after each step.
pub fn termination(phantom: &Phantom) -> Option<Result<(), FailureMode>> {
    let c = phantom.config().control;
    if phantom.failure().is_some() {
        return Some(Err(FailureMode::SolverFailure));
    }
    if phantom.last_prosthesis().value.max_abs_n() > c.force_abort_n {
        return Some(Err(FailureMode::ForceAbort));
    }
    let tip = phantom.rod().tip();
    let air = &phantom.airway().config;
    match phantom.airway().region(tip) {
        Region::Trachea if tip[1] <= air.glottis_z_m() - c.success_depth_m => return Some(Ok(())),
        Region::Oesophagus if tip[1] <= air.fork_z_m - c.oesophagus_depth_m => {
            return Some(Err(FailureMode::Oesophagus))
        }
        _ => {}
    }
    if phantom.time_s() >= c.timeout_s - 1e-9 {
        return Some(Err(FailureMode::Timeout));
    }
    None
}

/// Run `controller` on a fresh phantom of `config` for episode `seed`.
/// A solver failure ends the episode with [`FailureMode::SolverFailure`]
/// (the error is in the outcome's message), it is not returned as `Err`.
pub fn run_episode(
    config: &PhantomConfig,
    seed: u64,
    controller: &mut dyn Controller,
    options: &EpisodeOptions,
) -> Result<EpisodeRecord, SimError> {
    let mut phantom = Phantom::new(*config, seed)?;
    let camera = options.render.then(|| Camera::new(options.camera, seed));
    let mut steps = Vec::new();
    let mut samples = vec![phantom.last_prosthesis()];
    let mut shapes = Vec::new();
    let mut message = None;
    let result = loop {
        if let Some(end) = termination(&phantom) {
            break end;
        }
        let (frame, mask) = match &camera {
            Some(c) => {
                let (f, m) = c.render(&phantom);
                (Some(f), Some(m))
            }
            None => (None, None),
        };
        if options.keep_shapes {
            shapes.push(phantom.rod().positions());
        }
        let time_s = phantom.time_s();
        let pose = phantom.pose();
        let ee_force = phantom.ee_force();
        let prosthesis = phantom.last_prosthesis().value;
        let increment = controller.act(&phantom);
        let action = match phantom.step(increment) {
            Ok(a) => a,
            Err(e) => {
                message = Some(e.to_string());
                PoseIncrement::ZERO
            }
        };
        samples.extend(phantom.drain_samples());
        steps.push(EpisodeStep {
            time_s,
            frame,
            mask,
            pose,
            ee_force,
            prosthesis,
            action,
        });
    };
    if options.keep_shapes {
        shapes.push(phantom.rod().positions());
    }
    let (metrics, assessment) = assess_samples(
        &samples,
        &MetricsConfig::default(),
        &SafetyThresholds::default(),
    )
    .map_err(|e| SimError::Config(format!("force trace of episode {seed}: {e}")))?;
    let outcome = EpisodeOutcome {
        success: result.is_ok(),
        failure: result.err(),
        duration_s: phantom.time_s(),
        metrics,
        assessment,
        message,
    };
    Ok(EpisodeRecord {
        seed,
        outcome,
        steps,
        samples,
        shapes,
    })
}
