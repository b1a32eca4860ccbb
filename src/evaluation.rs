//! The paper's experiment on the phantom (`evaluate`): the operator groups and the
//! policy variants on one seed set, over a [`Study`] directory, and the report.
//!
//! 1. Scripted operator groups (doctor, experienced, novice) intubate the phantoms of the
//!    chosen seed set.
//! 2. The recipe's demonstrations are recorded and force-filtered, and each variant is
//!    trained on them with the recipe, once per training seed ([`Study::policy`]).
//! 3. Each trained policy intubates the same phantoms as every other group (the loop of
//!    [`crate::system::run_autonomous_trial`], one [`crate::system::control_step`] a
//!    frame).
//! 4. The table beside the paper's Table I, the radar chart and the success per training
//!    seed ([`crate::report::evaluation_report`], [`crate::report::seed_summary`]) are
//!    written to the study directory, with `trials.jsonl`.
//!
//! [`nti::experiment`](crate::experiment) holds the protocol's parts (seed sets, recipe,
//! study); this module runs the whole evaluation over them.
//!
//! ```
//! use nti::evaluation::EvaluationConfig;
//! use nti::experiment::Recipe;
//! let config = EvaluationConfig { quick: true, ..EvaluationConfig::new(Recipe::nti()) };
//! assert_eq!(config.trials(), 5);
//! assert_eq!(config.recipe().train.steps, 400);
//! ```

use crate::experiment::{Group, Recipe, SeedSet, Selection, Study};
use crate::report::{evaluation_report, seed_summary};
use crate::Error;
use nti_forces::Trial;
use nti_policy::{TrainConfig, Variant};
use nti_sim::OperatorKind;
use std::io::Write;
use std::ops::Range;
use std::path::PathBuf;
use std::time::Instant;

/// Trials per group of a full evaluation (the paper's 20).
pub const TRIALS: usize = 20;

/// What `--quick` changes: minutes instead of hours.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct QuickSettings {
    /// Trials per group.
    pub trials: usize,
    /// Demonstrations recorded before filtering.
    pub demonstrations: usize,
    /// Training steps per variant.
    pub steps: usize,
    /// Expert-takeover rounds (where the recipe has any).
    pub takeover_rounds: usize,
    /// Rollouts per takeover round.
    pub takeover_rollouts: usize,
    /// Validation trials per model (where the recipe chooses the round on them).
    pub selection_trials: usize,
}

/// `evaluate --quick`: 5 trials, 12 demonstrations, 400 steps, one takeover round of 10
/// rollouts, 5 validation trials per round.
pub const QUICK: QuickSettings = QuickSettings {
    trials: 5,
    demonstrations: 12,
    steps: 400,
    takeover_rounds: 1,
    takeover_rollouts: 10,
    selection_trials: 5,
};

/// What an evaluation runs (the flags of `evaluate`).
#[derive(Debug, Clone, PartialEq)]
pub struct EvaluationConfig {
    /// The study directory (dataset, checkpoints, trials, table, radar chart).
    pub out: PathBuf,
    /// Trials per group; `None`: [`TRIALS`] ([`QUICK`]'s with `quick`).
    pub trials: Option<usize>,
    /// Demonstrations to record before filtering; `None`: the recipe's.
    pub demos: Option<usize>,
    /// Training steps per variant; `None`: the recipe's.
    pub steps: Option<usize>,
    /// Fraction of the safety thresholds the demonstrations must stay under.
    pub filter_fraction: f64,
    /// The seed set of the trials (the test seeds for the table).
    pub set: SeedSet,
    /// The training recipe before the overrides of this configuration.
    pub recipe: Recipe,
    /// Training seeds: each of `seeded_variants` is trained once per seed.
    pub train_seeds: Vec<u64>,
    /// The policy variants to train and run.
    pub variants: Vec<Variant>,
    /// The variants trained once per training seed; the others once, with the first.
    pub seeded_variants: Vec<Variant>,
    /// Expert-takeover rounds per training; `None`: the recipe's ([`QUICK`]'s with
    /// `quick`). Ignored by a recipe without takeover rounds.
    pub takeover_rounds: Option<usize>,
    /// [`QUICK`] wherever no explicit value is given.
    pub quick: bool,
    /// Keep every finished training's round recordings (the rollouts' frames, about
    /// 6 GB a DAgger round) instead of deleting them ([`Study::keep_round_recordings`]).
    pub keep_rollouts: bool,
}

