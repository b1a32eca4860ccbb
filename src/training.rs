//! Training a policy on a recorded dataset (`train_racct`): the force filter (the
//! paper's 70 % rule), every kept frame turned into the model's input by the perception
//! of run time ([`crate::system::training_episodes`]), then the training, with the
//! recipe's expert-takeover rounds where it has any.
//!
//! ```
//! use nti::experiment::Recipe;
//! use nti::training::{DatasetTraining, Preset};
//! use nti_policy::Variant;
//! let mut run = DatasetTraining::new("demos".into(), "model".into(), Recipe::paper());
//! run.preset = Preset::Paper;
//! run.steps = Some(10);
//! let (cfg, train) = run.configs();
//! assert_eq!(run.variant, Variant::Racct);
//! assert!(cfg.confidence_head && cfg.recurrent_decoder);
//! assert_eq!(train.steps, 10);
//! ```

use crate::experiment::{selected_model, train_with_takeovers, Recipe, TakeoverPlan};
use crate::perception::{Perception, PerceptionConfig};
use crate::report::save_loss_curve;
use crate::system::training_episodes;
use crate::Error;
use nti_data::{filter_dataset, Dataset, ForceFilterConfig};
use nti_policy::{ChunkingPolicy, PolicyConfig, TrainConfig, Trainer, Variant};
use std::io::Write;
use std::path::PathBuf;
use std::str::FromStr;

/// The model size.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Preset {
    /// CPU minutes ([`PolicyConfig::small`], the recipe's training settings).
    Small,
    /// About 80 M parameters ([`PolicyConfig::paper`], [`TrainConfig::paper`]).
    Paper,
}

impl FromStr for Preset {
    type Err = Error;

    fn from_str(s: &str) -> Result<Self, Error> {
        match s {
            "small" => Ok(Preset::Small),
            "paper" => Ok(Preset::Paper),
            other => Err(Error::Config(format!(
                "--preset {other}: expected small or paper"
            ))),
        }
    }
}

impl std::fmt::Display for Preset {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Preset::Small => "small",
            Preset::Paper => "paper",
        })
    }
}

/// What a training on a dataset runs (the flags of `train_racct`).
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetTraining {
    /// The dataset directory.
    pub data: PathBuf,
    /// The checkpoint directory to write.
    pub out: PathBuf,
    /// The policy variant.
    pub variant: Variant,
    /// The model size.
    pub preset: Preset,
    /// Training steps; `None`: the preset's.
    pub steps: Option<usize>,
    /// Seed of initialisation and shuffling.
    pub seed: u64,
    /// Train on every episode, not only those the force filter keeps.
    pub no_filter: bool,
    /// Fraction of the safety thresholds the demonstrations must stay under.
    pub filter_fraction: f64,
    /// Loss, CVAE, schedule, ensemble and takeover rounds.
    pub recipe: Recipe,
    /// Expert-takeover rounds; `None`: the recipe's (a recipe without any gets rounds of
    /// 40 rollouts with the default rule).
    pub takeover_rounds: Option<usize>,
    /// Validation trials per model for choosing among the rounds
    /// ([`Selection::with_trials`](crate::experiment::Selection::with_trials) of the
    /// recipe's selection); `None`: the recipe's.
    pub selection_trials: Option<usize>,
}

impl DatasetTraining {
    /// `train_racct`'s defaults: RACCT, small, seed 0, the 70 % filter.
    pub fn new(data: PathBuf, out: PathBuf, recipe: Recipe) -> Self {
        DatasetTraining {
            data,
            out,
            variant: Variant::Racct,
            preset: Preset::Small,
            steps: None,
            seed: 0,
            no_filter: false,
            filter_fraction: 0.7,
            recipe,
            takeover_rounds: None,
            selection_trials: None,
        }
    }

    /// The recipe with [`DatasetTraining::takeover_rounds`] and
    /// [`DatasetTraining::selection_trials`] applied.
    pub fn recipe(&self) -> Recipe {
        let mut recipe = self.recipe.clone();
        if let Some(rounds) = self.takeover_rounds {
            let plan = recipe.takeover.get_or_insert(TakeoverPlan {
                rounds,
                rollouts: 40,
                rule: Default::default(),
                kind: Default::default(),
                takeovers_first: 0,
            });
            plan.rounds = rounds;
        }
        if let Some(trials) = self.selection_trials {
            recipe.selection = recipe.selection.with_trials(trials);
        }
        recipe
    }

    /// The model's configuration (the preset's, with the recipe applied) and the
    /// training settings (the recipe's for `small`, the paper's for `paper`, with the
    /// steps and seed of this run).
    pub fn configs(&self) -> (PolicyConfig, TrainConfig) {
        let recipe = self.recipe();
        let (mut cfg, mut train) = match self.preset {
            Preset::Small => (PolicyConfig::small(self.variant), recipe.train.clone()),
            Preset::Paper => (PolicyConfig::paper(self.variant), TrainConfig::paper()),
        };
        recipe.apply(&mut cfg);
        if let Some(s) = self.steps {
            train.steps = s;
        }
        train.seed = self.seed;
        (cfg, train)
    }

    /// The force filter of this run.
    pub fn filter(&self) -> ForceFilterConfig {
        let mut filter = ForceFilterConfig::default();
        filter.thresholds.filter_fraction = self.filter_fraction;
        filter
    }
}

