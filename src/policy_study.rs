//! One run of the policy study (`policy_study`): demonstrations (cached per count and
//! DART noise), the force filter, training with one recipe, then closed-loop trials on
//! the validation seeds for each run-time ensemble asked for, one JSON line each in
//! `OUT/study.jsonl`, so runs compare side by side.
//!
//! With takeover rounds the first training is followed by expert-takeover rounds
//! ([`train_with_takeovers`]), each scored as `<tag>-r<k>`. Choices are made on the
//! validation seeds; [`PolicyStudyConfig::test`] runs the test seeds instead (once, for
//! the final table). Where [`crate::evaluation`] runs the fixed protocol over every
//! variant, this scores one recipe given setting by setting.
//!
//! ```
//! use nti::policy_study::{parse_ensemble, takeover_rule};
//! use nti_policy::{IndexOrder, Variant, Weighting};
//! let e = parse_ensemble("oldest:0.95", Variant::Racct).unwrap();
//! assert_eq!((e.order, e.decay, e.weighting), (IndexOrder::OldestFirst, 0.95, Weighting::Confidence));
//! assert_eq!(takeover_rule(&[5.0, 2.5, 150.0]).unwrap(), Default::default());
//! ```

use crate::diagnosis::{operator_nostril_peaks, run_diagnosed_trials, TrialDiagnosis};
use crate::experiment::{
    finished_steps, history_training_episodes, kept_demonstrations, oracle_training_episodes,
    run_history_trials, run_oracle_trials, run_tip_oracle_trials, run_trials,
    tip_oracle_training_episodes, train_with_takeovers, Demonstrator, KeptDemonstrations, Recipe,
    RoundKind, SeedSet, TakeoverPlan, TakeoverReport, TakeoverRule, HISTORY_ACTION_DIM,
    ORACLE_EXTRA_STATE, TIP_ORACLE_EXTRA_STATE,
};
use crate::perception::{add_tube_shape_state, Perception, PerceptionConfig};
use crate::system::{training_episodes, trial_metrics, TrialConfig};
use crate::Error;
use nti_data::ForceFilterConfig;
use nti_policy::{
    ChunkingPolicy, Committee, EnsembleConfig, IndexOrder, LossForm, LrSchedule, Policy,
    PolicyConfig, PolicyError, TrainConfig, Trainer, TrainingEpisode, Variant, Weighting,
};
use nti_sim::{CameraConfig, OperatorKind, PhantomConfig};
use serde_json::json;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// What one run of the study trains and scores (the flags of `policy_study`).
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyStudyConfig {
    /// The study directory (demonstrations, models, `study.jsonl`).
    pub out: PathBuf,
    /// Name of this run in `study.jsonl`.
    pub tag: String,
    /// The policy variant (small preset).
    pub variant: Variant,
    /// Demonstrations recorded on the demonstration seeds.
    pub demos: usize,
    /// DART noise while demonstrating, as a fraction of the increment limits (0: none).
    pub dart: f64,
    /// Diagnostic: demonstrations by the experienced operator without its random terms
    /// ([`nti_sim::OperatorProfile::steady`]); never shipped.
    pub steady: bool,
    /// Fraction of the safety thresholds the demonstrations must stay under.
    pub filter_fraction: f64,
    /// Training steps.
    pub steps: usize,
    /// Batch size.
    pub batch: usize,
    /// Learning rate (the backbone's too).
    pub lr: f64,
    /// The confidence variants' loss.
    pub loss: LossForm,
    /// Cosine learning-rate schedule instead of a constant one.
    pub cosine: bool,
    /// Warm-up steps.
    pub warmup: usize,
    /// Train without the CVAE (z = 0 in training as at run time).
    pub no_vae: bool,
    /// Recurrent window (recurrent variants only); `None`: the preset's.
    pub window: Option<usize>,
    /// The model image (height, width), pixels; `None`: the small preset's 48 × 64
    /// ([`image_size`] reads `HxW`).
    pub image_size: Option<(usize, usize)>,
    /// Seed of initialisation and shuffling.
    pub seed: u64,
    /// Run-time ensembles to score, each `order:decay` ([`parse_ensemble`]).
    pub ensembles: Vec<String>,
    /// Trials per ensemble.
    pub trials: usize,
    /// Seeds of the set skipped before the trials: `skip_trials` 60 with `trials` 60
    /// scores a second block (validation 30 060–30 119) that no choice made on the first
    /// 60 has seen.
    pub skip_trials: usize,
    /// Score on the test seeds instead of the validation seeds.
    pub test: bool,
    /// Also score every periodic checkpoint of the first training (first ensemble only).
    pub score_checkpoints: bool,
    /// Diagnostic: a policy that also sees the five prosthesis channels (privileged
    /// information; never shipped).
    pub oracle: bool,
    /// Diagnostic: a policy that also sees the tube's hidden state (true inserted length,
    /// tip progress and position; privileged, never shipped). First trainings only.
    pub tip_oracle: bool,
    /// Diagnostic: keep a [`crate::diagnosis::TrialDiagnosis`] of every trial in its
    /// study.jsonl line (`"diagnosis"`, one per trial: where the tube was pressed when
    /// it ended). Not with the oracles or a history.
    pub diagnose: bool,
    /// The policy also sees its own last `history` executed increments
    /// ([`crate::experiment::ActionHistory`]); 0: off. First trainings only for now.
    pub history: usize,
    /// The policy's state also carries the tube's shape outside the nose as Camera 1's
    /// tracker measures it ([`crate::perception::tube_shape_state`]; a model property,
    /// [`PolicyConfig::tube_shape_state`]).
    pub tube_shape: bool,
    /// Score this checkpoint instead of training one.
    pub checkpoint: Option<PathBuf>,
    /// Score a [`Committee`] of these checkpoints (their actions averaged) instead of
    /// training one; empty: none.
    pub committee: Vec<PathBuf>,
    /// Expert-takeover rounds after the first training (none: behaviour cloning only).
    pub takeover: Option<TakeoverPlan>,
    /// The yardstick: score this scripted operator on the trial seeds instead of a
    /// policy (the evaluation's operator trials; with [`PolicyStudyConfig::diagnose`],
    /// each trial's [`crate::diagnosis::NostrilPeaks`]). Nothing is trained or loaded.
    pub operator: Option<OperatorKind>,
}

