//! Benchmark of the full control step — Camera-1 frame in hand → segmentation
//! and tube tracking → policy (chunk prediction, confidence, ensemble) → safety
//! check → command ready — for the small preset (the shipped checkpoint) and
//! the paper preset (ResNet-18 on the 480×640 segmented image, about 84 M
//! parameters, randomly initialised: the time does not depend on the weights).
//!
//! `cargo run --release --example control_step_bench -- [--small-steps 100]
//! [--paper-steps 5] [--json] [--compare-reference]`
//!
//! The frames are rendered beforehand from an experienced operator's episode
//! on the phantom, so rendering and physics are not timed. Every step is timed
//! end to end and per stage; the report gives median, 99th percentile and the
//! control rate the median allows. The target for the small preset is 10 Hz
//! (100 ms per step) on a laptop-class CPU.

use candle_core::Device;
use candle_nn::VarMap;
use clap::Parser;
use image::RgbImage;
use nti::perception::{state_vector, Perception, PerceptionConfig};
use nti::policy::{
    load_policy, parameter_count, ChunkingModel, ChunkingPolicy, NormStats, Observation, Policy,
    PolicyConfig, Variant,
};
use nti::safety_layer::{SafetyLayer, SafetyLayerConfig, StepObservation};
use nti::seg::reference::ReferenceHsvSegmenter;
use nti::seg::CoarseSegmenter;
use nti::sim::{CameraConfig, OperatorKind, PhantomConfig, ScriptedOperator};
use nti::system::{policy_increment, quantile, record_episode};
use nti_core::{Force3, IncrementLimits, PlanarPose};
use std::path::Path;
use std::process::ExitCode;
use std::time::Instant;

#[derive(Parser)]
#[command(about = "Time the full control step (frame -> segmentation -> policy -> command)")]
struct Args {
    /// Control steps timed with the small preset (the shipped checkpoint).
    #[arg(long, default_value_t = 100)]
    small_steps: usize,
    /// Control steps timed with the paper preset (0 skips it; each takes seconds on a CPU).
    #[arg(long, default_value_t = 5)]
    paper_steps: usize,
    /// Seed of the phantom episode whose frames are replayed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Print one JSON object per preset instead of text.
    #[arg(long)]
    json: bool,
    /// Also time the small preset with `nti_seg::reference`'s segmenter (the
    /// straightforward implementation the fast one is tested against; same
    /// masks), right before the fast one: perception before and after.
    #[arg(long)]
    compare_reference: bool,
}

/// One recorded input of the loop: the frame and the arm's state.
#[derive(Clone)]
struct Input {
    frame: RgbImage,
    pose: PlanarPose,
    ee_force: Force3,
}

/// Per-step times of one preset, seconds.
#[derive(Default)]
struct Times {
    perception: Vec<f64>,
    policy: Vec<f64>,
    total: Vec<f64>,
}

fn frames(seed: u64, n: usize) -> Result<Vec<Input>, String> {
    let mut operator = ScriptedOperator::new(OperatorKind::Experienced, seed);
    let record = record_episode(
        &PhantomConfig::default(),
        &CameraConfig::default(),
        &mut operator,
        seed,
    )
    .map_err(|e| e.to_string())?;
    let inputs: Vec<Input> = record
        .steps
        .into_iter()
        .filter_map(|s| {
            s.frame.map(|frame| Input {
                frame,
                pose: s.pose,
                ee_force: s.ee_force,
            })
        })
        .collect();
    if inputs.is_empty() {
        return Err("the phantom episode rendered no frames".into());
    }
    // Replay the episode as often as needed for n steps.
    Ok(inputs.into_iter().cycle().take(n.max(1)).collect())
}