impl EvaluationConfig {
    /// `evaluate`'s defaults with `recipe`: `target/nti-evaluate`, the test seeds, the
    /// 70 % filter, training seed 0, all four variants, no overrides.
    pub fn new(recipe: Recipe) -> Self {
        EvaluationConfig {
            out: PathBuf::from("target/nti-evaluate"),
            trials: None,
            demos: None,
            steps: None,
            filter_fraction: 0.7,
            set: SeedSet::Test,
            recipe,
            train_seeds: vec![0],
            variants: Variant::ALL.to_vec(),
            seeded_variants: Variant::ALL.to_vec(),
            takeover_rounds: None,
            quick: false,
            keep_rollouts: false,
        }
    }

    /// Trials per group.
    pub fn trials(&self) -> usize {
        self.trials
            .unwrap_or(if self.quick { QUICK.trials } else { TRIALS })
    }

    /// The recipe with this configuration's overrides: demonstrations, steps, takeover
    /// rounds, and with `quick` the rest of [`QUICK`].
    pub fn recipe(&self) -> Recipe {
        let mut recipe = self.recipe.clone();
        recipe.demonstrations = self.demos.unwrap_or(if self.quick {
            QUICK.demonstrations
        } else {
            recipe.demonstrations
        });
        recipe.train = TrainConfig {
            steps: self.steps.unwrap_or(if self.quick {
                QUICK.steps
            } else {
                recipe.train.steps
            }),
            ..recipe.train
        };
        if let Some(plan) = recipe.takeover.as_mut() {
            if self.quick {
                plan.rounds = QUICK.takeover_rounds;
                plan.rollouts = QUICK.takeover_rollouts;
            }
            plan.rounds = self.takeover_rounds.unwrap_or(plan.rounds);
        }
        if self.quick && recipe.selection != Selection::Last {
            recipe.selection = recipe.selection.with_trials(QUICK.selection_trials);
        }
        recipe
    }

    /// The variants to run, in the table's order ([`Variant::ALL`]), each with its
    /// training seeds.
    pub fn trainings(&self) -> Vec<(Variant, Vec<u64>)> {
        let first_seed = self.train_seeds.first().copied().unwrap_or(0);
        Variant::ALL
            .into_iter()
            .filter(|v| self.variants.contains(v))
            .map(|variant| {
                let seeds = if self.seeded_variants.contains(&variant) {
                    self.train_seeds.clone()
                } else {
                    vec![first_seed]
                };
                (variant, seeds)
            })
            .collect()
    }
}

/// The trials of one training of a policy variant, for the report.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TrainingRun {
    /// The variant.
    pub variant: Variant,
    /// Its training seed.
    pub train_seed: u64,
    /// Successful trials (trials without a force trace count as failures).
    pub successes: usize,
    /// Trials run.
    pub trials: usize,
    /// The round the recipe's selection chose.
    pub round: usize,
    /// Validation successes of every round compared (empty for [`Selection::Last`]).
    pub validation: Vec<usize>,
}