impl PolicyStudyConfig {
    /// The model's configuration: the small preset with the loss, CVAE switch, oracle
    /// state, recurrent window and image size of this run, and the first of
    /// [`PolicyStudyConfig::ensembles`] as its own ensemble (the one its takeover
    /// rollouts run with and its checkpoint keeps).
    pub fn policy_config(&self) -> PolicyConfig {
        let mut cfg = PolicyConfig::small(self.variant);
        if let Some(Ok(e)) = self
            .ensembles
            .first()
            .map(|spec| parse_ensemble(spec, self.variant))
        {
            cfg.ensemble = e;
        }
        cfg.use_vae = !self.no_vae;
        if self.oracle {
            cfg.state_dim += ORACLE_EXTRA_STATE;
        }
        cfg.state_dim += self.history * HISTORY_ACTION_DIM;
        if self.tip_oracle {
            cfg.state_dim += TIP_ORACLE_EXTRA_STATE;
        }
        if self.tube_shape {
            add_tube_shape_state(&mut cfg);
        }
        cfg.loss.form = self.loss;
        if let Some(w) = self.window.filter(|_| cfg.recurrent_decoder) {
            cfg.recurrent_window = w;
        }
        if let Some((h, w)) = self.image_size {
            cfg.image_height = h;
            cfg.image_width = w;
        }
        cfg
    }

    /// The training settings: the small preset's with this run's steps, batch, learning
    /// rate, seed, warm-up and schedule, without a progress bar.
    pub fn train_config(&self) -> TrainConfig {
        TrainConfig {
            steps: self.steps,
            batch_size: self.batch,
            lr: self.lr,
            lr_backbone: self.lr,
            seed: self.seed,
            progress: false,
            warmup_steps: self.warmup,
            schedule: if self.cosine {
                LrSchedule::Cosine
            } else {
                LrSchedule::Constant
            },
            ..TrainConfig::small()
        }
    }

    /// The seed set scored: validation, or test with [`PolicyStudyConfig::test`].
    pub fn seed_set(&self) -> SeedSet {
        if self.test {
            SeedSet::Test
        } else {
            SeedSet::Validation
        }
    }

    /// The trial seeds: [`PolicyStudyConfig::trials`] of the set after its first
    /// [`PolicyStudyConfig::skip_trials`].
    pub fn trial_seeds(&self) -> std::ops::Range<u64> {
        self.seed_set().seeds_from(self.skip_trials, self.trials)
    }

    /// The takeover rounds to run, if any.
    pub fn takeover_plan(&self) -> Option<&TakeoverPlan> {
        self.takeover.as_ref().filter(|p| p.rounds > 0)
    }

    /// The demonstrations' directory: one per count and DART noise.
    pub fn demonstrations_dir(&self) -> PathBuf {
        self.out.join(format!(
            "demos-{}-dart{}{}",
            self.demos,
            self.dart,
            if self.steady { "-steady" } else { "" }
        ))
    }
}

/// The loss of a name: `paper` (Eq. 2 as written) or `detached` (L1 on the actions,
/// Eq. 2 on the confidence only).
pub fn loss_form(name: &str) -> Result<LossForm, Error> {
    match name {
        "paper" => Ok(LossForm::Paper),
        "detached" => Ok(LossForm::DetachedConfidence),
        l => Err(Error::Config(format!(
            "--loss {l}: expected paper or detached"
        ))),
    }
}

/// The model image size of `HxW` (height by width, pixels, e.g. `96x128`): each side
/// 8 to 480, so the small preset's three stride-2 stages keep a feature map.
///
/// ```
/// use nti::policy_study::image_size;
/// assert_eq!(image_size("96x128").unwrap(), (96, 128));
/// assert!(image_size("96").is_err());
/// assert!(image_size("0x64").is_err());
/// ```
pub fn image_size(spec: &str) -> Result<(usize, usize), Error> {
    let bad = || {
        Error::Config(format!(
            "--image {spec}: expected HxW, each side 8 to 480 pixels (e.g. 96x128)"
        ))
    };
    let (h, w) = spec.split_once(['x', 'X']).ok_or_else(bad)?;
    let side = |t: &str| {
        t.trim()
            .parse::<usize>()
            .ok()
            .filter(|v| (8..=480).contains(v))
            .ok_or_else(bad)
    };
    Ok((side(h)?, side(w)?))
}

/// The name [`loss_form`] reads for `form`.
pub fn loss_name(form: LossForm) -> &'static str {
    match form {
        LossForm::Paper => "paper",
        LossForm::DetachedConfidence => "detached",
    }
}

/// The ensemble `evaluate` runs `variant` with under [`Recipe::nti`], as an
/// `order:decay` spec for [`parse_ensemble`]: newest first m = 0.3 for the confidence
/// variants, ACT's oldest first m = 0.01 for ACT and RACT. `policy_study`'s default.
///
/// ```
/// use nti::policy_study::recipe_ensemble;
/// use nti_policy::Variant;
/// assert_eq!(recipe_ensemble(Variant::Racct), "newest:0.3");
/// assert_eq!(recipe_ensemble(Variant::Act), "oldest:0.01");
/// ```
pub fn recipe_ensemble(variant: Variant) -> String {
    let recipe = Recipe::nti();
    let (order, decay) = if variant.has_confidence_head() {
        recipe.confidence_ensemble
    } else {
        recipe.plain_ensemble
    };
    let order = match order {
        IndexOrder::OldestFirst => "oldest",
        IndexOrder::NewestFirst => "newest",
    };
    format!("{order}:{decay}")
}