/// Time `steps` control steps. `channels` repeats the one-channel mask image
/// for a model that takes RGB-shaped input (the paper preset's ResNet-18).
fn time_steps<S: CoarseSegmenter>(
    policy: &mut dyn Policy,
    perception: &Perception<S>,
    channels: usize,
    inputs: &[Input],
) -> Result<Times, String> {
    let mut layer = SafetyLayer::new(SafetyLayerConfig::default()).map_err(|e| e.to_string())?;
    let limits = IncrementLimits::default();
    let mut times = Times::default();
    policy.reset();
    for (i, input) in inputs.iter().enumerate() {
        let t0 = Instant::now();
        let perceived = perception.perceive(&input.frame);
        let t1 = Instant::now();
        let [_, h, w] = perception.image_shape();
        let tube_found = perceived.tube_found();
        let image = if channels == 1 {
            perceived.image
        } else {
            perceived.image.repeat(channels)
        };
        let observation = Observation {
            image_shape: [channels, h, w],
            image,
            state: state_vector(&input.pose, &input.ee_force),
        };
        let act = policy.act(&observation).map_err(|e| e.to_string())?;
        let t2 = Instant::now();
        let _decision = layer.check(&StepObservation {
            ee_force: input.ee_force,
            confidence: Some(f64::from(act.confidence)),
            tube_found,
            state_age_s: 0.0,
        });
        let increment = policy_increment(&act.action).clamped(&limits);
        let command = input.pose.compose(&increment);
        std::hint::black_box(command);
        let t3 = Instant::now();
        if i == 0 {
            continue; // warm-up (allocations, thread pool start)
        }
        times.perception.push((t1 - t0).as_secs_f64());
        times.policy.push((t2 - t1).as_secs_f64());
        times.total.push((t3 - t0).as_secs_f64());
    }
    Ok(times)
}

fn report(name: &str, params: Option<usize>, times: &Times, json: bool) {
    let ms = |v: &[f64], q: f64| quantile(v, q) * 1e3;
    let p50 = ms(&times.total, 0.5);
    if json {
        println!(
            "{}",
            serde_json::json!({
                "preset": name,
                "parameters": params,
                "steps": times.total.len(),
                "perception_p50_ms": ms(&times.perception, 0.5),
                "policy_p50_ms": ms(&times.policy, 0.5),
                "total_p50_ms": p50,
                "total_p99_ms": ms(&times.total, 0.99),
                "rate_hz_at_p50": 1e3 / p50,
            })
        );
    } else {
        println!(
            "{name:<6} ({}{} steps): perception {:.2} ms, policy {:.1} ms, \
             whole step p50 {:.1} ms / p99 {:.1} ms -> {:.1} Hz",
            params.map_or(String::new(), |p| format!("{p} parameters, ")),
            times.total.len(),
            ms(&times.perception, 0.5),
            ms(&times.policy, 0.5),
            p50,
            ms(&times.total, 0.99),
            1e3 / p50
        );
    }
}

/// Time `steps` steps of `policy` with a perception sized for its model
/// (with the reference segmenter when `reference`).
fn time_policy(
    policy: &mut ChunkingPolicy,
    inputs: &[Input],
    steps: usize,
    reference: bool,
) -> Result<Times, String> {
    let cfg = policy.config().clone();
    let config = PerceptionConfig {
        image_width: cfg.image_width,
        image_height: cfg.image_height,
        ..PerceptionConfig::default()
    };
    let inputs = &inputs[..=steps];
    if reference {
        let segmenter = ReferenceHsvSegmenter::new(config.tracker.segmenter.clone());
        let perception = Perception::with_segmenter(config, segmenter);
        time_steps(policy, &perception, cfg.image_channels, inputs)
    } else {
        time_steps(policy, &Perception::new(config), cfg.image_channels, inputs)
    }
}

fn run(args: Args) -> Result<(), String> {
    let n = args.small_steps.max(args.paper_steps) + 1;
    let inputs = frames(args.seed, n)?;
    if args.small_steps > 0 {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/models/racct-small");
        let mut policy = load_policy(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
        if args.compare_reference {
            let times = time_policy(&mut policy, &inputs, args.small_steps, true)?;
            report("small-reference-segmenter", None, &times, args.json);
        }
        let times = time_policy(&mut policy, &inputs, args.small_steps, false)?;
        report("small", None, &times, args.json);
    }
    if args.paper_steps > 0 {
        let cfg = PolicyConfig::paper(Variant::Racct);
        let varmap = VarMap::new();
        let model =
            ChunkingModel::new(&cfg, &varmap, 0, &Device::Cpu).map_err(|e| e.to_string())?;
        let params = parameter_count(&varmap);
        let stats = NormStats::identity(cfg.image_channels, cfg.state_dim, cfg.action_dim);
        let mut policy = ChunkingPolicy::new(model, varmap, stats).map_err(|e| e.to_string())?;
        let times = time_policy(&mut policy, &inputs, args.paper_steps, false)?;
        report("paper", Some(params), &times, args.json);
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("control_step_bench: {e}");
            ExitCode::FAILURE
        }
    }
}
