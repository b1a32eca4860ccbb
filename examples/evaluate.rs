//! The paper's experiment on the phantom: operator groups and the four policy variants.
//!
//! `cargo run --release --example evaluate -- [--quick] [--out DIR] [--trials 20]
//! [--set test|validation] [--recipe nti|paper] [--train-seeds 0,1,2]
//! [--variants act,acct,ract,racct] [--seeded-variants act,racct] [--keep-rollouts]`
//!
//! 1. Scripted operator groups (doctor, experienced, novice) intubate the phantoms of the
//!    chosen seed set (the test seeds by default: run once, for the table).
//! 2. `experienced` demonstrations are recorded on the demonstration seeds (with the
//!    recipe's DART noise), force-filtered (70 % rule), and the four variants (ACT, ACCT,
//!    RACT, RACCT, small preset) are trained on the same episodes with the recipe, once
//!    per training seed.
//! 3. Each trained policy intubates the same phantoms as every other group.
//! 4. The table (Markdown and CSV, means with n and std; success per training seed with
//!    mean ± std) beside the paper's Table I, and the radar chart, are written to the
//!    output directory, with `trials.jsonl`: one JSON object per trial.
//!
//! The three seed sets are disjoint (`nti::experiment::SeedSet`); every choice of the
//! recipe was made on the validation set. A run resumes where it stopped: finished
//! trainings (`models/`) and finished groups of trials (`trials/`) are kept and reused;
//! a finished training's round recordings are deleted unless `--keep-rollouts`.
//! `--quick` uses fewer demonstrations, training steps, takeover rollouts and trials.
//!
//! The evaluation itself is [`nti::evaluation::run_evaluation`].

use clap::Parser;
use nti::evaluation::{run_evaluation, EvaluationConfig};
use nti::experiment::{Recipe, SeedSet};
use nti_policy::Variant;
use std::path::PathBuf;
use std::process::ExitCode;

/// mimalloc, which keeps freed pages for the next allocation where the system allocator
/// hands large blocks back to the kernel (feature `mimalloc`, default on;
/// [`nti_policy::allocator`]).
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: nti_policy::allocator::MiMalloc = nti_policy::allocator::MiMalloc;

#[derive(Parser)]
#[command(about = "The paper's evaluation on the phantom: operators and ACT/ACCT/RACT/RACCT")]
struct Args {
    /// Output directory (dataset, checkpoints, trials, table, radar chart).
    #[arg(long, default_value = "target/nti-evaluate")]
    out: PathBuf,
    /// Trials per group (the paper's 20).
    #[arg(long)]
    trials: Option<usize>,
    /// Demonstrations to record before filtering (default: the recipe's).
    #[arg(long)]
    demos: Option<usize>,
    /// Training steps per variant (default: the recipe's).
    #[arg(long)]
    steps: Option<usize>,
    /// Fraction of the safety thresholds the demonstrations must stay under.
    #[arg(long, default_value_t = 0.7)]
    filter_fraction: f64,
    /// The seed set of the trials: test (the table) or validation (choices).
    #[arg(long, default_value = "test", value_parser = ["test", "validation"])]
    set: String,
    /// nti (chosen on the validation seeds) or paper (the paper's formulation).
    #[arg(long, default_value = "nti", value_parser = ["nti", "paper"])]
    recipe: String,
    /// Training seeds, comma-separated: each variant of `--seeded-variants` is trained
    /// once per seed.
    #[arg(long, default_value = "0", value_delimiter = ',')]
    train_seeds: Vec<u64>,
    /// The policy variants to train and run (the table holds these and the operators).
    #[arg(long, default_value = "act,acct,ract,racct", value_delimiter = ',')]
    variants: Vec<Variant>,
    /// The variants trained once per training seed; the others are trained once, with
    /// the first seed (e.g. `act,racct` for the three-seed study).
    #[arg(long, default_value = "act,acct,ract,racct", value_delimiter = ',')]
    seeded_variants: Vec<Variant>,
    /// Expert-takeover rounds per training (default: the recipe's; `--quick`: 1).
    #[arg(long)]
    takeover_rounds: Option<usize>,
    /// Minutes instead of hours: 12 demonstrations, 400 steps, one takeover round of 10
    /// rollouts, 5 trials (and 5 validation trials per round where the recipe chooses
    /// the round on them).
    #[arg(long)]
    quick: bool,
    /// Keep every finished training's round recordings (each rollout's frames, about
    /// 6 GB a DAgger round of 80) instead of deleting them once its last round is
    /// trained; the models and the rounds' reports are always kept.
    #[arg(long)]
    keep_rollouts: bool,
}

fn main() -> ExitCode {
    // Candle's element-wise ops on the calling thread (nti_policy::threads).
    nti_policy::threads::candle_elementwise_inline();
    #[cfg(feature = "mimalloc")]
    nti_policy::allocator::keep_freed_pages();
    let args = Args::parse();
    let result = Recipe::by_name(&args.recipe).and_then(|recipe| {
        let config = EvaluationConfig {
            out: args.out,
            trials: args.trials,
            demos: args.demos,
            steps: args.steps,
            filter_fraction: args.filter_fraction,
            set: if args.set == "validation" {
                SeedSet::Validation
            } else {
                SeedSet::Test
            },
            recipe,
            train_seeds: args.train_seeds,
            variants: args.variants,
            seeded_variants: args.seeded_variants,
            takeover_rounds: args.takeover_rounds,
            quick: args.quick,
            keep_rollouts: args.keep_rollouts,
        };
        run_evaluation(&config, &mut std::io::stdout())
    });
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("evaluate: {e}");
            ExitCode::FAILURE
        }
    }
}
