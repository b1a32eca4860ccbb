//! One run of the policy study: demonstrations, the force filter, one recipe's training
//! and its closed-loop scores on the validation seeds, appended to `OUT/study.jsonl`
//! (`--help` lists the flags). The study is [`nti::policy_study::run_policy_study`].

use clap::Parser;
use nti::experiment::{DaggerLabel, RoundKind};
use nti::policy_study::{
    image_size, loss_form, recipe_ensemble, run_policy_study, takeover_plan, PolicyStudyConfig,
};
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
    /// Model image HxW, pixels (default: the small preset's 48x64).
    #[arg(long)]
    image: Option<String>,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Run-time ensembles to score, `order:decay[:confidence|exp]` (order oldest or newest); default: the
    /// variant's under the nti recipe (newest:0.3 with a confidence head, else oldest:0.01).
    /// The first is the model's own: its takeover rollouts run with it, its checkpoint keeps it.
    #[arg(long)]
    ensembles: Option<String>,
    #[arg(long, default_value_t = 10)]
    trials: usize,
    /// Skip this many seeds of the set first (a second block of validation seeds, e.g.
    /// `--skip-trials 60 --trials 60` for 30 060–30 119).
    #[arg(long, default_value_t = 0)]
    skip_trials: usize,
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
    /// The policy also sees its own last N executed increments (0: off; first
    /// trainings only, not with --oracle or takeover rounds)
    #[arg(long, default_value_t = 0)]
    history: usize,
    /// The policy's state also carries the tube's shape outside the nose from Camera 1
    /// (visible length and slack; a model property)
    #[arg(long)]
    tube_shape: bool,
    /// Diagnostic: train and run an oracle that also sees the tube's hidden state (true
    /// inserted length, tip progress and position; privileged; never shipped)
    #[arg(long)]
    tip_oracle: bool,
    /// Diagnostic: keep where the tube was pressed when each trial ended (the phantom's
    /// hidden state; nti::diagnosis) in its study.jsonl line, under "diagnosis"
    #[arg(long)]
    diagnose: bool,
    /// Score this checkpoint instead of training one (the recipe flags are then ignored;
    /// not with --takeover-rounds, which trains its own first policy).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Score a committee of these checkpoints, comma-separated (their actions averaged,
    /// each keeping its own recurrent state and ensemble; nti_policy::Committee) instead
    /// of training one
    #[arg(long, value_delimiter = ',')]
    committee: Vec<PathBuf>,
    /// Expert-takeover (DAgger) rounds after the first training, each retrained from
    /// scratch and scored as `<tag>-r<k>` (nti::experiment::train_with_takeovers).
    #[arg(long, default_value_t = 0)]
    takeover_rounds: usize,
    /// Rollouts per takeover round.
    #[arg(long, default_value_t = 40)]
    takeover_rollouts: usize,
    /// Takeover rule: end-effector force level, prosthesis level (newtons) and the
    /// latest random hand-over step (see nti::experiment::TakeoverRule).
    #[arg(long, value_delimiter = ',', default_value = "5,2.5,150")]
    takeover_rule: Vec<f64>,
    /// Make the rounds DAgger rounds: the policy drives every whole rollout and a
    /// steady experienced operator labels each step (nti::experiment::collect_dagger);
    /// the takeover rule is unused
    #[arg(long)]
    dagger: bool,
    /// With --dagger: the share of steps on which the expert's label is executed
    /// instead of the policy's action (DAgger's beta, in [0, 1])
    #[arg(long, default_value_t = 0.0)]
    dagger_expert_fraction: f64,
    /// With --dagger: label with a bounded correction closing this share of the gap
    /// to the expert's plan per step, in (0, 1] (nti::experiment::DaggerLabel);
    /// without it the label is the increment to the plan's own pose
    #[arg(long)]
    dagger_correction: Option<f64>,
    /// With --dagger: the first N of the --takeover-rounds are expert-takeover rounds,
    /// the later ones DAgger rounds (nti::experiment::TakeoverPlan::takeovers_first)
    #[arg(long, default_value_t = 0)]
    takeovers_first: usize,
    /// The yardstick: score this scripted operator (doctor, experienced, novice) on the
    /// trial seeds instead of a policy; with --diagnose, where each trial loaded the
    /// nostril (nti::diagnosis::NostrilPeaks). Nothing is trained or loaded
    #[arg(long)]
    operator: Option<nti::sim::OperatorKind>,
}

fn config(a: Args) -> Result<PolicyStudyConfig, nti::Error> {
    if a.takeovers_first > 0 && !a.dagger {
        return Err(nti::Error::Config(
            "--takeovers-first orders takeover rounds before DAgger rounds: add --dagger".into(),
        ));
    }
    Ok(PolicyStudyConfig {
        loss: loss_form(&a.loss)?,
        ensembles: match &a.ensembles {
            Some(list) => list.split(',').map(String::from).collect(),
            None => vec![recipe_ensemble(a.variant)],
        },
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
        image_size: a.image.as_deref().map(image_size).transpose()?,
        seed: a.seed,
        trials: a.trials,
        skip_trials: a.skip_trials,
        test: a.test,
        score_checkpoints: a.score_checkpoints,
        oracle: a.oracle,
        history: a.history,
        tube_shape: a.tube_shape,
        tip_oracle: a.tip_oracle,
        diagnose: a.diagnose,
        committee: a.committee,
        checkpoint: a.checkpoint,
        operator: a.operator,
        takeover: takeover_plan(a.takeover_rounds, a.takeover_rollouts, &a.takeover_rule)?.map(
            |mut plan| {
                if a.dagger {
                    plan.kind = RoundKind::Dagger {
                        expert_fraction: a.dagger_expert_fraction,
                        label: match a.dagger_correction {
                            Some(rate_per_step) => DaggerLabel::Correction { rate_per_step },
                            None => DaggerLabel::Plan,
                        },
                    };
                    plan.takeovers_first = a.takeovers_first;
                }
                plan
            },
        ),
    })
}

fn main() -> ExitCode {
    // Candle's element-wise ops on the calling thread (nti_policy::threads).
    nti_policy::threads::candle_elementwise_inline();
    #[cfg(feature = "mimalloc")]
    nti_policy::allocator::keep_freed_pages();
    match config(Args::parse()).and_then(|c| run_policy_study(&c, &mut std::io::stdout())) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("policy_study: {e}");
            ExitCode::FAILURE
        }
    }
}