/// Trains as `run` says and writes the checkpoint (weights, config, normalisation
/// statistics) into `run.out`: with takeover rounds, the model the recipe's selection
/// chooses (the rounds' work kept under `OUT/takeover-work`); without, the trained model
/// and `loss.png`, its loss curve. The result's line goes to `out`, progress to stderr.
pub fn train_on_dataset(run: &DatasetTraining, out: &mut dyn Write) -> Result<(), Error> {
    let recipe = run.recipe();
    let (cfg, mut train) = run.configs();
    let dataset = Dataset::open(&run.data)?;
    let filter = run.filter();
    let positions: Vec<usize> = if run.no_filter {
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
        return Err(Error::Config(format!(
            "only {} usable episode(s): collect more demonstrations",
            positions.len()
        )));
    }
    let perception = Perception::new(PerceptionConfig::for_model(&cfg));
    eprintln!("perceiving {} episodes ...", positions.len());
    let episodes = training_episodes(&dataset, &positions, &perception)?;
    train.progress = true;
    train.validation_episodes = train.validation_episodes.min(episodes.len() - 1).max(1);
    let stdout = |source| Error::Io {
        path: "stdout".into(),
        source,
    };
    if let Some(plan) = recipe.takeover.filter(|p| p.rounds > 0) {
        let work = run.out.join("takeover-work");
        train_with_takeovers(
            &cfg,
            &train,
            episodes,
            Some(&plan),
            &perception,
            &filter,
            &work,
            &mut |k, report, _| {
                eprintln!("round {k} ({}): {report:?}", plan.round_kind(k).name());
                Ok(())
            },
        )?;
        // The recipe's selection: the last round, or the best on the validation seeds.
        let (k, chosen, successes) =
            selected_model(&work, plan.rounds, recipe.selection, &perception)?;
        ChunkingPolicy::load(&chosen)?.save(&run.out)?;
        return writeln!(
            out,
            "trained with {}; round {k} chosen ({:?}; validation successes per round {successes:?}); checkpoint in {}",
            plan.describe(),
            recipe.selection,
            run.out.display()
        )
        .map_err(stdout);
    }
    let mut trainer = Trainer::new(&cfg, &train, episodes)?;
    let report = trainer.run(Some(&run.out))?;
    trainer.save(&run.out)?;
    let title = format!("{} ({}) training", run.variant, run.preset);
    save_loss_curve(&report, &title, &run.out.join("loss.png"))?;
    let last = report.history.last().map_or(f32::NAN, |r| r.loss);
    let val = report.validation.last().map_or(f32::NAN, |v| v.1);
    writeln!(
        out,
        "trained {} steps in {:.0} s: final loss {last:.4}, validation {val:.4}; checkpoint in {}",
        report.steps,
        report.elapsed_s,
        run.out.display()
    )
    .map_err(stdout)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::Selection;

    #[test]
    fn presets_read_and_print_their_names() {
        for p in [Preset::Small, Preset::Paper] {
            assert_eq!(p.to_string().parse::<Preset>().unwrap(), p);
        }
        let e = "huge".parse::<Preset>().unwrap_err().to_string();
        assert_eq!(e, "--preset huge: expected small or paper");
    }

    #[test]
    fn the_small_preset_trains_with_the_recipe_and_the_paper_preset_with_the_paper() {
        let mut run = DatasetTraining::new("d".into(), "o".into(), Recipe::nti());
        run.variant = Variant::Acct;
        run.seed = 7;
        let (cfg, train) = run.configs();
        assert_eq!(cfg, Recipe::nti().policy_config(Variant::Acct));
        assert_eq!(
            train,
            TrainConfig {
                seed: 7,
                ..Recipe::nti().train
            }
        );
        run.preset = Preset::Paper;
        run.steps = Some(3);
        let (cfg, train) = run.configs();
        let mut paper = PolicyConfig::paper(Variant::Acct);
        Recipe::nti().apply(&mut paper);
        assert_eq!(cfg, paper);
        assert_eq!(
            train,
            TrainConfig {
                steps: 3,
                seed: 7,
                ..TrainConfig::paper()
            }
        );
    }

    #[test]
    fn takeover_rounds_override_the_recipes_or_add_a_plan_to_a_recipe_without() {
        let mut run = DatasetTraining::new("d".into(), "o".into(), Recipe::nti());
        assert_eq!(run.recipe(), Recipe::nti());
        run.takeover_rounds = Some(1);
        let plan = run.recipe().takeover.unwrap();
        assert_eq!((plan.rounds, plan.rollouts), (1, 80));
        run.recipe = Recipe::paper();
        run.takeover_rounds = Some(2);
        let plan = run.recipe().takeover.unwrap();
        assert_eq!((plan.rounds, plan.rollouts), (2, 40));
        assert_eq!(plan.rule, Default::default());
    }

    #[test]
    fn selection_trials_override_the_recipes_selection() {
        let mut run = DatasetTraining::new("d".into(), "o".into(), Recipe::paper());
        assert_eq!(run.recipe().selection, Selection::Last);
        run.selection_trials = Some(20);
        assert_eq!(
            run.recipe().selection,
            Selection::BestOnValidation { trials: 20 }
        );
        // Today's recipe with two rounds and 20 trials keeps its kind of selection,
        // with the tolerance's share of the trials (3 of 60: 1 of 20).
        run.recipe = Recipe::nti();
        run.takeover_rounds = Some(2);
        let recipe = run.recipe();
        assert_eq!(recipe.takeover.unwrap().rounds, 2);
        assert_eq!(
            recipe.selection,
            Selection::GentlestOnValidation {
                trials: 20,
                tolerance: 1
            }
        );
        assert_eq!(recipe.loss_form, Recipe::nti().loss_form);
    }

    #[test]
    fn a_missing_dataset_is_an_error_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        let run =
            DatasetTraining::new(dir.path().join("none"), dir.path().join("o"), Recipe::nti());
        let e = train_on_dataset(&run, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("none"), "{e}");
        assert!(!dir.path().join("o").exists());
    }
}