/// The run-time ensemble of `spec`, `order:decay[:weighting]` with order `oldest` or
/// `newest` and weighting `confidence` or `exp`: by default confidence-weighted for the
/// variants with a confidence head, exponential otherwise; `exp` on a confidence
/// variant runs it without its confidences (a diagnostic), `confidence` on a variant
/// without a head is refused.
///
/// ```
/// use nti::policy_study::parse_ensemble;
/// use nti_policy::{Variant, Weighting};
/// let e = parse_ensemble("newest:0.3:exp", Variant::Racct).unwrap();
/// assert_eq!(e.weighting, Weighting::Exponential);
/// assert!(parse_ensemble("newest:0.3:confidence", Variant::Act).is_err());
/// ```
pub fn parse_ensemble(spec: &str, variant: Variant) -> Result<EnsembleConfig, Error> {
    let mut parts = spec.split(':');
    let (Some(order), Some(decay), weighting, None) =
        (parts.next(), parts.next(), parts.next(), parts.next())
    else {
        return Err(Error::Config(format!(
            "ensemble `{spec}`: expected order:decay or order:decay:weighting"
        )));
    };
    let order = match order {
        "oldest" => IndexOrder::OldestFirst,
        "newest" => IndexOrder::NewestFirst,
        o => {
            return Err(Error::Config(format!(
                "ensemble order `{o}`: expected oldest or newest"
            )))
        }
    };
    let decay: f64 = decay
        .parse()
        .map_err(|e| Error::Config(format!("ensemble decay `{decay}`: {e}")))?;
    let weighting = match weighting {
        None if variant.has_confidence_head() => Weighting::Confidence,
        None | Some("exp") => Weighting::Exponential,
        Some("confidence") if variant.has_confidence_head() => Weighting::Confidence,
        Some("confidence") => {
            return Err(Error::Config(format!(
                "ensemble `{spec}`: {variant} has no confidence head to weigh by"
            )))
        }
        Some(w) => {
            return Err(Error::Config(format!(
                "ensemble weighting `{w}`: expected confidence or exp"
            )))
        }
    };
    Ok(EnsembleConfig {
        decay,
        order,
        weighting,
    })
}

/// Most steps of `--history` (5 s at 10 Hz).
pub const MAX_HISTORY: usize = 50;

/// The takeover rule of `[ee_force_n, prosthesis_n, latest_step]` (newtons, newtons,
/// steps; the step is truncated to a whole number).
pub fn takeover_rule(values: &[f64]) -> Result<TakeoverRule, Error> {
    let [ee_force_n, prosthesis_n, latest] = values[..] else {
        return Err(Error::Config(
            "--takeover-rule: expected EE_N,PROSTHESIS_N,LATEST_STEP".into(),
        ));
    };
    if !(latest.is_finite() && latest >= 1.0) {
        return Err(Error::Config(format!(
            "--takeover-rule: LATEST_STEP must be a step count of at least 1, got {latest}"
        )));
    }
    let rule = TakeoverRule {
        ee_force_n,
        prosthesis_n,
        latest_step: latest as usize,
    };
    rule.validate()?;
    Ok(rule)
}

/// The takeover plan of `rounds` rounds of `rollouts` rollouts under the rule of
/// `rule` (see [`takeover_rule`]); `None` for no rounds.
///
/// ```
/// use nti::policy_study::takeover_plan;
/// assert_eq!(takeover_plan(0, 40, &[5.0, 2.5, 150.0]).unwrap(), None);
/// assert_eq!(takeover_plan(3, 40, &[5.0, 2.5, 150.0]).unwrap().unwrap().rounds, 3);
/// assert!(takeover_plan(3, 40, &[5.0]).is_err());
/// ```
pub fn takeover_plan(
    rounds: usize,
    rollouts: usize,
    rule: &[f64],
) -> Result<Option<TakeoverPlan>, Error> {
    if rounds == 0 {
        return Ok(None);
    }
    Ok(Some(TakeoverPlan {
        rounds,
        rollouts,
        rule: takeover_rule(rule)?,
        kind: RoundKind::Takeover,
        takeovers_first: 0,
    }))
}

/// `OUT/study.jsonl`, opened for appending (its directory made if needed), and its path.
/// Each line goes in one write: studies running side by side append to the same file.
fn open_study_lines(out: &Path) -> Result<(std::fs::File, PathBuf), Error> {
    let path = out.join("study.jsonl");
    std::fs::create_dir_all(out).map_err(|source| Error::Io {
        path: out.display().to_string(),
        source,
    })?;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .map_err(|source| Error::Io {
            path: path.display().to_string(),
            source,
        })?;
    Ok((file, path))
}

/// [`PolicyStudyConfig::operator`]: the scripted operator on the trial seeds, one line
/// in `study.jsonl` shaped as a policy's (`success`, `trials`, `peaks_of_successes`,
/// `ends`, and with `diagnose` a `"diagnosis"` entry per trial holding its
/// [`crate::diagnosis::NostrilPeaks`]).
fn score_operator(
    config: &PolicyStudyConfig,
    kind: OperatorKind,
    started: Instant,
    out: &mut dyn Write,
) -> Result<(), Error> {
    let seeds = config.trial_seeds();
    let trials = operator_nostril_peaks(&PhantomConfig::default(), kind, seeds.clone())?;
    let ok = trials.iter().filter(|t| t.success).count();
    let peaks: Vec<serde_json::Value> = trials
        .iter()
        .filter(|t| t.success)
        .map(|t| json!(t.metrics.per_channel(|c| c.peak_n)))
        .collect();
    let ends: Vec<String> = trials
        .iter()
        .map(|t| format!("{}: {}", t.seed, t.end))
        .collect();
    let mut line = json!({
        "tag": config.tag, "operator": kind.name(), "set": config.seed_set().name(),
        "success": ok, "trials": trials.len(), "first_seed": seeds.start,
        "peaks_of_successes": peaks, "ends": ends,
        "elapsed_s": started.elapsed().as_secs_f64(),
    });
    if config.diagnose {
        line["diagnosis"] = json!(trials
            .iter()
            .map(|t| json!({ "seed": t.seed, "nostril_peaks": t.nostril_peaks }))
            .collect::<Vec<_>>());
    }
    let (mut file, path) = open_study_lines(&config.out)?;
    let io = |source| Error::Io {
        path: path.display().to_string(),
        source,
    };
    file.write_all(format!("{line}\n").as_bytes()).map_err(io)?;
    writeln!(
        out,
        "{} operator {}: {ok}/{} on {} seeds",
        config.tag,
        kind.name(),
        trials.len(),
        config.seed_set().name()
    )
    .map_err(io)?;
    Ok(())
}

