//! Train a policy on the filtered demonstrations of a dataset.
//!
//! `cargo run --release --example train_racct -- --data DIR --out CHECKPOINT
//! [--variant act|acct|ract|racct] [--preset small|paper] [--steps N] [--seed S]`
//!
//! Filters the dataset by force (the paper's 70 % rule), turns every kept frame into the
//! model's input with the same perception as at run time, trains with progress and
//! validation loss, writes the checkpoint (weights, config, normalisation statistics)
//! and `loss.png`, the loss curve, into the checkpoint directory.
//!
//! The training itself is [`nti::training::train_on_dataset`].

use clap::Parser;
use nti::experiment::Recipe;
use nti::training::{train_on_dataset, DatasetTraining};
use nti_policy::Variant;
use std::process::ExitCode;

/// mimalloc, which keeps freed pages for the next allocation where the system allocator
/// hands large blocks back to the kernel (feature `mimalloc`, default on;
/// [`nti_policy::allocator`]).
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: nti_policy::allocator::MiMalloc = nti_policy::allocator::MiMalloc;

#[derive(Parser)]
#[command(about = "Train ACT / ACCT / RACT / RACCT on an nti dataset")]
struct Args {
    /// Dataset directory.
    #[arg(long)]
    data: std::path::PathBuf,
    /// Checkpoint directory to write.
    #[arg(long)]
    out: std::path::PathBuf,
    /// act, acct, ract or racct.
    #[arg(long, default_value = "racct")]
    variant: Variant,
    /// small (CPU minutes) or paper (about 80 M parameters).
    #[arg(long, default_value = "small")]
    preset: String,
    /// Training steps (default: the preset's).
    #[arg(long)]
    steps: Option<usize>,
    /// Seed of initialisation and shuffling.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Train on every episode, not only the filtered ones.
    #[arg(long)]
    no_filter: bool,
    /// Fraction of the safety thresholds the demonstrations must stay under
    /// (the paper's 0.7; 1.0 keeps every demonstration that passes safety).
    #[arg(long, default_value_t = 0.7)]
    filter_fraction: f64,
    /// Loss, CVAE, schedule and ensemble: nti (chosen on the validation seeds) or paper
    /// (the paper's formulation); see nti::experiment::Recipe.
    #[arg(long, default_value = "nti", value_parser = ["nti", "paper"])]
    recipe: String,
    /// Expert-takeover rounds (default: the recipe's); their rollouts, recoveries and
    /// round models are kept under OUT/takeover-work, and the model the recipe's selection
    /// chooses (`nti::experiment::Selection`) is saved in OUT.
    #[arg(long)]
    takeover_rounds: Option<usize>,
    /// Validation trials per model for choosing among the rounds (default: the
    /// recipe's; `nti::experiment::Selection::with_trials`).
    #[arg(long)]
    selection_trials: Option<usize>,
}

fn run(args: Args) -> Result<(), nti::Error> {
    let run = DatasetTraining {
        data: args.data,
        out: args.out,
        variant: args.variant,
        preset: args.preset.parse()?,
        steps: args.steps,
        seed: args.seed,
        no_filter: args.no_filter,
        filter_fraction: args.filter_fraction,
        recipe: Recipe::by_name(&args.recipe)?,
        takeover_rounds: args.takeover_rounds,
        selection_trials: args.selection_trials,
    };
    train_on_dataset(&run, &mut std::io::stdout())
}

fn main() -> ExitCode {
    // Candle's element-wise ops on the calling thread (nti_policy::threads).
    nti_policy::threads::candle_elementwise_inline();
    #[cfg(feature = "mimalloc")]
    nti_policy::allocator::keep_freed_pages();
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("train_racct: {e}");
            ExitCode::FAILURE
        }
    }
}
