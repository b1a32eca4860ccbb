//! One run of the policy study: demonstrations (cached per count and DART noise), the
//! force filter, training with the recipe given by the flags, then closed-loop trials on
//! the validation seeds for each run-time ensemble asked for. Appends one JSON line per
//! ensemble to `OUT/study.jsonl`, so runs compare side by side.
//!
//! `cargo run --release --example policy_study -- --tag NAME [--variant racct]
//! [--demos 40] [--dart 0.3] [--steps 2000] [--loss paper|detached] [--cosine]
//! [--warmup 100] [--no-vae] [--window 3] [--ensembles newest:0.3,oldest:0.95]
//! [--trials 10] [--test] [--takeover-rounds 3 --takeover-rollouts 40
//! --takeover-rule 5,2.5,150]`
//!
//! `--takeover-rounds K` adds K expert-takeover rounds, each scored as `<tag>-r<k>`;
//! `--test` scores the test seeds (once, for the final table). The study itself is
//! [`nti::policy_study::run_policy_study`].

use clap::Parser;
use nti::experiment::TakeoverPlan;
use nti::policy_study::{loss_form, run_policy_study, takeover_rule, PolicyStudyConfig};
use nti_policy::Variant;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(about = "Train one recipe and score it in closed loop on the validation seeds")]
struct Args {
    #[arg(long, default_value = "target/nti-study")]
    out: PathBuf,
    /// Name of this run in study.jsonl.
    #[arg(long)]
    tag: String,
    #[arg(long, default_value = "racct")]
    variant: Variant,
    #[arg(long, default_value_t = 40)]
    demos: usize,
    /// DART noise while demonstrating, as a fraction of the increment limits (0: none).
    #[arg(long, default_value_t = 0.0)]
    dart: f64,
    /// Diagnostic: demonstrations without the operator's random terms (never shipped).
    #[arg(long)]
    steady: bool,
    #[arg(long, default_value_t = 0.7)]
    filter_fraction: f64,
    #[arg(long, default_value_t = 2000)]
    steps: usize,
    #[arg(long, default_value_t = 8)]
    batch: usize,
    #[arg(long, default_value_t = 1e-3)]
    lr: f64,
    /// paper (Eq. 2 as written) or detached (L1 on actions, Eq. 2 on the confidence only).
    #[arg(long, default_value = "paper")]
    loss: String,
    #[arg(long)]
    cosine: bool,
    #[arg(long, default_value_t = 0)]
    warmup: usize,
    /// Train without the CVAE (z = 0 in training as at run time).
    #[arg(long)]
    no_vae: bool,
    /// Recurrent window (recurrent variants).
    #[arg(long)]
    window: Option<usize>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run-time ensembles to score, `order:decay` (order oldest or newest).
    #[arg(long, default_value = "newest:0.3")]
    ensembles: String,
    #[arg(long, default_value_t = 10)]
    trials: usize,
    /// Score on the test seeds instead of the validation seeds.
    #[arg(long)]
    test: bool,
    /// Also score every periodic checkpoint of the training (first ensemble only), to
    /// choose the checkpoint by closed-loop success.
    #[arg(long)]
    score_checkpoints: bool,
    /// Diagnostic: train and run an oracle that also sees the five prosthesis channels
    /// (privileged information; never shipped).
    #[arg(long)]
    oracle: bool,
    /// Score this checkpoint instead of training one (the recipe flags are then ignored,
    /// except by the takeover rounds, which train with them).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Expert-takeover (DAgger) rounds after the first training: each runs the latest
    /// policy on fresh demonstration-set phantoms, lets the experienced operator finish
    /// from wherever it hands over, adds those recoveries to the training data, retrains
    /// from scratch and scores the result (tag `<tag>-r<k>`).
    #[arg(long, default_value_t = 0)]
    takeover_rounds: usize,
    /// Rollouts per takeover round.
    #[arg(long, default_value_t = 40)]
    takeover_rollouts: usize,
    /// Takeover rule: end-effector force level, prosthesis level (newtons) and the
    /// latest random hand-over step (see nti::experiment::TakeoverRule).
    #[arg(long, value_delimiter = ',', default_value = "5,2.5,150")]
    takeover_rule: Vec<f64>,
}

fn config(a: Args) -> Result<PolicyStudyConfig, nti::Error> {
    let plan = |rule| TakeoverPlan {
        rounds: a.takeover_rounds,
        rollouts: a.takeover_rollouts,
        rule,
    };
    let takeover = (a.takeover_rounds > 0)
        .then(|| takeover_rule(&a.takeover_rule).map(plan))
        .transpose()?;
    Ok(PolicyStudyConfig {
        loss: loss_form(&a.loss)?,
        ensembles: a.ensembles.split(',').map(String::from).collect(),
        out: a.out,
        tag: a.tag,
        variant: a.variant,
        demos: a.demos,
        dart: a.dart,
        steady: a.steady,
        filter_fraction: a.filter_fraction,
        steps: a.steps,
        batch: a.batch,
        lr: a.lr,
        cosine: a.cosine,
        warmup: a.warmup,
        no_vae: a.no_vae,
        window: a.window,
        seed: a.seed,
        trials: a.trials,
        test: a.test,
        score_checkpoints: a.score_checkpoints,
        oracle: a.oracle,
        checkpoint: a.checkpoint,
        takeover,
    })
}

fn main() -> ExitCode {
    match config(Args::parse()).and_then(|c| run_policy_study(&c, &mut std::io::stdout())) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("policy_study: {e}");
            ExitCode::FAILURE
        }
    }
}