/// Runs the study of `config`: records the demonstrations unless kept, trains (or
/// loads [`PolicyStudyConfig::checkpoint`]) and scores each ensemble, then the takeover
/// rounds. Appends to `OUT/study.jsonl`; one line per score to `out`, progress to stderr.
pub fn run_policy_study(config: &PolicyStudyConfig, out: &mut dyn Write) -> Result<(), Error> {
    if config.checkpoint.is_some() && config.takeover_plan().is_some() {
        return Err(Error::Config(
            "--takeover-rounds trains its own first policy: drop --checkpoint".into(),
        ));
    }
    for spec in &config.ensembles {
        parse_ensemble(spec, config.variant)?;
    }
    if !config.committee.is_empty()
        && (config.checkpoint.is_some()
            || config.takeover_plan().is_some()
            || config.oracle
            || config.tip_oracle
            || config.history > 0)
    {
        return Err(Error::Config(
            "--committee scores saved checkpoints as they are: drop --checkpoint, \
             --takeover-rounds, --oracle and --history"
                .into(),
        ));
    }
    if config.history > 0 && (config.oracle || config.takeover_plan().is_some()) {
        return Err(Error::Config(
            "--history runs without --oracle and without takeover rounds (not yet supported)"
                .into(),
        ));
    }
    if config.tip_oracle
        && (config.oracle || config.history > 0 || config.takeover_plan().is_some())
    {
        return Err(Error::Config(
            "--tip-oracle runs alone: without --oracle, --history and takeover rounds".into(),
        ));
    }
    if config.diagnose && (config.oracle || config.tip_oracle || config.history > 0) {
        return Err(Error::Config(
            "--diagnose probes the plain policy: drop --oracle, --tip-oracle and --history".into(),
        ));
    }
    if config.history > MAX_HISTORY {
        return Err(Error::Config(format!(
            "--history {}: at most {MAX_HISTORY} steps",
            config.history
        )));
    }
    let started = Instant::now();
    if let Some(kind) = config.operator {
        if config.checkpoint.is_some()
            || !config.committee.is_empty()
            || config.takeover_plan().is_some()
            || config.oracle
            || config.tip_oracle
            || config.history > 0
        {
            return Err(Error::Config(
                "--operator scores a scripted operator alone: drop --checkpoint, --committee, \
                 --takeover-rounds, --oracle, --tip-oracle and --history"
                    .into(),
            ));
        }
        return score_operator(config, kind, started, out);
    }
    if !config.committee.is_empty() {
        let mut committee = Committee::load(&config.committee)?;
        for (dir, member) in config.committee.iter().zip(committee.members()) {
            same_variant(dir, member.config().variant(), config.variant)?;
        }
        let first = committee.members()[0].config();
        let perception = perception_for(first);
        let mut run = Run {
            config,
            perception: &perception,
            kept: None,
            window: first.recurrent_window,
            image: [first.image_height, first.image_width],
            tube_shape: first.tube_shape_state,
            started,
            out,
        };
        return run.score(&config.tag, &mut committee, json!(null), &config.ensembles);
    }
    if let Some(dir) = &config.checkpoint {
        // A saved policy is scored as it is: no demonstrations are recorded or read.
        let mut policy = ChunkingPolicy::load(dir)?;
        same_variant(dir, policy.config().variant(), config.variant)?;
        let perception = perception_for(policy.config());
        let mut run = Run {
            config,
            perception: &perception,
            kept: None,
            window: policy.config().recurrent_window,
            image: [policy.config().image_height, policy.config().image_width],
            tube_shape: policy.config().tube_shape_state,
            started,
            out,
        };
        return run.score(&config.tag, &mut policy, json!(null), &config.ensembles);
    }
    let (phantom, camera) = (PhantomConfig::default(), CameraConfig::default());
    let demonstrator = Demonstrator {
        dart_sigma_fraction: config.dart,
        steady: config.steady,
        ..Demonstrator::new(OperatorKind::Experienced)
    };
    let KeptDemonstrations {
        dataset,
        filter,
        kept,
    } = kept_demonstrations(
        &config.demonstrations_dir(),
        &phantom,
        &camera,
        &demonstrator,
        config.demos,
        config.filter_fraction,
    )?;
    let cfg = config.policy_config();
    let perception = perception_for(&cfg);
    let mut run = Run {
        config,
        perception: &perception,
        kept: Some(kept.len()),
        window: cfg.recurrent_window,
        image: [cfg.image_height, cfg.image_width],
        tube_shape: cfg.tube_shape_state,
        started,
        out,
    };
    let episodes = if config.oracle {
        oracle_training_episodes(&dataset, &kept, &perception)?
    } else if config.tip_oracle {
        tip_oracle_training_episodes(&dataset, &kept, &perception, &phantom)?
    } else if config.history > 0 {
        history_training_episodes(
            training_episodes(&dataset, &kept, &perception)?,
            config.history,
        )?
    } else {
        training_episodes(&dataset, &kept, &perception)?
    };
    eprintln!(
        "[{:4.0} s] {} of {} demonstrations kept",
        started.elapsed().as_secs_f64(),
        kept.len(),
        config.demos
    );
    let ckpt = config.out.join("models").join(&config.tag);
    if config.takeover_plan().is_some() && finished_steps(&ckpt) == Some(config.steps) {
        // A stopped run resumes at its rounds: the first training was scored already.
        eprintln!(
            "{}: first training finished before; resuming the rounds",
            ckpt.display()
        );
    } else {
        run.first_training(&cfg, &ckpt, episodes.clone())?;
    }
    if let Some(plan) = config.takeover_plan() {
        run.rounds(plan, &cfg, episodes, &filter, &ckpt)?;
    }
    Ok(())
}

