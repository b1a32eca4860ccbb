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
//! (100 ms per step) on a laptop-class CPU. The step timed is
//! [`nti::system::control_step`], the one the autonomous loop runs; the
//! benchmark is [`nti::benchmark::control_step_bench`].

use clap::Parser;
use nti::benchmark::{control_step_bench, StepBenchConfig};
use std::process::ExitCode;

/// mimalloc, which keeps freed pages for the next allocation where the system allocator
/// hands large blocks back to the kernel (feature `mimalloc`, default on;
/// [`nti_policy::allocator`]).
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: nti_policy::allocator::MiMalloc = nti_policy::allocator::MiMalloc;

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

fn main() -> ExitCode {
    // Candle's element-wise ops on the calling thread (nti_policy::threads).
    nti_policy::threads::candle_elementwise_inline();
    #[cfg(feature = "mimalloc")]
    nti_policy::allocator::keep_freed_pages();
    let args = Args::parse();
    let config = StepBenchConfig {
        small_steps: args.small_steps,
        paper_steps: args.paper_steps,
        seed: args.seed,
        compare_reference: args.compare_reference,
        json: args.json,
    };
    match control_step_bench(&config, &mut std::io::stdout()) {
        Ok(_) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("control_step_bench: {e}");
            ExitCode::FAILURE
        }
    }
}
