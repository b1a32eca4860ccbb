//! The control-step benchmark: the whole [`control_step`] — Camera-1 frame in
//! hand → segmentation and tube tracking → policy (chunk prediction,
//! confidence, ensemble) → safety check → command ready — timed per stage,
//! for the small preset (the shipped checkpoint) and the paper preset
//! (ResNet-18 on the 480×640 segmented image, about 84 M parameters, randomly
//! initialised: the time does not depend on the weights).
//!
//! The frames are rendered beforehand from an experienced operator's episode
//! on the phantom, so rendering and physics are not timed. The first step of
//! each run is a warm-up (allocations, thread pool start) and is not counted.

use crate::perception::{Perception, PerceptionConfig};
use crate::safety_layer::{SafetyLayer, SafetyLayerConfig};
use crate::system::{control_step, quantile, record_episode, shipped_checkpoint, ControlInput};
use crate::Error;
use image::RgbImage;
use nti_core::{Force3, IncrementLimits, PlanarPose};
use nti_policy::{
    load_policy, parameter_count, ChunkingModel, ChunkingPolicy, NormStats, Policy, PolicyConfig,
    Variant,
};
use nti_seg::reference::ReferenceHsvSegmenter;
use nti_seg::CoarseSegmenter;
use nti_sim::{CameraConfig, OperatorKind, PhantomConfig, ScriptedOperator};
use std::io::Write;

/// One recorded input of the loop: the frame and the arm's state.
#[derive(Debug, Clone)]
pub struct RecordedInput {
    /// The Camera-1 frame.
    pub frame: RgbImage,
    /// The end-effector pose when it was taken.
    pub pose: PlanarPose,
    /// The end-effector force when it was taken.
    pub ee_force: Force3,
}

/// `n` (at least one) inputs from the experienced operator's phantom episode
/// of `seed`, the episode replayed as often as needed.
pub fn recorded_inputs(seed: u64, n: usize) -> Result<Vec<RecordedInput>, Error> {
    let mut operator = ScriptedOperator::new(OperatorKind::Experienced, seed);
    let record = record_episode(
        &PhantomConfig::default(),
        &CameraConfig::default(),
        &mut operator,
        seed,
    )?;
    let inputs: Vec<RecordedInput> = record
        .steps
        .into_iter()
        .filter_map(|s| {
            s.frame.map(|frame| RecordedInput {
                frame,
                pose: s.pose,
                ee_force: s.ee_force,
            })
        })
        .collect();
    if inputs.is_empty() {
        return Err(Error::Config(
            "the phantom episode rendered no frames".into(),
        ));
    }
    Ok(inputs.into_iter().cycle().take(n.max(1)).collect())
}

/// Per-step times of one run, seconds (the warm-up step left out).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StepTimes {
    /// Segmentation and tube tracking.
    pub perception_s: Vec<f64>,
    /// The policy.
    pub policy_s: Vec<f64>,
    /// The whole step, frame in hand to command ready.
    pub total_s: Vec<f64>,
}

/// Time one [`control_step`] per input, with the default safety layer and
/// increment limits; the arm is taken to be where it was commanded. The
/// first step is a warm-up and is not counted. A fault of perception or the
/// policy is an error.
pub fn time_control_steps<S: CoarseSegmenter>(
    policy: &mut dyn Policy,
    perception: &Perception<S>,
    inputs: &[RecordedInput],
) -> Result<StepTimes, Error> {
    let mut layer = SafetyLayer::new(SafetyLayerConfig::default())?;
    let limits = IncrementLimits::default();
    let mut times = StepTimes::default();
    policy.reset();
    for (i, input) in inputs.iter().enumerate() {
        let step = control_step(
            &ControlInput {
                frame: &input.frame,
                pose: input.pose,
                ee_force: input.ee_force,
                commanded_pose: input.pose,
                state_age_s: 0.0,
            },
            perception,
            policy,
            &mut layer,
            &limits,
        )
        .map_err(|reason| Error::Config(format!("control step {i}: {reason}")))?;
        std::hint::black_box(step.target);
        if i == 0 {
            continue;
        }
        times.perception_s.push(step.timing.perception_s);
        times.policy_s.push(step.timing.policy_s);
        times.total_s.push(step.timing.total_s);
    }
    Ok(times)
}

/// The timing of one preset.
#[derive(Debug, Clone, PartialEq)]
pub struct PresetTimes {
    /// `small`, `small-reference-segmenter` or `paper`.
    pub preset: String,
    /// The model's parameter count, when reported.
    pub parameters: Option<usize>,
    /// The step times.
    pub times: StepTimes,
}

