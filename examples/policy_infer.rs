//! Runs a policy checkpoint on a batch of observations stored as tensors.
//!
//! ```text
//! cargo run --release --example policy_infer -- --checkpoint DIR [--lerobot] \
//!     --inputs IN.safetensors --out OUT.safetensors [--device cpu|cuda|cuda:N]
//! ```
//!
//! `IN` holds the tensors named in the checkpoint's config (e.g.
//! `observation.images.cam1` (B, C, H, W) and `observation.state` (B, S), F32, raw
//! values); `OUT` receives the predicted chunk `action` (B, k, A) and, for the
//! confidence variants, `confidence` (B, k). `--device cuda` runs the network on a GPU
//! (a build with `--features cuda`; without it, it is an error that says so).

use std::path::PathBuf;
use std::process::ExitCode;

/// mimalloc, which keeps freed pages for the next allocation where the system allocator
/// hands large blocks back to the kernel (feature `mimalloc`, default on;
/// [`nti_policy::allocator`]).
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: nti_policy::allocator::MiMalloc = nti_policy::allocator::MiMalloc;

use candle_core::Device;
use clap::Parser;
use nti_policy::{load_lerobot_on, ChunkingPolicy, DeviceChoice, PolicyError};

#[derive(Parser)]
#[command(
    name = "policy_infer",
    about = "Run a policy checkpoint on observations stored as tensors"
)]
struct Args {
    /// The checkpoint directory (ours, or LeRobot's with --lerobot).
    #[arg(long)]
    checkpoint: PathBuf,
    /// The checkpoint is LeRobot's ACT.
    #[arg(long)]
    lerobot: bool,
    /// The input tensors (safetensors).
    #[arg(long)]
    inputs: PathBuf,
    /// Where to write the predicted chunk (safetensors).
    #[arg(long)]
    out: PathBuf,
    /// cpu, cuda (GPU 0) or cuda:N; a GPU needs a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
}

fn run(args: &Args) -> Result<(), PolicyError> {
    let device = args.device.open()?;
    let policy = if args.lerobot {
        load_lerobot_on(&args.checkpoint, &device)?
    } else {
        ChunkingPolicy::load_on(&args.checkpoint, &device)?
    };
    let inputs = candle_core::safetensors::load(&args.inputs, &Device::Cpu).map_err(|e| {
        PolicyError::Input {
            name: args.inputs.display().to_string(),
            reason: format!("cannot read the input tensors: {e}"),
        }
    })?;
    let outputs = policy.predict_tensors(&inputs)?;
    candle_core::safetensors::save(&outputs, &args.out)?;
    let cfg = policy.config();
    eprintln!(
        "{:?} policy: wrote `{}`{} for a batch of {} to {}",
        cfg.variant(),
        cfg.action_key,
        if outputs.contains_key("confidence") {
            " and `confidence`"
        } else {
            ""
        },
        outputs[&cfg.action_key].dim(0)?,
        args.out.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    // Candle's element-wise ops on the calling thread (nti_policy::threads).
    nti_policy::threads::candle_elementwise_inline();
    #[cfg(feature = "mimalloc")]
    nti_policy::allocator::keep_freed_pages();
    match run(&Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("policy_infer: {e}");
            ExitCode::FAILURE
        }
    }
}