/// The perception a policy of `cfg` is fed by (its image and state inputs).
fn perception_for(cfg: &PolicyConfig) -> Perception {
    Perception::new(PerceptionConfig::for_model(cfg))
}

/// A policy the study scores: one model or a [`Committee`], whose run-time ensemble
/// each scored line sets.
trait Scored: Policy {
    /// Sets the run-time ensemble (every member's, for a committee).
    fn set_ensemble(&mut self, ensemble: EnsembleConfig) -> Result<(), PolicyError>;
}

impl Scored for ChunkingPolicy {
    fn set_ensemble(&mut self, ensemble: EnsembleConfig) -> Result<(), PolicyError> {
        ChunkingPolicy::set_ensemble(self, ensemble)
    }
}

impl Scored for Committee {
    fn set_ensemble(&mut self, ensemble: EnsembleConfig) -> Result<(), PolicyError> {
        Committee::set_ensemble(self, ensemble)
    }
}

/// What the steps of one run share.
struct Run<'a> {
    config: &'a PolicyStudyConfig,
    perception: &'a Perception,
    /// Demonstrations kept by the filter (`None` for a loaded checkpoint).
    kept: Option<usize>,
    /// The model's recurrent window, as written to `study.jsonl`.
    window: usize,
    /// The model image (height, width), as written to `study.jsonl`.
    image: [usize; 2],
    /// Whether the model's state carries the tube's shape, as written to `study.jsonl`.
    tube_shape: bool,
    started: Instant,
    out: &'a mut dyn Write,
}

impl Run<'_> {
    /// The first training of a run and its scoring (every periodic checkpoint too with
    /// [`PolicyStudyConfig::score_checkpoints`]).
    fn first_training(
        &mut self,
        cfg: &PolicyConfig,
        ckpt: &Path,
        episodes: Vec<TrainingEpisode>,
    ) -> Result<(), Error> {
        let config = self.config;
        let mut trainer = Trainer::new(cfg, &config.train_config(), episodes)?;
        let report = trainer.run(Some(ckpt))?;
        let val_loss = report.validation.last().map(|v| v.1);
        eprintln!(
            "[{:4.0} s] trained {} steps, validation loss {val_loss:?}",
            self.started.elapsed().as_secs_f64(),
            config.steps
        );
        let diagnostics = trainer.chunk_diagnostics()?;
        let mut policy = trainer.into_policy()?;
        if config.score_checkpoints {
            let checkpoints = ckpt.join("checkpoints");
            let mut steps: Vec<PathBuf> = std::fs::read_dir(&checkpoints)
                .map_err(|source| Error::Io {
                    path: checkpoints.display().to_string(),
                    source,
                })?
                .flatten()
                .map(|e| e.path())
                .collect();
            steps.sort();
            let first = config.ensembles.first().cloned();
            let first = [first.unwrap_or_else(|| "newest:0.3".into())];
            for dir in steps {
                let mut p = ChunkingPolicy::load(&dir)?;
                let step = json!({ "checkpoint_step": dir.file_name().map(|n| n.to_string_lossy().to_string()) });
                self.score(&config.tag, &mut p, step, &first)?;
            }
        }
        let fit = json!({ "val_loss": val_loss, "chunk": diagnostics });
        self.score(&config.tag, &mut policy, fit, &config.ensembles)
    }

    /// The expert-takeover rounds after the first training (kept in `base`): each
    /// collects the latest policy's recoveries, retrains on the demonstrations plus every
    /// round's recoveries so far, and is scored as `<tag>-r<k>`.
    fn rounds(
        &mut self,
        plan: &TakeoverPlan,
        cfg: &PolicyConfig,
        episodes: Vec<TrainingEpisode>,
        filter: &ForceFilterConfig,
        base: &Path,
    ) -> Result<(), Error> {
        let (config, perception) = (self.config, self.perception);
        let mut on_round =
            |k: usize, report: &TakeoverReport, policy: &mut ChunkingPolicy| -> Result<(), Error> {
                eprintln!(
                    "[{:4.0} s] round {k}: {report:?}",
                    self.started.elapsed().as_secs_f64()
                );
                let fit = json!({ "takeover": report });
                let tag = format!("{}-r{k}", config.tag);
                // Scoring switches the ensemble; the next round's rollouts run with the
                // configured one.
                let configured = policy.config().ensemble;
                self.score(&tag, policy, fit, &config.ensembles)?;
                Ok(policy.set_ensemble(configured)?)
            };
        train_with_takeovers(
            cfg,
            &config.train_config(),
            episodes,
            Some(plan),
            perception,
            filter,
            base,
            &mut on_round,
        )?;
        Ok(())
    }

    /// Closed-loop trials for each ensemble of `ensembles`, one line each in study.jsonl.
    fn score(
        &mut self,
        tag: &str,
        policy: &mut dyn Scored,
        fit: serde_json::Value,
        ensembles: &[String],
    ) -> Result<(), Error> {
        let a = self.config;
        let (phantom, camera) = (PhantomConfig::default(), CameraConfig::default());
        let set = a.seed_set();
        let (mut file, path) = open_study_lines(&a.out)?;
        let io = |source| Error::Io {
            path: path.display().to_string(),
            source,
        };
        let trial_seeds = a.trial_seeds();
        for spec in ensembles {
            policy.set_ensemble(parse_ensemble(spec, a.variant)?)?;
            let (seeds, trial) = (trial_seeds.clone(), TrialConfig::default());
            let mut diagnoses: Vec<Option<TrialDiagnosis>> = Vec::new();
            let logs = if a.oracle {
                run_oracle_trials(policy, self.perception, &phantom, &camera, seeds, &trial)
            } else if a.tip_oracle {
                run_tip_oracle_trials(policy, self.perception, &phantom, &camera, seeds, &trial)
            } else if a.history > 0 {
                let p = self.perception;
                run_history_trials(policy, a.history, p, &phantom, &camera, seeds, &trial)
            } else if a.diagnose {
                let p = self.perception;
                let runs = run_diagnosed_trials(policy, p, &phantom, &camera, seeds, &trial)?;
                let (logs, found) = runs.into_iter().map(|(s, l, d)| ((s, l), d)).unzip();
                diagnoses = found;
                Ok(logs)
            } else {
                run_trials(policy, self.perception, &phantom, &camera, seeds, &trial)
            }?;
            let ok = logs.iter().filter(|(_, l)| l.end.is_success()).count();
            let peaks: Vec<serde_json::Value> = logs
                .iter()
                .filter(|(_, l)| l.end.is_success())
                .filter_map(|(_, l)| trial_metrics(l))
                .map(|m| json!(m.per_channel(|c| c.peak_n)))
                .collect();
            let ends: Vec<String> = logs
                .iter()
                .map(|(s, l)| format!("{s}: {}", l.end))
                .collect();
            let elapsed_s = self.started.elapsed().as_secs_f64();
            let mut line = json!({
                "tag": tag, "variant": a.variant.to_string(), "set": set.name(), "ensemble": spec, "success": ok, "trials": logs.len(), "first_seed": trial_seeds.start,
                "demos": a.demos, "kept": self.kept, "dart": a.dart, "steady": a.steady, "steps": a.steps, "batch": a.batch, "lr": a.lr, "loss": loss_name(a.loss),
                "cosine": a.cosine, "warmup": a.warmup, "vae": !a.no_vae, "oracle": a.oracle, "tip_oracle": a.tip_oracle, "history": a.history, "tube_shape": self.tube_shape, "window": self.window, "image": self.image, "checkpoint": a.checkpoint, "committee": a.committee, "seed": a.seed,
                "fit": fit, "peaks_of_successes": peaks, "ends": ends, "elapsed_s": elapsed_s,
            });
            if a.diagnose {
                line["diagnosis"] = json!(logs
                    .iter()
                    .zip(&diagnoses)
                    .map(|((s, _), d)| json!({ "seed": s, "diagnosis": d }))
                    .collect::<Vec<_>>());
            }
            // One write per line: studies running side by side append to the same file
            // (opened in append mode), and a line written in pieces could interleave.
            file.write_all(format!("{line}\n").as_bytes()).map_err(io)?;
            writeln!(
                self.out,
                "{tag} {spec}: {ok}/{} on {} seeds [{:.0} s]",
                logs.len(),
                set.name(),
                self.started.elapsed().as_secs_f64()
            )
            .map_err(|source| Error::Io {
                path: "stdout".into(),
                source,
            })?;
        }
        Ok(())
    }
}

