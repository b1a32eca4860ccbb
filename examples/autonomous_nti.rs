//! The main job: autonomous nasotracheal intubation with RACCT.
//!
//! `cargo run --release --example autonomous_nti -- [--trials 5] [--seed 1000]
//! [--checkpoint DIR] [--report DIR] [--json] [--segmenter hsv|repvit-sam:PATH]`
//!
//! By default: the physics phantom and the shipped small RACCT checkpoint
//! (`testdata/models/racct-small`). Each trial runs the control loop — Camera-1 frame,
//! segmentation and tube tracking, the policy with its confidence-weighted ensemble,
//! the always-on safety layer, the arm — until the phantom judges success or failure.
//! Then per-trial metrics, the Table-I-style summary beside the paper's RACCT row, and a
//! report directory (radar chart, force traces, overlay frames, tables).
//!
//! Hardware by flags: `--arm fri:HOST:PORT`, `--camera v4l:/dev/videoN` (feature `v4l`),
//! `--forces serial:/dev/ttyX` (feature `serial`). On hardware a trial ends at the step
//! limit or when the safety layer halts; the operator judges the outcome.
//!
//! `--json` prints one JSON object per trial and a summary object (success_rate, means,
//! control-step latency p50/p99 in ms). After a halt, `arm_left` says whether the arm was
//! retracted and held (`held`) or stopped in place (`stopped`), and `retract_aborted` why a
//! retraction ended early.
//!
//! A bad flag (a NaN or out-of-range `--max-ee-force-n` or `--min-confidence`, zero
//! trials, seeds past `u64::MAX`) exits with status 2 and names the flag.
//!
//! `--segmenter repvit-sam:PATH` segments with RepViT-SAM instead of the HSV default
//! (prompted per frame with the HSV mask's box, then the last tracked tube's box; see
//! docs/seg.md); a checkpoint that does not load exits with status 1 naming the tensor.
//! `--checkpoint DIR --lerobot` runs a LeRobot ACT checkpoint (its `pretrained_model/`
//! directory) instead of an nti one. `--rerun run.rrd` records every control step for the
//! Rerun viewer, `--rerun-spawn` streams to a live one (both need `--features rerun`; see
//! docs/rerun.md).
//!
//! The job itself is [`nti::main_job::run_main_job`].

use clap::{CommandFactory, Parser};
use nti::hardware::DeviceRole;
use nti::main_job::{run_main_job_observed, MainJobConfig};
use nti::observe::observer_from_flags;
use nti::safety_layer::SafetyLayerConfig;
use nti::seg::SegmenterSpec;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "autonomous_nti",
    about = "Autonomous nasotracheal intubation with RACCT (phantom by default)"
)]
struct Args {
    /// Number of autonomous trials (at least 1).
    #[arg(long, default_value_t = 5, value_parser = clap::builder::RangedU64ValueParser::<usize>::new().range(1..=100_000))]
    trials: usize,
    /// Phantom seed of the first trial (trial i uses seed + i).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Policy checkpoint directory (default: the shipped small RACCT).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Report directory.
    #[arg(long, default_value = "target/nti-report")]
    report: PathBuf,
    /// One JSON object per trial and a summary object on stdout.
    #[arg(long)]
    json: bool,
    /// Safety layer: halt when the policy's confidence stays below this, in [0, 1].
    #[arg(long, value_parser = |s: &str| SafetyLayerConfig::MIN_CONFIDENCE.parse(s))]
    min_confidence: Option<f64>,
    /// Safety layer: halt when |end-effector force| reaches this, newtons, in (0, 100].
    #[arg(long, value_parser = |s: &str| SafetyLayerConfig::MAX_EE_FORCE_N.parse(s))]
    max_ee_force_n: Option<f64>,
    /// Robot arm: fri:HOST:PORT (default: the phantom; needs --camera).
    #[arg(long, requires = "camera", value_parser = |s: &str| DeviceRole::Arm.check(s))]
    arm: Option<String>,
    /// Camera 1: v4l:/dev/videoN (default: the phantom's renderer; needs --arm).
    #[arg(long, requires = "arm", value_parser = |s: &str| DeviceRole::Camera.check(s))]
    camera: Option<String>,
    /// Prosthesis force monitor: serial:/dev/ttyX[:BAUD] (default: the phantom's sensors;
    /// needs --arm and --camera; without it a hardware run expects no prosthesis).
    #[arg(long, requires = "arm", value_parser = |s: &str| DeviceRole::Forces.check(s))]
    forces: Option<String>,
    /// Coarse segmenter: hsv, or repvit-sam:PATH (a converted RepViT-SAM checkpoint, or a
    /// directory with weights.safetensors and model.json; docs/seg.md).
    #[arg(long, default_value = "hsv", value_parser = |s: &str| s.parse::<SegmenterSpec>())]
    segmenter: SegmenterSpec,
    /// The checkpoint is a LeRobot ACT `pretrained_model/` directory (config.json,
    /// model.safetensors, the normaliser files), not an nti one.
    #[arg(long, requires = "checkpoint")]
    lerobot: bool,
    /// Record the run to a Rerun file, FILE.rrd, to open with `rerun FILE.rrd` (needs
    /// `--features rerun`).
    #[arg(long, value_name = "FILE.rrd")]
    rerun: Option<PathBuf>,
    /// Stream the run to a live Rerun viewer, the `rerun` executable on PATH (needs
    /// `--features rerun`).
    #[arg(long, conflicts_with = "rerun")]
    rerun_spawn: bool,
}

fn main() -> ExitCode {
    let args = Args::parse();
    if args.seed.checked_add(args.trials as u64).is_none() {
        Args::command()
            .error(
                clap::error::ErrorKind::ValueValidation,
                format!(
                    "--seed {} with --trials {}: the trial seeds pass u64::MAX",
                    args.seed, args.trials
                ),
            )
            .exit();
    }
    let config = MainJobConfig {
        trials: args.trials,
        seed: args.seed,
        checkpoint: args.checkpoint,
        report: args.report,
        json: args.json,
        min_confidence: args.min_confidence,
        max_ee_force_n: args.max_ee_force_n,
        arm: args.arm,
        camera: args.camera,
        forces: args.forces,
        segmenter: args.segmenter,
        lerobot: args.lerobot,
    };
    let run = observer_from_flags(args.rerun, args.rerun_spawn, "autonomous_nti").and_then(
        |mut observer| run_main_job_observed(&config, &mut std::io::stdout(), observer.as_mut()),
    );
    match run {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("autonomous_nti: {e}");
            ExitCode::FAILURE
        }
    }
}
