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
//! The job itself is [`nti::main_job::run_main_job`]; its flags are
//! [`nti::main_job::MainJobConfig`] and [`nti::observe::RerunArgs`].

use clap::{CommandFactory, Parser};
use nti::main_job::{run_main_job_observed, MainJobConfig};
use nti::observe::RerunArgs;
use std::process::ExitCode;

/// mimalloc, which keeps freed pages for the next allocation where the system allocator
/// hands large blocks back to the kernel (feature `mimalloc`, default on;
/// [`nti_policy::allocator`]).
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: nti_policy::allocator::MiMalloc = nti_policy::allocator::MiMalloc;

#[derive(Parser)]
#[command(
    name = "autonomous_nti",
    about = "Autonomous nasotracheal intubation with RACCT (phantom by default)"
)]
struct Args {
    #[command(flatten)]
    job: MainJobConfig,
    #[command(flatten)]
    rerun: RerunArgs,
}

fn main() -> ExitCode {
    // Candle's element-wise ops on the calling thread (nti_policy::threads).
    nti_policy::threads::candle_elementwise_inline();
    #[cfg(feature = "mimalloc")]
    nti_policy::allocator::keep_freed_pages();
    let args = Args::parse();
    if let Err(message) = args.job.check_seeds() {
        Args::command()
            .error(clap::error::ErrorKind::ValueValidation, message)
            .exit();
    }
    let run = args
        .rerun
        .observer("autonomous_nti")
        .and_then(|mut observer| {
            run_main_job_observed(&args.job, &mut std::io::stdout(), observer.as_mut())
        });
    match run {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("autonomous_nti: {e}");
            ExitCode::FAILURE
        }
    }
}