/// The paragraph above the evaluation's table: what was run, with which recipe, and the
/// success per training seed.
pub fn evaluation_header(
    config: &EvaluationConfig,
    recipe: &Recipe,
    seeds: &Range<u64>,
    kept: usize,
    runs: &[TrainingRun],
) -> String {
    let seeded: Vec<String> = config
        .seeded_variants
        .iter()
        .map(|v| v.to_string())
        .collect();
    let chosen: Vec<String> = runs
        .iter()
        .filter(|r| !r.validation.is_empty())
        .map(|r| {
            format!(
                "{} seed {}: round {} (validation successes per round {:?})",
                r.variant, r.train_seed, r.round, r.validation
            )
        })
        .collect();
    let per_seed: Vec<(Variant, u64, usize, usize)> = runs
        .iter()
        .map(|r| (r.variant, r.train_seed, r.successes, r.trials))
        .collect();
    format!(
        "{} trials per group on the {} seeds {}..{}; recipe `{}`{}; {} demonstrations recorded on seeds {}.., {} kept (filter at {} of the safety thresholds); {} training steps per variant, {}; training seeds {:?} for {} (the others: the first).{}\n\n{}",
        config.trials(),
        config.set.name(),
        seeds.start,
        seeds.end,
        recipe.name,
        if recipe.tube_shape_state {
            " (the state carries the tube's shape outside the nose)"
        } else {
            ""
        },
        recipe.demonstrations,
        SeedSet::Demonstration.first(),
        kept,
        config.filter_fraction,
        recipe.train.steps,
        recipe
            .takeover
            .filter(|p| p.rounds > 0)
            .map_or("no rounds after the first training".into(), |p| p.describe()),
        config.train_seeds,
        seeded.join(", "),
        if chosen.is_empty() {
            String::new()
        } else {
            format!(" Models chosen on the validation seeds: {}.", chosen.join("; "))
        },
        seed_summary(&per_seed)
    )
}

