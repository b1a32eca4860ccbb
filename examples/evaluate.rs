//! The paper's experiment on the phantom: operator groups and the four policy variants.
//!
//! `cargo run --release --example evaluate -- [--quick] [--out DIR] [--trials 20]
//! [--set test|validation] [--recipe nti|paper] [--train-seeds 0,1,2]
//! [--variants act,acct,ract,racct] [--seeded-variants act,racct]`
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
//! trainings (`models/`) and finished groups of trials (`trials/`) are kept and reused.
//! `--quick` uses fewer demonstrations, training steps, takeover rollouts and trials.

use clap::Parser;
use nti::experiment::{Group, Recipe, SeedSet, Selection, Study};
use nti::report::{evaluation_report, seed_summary};
use nti_forces::Trial;
use nti_policy::{TrainConfig, Variant};
use nti_sim::OperatorKind;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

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
}

fn run(args: Args) -> Result<(), String> {
    let started = Instant::now();
    let mut recipe = if args.recipe == "paper" {
        Recipe::paper()
    } else {
        Recipe::nti()
    };
    let trials = args.trials.unwrap_or(if args.quick { 5 } else { 20 });
    recipe.demonstrations = args.demos.unwrap_or(if args.quick {
        12
    } else {
        recipe.demonstrations
    });
    recipe.train = TrainConfig {
        steps: args
            .steps
            .unwrap_or(if args.quick { 400 } else { recipe.train.steps }),
        ..recipe.train
    };
    if let Some(plan) = recipe.takeover.as_mut() {
        if args.quick {
            plan.rounds = 1;
            plan.rollouts = 10;
        }
        plan.rounds = args.takeover_rounds.unwrap_or(plan.rounds);
    }
    if let (true, Selection::BestOnValidation { trials }) = (args.quick, &mut recipe.selection) {
        *trials = 5;
    }
    let set = if args.set == "validation" {
        SeedSet::Validation
    } else {
        SeedSet::Test
    };
    let seeds = set.seeds(trials);
    eprintln!(
        "evaluate: recipe {}, trials on the {} seeds {}..{}, demonstrations on seeds {}..",
        recipe.name,
        set.name(),
        seeds.start,
        seeds.end,
        SeedSet::Demonstration.first()
    );
    let mut study =
        Study::open(&args.out, &recipe, args.filter_fraction).map_err(|e| e.to_string())?;
    let mut all: Vec<Trial> = Vec::new();
    for kind in [
        OperatorKind::Doctor,
        OperatorKind::Experienced,
        OperatorKind::Novice,
    ] {
        all.extend(
            study
                .trials(Group::Operator(kind), seeds.clone())
                .map_err(|e| e.to_string())?,
        );
    }
    let mut per_seed = Vec::new();
    let mut chosen = Vec::new();
    let first_seed = args.train_seeds.first().copied().unwrap_or(0);
    for variant in Variant::ALL
        .into_iter()
        .filter(|v| args.variants.contains(v))
    {
        let train_seeds = if args.seeded_variants.contains(&variant) {
            args.train_seeds.clone()
        } else {
            vec![first_seed]
        };
        for train_seed in train_seeds {
            let group = Group::Policy {
                variant,
                train_seed,
            };
            let done = study
                .trials(group, seeds.clone())
                .map_err(|e| e.to_string())?;
            // Trials without a force trace count as failures of the seed's rate.
            let ok = done.iter().filter(|t| t.success).count();
            per_seed.push((variant, train_seed, ok, trials));
            let (round, val) = study
                .chosen_round(variant, train_seed)
                .map_err(|e| e.to_string())?;
            if !val.is_empty() {
                chosen.push(format!(
                    "{variant} seed {train_seed}: round {round} (validation successes per round {val:?})"
                ));
            }
            all.extend(done);
        }
        eprintln!("[{:5.0} s] {variant} done", started.elapsed().as_secs_f64());
    }
    let seeded: Vec<String> = args.seeded_variants.iter().map(|v| v.to_string()).collect();
    let seeded = seeded.join(", ");
    let md = evaluation_report(&args.out, &all, &format!(
        "{trials} trials per group on the {} seeds {}..{}; recipe `{}`; {} demonstrations recorded on seeds {}.., {} kept (filter at {} of the safety thresholds); {} training steps per variant, {} expert-takeover rounds; training seeds {:?} for {} (the others: the first).{}\n\n{}",
        set.name(), seeds.start, seeds.end, recipe.name, recipe.demonstrations, SeedSet::Demonstration.first(),
        study.kept(), args.filter_fraction, recipe.train.steps, recipe.takeover.map_or(0, |p| p.rounds), args.train_seeds, seeded,
        if chosen.is_empty() { String::new() } else { format!(" Models chosen on the validation seeds: {}.", chosen.join("; ")) },
        seed_summary(&per_seed)
    ))
    .map_err(|e| e.to_string())?;
    println!("{md}");
    println!(
        "written to {} in {:.0} s",
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("evaluate: {e}");
            ExitCode::FAILURE
        }
    }
}
