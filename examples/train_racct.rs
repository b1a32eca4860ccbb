//! Train a policy on the filtered demonstrations of a dataset.
//!
//! `cargo run --release --example train_racct -- --data DIR --out CHECKPOINT
//! [--variant act|acct|ract|racct] [--preset small|paper] [--steps N] [--seed S]`
//!
//! Filters the dataset by force (the paper's 70 % rule), turns every kept frame into the
//! model's input with the same perception as at run time, trains with progress and
//! validation loss, writes the checkpoint (weights, config, normalisation statistics)
//! and `loss.png`, the loss curve, into the checkpoint directory.

use clap::Parser;
use nti::experiment::{selected_model, train_with_takeovers, Recipe, TakeoverPlan};
use nti::perception::{Perception, PerceptionConfig};
use nti::system::training_episodes;
use nti_data::{filter_dataset, Dataset, ForceFilterConfig};
use nti_forces::{plot_lines, NamedSeries};
use nti_policy::{ChunkingPolicy, PolicyConfig, TrainConfig, Trainer, Variant};
use std::process::ExitCode;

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
}

fn run(args: Args) -> Result<(), String> {
    let mut recipe = Recipe::by_name(&args.recipe).map_err(|e| e.to_string())?;
    if let Some(rounds) = args.takeover_rounds {
        let plan = recipe.takeover.get_or_insert(TakeoverPlan {
            rounds,
            rollouts: 40,
            rule: Default::default(),
        });
        plan.rounds = rounds;
    }
    let (mut cfg, mut train) = match args.preset.as_str() {
        "small" => (PolicyConfig::small(args.variant), recipe.train.clone()),
        "paper" => (PolicyConfig::paper(args.variant), TrainConfig::paper()),
        other => return Err(format!("--preset {other}: expected small or paper")),
    };
    recipe.apply(&mut cfg);
    if let Some(s) = args.steps {
        train.steps = s;
    }
    train.seed = args.seed;
    let dataset = Dataset::open(&args.data).map_err(|e| e.to_string())?;
    let mut filter = ForceFilterConfig::default();
    filter.thresholds.filter_fraction = args.filter_fraction;
    let positions: Vec<usize> = if args.no_filter {
        (0..dataset.len()).collect()
    } else {
        let report = filter_dataset(&dataset, &filter);
        eprintln!(
            "force filter: kept {} of {} episodes",
            report.kept_count(),
            report.verdicts.len()
        );
        report.kept_positions()
    };
    if positions.len() < 2 {
        return Err(format!(
            "only {} usable episode(s): collect more demonstrations",
            positions.len()
        ));
    }
    let perception = Perception::new(PerceptionConfig {
        image_width: cfg.image_width,
        image_height: cfg.image_height,
        ..Default::default()
    });
    eprintln!("perceiving {} episodes ...", positions.len());
    let episodes =
        training_episodes(&dataset, &positions, &perception).map_err(|e| e.to_string())?;
    train.progress = true;
    train.validation_episodes = train.validation_episodes.min(episodes.len() - 1).max(1);
    if let Some(plan) = recipe.takeover.filter(|p| p.rounds > 0) {
        let work = args.out.join("takeover-work");
        train_with_takeovers(
            &cfg,
            &train,
            episodes,
            Some(&plan),
            &perception,
            &filter,
            &work,
            &mut |k, report, _| {
                eprintln!("takeover round {k}: {report:?}");
                Ok(())
            },
        )
        .map_err(|e| e.to_string())?;
        // The recipe's selection: the last round, or the best on the validation seeds.
        let (k, chosen, successes) =
            selected_model(&work, plan.rounds, recipe.selection, &perception)
                .map_err(|e| e.to_string())?;
        ChunkingPolicy::load(&chosen)
            .and_then(|p| p.save(&args.out))
            .map_err(|e| e.to_string())?;
        println!(
            "trained with {} takeover rounds; round {k} chosen ({:?}; validation successes per round {successes:?}); checkpoint in {}",
            plan.rounds,
            recipe.selection,
            args.out.display()
        );
        return Ok(());
    }
    let mut trainer = Trainer::new(&cfg, &train, episodes).map_err(|e| e.to_string())?;
    let report = trainer.run(Some(&args.out)).map_err(|e| e.to_string())?;
    trainer.save(&args.out).map_err(|e| e.to_string())?;
    let mut series = vec![NamedSeries {
        name: "training loss".into(),
        points: report
            .history
            .iter()
            .map(|r| (r.step as f64, f64::from(r.loss)))
            .collect(),
    }];
    if !report.validation.is_empty() {
        series.push(NamedSeries {
            name: "validation loss".into(),
            points: report
                .validation
                .iter()
                .map(|(s, l)| (*s as f64, f64::from(*l)))
                .collect(),
        });
    }
    let title = format!("{} ({}) training", args.variant, args.preset);
    plot_lines(
        &series,
        &title,
        "step",
        "loss",
        false,
        args.out.join("loss.png"),
    )
    .map_err(|e| e.to_string())?;
    let last = report.history.last().map_or(f32::NAN, |r| r.loss);
    let val = report.validation.last().map_or(f32::NAN, |v| v.1);
    println!(
        "trained {} steps in {:.0} s: final loss {last:.4}, validation {val:.4}; checkpoint in {}",
        report.steps,
        report.elapsed_s,
        args.out.display()
    );
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("train_racct: {e}");
            ExitCode::FAILURE
        }
    }
}