/// Runs the evaluation of `config` (resuming whatever its study directory holds), writes
/// the report there and the table's Markdown and where it was written to `out`. Progress
/// goes to stderr.
pub fn run_evaluation(config: &EvaluationConfig, out: &mut dyn Write) -> Result<(), Error> {
    let started = Instant::now();
    let recipe = config.recipe();
    let trials = config.trials();
    let seeds = config.set.seeds(trials);
    eprintln!(
        "evaluate: recipe {}, trials on the {} seeds {}..{}, demonstrations on seeds {}..",
        recipe.name,
        config.set.name(),
        seeds.start,
        seeds.end,
        SeedSet::Demonstration.first()
    );
    let mut study = Study::open(&config.out, &recipe, config.filter_fraction)?;
    study.keep_round_recordings(config.keep_rollouts);
    let mut all: Vec<Trial> = Vec::new();
    for kind in [
        OperatorKind::Doctor,
        OperatorKind::Experienced,
        OperatorKind::Novice,
    ] {
        all.extend(study.trials(Group::Operator(kind), seeds.clone())?);
    }
    let mut runs = Vec::new();
    for (variant, train_seeds) in config.trainings() {
        for train_seed in train_seeds {
            let group = Group::Policy {
                variant,
                train_seed,
            };
            let done = study.trials(group, seeds.clone())?;
            let (round, validation) = study.chosen_round(variant, train_seed)?;
            runs.push(TrainingRun {
                variant,
                train_seed,
                successes: done.iter().filter(|t| t.success).count(),
                trials,
                round,
                validation,
            });
            all.extend(done);
        }
        eprintln!("[{:5.0} s] {variant} done", started.elapsed().as_secs_f64());
    }
    let header = evaluation_header(config, &recipe, &seeds, study.kept(), &runs);
    let md = evaluation_report(&config.out, &all, &header)?;
    writeln!(
        out,
        "{md}\nwritten to {} in {:.0} s",
        config.out.display(),
        started.elapsed().as_secs_f64()
    )
    .map_err(|source| Error::Io {
        path: "stdout".into(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quick_sets_every_count_the_flags_leave_open() {
        let config = EvaluationConfig {
            quick: true,
            ..EvaluationConfig::new(Recipe::nti())
        };
        let recipe = config.recipe();
        assert_eq!(config.trials(), 5);
        assert_eq!(recipe.demonstrations, 12);
        assert_eq!(recipe.train.steps, 400);
        let plan = recipe.takeover.unwrap();
        assert_eq!((plan.rounds, plan.rollouts), (1, 10));
        // The recipe's tolerance of 3 in 60 trials is none in 5.
        assert_eq!(
            recipe.selection,
            Selection::GentlestOnValidation {
                trials: 5,
                tolerance: 0
            }
        );
        // Everything else is the recipe's.
        assert_eq!(recipe.loss_form, Recipe::nti().loss_form);
        assert_eq!(recipe.train.batch_size, Recipe::nti().train.batch_size);
    }

    #[test]
    fn explicit_values_win_over_quick_and_the_recipe() {
        let config = EvaluationConfig {
            quick: true,
            trials: Some(7),
            demos: Some(30),
            steps: Some(50),
            takeover_rounds: Some(2),
            ..EvaluationConfig::new(Recipe::nti())
        };
        let recipe = config.recipe();
        assert_eq!(config.trials(), 7);
        assert_eq!((recipe.demonstrations, recipe.train.steps), (30, 50));
        let plan = recipe.takeover.unwrap();
        assert_eq!((plan.rounds, plan.rollouts), (2, 10));
    }

    #[test]
    fn without_overrides_the_recipe_is_unchanged() {
        for recipe in [Recipe::nti(), Recipe::paper()] {
            let config = EvaluationConfig::new(recipe.clone());
            assert_eq!(config.recipe(), recipe);
            assert_eq!(config.trials(), TRIALS);
        }
        // The paper's recipe has no rounds for --takeover-rounds or --quick to set.
        let config = EvaluationConfig {
            quick: true,
            takeover_rounds: Some(3),
            ..EvaluationConfig::new(Recipe::paper())
        };
        assert_eq!(config.recipe().takeover, None);
        assert_eq!(config.recipe().selection, Selection::Last);
    }

    #[test]
    fn unseeded_variants_train_once_with_the_first_seed_in_table_order() {
        let config = EvaluationConfig {
            train_seeds: vec![4, 5, 6],
            variants: vec![Variant::Racct, Variant::Act, Variant::Acct],
            seeded_variants: vec![Variant::Racct],
            ..EvaluationConfig::new(Recipe::nti())
        };
        assert_eq!(
            config.trainings(),
            [
                (Variant::Act, vec![4]),
                (Variant::Acct, vec![4]),
                (Variant::Racct, vec![4, 5, 6]),
            ]
        );
    }

    #[test]
    fn the_header_names_the_run_and_the_chosen_rounds() {
        let config = EvaluationConfig {
            trials: Some(4),
            train_seeds: vec![0, 1],
            seeded_variants: vec![Variant::Act, Variant::Racct],
            ..EvaluationConfig::new(Recipe::nti())
        };
        let recipe = config.recipe();
        let runs = [
            TrainingRun {
                variant: Variant::Act,
                train_seed: 0,
                successes: 3,
                trials: 4,
                round: 2,
                validation: vec![1, 2, 4],
            },
            TrainingRun {
                variant: Variant::Act,
                train_seed: 1,
                successes: 1,
                trials: 4,
                round: 1,
                validation: Vec::new(),
            },
        ];
        let header = evaluation_header(&config, &recipe, &(50_000..50_004), 70, &runs);
        assert_eq!(
            header,
            "4 trials per group on the test seeds 50000..50004; recipe `nti` (the state carries \
             the tube's shape outside the nose); 80 demonstrations \
             recorded on seeds 1.., 70 kept (filter at 0.7 of the safety thresholds); 2000 \
             training steps per variant, 3 DAgger rounds; training seeds [0, 1] for \
             act, racct (the others: the first). Models chosen on the validation seeds: act \
             seed 0: round 2 (validation successes per round [1, 2, 4]).\n\n\
             | variant | success per training seed | mean ± std |\n|---|---|---|\n\
             | act | 3/4, 1/4 | 50.0 ± 35.4 % |\n"
        );
        // The paper's formulation has no such input, and its header says none.
        let paper = evaluation_header(&config, &Recipe::paper(), &(50_000..50_004), 70, &runs);
        assert!(paper.contains("recipe `paper`; "), "{paper}");
    }
}