/// A saved model of `saved` asked to be scored as `asked`: the variant names the ensembles
/// scored, and another variant's would score the model with an ensemble it was never
/// chosen with, so it is refused.
fn same_variant(dir: &Path, saved: Variant, asked: Variant) -> Result<(), Error> {
    if saved == asked {
        return Ok(());
    }
    Err(Error::Config(format!(
        "{}: a {saved} checkpoint asked to be scored as {asked}: pass --variant {saved}",
        dir.display()
    )))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::{STATE_DIM, TUBE_SHAPE_STATE};

    fn config() -> PolicyStudyConfig {
        PolicyStudyConfig {
            out: PathBuf::from("target/nti-study"),
            tag: "t".into(),
            variant: Variant::Racct,
            demos: 40,
            dart: 0.3,
            steady: false,
            filter_fraction: 0.7,
            steps: 123,
            batch: 4,
            lr: 2e-4,
            loss: LossForm::DetachedConfidence,
            cosine: true,
            warmup: 10,
            no_vae: true,
            window: Some(5),
            image_size: Some((96, 128)),
            seed: 9,
            ensembles: vec!["newest:0.3".into()],
            trials: 10,
            skip_trials: 0,
            test: false,
            score_checkpoints: false,
            oracle: true,
            history: 0,
            tube_shape: false,
            tip_oracle: false,
            diagnose: false,
            committee: Vec::new(),
            checkpoint: None,
            takeover: None,
            operator: None,
        }
    }

    #[test]
    fn the_run_settings_reach_the_model_and_the_training() {
        let c = config();
        let cfg = c.policy_config();
        let small = PolicyConfig::small(Variant::Racct);
        assert!(!cfg.use_vae);
        assert_eq!(cfg.state_dim, small.state_dim + ORACLE_EXTRA_STATE);
        assert_eq!(cfg.loss.form, LossForm::DetachedConfidence);
        assert_eq!(cfg.recurrent_window, 5);
        assert_eq!((cfg.image_height, cfg.image_width), (96, 128));
        assert_eq!(
            cfg.ensemble,
            parse_ensemble("newest:0.3", c.variant).unwrap()
        );
        cfg.validate().unwrap();
        let exp = PolicyStudyConfig {
            ensembles: vec!["newest:0.5:exp".into(), "oldest:0.01".into()],
            ..config()
        };
        let e = exp.policy_config().ensemble;
        assert_eq!(
            (e.order, e.decay, e.weighting),
            (IndexOrder::NewestFirst, 0.5, Weighting::Exponential)
        );
        let train = c.train_config();
        assert_eq!((train.steps, train.batch_size, train.seed), (123, 4, 9));
        assert_eq!((train.lr, train.lr_backbone), (2e-4, 2e-4));
        assert_eq!(
            (train.warmup_steps, train.schedule),
            (10, LrSchedule::Cosine)
        );
        assert!(!train.progress);
        assert_eq!(c.seed_set(), SeedSet::Validation);
        assert_eq!(c.trial_seeds(), 30_000..30_010);
        let second = PolicyStudyConfig {
            skip_trials: 60,
            ..config()
        };
        assert_eq!(second.trial_seeds(), 30_060..30_070);
        let test = PolicyStudyConfig {
            test: true,
            ..second
        };
        assert_eq!(test.trial_seeds(), 50_060..50_070);
        assert_eq!(
            c.demonstrations_dir(),
            PathBuf::from("target/nti-study/demos-40-dart0.3")
        );
        let steady = PolicyStudyConfig {
            steady: true,
            ..config()
        };
        assert_eq!(
            steady.demonstrations_dir(),
            PathBuf::from("target/nti-study/demos-40-dart0.3-steady")
        );
    }

    #[test]
    fn a_window_is_ignored_by_a_variant_without_a_recurrent_decoder() {
        let c = PolicyStudyConfig {
            variant: Variant::Acct,
            oracle: false,
            history: 0,
            tube_shape: false,
            tip_oracle: false,
            diagnose: false,
            committee: Vec::new(),
            ..config()
        };
        let small = PolicyConfig::small(Variant::Acct);
        assert_eq!(c.policy_config().recurrent_window, small.recurrent_window);
        assert_eq!(c.policy_config().state_dim, small.state_dim);
    }

    #[test]
    fn ensembles_weigh_by_confidence_only_with_a_confidence_head() {
        let e = parse_ensemble("newest:0.3", Variant::Act).unwrap();
        assert_eq!(
            (e.order, e.decay, e.weighting),
            (IndexOrder::NewestFirst, 0.3, Weighting::Exponential)
        );
        let e = parse_ensemble("oldest:0.01", Variant::Acct).unwrap();
        assert_eq!(e.weighting, Weighting::Confidence);
        let e = parse_ensemble("newest:0.3:exp", Variant::Racct).unwrap();
        assert_eq!(e.weighting, Weighting::Exponential);
        let e = parse_ensemble("newest:0.3:confidence", Variant::Racct).unwrap();
        assert_eq!(e.weighting, Weighting::Confidence);
        for bad in [
            "newest",
            "middle:0.3",
            "newest:fast",
            "",
            "newest:0.3:median",
            "newest:0.3:exp:1",
        ] {
            let e = parse_ensemble(bad, Variant::Racct).unwrap_err().to_string();
            assert!(e.contains("ensemble"), "{bad}: {e}");
        }
        let e = parse_ensemble("newest:0.3:confidence", Variant::Act).unwrap_err();
        assert!(e.to_string().contains("no confidence head"), "{e}");
    }

    #[test]
    fn the_default_ensemble_is_what_the_recipe_and_the_model_run() {
        for v in [Variant::Act, Variant::Acct, Variant::Ract, Variant::Racct] {
            let e = parse_ensemble(&recipe_ensemble(v), v).unwrap();
            assert_eq!(e, Recipe::nti().policy_config(v).ensemble, "{v}");
            assert_eq!(e, PolicyConfig::small(v).ensemble, "{v}");
        }
    }

    #[test]
    fn loss_names_round_trip_and_others_are_refused() {
        for form in [LossForm::Paper, LossForm::DetachedConfidence] {
            assert_eq!(loss_form(loss_name(form)).unwrap(), form);
        }
        assert!(loss_form("l2")
            .unwrap_err()
            .to_string()
            .contains("--loss l2"));
    }

    #[test]
    fn a_takeover_rule_needs_three_numbers() {
        let rule = takeover_rule(&[4.0, 1.5, 99.9]).unwrap();
        assert_eq!(
            (rule.ee_force_n, rule.prosthesis_n, rule.latest_step),
            (4.0, 1.5, 99)
        );
        assert!(takeover_rule(&[4.0, 1.5]).is_err());
        for bad in [
            [f64::NAN, 1.5, 150.0],
            [4.0, -1.0, 150.0],
            [4.0, 1.5, 0.5],
            [4.0, 1.5, f64::INFINITY],
        ] {
            let e = takeover_rule(&bad).unwrap_err().to_string();
            assert!(e.contains("takeover"), "{bad:?}: {e}");
        }
    }

    #[test]
    fn a_history_or_a_committee_that_cannot_run_is_refused_before_any_work() {
        let dir = tempfile::tempdir().unwrap();
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            history: 5,
            takeover: Some(TakeoverPlan {
                rounds: 1,
                rollouts: 2,
                rule: TakeoverRule::default(),
                kind: RoundKind::Takeover,
                takeovers_first: 0,
            }),
            ..config()
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("--history"), "{e}");
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            history: MAX_HISTORY + 1,
            oracle: false,
            takeover: None,
            ..config()
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("at most"), "{e}");
        assert!(!dir.path().join("study").exists(), "nothing was written");
        let c = PolicyStudyConfig {
            history: 4,
            oracle: false,
            ..config()
        };
        assert_eq!(c.policy_config().state_dim, 6 + 4 * HISTORY_ACTION_DIM);
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            committee: vec![dir.path().join("a"), dir.path().join("b")],
            checkpoint: Some(dir.path().join("a")),
            ..config()
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("--committee"), "{e}");
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            committee: vec![dir.path().join("missing")],
            oracle: false,
            takeover: None,
            ..config()
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("missing"), "{e}");
        assert!(!dir.path().join("study").exists(), "nothing was written");
    }

    #[test]
    fn a_checkpoint_with_takeover_rounds_or_a_bad_ensemble_is_refused_before_any_work() {
        let dir = tempfile::tempdir().unwrap();
        let plan = TakeoverPlan {
            rounds: 1,
            rollouts: 2,
            rule: TakeoverRule::default(),
            kind: RoundKind::Takeover,
            takeovers_first: 0,
        };
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            checkpoint: Some(dir.path().join("model")),
            takeover: Some(plan),
            ..config()
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("drop --checkpoint"), "{e}");
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            ensembles: vec!["newest:0.3".into(), "sideways:1".into()],
            ..config()
        };
        assert!(run_policy_study(&c, &mut Vec::new()).is_err());
        // Nothing was recorded.
        assert!(!dir.path().join("study").exists());
    }

    #[test]
    fn a_checkpoint_is_scored_without_recording_demonstrations() {
        // A missing checkpoint fails at once: before this was fixed, the run recorded
        // its 40 demonstrations first.
        let dir = tempfile::tempdir().unwrap();
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            checkpoint: Some(dir.path().join("no-such-model")),
            ..config()
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("no-such-model"), "{e}");
        assert!(!c.demonstrations_dir().exists());
    }

    #[test]
    fn a_policy_with_the_tube_shape_trains_on_it_and_its_checkpoint_runs_with_it() {
        let dir = tempfile::tempdir().unwrap();
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            demos: 3,
            dart: 0.0,
            filter_fraction: 1.0,
            steps: 2,
            image_size: None,
            oracle: false,
            tube_shape: true,
            trials: 1,
            ..config()
        };
        let cfg = c.policy_config();
        assert!(cfg.tube_shape_state);
        assert_eq!(cfg.state_dim, STATE_DIM + TUBE_SHAPE_STATE);
        run_policy_study(&c, &mut Vec::new()).unwrap();
        // The saved model says so, and scoring it builds the same state (a state of
        // another length would fail the policy's first step).
        let saved = ChunkingPolicy::load(&c.out.join("models").join("t")).unwrap();
        assert!(saved.config().tube_shape_state);
        assert_eq!(saved.config().state_dim, STATE_DIM + TUBE_SHAPE_STATE);
        let scored = PolicyStudyConfig {
            tag: "again".into(),
            tube_shape: false,
            checkpoint: Some(c.out.join("models").join("t")),
            ..c.clone()
        };
        run_policy_study(&scored, &mut Vec::new()).unwrap();
        let text = std::fs::read_to_string(c.out.join("study.jsonl")).unwrap();
        let lines: Vec<serde_json::Value> = text
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(lines.len(), 2);
        for line in &lines {
            assert_eq!(line["tube_shape"], true, "{line}");
            assert_eq!(line["trials"], 1);
        }
    }

    #[test]
    fn a_checkpoint_is_refused_under_another_variant() {
        // The shipped RACCT scored as RACT would run with RACT's ensemble (oldest first,
        // m 0.01): refused before any trial, nothing written.
        let dir = tempfile::tempdir().unwrap();
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            variant: Variant::Ract,
            oracle: false,
            ensembles: vec!["oldest:0.01".into()],
            checkpoint: Some(crate::system::shipped_checkpoint()),
            ..config()
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("pass --variant racct"), "{e}");
        assert!(!c.out.join("study.jsonl").exists());
        // So is a committee with such a member.
        let shipped = crate::system::shipped_checkpoint();
        let c = PolicyStudyConfig {
            checkpoint: None,
            committee: vec![shipped.clone(), shipped],
            ..c
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(e.to_string().contains("pass --variant racct"), "{e}");
        assert!(!c.out.join("study.jsonl").exists());
    }

    #[test]
    fn a_diagnosed_checkpoint_keeps_one_diagnosis_per_trial_in_a_new_directory() {
        // The study directory does not exist yet: scoring a checkpoint makes it.
        let dir = tempfile::tempdir().unwrap();
        let c = PolicyStudyConfig {
            out: dir.path().join("new").join("study"),
            oracle: false,
            diagnose: true,
            trials: 1,
            checkpoint: Some(crate::system::shipped_checkpoint()),
            ..config()
        };
        run_policy_study(&c, &mut Vec::new()).unwrap();
        let text = std::fs::read_to_string(c.out.join("study.jsonl")).unwrap();
        let line: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
        let diagnoses = line["diagnosis"].as_array().unwrap();
        assert_eq!(diagnoses.len(), 1);
        assert_eq!(diagnoses[0]["seed"], 30_000);
        let d: TrialDiagnosis = serde_json::from_value(diagnoses[0]["diagnosis"].clone()).unwrap();
        assert!(d.deepest_progress_m >= d.last.tip_progress_m);
        // Diagnosing an oracle is refused before any work.
        let c = PolicyStudyConfig {
            out: dir.path().join("other"),
            oracle: true,
            ..c
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(
            e.to_string().contains("--diagnose probes the plain policy"),
            "{e}"
        );
        assert!(!c.out.exists());
    }

    #[test]
    fn the_operator_yardstick_scores_its_trials_and_files_its_nostril_peaks() {
        let dir = tempfile::tempdir().unwrap();
        let c = PolicyStudyConfig {
            out: dir.path().join("study"),
            oracle: false,
            diagnose: true,
            trials: 2,
            operator: Some(OperatorKind::Experienced),
            ..config()
        };
        let mut said = Vec::new();
        run_policy_study(&c, &mut said).unwrap();
        assert!(String::from_utf8(said)
            .unwrap()
            .contains("operator experienced: 2/2"));
        // Nothing was trained or recorded: only the line.
        let entries: Vec<_> = std::fs::read_dir(&c.out).unwrap().collect();
        assert_eq!(entries.len(), 1);
        let text = std::fs::read_to_string(c.out.join("study.jsonl")).unwrap();
        let line: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
        assert_eq!(
            (line["success"].as_u64(), line["trials"].as_u64()),
            (Some(2), Some(2))
        );
        assert_eq!(line["first_seed"], 30_000);
        let peaks = line["peaks_of_successes"].as_array().unwrap();
        let diagnoses = line["diagnosis"].as_array().unwrap();
        for (k, (p, d)) in peaks.iter().zip(diagnoses).enumerate() {
            assert_eq!(d["seed"], 30_000 + k as u64);
            let n: crate::diagnosis::NostrilPeaks =
                serde_json::from_value(d["nostril_peaks"].clone()).unwrap();
            for (c, name) in ["Fx", "Fy", "Fz"].iter().enumerate() {
                assert_eq!(n.overall[c].peak_n, p[name].as_f64().unwrap());
            }
        }
        // An operator with a policy to score is refused before any work.
        let c = PolicyStudyConfig {
            out: dir.path().join("other"),
            checkpoint: Some(crate::system::shipped_checkpoint()),
            ..c
        };
        let e = run_policy_study(&c, &mut Vec::new()).unwrap_err();
        assert!(
            e.to_string()
                .contains("--operator scores a scripted operator alone"),
            "{e}"
        );
        assert!(!c.out.exists());
    }
}
