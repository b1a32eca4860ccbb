//! Runs a policy checkpoint on a batch of observations stored as tensors.
//!
//! ```text
//! cargo run --release --example policy_infer -- --checkpoint DIR [--lerobot] \
//!     --inputs IN.safetensors --out OUT.safetensors
//! ```
//!
//! `IN` holds the tensors named in the checkpoint's config (e.g.
//! `observation.images.cam1` (B, C, H, W) and `observation.state` (B, S), F32, raw
//! values); `OUT` receives the predicted chunk `action` (B, k, A) and, for the
//! confidence variants, `confidence` (B, k).

use std::path::PathBuf;
use std::process::ExitCode;

use candle_core::Device;
use nti_policy::{load_lerobot, load_policy, PolicyError};

struct Args {
    checkpoint: PathBuf,
    lerobot: bool,
    inputs: PathBuf,
    out: PathBuf,
}

const USAGE: &str = "usage: policy_infer --checkpoint DIR [--lerobot] --inputs IN.safetensors --out OUT.safetensors";

fn parse() -> Result<Args, String> {
    let mut checkpoint = None;
    let mut inputs = None;
    let mut out = None;
    let mut lerobot = false;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |name: &str| it.next().ok_or(format!("{name} needs a value"));
        match a.as_str() {
            "--checkpoint" => checkpoint = Some(PathBuf::from(value("--checkpoint")?)),
            "--inputs" => inputs = Some(PathBuf::from(value("--inputs")?)),
            "--out" => out = Some(PathBuf::from(value("--out")?)),
            "--lerobot" => lerobot = true,
            "-h" | "--help" => return Err(USAGE.into()),
            other => return Err(format!("unknown argument `{other}`\n{USAGE}")),
        }
    }
    Ok(Args {
        checkpoint: checkpoint.ok_or(format!("--checkpoint is required\n{USAGE}"))?,
        inputs: inputs.ok_or(format!("--inputs is required\n{USAGE}"))?,
        out: out.ok_or(format!("--out is required\n{USAGE}"))?,
        lerobot,
    })
}

fn run(args: &Args) -> Result<(), PolicyError> {
    let policy = if args.lerobot {
        load_lerobot(&args.checkpoint)?
    } else {
        load_policy(&args.checkpoint)?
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
    let args = match parse() {
        Ok(a) => a,
        Err(msg) => {
            eprintln!("{msg}");
            return ExitCode::from(2);
        }
    };
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("policy_infer: {e}");
            ExitCode::FAILURE
        }
    }
}