impl PresetTimes {
    /// The JSON object of `control_step_bench --json`: `preset`,
    /// `parameters`, `steps`, `perception_p50_ms`, `policy_p50_ms`,
    /// `total_p50_ms`, `total_p99_ms`, `rate_hz_at_p50`.
    pub fn to_json(&self) -> serde_json::Value {
        let t = &self.times;
        let p50 = ms(&t.total_s, 0.5);
        serde_json::json!({
            "preset": self.preset,
            "parameters": self.parameters,
            "steps": t.total_s.len(),
            "perception_p50_ms": ms(&t.perception_s, 0.5),
            "policy_p50_ms": ms(&t.policy_s, 0.5),
            "total_p50_ms": p50,
            "total_p99_ms": ms(&t.total_s, 0.99),
            "rate_hz_at_p50": 1e3 / p50,
        })
    }
}

/// One line: the stage medians, the whole step's p50 and p99, and the rate
/// the median allows.
impl std::fmt::Display for PresetTimes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = &self.times;
        let p50 = ms(&t.total_s, 0.5);
        write!(
            f,
            "{:<6} ({}{} steps): perception {:.2} ms, policy {:.1} ms, \
             whole step p50 {:.1} ms / p99 {:.1} ms -> {:.1} Hz",
            self.preset,
            self.parameters
                .map_or(String::new(), |p| format!("{p} parameters, ")),
            t.total_s.len(),
            ms(&t.perception_s, 0.5),
            ms(&t.policy_s, 0.5),
            p50,
            ms(&t.total_s, 0.99),
            1e3 / p50
        )
    }
}

/// The `q`-quantile of `values` (seconds) in milliseconds.
fn ms(values: &[f64], q: f64) -> f64 {
    quantile(values, q) * 1e3
}

/// What `control_step_bench` runs.
#[derive(Debug, Clone, PartialEq)]
pub struct StepBenchConfig {
    /// Steps timed with the small preset (the shipped checkpoint); 0 skips it.
    pub small_steps: usize,
    /// Steps timed with the paper preset; 0 skips it.
    pub paper_steps: usize,
    /// Seed of the phantom episode whose frames are replayed.
    pub seed: u64,
    /// Also time the small preset with `nti_seg::reference`'s segmenter,
    /// right before the fast one.
    pub compare_reference: bool,
    /// One JSON object per preset instead of a line.
    pub json: bool,
}

/// Time every preset `config` asks for, writing each one's line (or JSON
/// object) to `out` as soon as it is done; returns the timings.
pub fn control_step_bench(
    config: &StepBenchConfig,
    out: &mut dyn Write,
) -> Result<Vec<PresetTimes>, Error> {
    let n = config.small_steps.max(config.paper_steps) + 1;
    let inputs = recorded_inputs(config.seed, n)?;
    let mut done = Vec::new();
    let mut report = |preset: PresetTimes, out: &mut dyn Write| -> Result<(), Error> {
        let line = if config.json {
            preset.to_json().to_string()
        } else {
            preset.to_string()
        };
        writeln!(out, "{line}").map_err(|source| Error::Io {
            path: "stdout".into(),
            source,
        })?;
        done.push(preset);
        Ok(())
    };
    if config.small_steps > 0 {
        let dir = shipped_checkpoint();
        let mut policy =
            load_policy(&dir).map_err(|e| Error::Config(format!("{}: {e}", dir.display())))?;
        let inputs = &inputs[..=config.small_steps];
        let perception = PerceptionConfig::for_model(policy.config());
        if config.compare_reference {
            let segmenter = ReferenceHsvSegmenter::new(perception.tracker.segmenter.clone());
            let reference = Perception::with_segmenter(perception.clone(), segmenter);
            let times = time_control_steps(&mut policy, &reference, inputs)?;
            report(preset("small-reference-segmenter", None, times), out)?;
        }
        let times = time_control_steps(&mut policy, &Perception::new(perception), inputs)?;
        report(preset("small", None, times), out)?;
    }
    if config.paper_steps > 0 {
        let cfg = PolicyConfig::paper(Variant::Racct);
        let varmap = candle_nn::VarMap::new();
        let model = ChunkingModel::new(&cfg, &varmap, 0, &candle_core::Device::Cpu)?;
        let parameters = parameter_count(&varmap);
        let stats = NormStats::identity(cfg.image_channels, cfg.state_dim, cfg.action_dim);
        let mut policy = ChunkingPolicy::new(model, varmap, stats)?;
        let perception = Perception::new(PerceptionConfig::for_model(&cfg));
        let times = time_control_steps(&mut policy, &perception, &inputs[..=config.paper_steps])?;
        report(preset("paper", Some(parameters), times), out)?;
    }
    Ok(done)
}

fn preset(name: &str, parameters: Option<usize>, times: StepTimes) -> PresetTimes {
    PresetTimes {
        preset: name.to_string(),
        parameters,
        times,
    }
}
