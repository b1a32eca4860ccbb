//! The evaluation protocol as a library: three disjoint seed sets, demonstrations
//! collected on their own seeds (optionally with DART noise injection), and closed-loop
//! trials of a policy on a seed set.
//!
//! Every choice of a training recipe is made by closed-loop success on
//! [`SeedSet::Validation`]; [`SeedSet::Test`] is run once, for the table. Demonstrations
//! use [`SeedSet::Demonstration`]. The three ranges never overlap.
//!
//! ```
//! use nti::experiment::SeedSet;
//! let val: Vec<u64> = SeedSet::Validation.seeds(3).collect();
//! assert_eq!(val, [30_000, 30_001, 30_002]);
//! assert!(SeedSet::Demonstration.seeds(1000).all(|s| s < SeedSet::Validation.first()));
//! ```

use crate::perception::{Perception, PerceptionConfig};
use crate::system::{
    quantile, record_episode, run_phantom_trial, training_episodes, trial_metrics, write_episode,
    TrialConfig, TrialEnd, TrialLog,
};
use crate::Error;
use nti_core::{Channel, PoseIncrement};
use nti_data::{
    filter_dataset, Dataset, DatasetInfo, DatasetWriter, EpisodeMeta, ForceFilterConfig,
};
use nti_forces::{ChannelMetrics, TraceMetrics, Trial};
use nti_policy::{
    ChunkingPolicy, IndexOrder, LossForm, Policy, PolicyConfig, TrainConfig, Trainer,
    TrainingEpisode, Variant,
};
use nti_sim::{
    run_episode, CameraConfig, Controller, EpisodeOptions, EpisodeRecord, OperatorKind, Phantom,
    PhantomConfig, ScriptedOperator,
};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use serde_json::json;
use std::cell::Cell;
use std::io::Write;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::rc::Rc;

/// One of the protocol's three disjoint seed ranges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeedSet {
    /// Phantoms the demonstrations are recorded on (seeds 1 ..).
    Demonstration,
    /// Phantoms every choice is made on (seeds 30 000 ..).
    Validation,
    /// Phantoms of the final table, run once (seeds 50 000 ..).
    Test,
}

impl SeedSet {
    /// Most seeds a set may hold (the ranges are this far apart at least).
    pub const CAPACITY: u64 = 20_000;

    /// The first seed of the set.
    pub const fn first(self) -> u64 {
        match self {
            SeedSet::Demonstration => 1,
            SeedSet::Validation => 30_000,
            SeedSet::Test => 50_000,
        }
    }

    /// The first `n` seeds of the set (at most [`SeedSet::CAPACITY`]).
    pub fn seeds(self, n: usize) -> Range<u64> {
        self.seeds_from(0, n)
    }

    /// `n` seeds of the set after its first `skip`, never past [`SeedSet::CAPACITY`]:
    /// a second block of the same set that no choice made on the first block has seen
    /// (e.g. judging a selection rule that chose on `seeds(60)` on `seeds_from(60, 60)`).
    ///
    /// ```
    /// use nti::experiment::SeedSet;
    /// assert_eq!(SeedSet::Validation.seeds_from(60, 60), 30_060..30_120);
    /// assert_eq!(SeedSet::Validation.seeds_from(0, 3), SeedSet::Validation.seeds(3));
    /// let last = SeedSet::Validation.seeds_from(19_990, 50);
    /// assert_eq!(last.end, SeedSet::Validation.first() + SeedSet::CAPACITY);
    /// ```
    pub fn seeds_from(self, skip: usize, n: usize) -> Range<u64> {
        let start = (skip as u64).min(Self::CAPACITY);
        let end = start.saturating_add(n as u64).min(Self::CAPACITY);
        self.first() + start..self.first() + end
    }

    /// The set's name in reports.
    pub const fn name(self) -> &'static str {
        match self {
            SeedSet::Demonstration => "demonstration",
            SeedSet::Validation => "validation",
            SeedSet::Test => "test",
        }
    }
}

/// A training recipe: the demonstrations, the loss, the schedule and the run-time
/// ensemble, for the `small` preset of every variant. [`Recipe::paper`] is the paper's
/// formulation at the small size; [`Recipe::nti`] is the one chosen on the validation
/// seeds (docs/policy.md gives the numbers that chose each departure).
#[derive(Debug, Clone, PartialEq)]
pub struct Recipe {
    /// The recipe's name in reports.
    pub name: &'static str,
    /// Demonstrations recorded (before the force filter).
    pub demonstrations: usize,
    /// DART noise while demonstrating, a fraction of the increment limits (0: none).
    pub dart_sigma_fraction: f64,
    /// The confidence variants' loss.
    pub loss_form: LossForm,
    /// Whether the CVAE encoder gives z in training (ACT; z = 0 at run time either way).
    pub use_vae: bool,
    /// Training steps, batch, learning rate, warm-up and schedule.
    pub train: TrainConfig,
    /// Ensemble order and decay of the confidence variants.
    pub confidence_ensemble: (IndexOrder, f64),
    /// Ensemble order and decay of ACT and RACT.
    pub plain_ensemble: (IndexOrder, f64),
    /// Expert-takeover rounds after the first training (none: behaviour cloning of
    /// the demonstrations only).
    pub takeover: Option<TakeoverPlan>,
    /// Which of a training's models (the first training and each takeover round) is
    /// the result.
    pub selection: Selection,
    /// Whether the policy's state also carries the tube's shape outside the nose
    /// ([`crate::perception::tube_shape_state`], [`PolicyConfig::tube_shape_state`]).
    pub tube_shape_state: bool,
}

/// How the result of a training with takeover rounds is chosen among its models (the
/// first training, round 0, and each round's retraining).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Selection {
    /// The last round's model.
    Last,
    /// The model with the most successes in closed-loop trials on the first `trials`
    /// validation seeds ([`SeedSet::Validation`]); a tie goes to the later round, which
    /// was trained on more data. Never the test seeds.
    BestOnValidation {
        /// Validation trials per model.
        trials: usize,
    },
    /// Among the models within `tolerance` successes of the most successful one on the
    /// first `trials` validation seeds, the one whose successes pressed on the nostril
    /// least: the lowest mean, over its successful trials, of the summed peak forces of
    /// the nostril sensor (Fx + Fy + Fz, [`ValidationScore::peak_sum_n`]). A tie goes
    /// to more successes, then to the later round. Never the test seeds (sixteenth
    /// sitting: as many successes as [`Selection::BestOnValidation`] over five training
    /// seeds, with 11–26 % lower nostril peaks; docs/policy.md).
    GentlestOnValidation {
        /// Validation trials per model.
        trials: usize,
        /// How many successes fewer than the best a model may have and still be chosen.
        tolerance: usize,
    },
}

impl Selection {
    /// This selection with `trials` validation trials per model: the tolerance of
    /// [`Selection::GentlestOnValidation`] keeps its share of the trials (rounded
    /// down), and [`Selection::Last`] becomes [`Selection::BestOnValidation`].
    ///
    /// ```
    /// use nti::experiment::Selection;
    /// let s = Selection::GentlestOnValidation { trials: 60, tolerance: 3 };
    /// assert_eq!(s.with_trials(20), Selection::GentlestOnValidation { trials: 20, tolerance: 1 });
    /// assert_eq!(Selection::Last.with_trials(5), Selection::BestOnValidation { trials: 5 });
    /// ```
    pub fn with_trials(self, trials: usize) -> Self {
        match self {
            Selection::Last | Selection::BestOnValidation { .. } => {
                Selection::BestOnValidation { trials }
            }
            Selection::GentlestOnValidation {
                trials: old,
                tolerance,
            } => Selection::GentlestOnValidation {
                trials,
                tolerance: (tolerance * trials).checked_div(old).unwrap_or(0),
            },
        }
    }
}

impl Recipe {
    /// The paper's formulation at the small size: Eq. 2 as written, the CVAE, constant
    /// learning rate, m = 0.95 oldest first (ACT's index order) for the confidence
    /// variants and ACT's m = 0.01 for the others, 40 demonstrations without noise.
    pub fn paper() -> Self {
        Recipe {
            name: "paper",
            demonstrations: 40,
            dart_sigma_fraction: 0.0,
            loss_form: LossForm::Paper,
            use_vae: true,
            train: TrainConfig::small(),
            confidence_ensemble: (IndexOrder::OldestFirst, 0.95),
            plain_ensemble: (IndexOrder::OldestFirst, 0.01),
            takeover: None,
            selection: Selection::Last,
            tube_shape_state: false,
        }
    }

    /// The recipe chosen on the validation seeds (docs/policy.md gives the numbers):
    /// the ensemble newest first at m = 0.3 (0/20 → 15/20 on the same weights), ACT's
    /// L1 on the actions with Eq. 2 training only the confidence, 80 demonstrations
    /// (as many successes as the paper's loss on 40, 15/20, with 19–34 % lower nostril
    /// peaks), and three DAgger rounds of 80 rollouts ([`RoundKind::Dagger`]: the policy
    /// drives, the steady experienced operator's correction label
    /// ([`DaggerLabel::Correction`], 0.2 of the gap per step) is executed on half of the
    /// steps, every step is labelled; thirteenth sitting), the result chosen among the
    /// four models (the first training and the three rounds) on 60 validation trials
    /// (fifteenth sitting: more successes than two rounds chosen on 20 trials, over five
    /// training seeds judged on 60 further validation seeds) as the gentlest of those
    /// within 3 successes of the best ([`Selection::GentlestOnValidation`]; sixteenth
    /// sitting: as many successes on the further seeds, 11–26 % lower nostril peaks),
    /// with the tube's shape outside the nose in the state (eighteenth sitting: 284
    /// against 278 of 300 on a fresh validation block over five training seeds, at
    /// nostril peaks within 0.04 N). scripts/make_shipped_model.sh trains the shipped
    /// RACCT with it (training seed 1).
    pub fn nti() -> Self {
        Recipe {
            name: "nti",
            demonstrations: 80,
            loss_form: LossForm::DetachedConfidence,
            confidence_ensemble: (IndexOrder::NewestFirst, 0.3),
            takeover: Some(TakeoverPlan {
                rounds: 3,
                rollouts: 80,
                rule: TakeoverRule::default(),
                kind: RoundKind::Dagger {
                    expert_fraction: 0.5,
                    label: DaggerLabel::Correction { rate_per_step: 0.2 },
                },
                takeovers_first: 0,
            }),
            selection: Selection::GentlestOnValidation {
                trials: 60,
                tolerance: 3,
            },
            tube_shape_state: true,
            ..Recipe::paper()
        }
    }

    /// The model configuration of `variant` under this recipe (small preset).
    pub fn policy_config(&self, variant: Variant) -> PolicyConfig {
        let mut cfg = PolicyConfig::small(variant);
        self.apply(&mut cfg);
        cfg
    }

    /// Sets the recipe's loss, CVAE switch, ensemble and state inputs on any
    /// configuration (e.g. the paper preset's).
    pub fn apply(&self, cfg: &mut PolicyConfig) {
        cfg.loss.form = self.loss_form;
        cfg.use_vae = self.use_vae;
        if self.tube_shape_state {
            crate::perception::add_tube_shape_state(cfg);
        }
        let (order, decay) = if cfg.confidence_head {
            self.confidence_ensemble
        } else {
            self.plain_ensemble
        };
        cfg.ensemble.order = order;
        cfg.ensemble.decay = decay;
    }

    /// The recipe of a name: `nti` or `paper`.
    pub fn by_name(name: &str) -> Result<Self, Error> {
        match name {
            "nti" => Ok(Recipe::nti()),
            "paper" => Ok(Recipe::paper()),
            other => Err(Error::Config(format!(
                "recipe `{other}`: expected nti or paper"
            ))),
        }
    }
}

/// DART (Laskey et al. 2017): the robot executes the operator's increment plus Gaussian
/// noise while the operator's own, clean increment is what gets recorded, so the
/// demonstrations show how the operator brings a drifted tube back.
///
/// The noise's standard deviation is `sigma_fraction` of the per-step increment limits
/// on each axis (translation in x and z, rotation about y).
pub struct NoisyExecution<C: Controller> {
    inner: C,
    rng: ChaCha8Rng,
    noise_translation: Normal<f64>,
    noise_rotation: Normal<f64>,
    clean: Vec<PoseIncrement>,
}

impl<C: Controller> NoisyExecution<C> {
    /// Wraps `inner`; `seed` drives the noise.
    pub fn new(
        inner: C,
        phantom: &PhantomConfig,
        sigma_fraction: f64,
        seed: u64,
    ) -> Result<Self, Error> {
        if !(sigma_fraction.is_finite() && (0.0..=1.0).contains(&sigma_fraction)) {
            return Err(Error::Config(format!(
                "DART noise {sigma_fraction} must lie in [0, 1] (a fraction of the increment limits)"
            )));
        }
        let limits = phantom.control.limits;
        let normal =
            |s: f64| Normal::new(0.0, s).map_err(|e| Error::Config(format!("DART noise: {e}")));
        Ok(NoisyExecution {
            inner,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0xDA27_0000_0000_0000),
            noise_translation: normal(sigma_fraction * limits.max_translation_m)?,
            noise_rotation: normal(sigma_fraction * limits.max_rotation_rad)?,
            clean: Vec::new(),
        })
    }

    /// The operator's clean increments, one per step so far.
    pub fn clean(&self) -> &[PoseIncrement] {
        &self.clean
    }
}

impl<C: Controller> Controller for NoisyExecution<C> {
    fn act(&mut self, phantom: &Phantom) -> PoseIncrement {
        let clean = self.inner.act(phantom);
        self.clean.push(clean);
        PoseIncrement::new(
            clean.dx_m + self.noise_translation.sample(&mut self.rng),
            clean.dz_m + self.noise_translation.sample(&mut self.rng),
            clean.dtheta_rad + self.noise_rotation.sample(&mut self.rng),
        )
    }
}

/// Who records a demonstration: a scripted operator, with DART noise in what is
/// executed and, as a diagnostic, without the operator's random terms.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Demonstrator {
    /// The scripted operator.
    pub operator: OperatorKind,
    /// DART noise while demonstrating, a fraction of the increment limits (0: none).
    pub dart_sigma_fraction: f64,
    /// Diagnostic: the operator's profile without its random terms
    /// ([`nti_sim::OperatorProfile::steady`]); never the project's demonstrations.
    pub steady: bool,
}

impl Demonstrator {
    /// `operator` as it is calibrated, without noise injection.
    pub fn new(operator: OperatorKind) -> Self {
        Demonstrator {
            operator,
            dart_sigma_fraction: 0.0,
            steady: false,
        }
    }

    /// The name written with a demonstration: the operator's, with `+steady` for the
    /// diagnostic profile and `+dart<σ>` when noise was injected.
    ///
    /// ```
    /// use nti::experiment::Demonstrator;
    /// use nti_sim::OperatorKind;
    /// let d = Demonstrator { dart_sigma_fraction: 0.3, ..Demonstrator::new(OperatorKind::Experienced) };
    /// assert_eq!(d.name(), "experienced+dart0.3");
    /// assert_eq!(Demonstrator { steady: true, ..d }.name(), "experienced+steady+dart0.3");
    /// ```
    pub fn name(&self) -> String {
        let mut name = self.operator.name().to_string();
        if self.steady {
            name.push_str("+steady");
        }
        if self.dart_sigma_fraction > 0.0 {
            name.push_str(&format!("+dart{}", self.dart_sigma_fraction));
        }
        name
    }

    /// The scripted operator for phantom `seed`.
    fn scripted(&self, seed: u64) -> ScriptedOperator {
        let profile = self.operator.profile();
        let profile = if self.steady {
            profile.steady()
        } else {
            profile
        };
        ScriptedOperator::with_profile(self.operator, profile, seed)
    }
}

/// Records one scripted demonstration on phantom `seed`, with DART noise when
/// `demonstrator.dart_sigma_fraction > 0` (the recorded actions are then the
/// operator's clean increments, clamped to the increment limits as any executed one).
pub fn demonstration(
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    demonstrator: &Demonstrator,
    seed: u64,
) -> Result<EpisodeRecord, Error> {
    let mut op = demonstrator.scripted(seed);
    let sigma = demonstrator.dart_sigma_fraction;
    if sigma == 0.0 {
        return record_episode(phantom, camera, &mut op, seed);
    }
    let mut noisy = NoisyExecution::new(op, phantom, sigma, seed)?;
    let mut record = record_episode(phantom, camera, &mut noisy, seed)?;
    if noisy.clean.len() != record.steps.len() {
        return Err(Error::Config(format!(
            "DART episode {seed}: {} operator increments for {} steps",
            noisy.clean.len(),
            record.steps.len()
        )));
    }
    for (step, clean) in record.steps.iter_mut().zip(&noisy.clean) {
        step.action = clean.clamped(&phantom.control.limits);
    }
    Ok(record)
}

/// Records the demonstrations of `seeds` into `writer` (see [`demonstration`]), each
/// under [`Demonstrator::name`].
pub fn collect_demonstrations(
    writer: &mut DatasetWriter,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    demonstrator: &Demonstrator,
    seeds: Range<u64>,
) -> Result<Vec<EpisodeMeta>, Error> {
    let name = demonstrator.name();
    seeds
        .map(|seed| {
            let record = demonstration(phantom, camera, demonstrator, seed)?;
            write_episode(writer, &record, &name, seed)
        })
        .collect()
}

/// Closed-loop trials of `policy` on each seed (a fresh phantom each).
pub fn run_trials(
    policy: &mut dyn Policy,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seeds: Range<u64>,
    config: &TrialConfig,
) -> Result<Vec<(u64, TrialLog)>, Error> {
    seeds
        .map(|seed| {
            run_phantom_trial(
                policy,
                perception,
                phantom,
                camera,
                seed,
                config,
                &mut |_, _, _| {},
            )
            .map(|log| (seed, log))
        })
        .collect()
}

/// **Diagnostic only, never shipped**: a policy that is also given the five prosthesis
/// channels (privileged: a patient has no force-sensing prosthesis), appended to its
/// state as at recording time. Trained on [`oracle_training_episodes`] and run by
/// [`run_oracle_trials`], it measures how much the missing information costs.
pub struct ProsthesisOracle<'a> {
    inner: &'a mut dyn Policy,
    phantom: nti_sim::SharedPhantom,
}

impl<'a> ProsthesisOracle<'a> {
    /// Wraps `inner`, reading the prosthesis of `phantom` at every step.
    pub fn new(inner: &'a mut dyn Policy, phantom: nti_sim::SharedPhantom) -> Self {
        ProsthesisOracle { inner, phantom }
    }
}

impl Policy for ProsthesisOracle<'_> {
    fn reset(&mut self) {
        self.inner.reset();
    }

    fn act(
        &mut self,
        observation: &nti_policy::Observation,
    ) -> Result<nti_policy::PolicyAction, nti_policy::PolicyError> {
        let mut seen = observation.clone();
        let forces = self.phantom.borrow().last_prosthesis().value.forces_n;
        seen.state.extend(forces.iter().map(|&f| f as f32));
        self.inner.act(&seen)
    }
}

/// The prosthesis channels a [`ProsthesisOracle`] adds to the state.
pub const ORACLE_EXTRA_STATE: usize = 5;

/// [`training_episodes`] with each step's recorded prosthesis channels appended to the
/// state (state `[x, z, θ, Fx, Fy, Fz, F_x, F_y, F_z, F1, F2]`): the oracle's training data.
pub fn oracle_training_episodes(
    dataset: &Dataset,
    positions: &[usize],
    perception: &Perception,
) -> Result<Vec<TrainingEpisode>, Error> {
    let plain = training_episodes(dataset, positions, perception)?;
    plain
        .into_iter()
        .zip(positions)
        .map(|(ep, &p)| {
            let entry = dataset.episode(p)?;
            with_extra_state(&ep, ORACLE_EXTRA_STATE, |t, states| {
                let forces = entry.values[t].prosthesis.forces_n;
                states.extend(forces.iter().map(|&f| f as f32));
                Ok(())
            })
        })
        .collect()
}

/// `ep` with `extra` values appended to every step's state, the ones `per_step(t,
/// states)` pushes after step `t`'s own state; images and actions unchanged.
fn with_extra_state(
    ep: &TrainingEpisode,
    extra: usize,
    mut per_step: impl FnMut(usize, &mut Vec<f32>) -> Result<(), Error>,
) -> Result<TrainingEpisode, Error> {
    let d = ep.state_dim();
    let mut states = Vec::with_capacity(ep.len() * (d + extra));
    for t in 0..ep.len() {
        states.extend_from_slice(ep.state(t));
        per_step(t, &mut states)?;
    }
    Ok(TrainingEpisode::new(
        ep.image_shape(),
        ep.images().to_vec(),
        d + extra,
        states,
        ep.action_dim(),
        ep.actions().to_vec(),
    )?)
}

/// [`run_trials`] for a policy trained on [`oracle_training_episodes`]: each trial's
/// policy sees the phantom's prosthesis channels too.
pub fn run_oracle_trials(
    policy: &mut dyn Policy,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seeds: Range<u64>,
    config: &TrialConfig,
) -> Result<Vec<(u64, TrialLog)>, Error> {
    run_wrapped_trials(
        policy,
        perception,
        phantom,
        camera,
        seeds,
        config,
        |p, ph| Box::new(ProsthesisOracle::new(p, ph)),
    )
}

/// Runs one trial per seed on a fresh shared phantom with the policy wrapped by `wrap`
/// (which may read that phantom): [`run_trials`] for the oracles and the history.
fn run_wrapped_trials(
    policy: &mut dyn Policy,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seeds: Range<u64>,
    config: &TrialConfig,
    wrap: impl for<'p> Fn(&'p mut dyn Policy, nti_sim::SharedPhantom) -> Box<dyn Policy + 'p>,
) -> Result<Vec<(u64, TrialLog)>, Error> {
    let mut out = Vec::new();
    for seed in seeds {
        let shared = nti_sim::share(Phantom::new(*phantom, seed)?);
        let mut wrapped = wrap(&mut *policy, shared.clone());
        let log = crate::system::run_shared_phantom_trial(
            shared,
            &mut *wrapped,
            perception,
            camera,
            config,
            &mut |_, _, _| {},
        )?;
        out.push((seed, log));
    }
    Ok(out)
}

/// What a [`TipOracle`] adds to the state: the true inserted length, the tip's progress
/// along the airway's centreline, and the tip's position (x, z) in the phantom frame,
/// all metres.
pub const TIP_ORACLE_EXTRA_STATE: usize = 4;

/// The [`TIP_ORACLE_EXTRA_STATE`] values of `phantom` now.
fn tip_state(phantom: &Phantom) -> [f32; TIP_ORACLE_EXTRA_STATE] {
    let p = phantom.privileged();
    let tip = p.nodes.last().copied().unwrap_or([0.0, 0.0]);
    [
        phantom.inserted_length_m() as f32,
        p.tip_progress_m as f32,
        tip[0] as f32,
        tip[1] as f32,
    ]
}

/// **Diagnostic only, never shipped**: a policy that is also given the tube's hidden
/// state (the true inserted length, the tip's progress along the airway and its
/// position; [`TIP_ORACLE_EXTRA_STATE`]), which the scripted operators act on and no
/// camera outside the nose shows. Trained on [`tip_oracle_training_episodes`] and run by
/// [`run_tip_oracle_trials`], it measures how much the missing tip state costs.
pub struct TipOracle<'a> {
    inner: &'a mut dyn Policy,
    phantom: nti_sim::SharedPhantom,
}

impl<'a> TipOracle<'a> {
    /// Wraps `inner`, reading the tube of `phantom` at every step.
    pub fn new(inner: &'a mut dyn Policy, phantom: nti_sim::SharedPhantom) -> Self {
        TipOracle { inner, phantom }
    }
}

impl Policy for TipOracle<'_> {
    fn reset(&mut self) {
        self.inner.reset();
    }

    fn act(
        &mut self,
        observation: &nti_policy::Observation,
    ) -> Result<nti_policy::PolicyAction, nti_policy::PolicyError> {
        let mut seen = observation.clone();
        seen.state.extend(tip_state(&self.phantom.borrow()));
        self.inner.act(&seen)
    }
}

/// [`training_episodes`] with the tube's hidden state appended to each step's state, as a
/// [`TipOracle`] sees it. The recordings do not keep it, so each episode is replayed on
/// a fresh phantom of its seed with its recorded increments (the phantom is
/// deterministic given both); a replay whose pose leaves the recorded one by more than
/// 10 µm / 10 µrad (a recording with DART noise, another phantom) is an error.
pub fn tip_oracle_training_episodes(
    dataset: &Dataset,
    positions: &[usize],
    perception: &Perception,
    phantom: &PhantomConfig,
) -> Result<Vec<TrainingEpisode>, Error> {
    let plain = training_episodes(dataset, positions, perception)?;
    plain
        .into_iter()
        .zip(positions)
        .map(|(ep, &p)| {
            let entry = dataset.episode(p)?;
            let seed = entry.meta.source.seed.ok_or_else(|| {
                Error::Config(format!("tip oracle: episode {p} has no phantom seed to replay"))
            })?;
            let mut sim = Phantom::new(*phantom, seed)?;
            with_extra_state(&ep, TIP_ORACLE_EXTRA_STATE, |t, states| {
                let v = &entry.values[t];
                let (now, rec) = (sim.pose(), v.pose);
                let off = (now.x_m - rec.x_m)
                    .abs()
                    .max((now.z_m - rec.z_m).abs())
                    .max((now.theta_rad - rec.theta_rad).abs());
                if off.is_nan() || off > 1e-5 {
                    return Err(Error::Config(format!(
                        "tip oracle: the replay of episode {p} (seed {seed}) left the recorded pose at step {t} by {off:.2e}"
                    )));
                }
                states.extend(tip_state(&sim));
                sim.ee_force();
                sim.step(v.action)?;
                sim.drain_samples();
                Ok(())
            })
        })
        .collect()
}

/// [`run_trials`] for a policy trained on [`tip_oracle_training_episodes`]: each
/// trial's policy sees the phantom's hidden tube state too.
pub fn run_tip_oracle_trials(
    policy: &mut dyn Policy,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seeds: Range<u64>,
    config: &TrialConfig,
) -> Result<Vec<(u64, TrialLog)>, Error> {
    run_wrapped_trials(
        policy,
        perception,
        phantom,
        camera,
        seeds,
        config,
        |p, ph| Box::new(TipOracle::new(p, ph)),
    )
}

/// Components of one executed increment `[dx, dz, dθ]` in an [`ActionHistory`]'s state.
pub const HISTORY_ACTION_DIM: usize = 3;

/// A policy that is also given its own last `steps` executed increments (clamped to the
/// trial's limits, oldest first, zeros before the first step), appended to its state:
/// the operator's short memory (a wiggle's phase, a retraction under way), which the
/// pose alone does not show. Trained on [`history_training_episodes`] and run by
/// [`run_history_trials`]; a study switch (`policy_study --history`), not yet a model
/// property.
pub struct ActionHistory<'a> {
    inner: &'a mut dyn Policy,
    steps: usize,
    limits: nti_core::IncrementLimits,
    past: std::collections::VecDeque<[f32; HISTORY_ACTION_DIM]>,
}

impl<'a> ActionHistory<'a> {
    /// Wraps `inner` with a history of `steps` increments clamped to `limits`.
    pub fn new(inner: &'a mut dyn Policy, steps: usize, limits: nti_core::IncrementLimits) -> Self {
        ActionHistory {
            inner,
            steps,
            limits,
            past: std::collections::VecDeque::with_capacity(steps + 1),
        }
    }

    /// The history as it is appended to the state: `steps` × [`HISTORY_ACTION_DIM`]
    /// values, oldest first, zero-padded at the front.
    pub fn history(&self) -> Vec<f32> {
        let mut out = vec![0.0; (self.steps - self.past.len()) * HISTORY_ACTION_DIM];
        out.extend(self.past.iter().flatten());
        out
    }
}

impl Policy for ActionHistory<'_> {
    fn reset(&mut self) {
        self.past.clear();
        self.inner.reset();
    }

    fn act(
        &mut self,
        observation: &nti_policy::Observation,
    ) -> Result<nti_policy::PolicyAction, nti_policy::PolicyError> {
        let mut seen = observation.clone();
        seen.state.extend(self.history());
        let act = self.inner.act(&seen)?;
        if self.steps > 0 {
            let sent = crate::system::policy_increment(&act.action)
                .clamped(&self.limits)
                .to_array();
            self.past.push_back(sent.map(|v| v as f32));
            if self.past.len() > self.steps {
                self.past.pop_front();
            }
        }
        Ok(act)
    }
}

/// Training episodes with each step's previous `steps` recorded increments appended to
/// the state, as an [`ActionHistory`] sees them at run time (oldest first, zeros before
/// the episode's first step). The recorded increments are the ones sent, after clamping.
///
/// ```
/// use nti::experiment::history_training_episodes;
/// use nti_policy::TrainingEpisode;
/// let ep = TrainingEpisode::new([1, 1, 1], vec![0.0; 3], 1, vec![10.0, 11.0, 12.0], 3,
///     vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0]).unwrap();
/// let with = &history_training_episodes(vec![ep], 2).unwrap()[0];
/// assert_eq!(with.state(0), &[10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
/// assert_eq!(with.state(2), &[12.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
/// ```
pub fn history_training_episodes(
    episodes: Vec<TrainingEpisode>,
    steps: usize,
) -> Result<Vec<TrainingEpisode>, Error> {
    episodes
        .into_iter()
        .map(|ep| {
            let a = ep.action_dim();
            if a != HISTORY_ACTION_DIM {
                return Err(Error::Config(format!(
                    "action history: episodes have {a} action components, expected {HISTORY_ACTION_DIM}"
                )));
            }
            with_extra_state(&ep, steps * a, |t, states| {
                for back in (1..=steps).rev() {
                    match t.checked_sub(back) {
                        Some(u) => states.extend_from_slice(&ep.actions()[u * a..(u + 1) * a]),
                        None => states.extend(std::iter::repeat_n(0.0, a)),
                    }
                }
                Ok(())
            })
        })
        .collect()
}

/// [`run_trials`] for a policy trained on [`history_training_episodes`] with `steps`:
/// each trial's policy is wrapped in an [`ActionHistory`].
pub fn run_history_trials(
    policy: &mut dyn Policy,
    steps: usize,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seeds: Range<u64>,
    config: &TrialConfig,
) -> Result<Vec<(u64, TrialLog)>, Error> {
    run_wrapped_trials(
        policy,
        perception,
        phantom,
        camera,
        seeds,
        config,
        |p, _| Box::new(ActionHistory::new(p, steps, config.limits)),
    )
}

/// When the expert takes the tube over from the policy in an [`ExpertTakeover`]
/// rollout: at the first step where the end-effector force or any prosthesis channel
/// passes its level (what a supervising clinician watching the monitors would react
/// to), or at a step drawn per rollout uniformly below `latest_step`, whichever comes
/// first.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TakeoverRule {
    /// End-effector force magnitude that hands over, newtons.
    pub ee_force_n: f64,
    /// Prosthesis level (largest channel) that hands over, newtons.
    pub prosthesis_n: f64,
    /// The random hand-over step is drawn from `0..latest_step`.
    pub latest_step: usize,
}

impl TakeoverRule {
    /// Refuses a rule no rollout could follow: a force level that is NaN or not positive
    /// (a NaN level would silently never hand over, a negative one always; an infinite
    /// level is allowed and turns that trigger off), or a latest step of 0.
    ///
    /// ```
    /// use nti::experiment::TakeoverRule;
    /// assert!(TakeoverRule::default().validate().is_ok());
    /// let nan = TakeoverRule { ee_force_n: f64::NAN, ..Default::default() };
    /// assert!(nan.validate().unwrap_err().to_string().contains("ee_force_n"));
    /// let never = TakeoverRule { ee_force_n: f64::INFINITY, ..Default::default() };
    /// assert!(never.validate().is_ok());
    /// ```
    pub fn validate(&self) -> Result<(), Error> {
        for (name, level) in [
            ("ee_force_n", self.ee_force_n),
            ("prosthesis_n", self.prosthesis_n),
        ] {
            if level.is_nan() || level <= 0.0 {
                return Err(Error::Config(format!(
                    "takeover rule: {name} must be a positive number of newtons (inf: never), got {level}"
                )));
            }
        }
        if self.latest_step == 0 {
            return Err(Error::Config(
                "takeover rule: latest_step must be at least 1 (usize::MAX: never at random)"
                    .into(),
            ));
        }
        Ok(())
    }
}

impl Default for TakeoverRule {
    /// 5 N at the end effector (the safety layer halts at 8 N), the experienced
    /// operator's own comfort level of 2.5 N on the prosthesis, and a random step
    /// within the first 15 s (150 steps at 10 Hz).
    fn default() -> Self {
        TakeoverRule {
            ee_force_n: 5.0,
            prosthesis_n: 2.5,
            latest_step: 150,
        }
    }
}

/// Expert takeover (a human-gated DAgger, Kelly et al. 2019, with the scripted
/// operator as the expert): the policy drives the phantom until the [`TakeoverRule`]
/// fires, then a fresh scripted operator finishes the intubation from wherever the
/// policy left the tube. The steps after the hand-over are a demonstration that starts
/// in a state the policy itself reached: how to come back from the policy's own drifts
/// and jams, which the operators' demonstrations never show.
///
/// Used as the policy of a trial: before the hand-over it returns the policy's
/// actions, after it the operator's increments (clamped to `limits`) with confidence 1.
pub struct ExpertTakeover<'a> {
    inner: &'a mut dyn Policy,
    phantom: nti_sim::SharedPhantom,
    expert: OperatorKind,
    seed: u64,
    rule: TakeoverRule,
    limits: nti_core::IncrementLimits,
    takeover_step: usize,
    step: usize,
    operator: Option<ScriptedOperator>,
    taken: Rc<Cell<bool>>,
    by_force: bool,
}

impl<'a> ExpertTakeover<'a> {
    /// Wraps `inner` on `phantom` (the trial's own), for the rollout of phantom `seed`.
    pub fn new(
        inner: &'a mut dyn Policy,
        phantom: nti_sim::SharedPhantom,
        expert: OperatorKind,
        seed: u64,
        rule: TakeoverRule,
        limits: nti_core::IncrementLimits,
    ) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7A4E_0000_0000_0001);
        let takeover_step = rand::Rng::random_range(&mut rng, 0..rule.latest_step.max(1));
        ExpertTakeover {
            inner,
            phantom,
            expert,
            seed,
            rule,
            limits,
            takeover_step,
            step: 0,
            operator: None,
            taken: Rc::new(Cell::new(false)),
            by_force: false,
        }
    }

    /// Whether the expert has the tube.
    pub fn taken_over(&self) -> bool {
        self.operator.is_some()
    }

    /// Whether a force level (not the random step) handed over.
    pub fn by_force(&self) -> bool {
        self.by_force
    }

    /// A flag that turns true at the hand-over, readable while the trial holds the
    /// wrapper (by a step hook, which runs after the step's action was chosen).
    pub fn flag(&self) -> Rc<Cell<bool>> {
        self.taken.clone()
    }
}

impl Policy for ExpertTakeover<'_> {
    fn reset(&mut self) {
        self.inner.reset();
        self.step = 0;
        self.operator = None;
        self.taken.set(false);
        self.by_force = false;
    }

    fn act(
        &mut self,
        observation: &nti_policy::Observation,
    ) -> Result<nti_policy::PolicyAction, nti_policy::PolicyError> {
        self.step += 1;
        if self.operator.is_none() {
            let f = observation.state.get(3..6).unwrap_or(&[]);
            let ee = f.iter().map(|v| f64::from(*v).powi(2)).sum::<f64>().sqrt();
            let prosthesis = self.phantom.borrow().last_prosthesis().value.max_abs_n();
            let by_force = ee > self.rule.ee_force_n || prosthesis > self.rule.prosthesis_n;
            if by_force || self.step > self.takeover_step {
                self.by_force = by_force;
                self.operator = Some(ScriptedOperator::new(
                    self.expert,
                    self.seed ^ 0x7A4E_0000_0000_0002,
                ));
                self.taken.set(true);
            }
        }
        match self.operator.as_mut() {
            None => self.inner.act(observation),
            Some(op) => {
                let inc = op.act(&self.phantom.borrow()).clamped(&self.limits);
                Ok(nti_policy::PolicyAction {
                    action: inc.to_array().iter().map(|&v| v as f32).collect(),
                    confidence: 1.0,
                })
            }
        }
    }
}

/// What [`collect_takeovers`] did.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TakeoverReport {
    /// Rollouts run.
    pub rollouts: usize,
    /// Rollouts where the policy finished alone (nothing recorded).
    pub policy_finished: usize,
    /// Rollouts where the expert took over and then succeeded: recorded.
    pub recorded: usize,
    /// Rollouts where the expert took over and failed or was halted: discarded.
    pub expert_failed: usize,
    /// Recorded ones that a force level handed over (the rest: the random step).
    #[serde(default)]
    pub by_force: usize,
    /// Mean hand-over time of the recorded ones, seconds.
    pub mean_takeover_s: f64,
}

/// Runs one [`ExpertTakeover`] rollout of `policy` per seed and appends the steps after
/// each hand-over that ended in success to `writer`, as a demonstration of `expert`
/// (operator name `<expert>+takeover`). Camera-1 frames, poses, end-effector forces,
/// the executed increments and the prosthesis channels are recorded as for any
/// demonstration, so the same force filter and the same perception path apply.
#[allow(clippy::too_many_arguments)]
pub fn collect_takeovers(
    writer: &mut DatasetWriter,
    policy: &mut dyn Policy,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seeds: Range<u64>,
    config: &TrialConfig,
    expert: OperatorKind,
    rule: TakeoverRule,
) -> Result<TakeoverReport, Error> {
    rule.validate()?;
    let mut report = TakeoverReport::default();
    let mut takeover_sum_s = 0.0;
    let operator = format!("{}+takeover", expert.name());
    for seed in seeds {
        report.rollouts += 1;
        let shared = nti_sim::share(Phantom::new(*phantom, seed)?);
        let mut wrapper = ExpertTakeover::new(
            &mut *policy,
            shared.clone(),
            expert,
            seed,
            rule,
            config.limits,
        );
        let taken = wrapper.flag();
        let episode = writer.begin_episode(nti_data::EpisodeSource {
            operator: operator.clone(),
            seed: Some(seed),
        })?;
        let record = |log: &crate::system::StepLog| taken.get().then_some(log.action);
        let (log, first_time_s, episode) = record_rollout(
            episode,
            &mut wrapper,
            shared,
            perception,
            camera,
            config,
            &record,
        )?;
        if !taken.get() {
            report.policy_finished += 1;
            episode.abandon()?;
        } else if log.end.is_success() && episode.len() >= 2 {
            report.recorded += 1;
            report.by_force += usize::from(wrapper.by_force());
            takeover_sum_s += first_time_s.unwrap_or(0.0);
            episode.finish(nti_data::Outcome::Success)?;
        } else {
            report.expert_failed += 1;
            episode.abandon()?;
        }
    }
    if report.recorded > 0 {
        report.mean_takeover_s = takeover_sum_s / report.recorded as f64;
    }
    Ok(report)
}

/// Runs one trial of `policy` on `shared` and writes to `episode` every step for which
/// `record` gives an action (the action written for that step), with times from the
/// first written step. On an error the episode is abandoned. Returns the trial's log,
/// the trial time of the first written step and the episode, still open.
fn record_rollout<'w>(
    mut episode: nti_data::EpisodeWriter<'w>,
    policy: &mut dyn Policy,
    shared: nti_sim::SharedPhantom,
    perception: &Perception,
    camera: &CameraConfig,
    config: &TrialConfig,
    record: &dyn Fn(&crate::system::StepLog) -> Option<PoseIncrement>,
) -> Result<
    (
        crate::system::TrialLog,
        Option<f64>,
        nti_data::EpisodeWriter<'w>,
    ),
    Error,
> {
    let mut first_time_s: Option<f64> = None;
    let mut failed: Option<Error> = None;
    let result = {
        let hook_phantom = shared.clone();
        let mut hook = |log: &crate::system::StepLog,
                        frame: &image::RgbImage,
                        _: &crate::system::StepDetail<'_>| {
            if failed.is_some() {
                return;
            }
            let Some(action) = record(log) else {
                return;
            };
            let t0 = *first_time_s.get_or_insert(log.time_s);
            let values = nti_data::StepValues {
                time_s: log.time_s - t0,
                pose: log.pose,
                pose6: None,
                ee_force: log.ee_force,
                action,
                prosthesis: hook_phantom.borrow().last_prosthesis().value,
            };
            if let Err(e) = episode.push(values, frame) {
                failed = Some(e.into());
            }
        };
        crate::system::run_shared_phantom_trial(
            shared, policy, perception, camera, config, &mut hook,
        )
    };
    match (result, failed) {
        (Ok(log), None) => Ok((log, first_time_s, episode)),
        (Err(e), _) | (Ok(_), Some(e)) => {
            episode.abandon()?;
            Err(e)
        }
    }
}

/// The DAgger expert (Ross, Gordon and Bagnell 2011, with the scripted operator as
/// the expert): the policy drives the whole rollout, and a scripted operator watching
/// the same phantom says at every step which increment it would send from there
/// ([`DaggerLabeller::label`]). Unlike [`ExpertTakeover`], nothing the expert says
/// is executed: its labels cover the states the policy itself reaches, to the end of
/// the rollout, including the slow build-up of the jams that end in the safety
/// layer's halts, which a hand-over early in the rollout never reaches.
///
/// The watching operator keeps its plan at or past the tube's actual insertion
/// ([`ScriptedOperator::keep_up_with`]), so that its label is what it would do from
/// the current state rather than a pull back to its own plan; its labels are clamped
/// to `limits`, as the loop clamps any increment.
pub struct DaggerLabeller<'a> {
    inner: &'a mut dyn Policy,
    phantom: nti_sim::SharedPhantom,
    fresh: ScriptedOperator,
    operator: ScriptedOperator,
    limits: nti_core::IncrementLimits,
    label: Rc<Cell<Option<PoseIncrement>>>,
    expert_fraction: f64,
    seed: u64,
    rng: ChaCha8Rng,
    answer: DaggerLabel,
    last_target: Option<nti_core::PlanarPose>,
}

/// What a DAgger expert's label says from a state the policy reached.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum DaggerLabel {
    /// The increment from the commanded pose to the expert's own target for the
    /// next step (what the expert would send if it drove): from a state off its
    /// plan, a jump back onto the plan at the full rate the limits allow.
    #[default]
    Plan,
    /// A bounded correction: the plan's own motion over the step (this step's
    /// target minus the last one) plus `rate_per_step` of the gap between the last
    /// target and the commanded pose. On the plan it is the expert's own increment;
    /// off it, the gap closes geometrically (by `rate_per_step` each step) while the
    /// plan goes on, instead of every label being the saturated step back. The first
    /// label of a rollout is the expert's own.
    Correction {
        /// The share of the gap closed per control step, in (0, 1].
        rate_per_step: f64,
    },
}

impl DaggerLabel {
    /// Refuses a correction rate outside (0, 1] (or NaN).
    pub fn validate(self) -> Result<Self, Error> {
        if let DaggerLabel::Correction { rate_per_step } = self {
            if !(rate_per_step > 0.0 && rate_per_step <= 1.0) {
                return Err(Error::Config(format!(
                    "DAgger: the correction rate per step must be in (0, 1], got {rate_per_step}"
                )));
            }
        }
        Ok(self)
    }

    /// The label from the commanded pose `commanded`, given the expert's target for
    /// the next step and its target of the step before (`None` on the first step).
    ///
    /// ```
    /// use nti::experiment::DaggerLabel;
    /// use nti_core::PlanarPose;
    /// let commanded = PlanarPose::new(0.0, 0.0, 0.0);
    /// let (last, next) = (PlanarPose::new(0.010, 0.0, 0.0), PlanarPose::new(0.012, 0.0, 0.0));
    /// // The plan: all the way to the target.
    /// assert!((DaggerLabel::Plan.label(&commanded, &next, Some(&last)).dx_m - 0.012).abs() < 1e-12);
    /// // A correction: the plan's 2 mm plus a quarter of the 10 mm gap.
    /// let c = DaggerLabel::Correction { rate_per_step: 0.25 };
    /// assert!((c.label(&commanded, &next, Some(&last)).dx_m - 0.0045).abs() < 1e-12);
    /// ```
    pub fn label(
        self,
        commanded: &nti_core::PlanarPose,
        next: &nti_core::PlanarPose,
        last: Option<&nti_core::PlanarPose>,
    ) -> PoseIncrement {
        match (self, last) {
            (DaggerLabel::Plan, _) | (DaggerLabel::Correction { .. }, None) => {
                commanded.increment_to(next)
            }
            (DaggerLabel::Correction { rate_per_step }, Some(last)) => {
                let path = last.increment_to(next);
                let gap = commanded.increment_to(last);
                PoseIncrement::new(
                    path.dx_m + rate_per_step * gap.dx_m,
                    path.dz_m + rate_per_step * gap.dz_m,
                    path.dtheta_rad + rate_per_step * gap.dtheta_rad,
                )
            }
        }
    }
}

impl<'a> DaggerLabeller<'a> {
    /// Wraps `inner` on `phantom` (the trial's own), labelled by `expert`; the policy
    /// drives every step.
    pub fn new(
        inner: &'a mut dyn Policy,
        phantom: nti_sim::SharedPhantom,
        expert: ScriptedOperator,
        limits: nti_core::IncrementLimits,
    ) -> Self {
        DaggerLabeller {
            inner,
            phantom,
            operator: expert.clone(),
            fresh: expert,
            limits,
            label: Rc::new(Cell::new(None)),
            expert_fraction: 0.0,
            seed: 0,
            rng: mixture_rng(0),
            answer: DaggerLabel::Plan,
            last_target: None,
        }
    }

    /// Labels with `answer` ([`DaggerLabel::Plan`] unless set). Refuses a correction
    /// rate outside (0, 1].
    pub fn with_label(mut self, answer: DaggerLabel) -> Result<Self, Error> {
        self.answer = answer.validate()?;
        Ok(self)
    }

    /// Executes the expert's label instead of the policy's action on a share
    /// `expert_fraction` of the steps, drawn per step from `seed` (DAgger's mixture
    /// policy, β = `expert_fraction`; the policy still acts on every step, so that its
    /// recurrent state and ensemble see the whole rollout). Refuses a fraction outside
    /// [0, 1].
    pub fn with_expert_fraction(mut self, expert_fraction: f64, seed: u64) -> Result<Self, Error> {
        if !(0.0..=1.0).contains(&expert_fraction) {
            return Err(Error::Config(format!(
                "DAgger: the expert's share of the steps must be in [0, 1], got {expert_fraction}"
            )));
        }
        self.expert_fraction = expert_fraction;
        self.seed = seed;
        self.rng = mixture_rng(seed);
        Ok(self)
    }

    /// The expert's label of the latest step: the increment it would have sent from
    /// the state the policy acted on (`None` before the first step). Readable while a
    /// trial holds the labeller, by a step hook.
    pub fn label(&self) -> Rc<Cell<Option<PoseIncrement>>> {
        self.label.clone()
    }
}

impl Policy for DaggerLabeller<'_> {
    fn reset(&mut self) {
        self.inner.reset();
        self.operator = self.fresh.clone();
        self.label.set(None);
        self.rng = mixture_rng(self.seed);
        self.last_target = None;
    }

    fn act(
        &mut self,
        observation: &nti_policy::Observation,
    ) -> Result<nti_policy::PolicyAction, nti_policy::PolicyError> {
        let label = {
            let phantom = self.phantom.borrow();
            self.operator.keep_up_with(phantom.inserted_length_m());
            let target = self.operator.next_target(&phantom);
            let label = self.answer.label(
                &phantom.commanded_pose(),
                &target,
                self.last_target.as_ref(),
            );
            self.last_target = Some(target);
            label
                .clamped(&phantom.config().control.limits)
                .clamped(&self.limits)
        };
        self.label.set(Some(label));
        let action = self.inner.act(observation)?;
        let expert_drives = self.expert_fraction > 0.0
            && rand::Rng::random_bool(&mut self.rng, self.expert_fraction);
        if !expert_drives {
            return Ok(action);
        }
        Ok(nti_policy::PolicyAction {
            action: label.to_array().iter().map(|&v| v as f32).collect(),
            confidence: 1.0,
        })
    }
}

/// The generator of a [`DaggerLabeller`]'s per-step draws for rollout `seed`.
fn mixture_rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed ^ 0xDA66_0000_0000_0002)
}

/// The expert of a DAgger round: the `experienced` operator without its random
/// terms ([`nti_sim::OperatorProfile::steady`]: no speed noise, hesitations or
/// drifts; its reactions stay), seeded by the rollout's phantom seed. A label is the
/// expert's answer to "what now?"; a random pause or drift in it would be noise the
/// policy cannot predict from the state.
pub fn dagger_expert(seed: u64) -> ScriptedOperator {
    let kind = OperatorKind::Experienced;
    ScriptedOperator::with_profile(kind, kind.profile().steady(), seed ^ 0xDA66_0000_0000_0001)
}

/// Runs one [`DaggerLabeller`] rollout of `policy` per seed, labelled by
/// [`dagger_expert`] with `answer` ([`DaggerLabeller::with_label`]), the expert's label
/// executed on a share `expert_fraction` of the steps
/// ([`DaggerLabeller::with_expert_fraction`]), and appends each whole rollout to `writer` with the expert's
/// labels as the actions (operator name `experienced+dagger`): Camera-1 frames, poses,
/// end-effector forces and prosthesis channels of the states the policy reached.
/// Every rollout is kept, whatever its end (success, failure, halt, step limit),
/// except one the phantom's solver gave up on (its last states are not physical).
/// The report counts, for a DAgger round: `rollouts`; `recorded`; `policy_finished`,
/// the recorded rollouts the policy itself brought to success; `by_force`, the
/// recorded rollouts the safety layer halted; `expert_failed`, those not kept.
#[allow(clippy::too_many_arguments)]
pub fn collect_dagger(
    writer: &mut DatasetWriter,
    policy: &mut dyn Policy,
    perception: &Perception,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    seeds: Range<u64>,
    config: &TrialConfig,
    expert_fraction: f64,
    answer: DaggerLabel,
) -> Result<TakeoverReport, Error> {
    let mut report = TakeoverReport::default();
    for seed in seeds {
        report.rollouts += 1;
        let shared = nti_sim::share(Phantom::new(*phantom, seed)?);
        let mut wrapper = DaggerLabeller::new(
            &mut *policy,
            shared.clone(),
            dagger_expert(seed),
            config.limits,
        )
        .with_expert_fraction(expert_fraction, seed)?
        .with_label(answer)?;
        let label = wrapper.label();
        let episode = writer.begin_episode(nti_data::EpisodeSource {
            operator: "experienced+dagger".into(),
            seed: Some(seed),
        })?;
        let record = |_: &crate::system::StepLog| label.get();
        let (log, _, episode) = record_rollout(
            episode,
            &mut wrapper,
            shared.clone(),
            perception,
            camera,
            config,
            &record,
        )?;
        let solver_failed = shared.borrow().failure().is_some();
        if solver_failed || episode.len() < 2 {
            report.expert_failed += 1;
            episode.abandon()?;
            continue;
        }
        report.recorded += 1;
        let outcome = match &log.end {
            crate::system::TrialEnd::Success => {
                report.policy_finished += 1;
                nti_data::Outcome::Success
            }
            crate::system::TrialEnd::Halted(_) => {
                report.by_force += 1;
                nti_data::Outcome::Aborted
            }
            _ => nti_data::Outcome::Failure,
        };
        episode.finish(outcome)?;
    }
    Ok(report)
}

/// The phantoms of takeover round `round` (1, 2, …): `n` seeds of the demonstration
/// set, 10 000 + 1 000 × (round − 1) past its start, so they never meet the recorded
/// demonstrations (fewer than 10 000), the validation or the test seeds.
///
/// ```
/// use nti::experiment::{takeover_seeds, SeedSet};
/// assert_eq!(takeover_seeds(2, 40), 11_001..11_041);
/// assert!(takeover_seeds(9, 1000).end <= SeedSet::Validation.first());
/// ```
pub fn takeover_seeds(round: usize, n: usize) -> Range<u64> {
    let n = n.min(1000) as u64;
    let first = SeedSet::Demonstration.first() + 10_000 + 1000 * round.saturating_sub(1) as u64;
    first..first + n
}

/// One round after a training, kept in `dir`, as training episodes through the same
/// perception (collected there unless `dir` already holds a finished round with its
/// recording):
/// - [`RoundKind::Takeover`]: the recoveries of `policy` on `seeds`, collected by
///   [`collect_takeovers`] with the experienced operator and `rule`, force-filtered by
///   `filter` as any demonstration;
/// - [`RoundKind::Dagger`]: the whole rollouts of `policy` on `seeds` with the
///   expert's labels, collected by [`collect_dagger`], unfiltered (`rule` and
///   `filter` unused): their forces are the policy's, the labels the expert's.
pub fn takeover_round(
    dir: &Path,
    policy: &mut dyn Policy,
    perception: &Perception,
    seeds: Range<u64>,
    plan_kind: RoundKind,
    rule: TakeoverRule,
    filter: &ForceFilterConfig,
) -> Result<(Vec<TrainingEpisode>, TakeoverReport), Error> {
    let report_path = dir.join("takeover.json");
    let data = dir.join(ROUND_RECORDING);
    // A round whose recording was deleted ([`prune_round_recordings`]) is recorded again.
    let report: TakeoverReport = if report_path.exists() && data.exists() {
        let text = std::fs::read_to_string(&report_path).map_err(io(&report_path))?;
        serde_json::from_str(&text)
            .map_err(|e| Error::Config(format!("{}: {e}", report_path.display())))?
    } else {
        let (phantom, camera) = (PhantomConfig::default(), CameraConfig::default());
        let description = match plan_kind {
            RoundKind::Takeover => "nti expert takeover",
            RoundKind::Dagger { .. } => "nti DAgger",
        };
        let mut writer = fresh_dataset(&data, &phantom, &camera, description)?;
        let trial = TrialConfig::default();
        let report = match plan_kind {
            RoundKind::Takeover => collect_takeovers(
                &mut writer,
                policy,
                perception,
                &phantom,
                &camera,
                seeds,
                &trial,
                OperatorKind::Experienced,
                rule,
            )?,
            RoundKind::Dagger {
                expert_fraction,
                label,
            } => collect_dagger(
                &mut writer,
                policy,
                perception,
                &phantom,
                &camera,
                seeds,
                &trial,
                expert_fraction,
                label,
            )?,
        };
        let text =
            serde_json::to_string_pretty(&report).map_err(|e| Error::Config(e.to_string()))?;
        std::fs::write(&report_path, text).map_err(io(&report_path))?;
        report
    };
    let dataset = Dataset::open(&data)?;
    let kept = match plan_kind {
        RoundKind::Takeover => filter_dataset(&dataset, filter).kept_positions(),
        RoundKind::Dagger { .. } => (0..dataset.len()).collect(),
    };
    Ok((training_episodes(&dataset, &kept, perception)?, report))
}

/// Where a round directory keeps its recording (a dataset), beside `takeover.json`.
const ROUND_RECORDING: &str = "episodes";

/// The folders of a [`train_with_takeovers`] directory that hold its rounds, by kind
/// ([`RoundKind::dir_name`]).
const ROUND_KIND_DIRS: [&str; 2] = ["takeovers", "dagger"];

/// Deletes the recordings of the rounds of the [`train_with_takeovers`] directory `dir`
/// (`takeovers/r<k>/episodes`, `dagger/r<k>/episodes`: every rollout's Camera-1 frames,
/// about 6 GB for a DAgger round of 80 rollouts), keeping each round's report
/// (`takeover.json`) and every model. Call it once the chain's last model is trained:
/// a finished chain never reads them again, and a round that must be collected again
/// (its later models removed) is recorded anew by [`takeover_round`]. Returns how many
/// recordings were deleted.
///
/// ```
/// let dir = tempfile::tempdir()?;
/// let round = dir.path().join("dagger/r1");
/// std::fs::create_dir_all(round.join("episodes"))?;
/// std::fs::write(round.join("takeover.json"), "{}")?;
/// assert_eq!(nti::experiment::prune_round_recordings(dir.path())?, 1);
/// assert!(!round.join("episodes").exists() && round.join("takeover.json").exists());
/// assert_eq!(nti::experiment::prune_round_recordings(dir.path())?, 0);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn prune_round_recordings(dir: &Path) -> Result<usize, Error> {
    let mut deleted = 0;
    for kind in ROUND_KIND_DIRS {
        let rounds = dir.join(kind);
        if !rounds.is_dir() {
            continue;
        }
        for entry in std::fs::read_dir(&rounds).map_err(io(&rounds))? {
            let recording = entry.map_err(io(&rounds))?.path().join(ROUND_RECORDING);
            if recording.is_dir() {
                std::fs::remove_dir_all(&recording).map_err(io(&recording))?;
                deleted += 1;
            }
        }
    }
    Ok(deleted)
}

/// What each round after the first training collects from the latest policy.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub enum RoundKind {
    /// Expert takeover ([`collect_takeovers`]): the expert finishes from where a
    /// [`TakeoverRule`] handed over; the recoveries are recorded.
    #[default]
    Takeover,
    /// DAgger ([`collect_dagger`]): the policy drives every whole rollout, the expert
    /// labels every step.
    Dagger {
        /// The chance per step that the expert's label is executed instead of the
        /// policy's action (DAgger's β), in [0, 1]; 0: the policy drives alone.
        expert_fraction: f64,
        /// What the expert's labels say (its plan when absent from a file).
        #[serde(default)]
        label: DaggerLabel,
    },
}

impl RoundKind {
    /// The kind's name in reports: `expert-takeover` or `DAgger`.
    pub fn name(self) -> &'static str {
        match self {
            RoundKind::Takeover => "expert-takeover",
            RoundKind::Dagger { .. } => "DAgger",
        }
    }

    /// The folder of a [`train_with_takeovers`] directory that holds rounds of this kind.
    fn dir_name(self) -> &'static str {
        match self {
            RoundKind::Takeover => ROUND_KIND_DIRS[0],
            RoundKind::Dagger { .. } => ROUND_KIND_DIRS[1],
        }
    }
}

/// The rounds part of a recipe: how many rounds, how many rollouts each, what they
/// collect and (for takeover) when the expert takes over.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TakeoverPlan {
    /// Rounds after the first training (each collects, retrains from scratch).
    pub rounds: usize,
    /// Rollouts per round (on [`takeover_seeds`]).
    pub rollouts: usize,
    /// When the expert takes over (takeover rounds only).
    pub rule: TakeoverRule,
    /// What the rounds collect (takeover when absent from a file).
    #[serde(default)]
    pub kind: RoundKind,
    /// How many takeover rounds come before the rounds of `kind` (rounds 1 to this
    /// one collect takeovers with `rule`, the later ones what `kind` says; 0 when
    /// absent from a file: every round is of `kind`).
    #[serde(default)]
    pub takeovers_first: usize,
}

impl TakeoverPlan {
    /// The rounds in words, as the reports print them: "2 DAgger rounds",
    /// "1 expert-takeover round", "2 expert-takeover rounds, then 1 DAgger round".
    ///
    /// ```
    /// use nti::experiment::Recipe;
    /// assert_eq!(Recipe::nti().takeover.unwrap().describe(), "3 DAgger rounds");
    /// ```
    pub fn describe(&self) -> String {
        fn count(n: usize, kind: &str) -> String {
            format!("{n} {kind} round{}", if n == 1 { "" } else { "s" })
        }
        let first = match self.kind {
            RoundKind::Takeover => 0,
            RoundKind::Dagger { .. } => self.takeovers_first.min(self.rounds),
        };
        match (first, self.rounds - first) {
            (0, n) => count(n, self.kind.name()),
            (t, 0) => count(t, RoundKind::Takeover.name()),
            (t, n) => format!(
                "{}, then {}",
                count(t, RoundKind::Takeover.name()),
                count(n, self.kind.name())
            ),
        }
    }

    /// What round `k` (1, 2, …) collects.
    ///
    /// ```
    /// use nti::experiment::{DaggerLabel, RoundKind, TakeoverPlan, TakeoverRule};
    /// let dagger = RoundKind::Dagger { expert_fraction: 0.0, label: DaggerLabel::Plan };
    /// let plan = TakeoverPlan {
    ///     rounds: 3,
    ///     rollouts: 80,
    ///     rule: TakeoverRule::default(),
    ///     kind: dagger,
    ///     takeovers_first: 2,
    /// };
    /// assert_eq!(plan.round_kind(2), RoundKind::Takeover);
    /// assert_eq!(plan.round_kind(3), dagger);
    /// ```
    pub fn round_kind(&self, k: usize) -> RoundKind {
        if k <= self.takeovers_first {
            RoundKind::Takeover
        } else {
            self.kind
        }
    }
}

/// Trains with `config` and `train` on `episodes` in `dir`, then runs the takeover
/// rounds of `plan` (none when `None`): round k collects the latest policy's recoveries
/// in `dir/takeovers/r<k>` ([`takeover_round`]), adds them to the training data and
/// retrains from scratch in `dir/r<k>`. Everything finished is kept and resumed.
/// `on_round` sees each round's report and policy (to score it, for instance). Returns
/// the last policy.
#[allow(clippy::too_many_arguments)]
pub fn train_with_takeovers(
    config: &PolicyConfig,
    train: &TrainConfig,
    mut episodes: Vec<TrainingEpisode>,
    plan: Option<&TakeoverPlan>,
    perception: &Perception,
    filter: &ForceFilterConfig,
    dir: &Path,
    on_round: &mut dyn FnMut(usize, &TakeoverReport, &mut ChunkingPolicy) -> Result<(), Error>,
) -> Result<ChunkingPolicy, Error> {
    let mut policy = train_or_resume(config, train, episodes.clone(), dir)?;
    let Some(plan) = plan else {
        return Ok(policy);
    };
    for k in 1..=plan.rounds {
        let seeds = takeover_seeds(k, plan.rollouts);
        let kind = plan.round_kind(k);
        let round_dir = dir.join(kind.dir_name()).join(format!("r{k}"));
        let (recoveries, report) = takeover_round(
            &round_dir,
            &mut policy,
            perception,
            seeds,
            kind,
            plan.rule,
            filter,
        )?;
        episodes.extend(recoveries);
        policy = train_or_resume(config, train, episodes.clone(), &round_model_dir(dir, k))?;
        on_round(k, &report, &mut policy)?;
    }
    Ok(policy)
}

/// A model's closed-loop score on the validation seeds ([`validation_score`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValidationScore {
    /// Successful trials.
    pub successes: usize,
    /// The mean, over the successful trials that left a force trace, of the summed peak
    /// forces of the nostril sensor, Fx + Fy + Fz (N); `None` without such a trial.
    pub peak_sum_n: Option<f64>,
}

impl ValidationScore {
    /// The score of trials that ended with `logs`.
    pub fn of(logs: &[(u64, TrialLog)]) -> Self {
        let successes: Vec<&TrialLog> = logs
            .iter()
            .map(|(_, log)| log)
            .filter(|log| log.end.is_success())
            .collect();
        let sums: Vec<f64> = successes
            .iter()
            .filter_map(|log| trial_metrics(log))
            .map(|m| {
                [Channel::Fx, Channel::Fy, Channel::Fz]
                    .iter()
                    .map(|&c| m.channel(c).peak_n)
                    .sum::<f64>()
            })
            .collect();
        ValidationScore {
            successes: successes.len(),
            peak_sum_n: (!sums.is_empty()).then(|| sums.iter().sum::<f64>() / sums.len() as f64),
        }
    }
}

/// Closed-loop score of the model kept in `dir` on the first `trials` validation seeds,
/// with its own configured ensemble. It is kept in `dir/validation.json` beside the
/// model and read back when it was taken with the same number of trials, the model has
/// not been retrained since, and it holds what is asked for (a count kept before peaks
/// were recorded serves the successes only: `need_peaks` false).
pub fn validation_score(
    dir: &Path,
    perception: &Perception,
    trials: usize,
    need_peaks: bool,
) -> Result<ValidationScore, Error> {
    #[derive(Serialize, Deserialize)]
    struct Kept {
        trials: usize,
        successes: usize,
        step: usize,
        /// Absent in files written before the sixteenth sitting.
        #[serde(default)]
        peaks_recorded: bool,
        #[serde(default)]
        peak_sum_n: Option<f64>,
        ends: Vec<String>,
    }
    let step = finished_steps(dir).ok_or_else(|| {
        Error::Config(format!(
            "{}: no finished training to validate",
            dir.display()
        ))
    })?;
    let path = dir.join("validation.json");
    if let Ok(text) = std::fs::read_to_string(&path) {
        if let Ok(kept) = serde_json::from_str::<Kept>(&text) {
            if kept.trials == trials && kept.step == step && (kept.peaks_recorded || !need_peaks) {
                return Ok(ValidationScore {
                    successes: kept.successes,
                    peak_sum_n: kept.peak_sum_n,
                });
            }
        }
    }
    let mut policy = ChunkingPolicy::load(dir)?;
    let logs = run_trials(
        &mut policy,
        perception,
        &PhantomConfig::default(),
        &CameraConfig::default(),
        SeedSet::Validation.seeds(trials),
        &TrialConfig::default(),
    )?;
    let score = ValidationScore::of(&logs);
    let kept = Kept {
        trials,
        successes: score.successes,
        step,
        peaks_recorded: true,
        peak_sum_n: score.peak_sum_n,
        ends: logs
            .iter()
            .map(|(seed, log)| format!("{seed}: {}", log.end))
            .collect(),
    };
    let text = serde_json::to_string_pretty(&kept).map_err(|e| Error::Config(e.to_string()))?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io(&path))?;
    Ok(score)
}

/// The round [`Selection::BestOnValidation`] picks from each round's validation
/// successes (index k: round k): the most successes, a tie to the later round.
///
/// ```
/// use nti::experiment::select_round;
/// assert_eq!(select_round(&[12, 17, 15, 17]), Some(3)); // the tie goes to round 3
/// assert_eq!(select_round(&[20, 13]), Some(0));
/// assert_eq!(select_round(&[]), None);
/// ```
pub fn select_round(successes: &[usize]) -> Option<usize> {
    successes
        .iter()
        .enumerate()
        .max_by_key(|&(k, &n)| (n, k))
        .map(|(k, _)| k)
}

/// The round [`Selection::GentlestOnValidation`] picks from each round's validation
/// score (index k: round k): among those within `tolerance` successes of the best, the
/// lowest [`ValidationScore::peak_sum_n`] (none counts as infinitely high); a tie goes to
/// more successes, then to the later round.
///
/// ```
/// use nti::experiment::{select_gentlest, ValidationScore};
/// let s = |successes, peak: f64| ValidationScore { successes, peak_sum_n: Some(peak) };
/// // Round 3 is gentler than round 2 and only one success short: it is chosen.
/// let rounds = [s(35, 6.52), s(55, 4.70), s(58, 5.72), s(57, 4.29)];
/// assert_eq!(select_gentlest(&rounds, 3), Some(3));
/// // Round 3 is the gentlest but 24 successes short: round 1 is chosen.
/// let rounds = [s(32, 7.80), s(58, 4.43), s(60, 7.44), s(36, 4.15)];
/// assert_eq!(select_gentlest(&rounds, 3), Some(1));
/// // With no tolerance it is `select_round`'s choice among the best.
/// assert_eq!(select_gentlest(&rounds, 0), Some(2));
/// assert_eq!(select_gentlest(&[], 3), None);
/// ```
pub fn select_gentlest(scores: &[ValidationScore], tolerance: usize) -> Option<usize> {
    let best = scores.iter().map(|s| s.successes).max()?;
    let floor = best.saturating_sub(tolerance);
    let peak = |s: &ValidationScore| s.peak_sum_n.unwrap_or(f64::INFINITY);
    scores
        .iter()
        .enumerate()
        .filter(|(_, s)| s.successes >= floor)
        .min_by(|(ka, a), (kb, b)| {
            peak(a)
                .total_cmp(&peak(b))
                .then(b.successes.cmp(&a.successes))
                .then(kb.cmp(ka))
        })
        .map(|(k, _)| k)
}

/// The model of `dir` (a [`train_with_takeovers`] directory of `rounds` rounds) that
/// `selection` chooses: its round and directory, and the validation successes of every
/// round it compared (empty for [`Selection::Last`]).
pub fn selected_model(
    dir: &Path,
    rounds: usize,
    selection: Selection,
    perception: &Perception,
) -> Result<(usize, PathBuf, Vec<usize>), Error> {
    let (trials, need_peaks) = match selection {
        Selection::Last => return Ok((rounds, round_model_dir(dir, rounds), Vec::new())),
        Selection::BestOnValidation { trials } => (trials, false),
        Selection::GentlestOnValidation { trials, .. } => (trials, true),
    };
    let scores = (0..=rounds)
        .map(|k| validation_score(&round_model_dir(dir, k), perception, trials, need_peaks))
        .collect::<Result<Vec<_>, _>>()?;
    let successes: Vec<usize> = scores.iter().map(|s| s.successes).collect();
    let k = match selection {
        Selection::GentlestOnValidation { tolerance, .. } => select_gentlest(&scores, tolerance),
        _ => select_round(&successes),
    };
    let k = k.unwrap_or(rounds);
    Ok((k, round_model_dir(dir, k), successes))
}

/// A group of trials in a [`Study`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Group {
    /// A scripted operator group.
    Operator(OperatorKind),
    /// A policy variant trained with the study's recipe and a training seed.
    Policy {
        /// Which of the four models.
        variant: Variant,
        /// Seed of initialisation and shuffling.
        train_seed: u64,
    },
}

impl Group {
    /// The group's name in the table: the operator's or the variant's.
    pub fn name(&self) -> String {
        match self {
            Group::Operator(kind) => kind.name().to_string(),
            Group::Policy { variant, .. } => variant.to_string(),
        }
    }

    /// A file-name label that includes the training seed.
    fn label(&self) -> String {
        match self {
            Group::Operator(kind) => kind.name().to_string(),
            Group::Policy {
                variant,
                train_seed,
            } => format!("{variant}-seed{train_seed}"),
        }
    }
}

/// What a [`Study`] directory was made with (`study.json`): a directory is reused only
/// with the same settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct StudyKey {
    recipe: String,
    demonstrations: usize,
    dart_sigma_fraction: f64,
    steps: usize,
    filter_fraction: f64,
    /// The takeover plan as written by `Debug` (its levels may be infinite, which JSON
    /// numbers cannot hold).
    #[serde(default)]
    takeover: Option<String>,
    /// The recipe's [`Selection`] as written by `Debug`.
    #[serde(default)]
    selection: Option<String>,
}

/// One trial's record in a study: its line of `trials.jsonl` and, when the trial left a
/// force trace, its entry of the table.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct TrialRecord {
    line: serde_json::Value,
    trial: Option<Trial>,
}

/// The evaluation protocol on disk: the recipe's demonstrations (`demos/`), trained
/// policies (`models/<variant>-seed<k>/`), finished groups of trials
/// (`trials/<group>-<first seed>-<n>.json`) and `trials.jsonl` (one line per trial of the
/// groups run or read back since the study was opened: a rerun rewrites it rather than
/// repeating its lines). Everything finished is
/// kept, so a stopped study resumes where it stopped; a training resumes from its last
/// periodic checkpoint. The round recordings of a finished training are deleted unless
/// [`Study::keep_round_recordings`] says otherwise (its models and round reports stay).
pub struct Study {
    dir: PathBuf,
    recipe: Recipe,
    phantom: PhantomConfig,
    camera: CameraConfig,
    perception: Perception,
    dataset: Dataset,
    kept: Vec<usize>,
    filter: ForceFilterConfig,
    episodes: Option<Vec<TrainingEpisode>>,
    keep_round_recordings: bool,
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |source| Error::Io {
        path: path.display().to_string(),
        source,
    }
}

impl Study {
    /// Opens (or starts) the study in `dir`: records the recipe's demonstrations on the
    /// demonstration seeds unless `dir/demos` already holds them, and force-filters them
    /// at `filter_fraction` of the safety thresholds.
    pub fn open(dir: &Path, recipe: &Recipe, filter_fraction: f64) -> Result<Self, Error> {
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let key = StudyKey {
            recipe: recipe.name.to_string(),
            demonstrations: recipe.demonstrations,
            dart_sigma_fraction: recipe.dart_sigma_fraction,
            steps: recipe.train.steps,
            filter_fraction,
            takeover: recipe.takeover.map(|p| format!("{p:?}")),
            selection: Some(format!("{:?}", recipe.selection)),
        };
        let key_path = dir.join("study.json");
        if key_path.exists() {
            let text = std::fs::read_to_string(&key_path).map_err(io(&key_path))?;
            let old: StudyKey = serde_json::from_str(&text)
                .map_err(|e| Error::Config(format!("{}: {e}", key_path.display())))?;
            if old != key {
                return Err(Error::Config(format!(
                    "{} holds a study with other settings ({old:?}); use another output directory",
                    dir.display()
                )));
            }
        } else {
            let text =
                serde_json::to_string_pretty(&key).map_err(|e| Error::Config(e.to_string()))?;
            std::fs::write(&key_path, text).map_err(io(&key_path))?;
        }
        // The per-trial lines are this opening's: finished groups add theirs again
        // from `trials/` as they are asked for.
        let lines = dir.join("trials.jsonl");
        if lines.exists() {
            std::fs::remove_file(&lines).map_err(io(&lines))?;
        }
        let phantom = PhantomConfig::default();
        let camera = CameraConfig::default();
        let demonstrator = Demonstrator {
            dart_sigma_fraction: recipe.dart_sigma_fraction,
            ..Demonstrator::new(OperatorKind::Experienced)
        };
        let KeptDemonstrations {
            dataset,
            filter,
            kept,
        } = kept_demonstrations(
            &dir.join("demos"),
            &phantom,
            &camera,
            &demonstrator,
            recipe.demonstrations,
            filter_fraction,
        )?;
        let perception = Perception::new(PerceptionConfig::for_model(
            &recipe.policy_config(Variant::Racct),
        ));
        Ok(Study {
            dir: dir.to_path_buf(),
            recipe: recipe.clone(),
            phantom,
            camera,
            perception,
            dataset,
            kept,
            filter,
            episodes: None,
            keep_round_recordings: false,
        })
    }

    /// Whether a finished training's round recordings are kept (default: deleted by
    /// [`prune_round_recordings`] once its last round's model is trained, so that a
    /// study needs the disk of one training's rounds at a time rather than of all).
    pub fn keep_round_recordings(&mut self, keep: bool) {
        self.keep_round_recordings = keep;
    }

    /// Demonstrations kept by the force filter.
    pub fn kept(&self) -> usize {
        self.kept.len()
    }

    /// The policy of `variant` trained with the recipe and `train_seed`: loaded when
    /// its training finished before, resumed from its last periodic checkpoint when it
    /// was stopped, trained otherwise; of the first training and its takeover rounds, the
    /// model the recipe's [`Selection`] chooses (validation trials kept beside each).
    pub fn policy(&mut self, variant: Variant, train_seed: u64) -> Result<ChunkingPolicy, Error> {
        let (_, dir, _) = self.trained(variant, train_seed)?;
        Ok(ChunkingPolicy::load(&dir)?)
    }

    /// The round the recipe's [`Selection`] chose for `variant` and `train_seed`, with
    /// the validation successes of every round (empty for [`Selection::Last`]); trains
    /// first if needed.
    pub fn chosen_round(
        &mut self,
        variant: Variant,
        train_seed: u64,
    ) -> Result<(usize, Vec<usize>), Error> {
        let (k, _, successes) = self.trained(variant, train_seed)?;
        Ok((k, successes))
    }

    /// Trains (or checks the kept models of) `variant` with `train_seed` and returns
    /// what [`selected_model`] gives: the chosen round, its directory, the validation
    /// successes of every round compared.
    fn trained(
        &mut self,
        variant: Variant,
        train_seed: u64,
    ) -> Result<(usize, PathBuf, Vec<usize>), Error> {
        let label = Group::Policy {
            variant,
            train_seed,
        }
        .label();
        let ckpt = self.dir.join("models").join(label);
        let rounds = self.recipe.takeover.map_or(0, |p| p.rounds);
        let config = self.recipe.policy_config(variant);
        let train = TrainConfig {
            seed: train_seed,
            progress: false,
            ..self.recipe.train.clone()
        };
        if finished_steps(&round_model_dir(&ckpt, rounds)) == Some(train.steps) {
            // Kept models are reused only for the settings they were trained with.
            for k in 0..=rounds {
                let dir = round_model_dir(&ckpt, k);
                same_training(&dir, &config, &train, ChunkingPolicy::load(&dir)?.config())?;
            }
        } else {
            if self.episodes.is_none() {
                self.episodes = Some(training_episodes(
                    &self.dataset,
                    &self.kept,
                    &self.perception,
                )?);
            }
            let episodes = self.episodes.clone().unwrap_or_default();
            train_with_takeovers(
                &config,
                &train,
                episodes,
                self.recipe.takeover.as_ref(),
                &self.perception,
                &self.filter,
                &ckpt,
                &mut |_, _, _| Ok(()),
            )?;
        }
        if !self.keep_round_recordings {
            prune_round_recordings(&ckpt)?;
        }
        selected_model(&ckpt, rounds, self.recipe.selection, &self.perception)
    }

    /// The trials of `group` on `seeds`: read back when the group finished before, run
    /// (training the policy first if needed) otherwise. Appends each trial's line to
    /// `trials.jsonl`; returns the table's entries (trials that left a force trace).
    pub fn trials(&mut self, group: Group, seeds: Range<u64>) -> Result<Vec<Trial>, Error> {
        let done_dir = self.dir.join("trials");
        std::fs::create_dir_all(&done_dir).map_err(io(&done_dir))?;
        let done = done_dir.join(format!(
            "{}-{}-{}.json",
            group.label(),
            seeds.start,
            seeds.end - seeds.start
        ));
        let records: Vec<TrialRecord> = if done.exists() {
            let text = std::fs::read_to_string(&done).map_err(io(&done))?;
            serde_json::from_str(&text)
                .map_err(|e| Error::Config(format!("{}: {e}", done.display())))?
        } else {
            let records = self.run_group(group, seeds)?;
            let text = serde_json::to_string(&records).map_err(|e| Error::Config(e.to_string()))?;
            let tmp = done.with_extension("json.tmp");
            std::fs::write(&tmp, text).map_err(io(&tmp))?;
            std::fs::rename(&tmp, &done).map_err(io(&done))?;
            records
        };
        let lines = self.dir.join("trials.jsonl");
        let mut file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&lines)
            .map_err(io(&lines))?;
        for r in &records {
            writeln!(file, "{}", r.line).map_err(io(&lines))?;
        }
        Ok(records.into_iter().filter_map(|r| r.trial).collect())
    }

    fn run_group(&mut self, group: Group, seeds: Range<u64>) -> Result<Vec<TrialRecord>, Error> {
        let name = group.name();
        let (train_seed, mut policy) = match group {
            Group::Operator(_) => (None, None),
            Group::Policy {
                variant,
                train_seed,
            } => (Some(train_seed), Some(self.policy(variant, train_seed)?)),
        };
        let mut records = Vec::new();
        for seed in seeds {
            let (end, metrics, confidence) = match (&group, policy.as_mut()) {
                (Group::Operator(kind), _) => {
                    let mut op = ScriptedOperator::new(*kind, seed);
                    let options = EpisodeOptions {
                        render: false,
                        ..Default::default()
                    };
                    let rec = run_episode(&self.phantom, seed, &mut op, &options)?;
                    // Worded as the policies' trials, whose judge reports the same modes.
                    let end = match rec.outcome.failure {
                        None => TrialEnd::Success,
                        Some(f) => TrialEnd::Failure(format!("{f:?}")),
                    };
                    (end, Some(rec.outcome.metrics), Vec::new())
                }
                (_, Some(policy)) => {
                    let log = run_phantom_trial(
                        policy,
                        &self.perception,
                        &self.phantom,
                        &self.camera,
                        seed,
                        &TrialConfig::default(),
                        &mut |_, _, _| {},
                    )?;
                    let confidence = log.steps.iter().map(|s| f64::from(s.confidence)).collect();
                    (log.end.clone(), trial_metrics(&log), confidence)
                }
                (_, None) => return Err(Error::Config("a policy group without a policy".into())),
            };
            let mut line = trial_line(&name, seed, &end, metrics.as_ref(), &confidence);
            if let Some(s) = train_seed {
                line["train_seed"] = json!(s);
            }
            records.push(TrialRecord {
                line,
                trial: metrics.map(|metrics| Trial {
                    group: name.clone(),
                    success: end.is_success(),
                    metrics,
                }),
            });
        }
        Ok(records)
    }
}

/// The policy trained with `config` and `train` on `episodes`, kept in `dir`: loaded
/// when a training there finished before (its step count equals `train.steps`),
/// resumed from the last periodic checkpoint of a stopped one, trained otherwise.
pub fn train_or_resume(
    config: &PolicyConfig,
    train: &TrainConfig,
    episodes: Vec<TrainingEpisode>,
    dir: &Path,
) -> Result<ChunkingPolicy, Error> {
    let steps = train.steps;
    if finished_steps(dir) == Some(steps) {
        let policy = ChunkingPolicy::load(dir)?;
        same_training(dir, config, train, policy.config())?;
        return Ok(policy);
    }
    let latest = std::fs::read_dir(dir.join("checkpoints"))
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| finished_steps(p).is_some_and(|s| s < steps))
        .max_by_key(|p| finished_steps(p));
    let mut trainer = match latest {
        Some(ckpt) => Trainer::resume(&ckpt, episodes)?,
        None => Trainer::new(config, train, episodes)?,
    };
    trainer.run(Some(dir))?;
    Ok(trainer.into_policy()?)
}

/// An error unless the finished model in `dir` (whose configuration is `found`) was
/// trained with `config` and `train` (the progress switch aside): a kept model is
/// reused only for the settings it was made with.
fn same_training(
    dir: &Path,
    config: &PolicyConfig,
    train: &TrainConfig,
    found: &PolicyConfig,
) -> Result<(), Error> {
    let path = dir.join(nti_policy::train::TRAIN_STATE_FILE);
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let state: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| Error::Config(format!("{}: {e}", path.display())))?;
    let trained: Option<TrainConfig> = state
        .get("train")
        .and_then(|t| serde_json::from_value(t.clone()).ok());
    let same_train = trained.is_some_and(|t| {
        TrainConfig {
            progress: train.progress,
            ..t
        } == *train
    });
    if found != config || !same_train {
        return Err(Error::Config(format!(
            "{} holds a model trained with other settings; remove it or use another directory",
            dir.display()
        )));
    }
    Ok(())
}

/// Where [`train_with_takeovers`] in `dir` keeps the model of round `k` (0: the first
/// training, `dir` itself).
fn round_model_dir(dir: &Path, k: usize) -> PathBuf {
    match k {
        0 => dir.to_path_buf(),
        k => dir.join(format!("r{k}")),
    }
}

/// A study's demonstrations after the force filter (see [`kept_demonstrations`]).
pub struct KeptDemonstrations {
    /// Every recorded demonstration.
    pub dataset: Dataset,
    /// The force filter applied.
    pub filter: ForceFilterConfig,
    /// Positions in `dataset` of the demonstrations the filter kept.
    pub kept: Vec<usize>,
}

/// The demonstrations of a study in `dir`: `count` episodes by `demonstrator` on the
/// demonstration seeds, recorded unless `dir` already holds exactly that many (an
/// unfinished or unreadable set is recorded again), then force-filtered at
/// `filter_fraction` of the safety thresholds. An error when fewer than two pass.
pub fn kept_demonstrations(
    dir: &Path,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    demonstrator: &Demonstrator,
    count: usize,
    filter_fraction: f64,
) -> Result<KeptDemonstrations, Error> {
    if !Dataset::open(dir).is_ok_and(|d| d.len() == count) {
        let description = format!("nti study: {}", demonstrator.name());
        let mut writer = fresh_dataset(dir, phantom, camera, &description)?;
        let seeds = SeedSet::Demonstration.seeds(count);
        collect_demonstrations(&mut writer, phantom, camera, demonstrator, seeds)?;
    }
    let dataset = Dataset::open(dir)?;
    let mut filter = ForceFilterConfig::default();
    filter.thresholds.filter_fraction = filter_fraction;
    let kept = filter_dataset(&dataset, &filter).kept_positions();
    if kept.len() < 2 {
        return Err(Error::Config(format!(
            "only {} demonstration(s) passed the filter at {filter_fraction} of the thresholds: record more or loosen the filter",
            kept.len()
        )));
    }
    Ok(KeptDemonstrations {
        dataset,
        filter,
        kept,
    })
}

/// A new, empty dataset of phantom recordings in `dir`, replacing whatever an
/// unfinished earlier run left there.
pub fn fresh_dataset(
    dir: &Path,
    phantom: &PhantomConfig,
    camera: &CameraConfig,
    description: &str,
) -> Result<DatasetWriter, Error> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).map_err(io(dir))?;
    }
    if let Some(parent) = dir.parent() {
        std::fs::create_dir_all(parent).map_err(io(parent))?;
    }
    let info = DatasetInfo::new(
        phantom.control.control_rate_hz,
        camera.width,
        camera.height,
        description,
    );
    Ok(DatasetWriter::create(dir, info)?)
}

/// The step count of a finished training checkpoint directory, if it is one.
///
/// ```
/// assert_eq!(nti::experiment::finished_steps(std::path::Path::new("no/such/dir")), None);
/// ```
pub fn finished_steps(dir: &Path) -> Option<usize> {
    let text = std::fs::read_to_string(dir.join(nti_policy::train::TRAIN_STATE_FILE)).ok()?;
    let state: serde_json::Value = serde_json::from_str(&text).ok()?;
    let step = state.get("step")?.as_u64()? as usize;
    dir.join(nti_policy::checkpoint::WEIGHTS_FILE)
        .exists()
        .then_some(step)
}

/// One line of `trials.jsonl`: group, seed, success, how it ended, duration, per-channel
/// peak and ln(1 + I), and for policies the median and least ensembled confidence.
pub fn trial_line(
    group: &str,
    seed: u64,
    end: &TrialEnd,
    metrics: Option<&TraceMetrics>,
    confidence: &[f64],
) -> serde_json::Value {
    let per = |f: fn(&ChannelMetrics) -> f64| metrics.map(|m| m.per_channel(f)).unwrap_or_default();
    let mut line = json!({
        "group": group, "seed": seed, "success": end.is_success(), "end": end.to_string(),
        "duration_s": metrics.map(|m| m.duration_s),
        "peak_n": per(|c| c.peak_n), "log_impulse": per(|c| c.log_impulse),
    });
    if !confidence.is_empty() {
        line["confidence_p50"] = json!(quantile(confidence, 0.5));
        line["confidence_min"] = json!(confidence.iter().copied().fold(f64::INFINITY, f64::min));
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A trial that ended with `end` and whose prosthesis read `forces_n` (Table I's
    /// channel order) for one second, zero before and after.
    fn trial(end: TrialEnd, forces_n: [f64; 5]) -> TrialLog {
        let sample = |t: f64, f| nti_core::Stamped::new(t, nti_core::ProsthesisSample::new(f));
        TrialLog {
            end,
            steps: Vec::new(),
            samples: (0..=30)
                .map(|i| {
                    let t = i as f64 * 0.1;
                    sample(
                        t,
                        if (1.0..=2.0).contains(&t) {
                            forces_n
                        } else {
                            [0.0; 5]
                        },
                    )
                })
                .collect(),
            retract_steps: 0,
            retract_aborted: None,
            arm_left: None,
            halt_to_command_s: None,
            safe_state_errors: Vec::new(),
        }
    }

    #[test]
    fn a_recipe_with_the_tube_shape_widens_the_state_once_and_perception_follows() {
        let plain = Recipe::paper().policy_config(Variant::Racct);
        assert!(!plain.tube_shape_state);
        let recipe = Recipe {
            tube_shape_state: true,
            ..Recipe::paper()
        };
        let mut cfg = recipe.policy_config(Variant::Act);
        assert!(cfg.tube_shape_state);
        let widened = plain.state_dim + crate::perception::TUBE_SHAPE_STATE;
        assert_eq!(cfg.state_dim, widened);
        recipe.apply(&mut cfg);
        assert_eq!(cfg.state_dim, widened, "applied twice, widened once");
        let perception = Perception::new(PerceptionConfig::for_model(&cfg));
        assert_eq!(perception.config().state_dim(), cfg.state_dim);
    }

    #[test]
    fn a_validation_score_averages_the_nostril_peaks_of_the_successes_only() {
        let logs = vec![
            // Nostril peaks 1 + 2 + 3 = 6 N; F1 and F2 are not the nostril's.
            (
                30_000,
                trial(TrialEnd::Success, [1.0, 2.0, 3.0, 40.0, 50.0]),
            ),
            // A failure's forces do not count, however high.
            (
                30_001,
                trial(TrialEnd::StepLimit, [9.0, 9.0, 9.0, 0.0, 0.0]),
            ),
            (30_002, trial(TrialEnd::Success, [0.5, 0.5, 1.0, 0.0, 0.0])),
        ];
        let score = ValidationScore::of(&logs);
        assert_eq!(score.successes, 2);
        assert!((score.peak_sum_n.unwrap() - 4.0).abs() < 1e-12, "{score:?}");
        // No success: no peaks to rank by.
        let none = ValidationScore::of(&logs[1..2]);
        assert_eq!(
            none,
            ValidationScore {
                successes: 0,
                peak_sum_n: None
            }
        );
    }

    #[test]
    fn gentlest_falls_back_to_the_most_successes_without_peaks() {
        // Rounds without successes (no peaks) lose to any gentler-known round in reach.
        let s = |successes, peak_sum_n| ValidationScore {
            successes,
            peak_sum_n,
        };
        assert_eq!(select_gentlest(&[s(0, None), s(0, None)], 3), Some(1));
        assert_eq!(select_gentlest(&[s(3, Some(9.0)), s(1, None)], 3), Some(0));
        // Equal peaks: more successes, then the later round.
        let rounds = [s(58, Some(4.0)), s(59, Some(4.0)), s(59, Some(4.0))];
        assert_eq!(select_gentlest(&rounds, 3), Some(2));
    }

    #[test]
    fn the_three_seed_sets_are_disjoint() {
        let sets = [SeedSet::Demonstration, SeedSet::Validation, SeedSet::Test];
        for (i, a) in sets.iter().enumerate() {
            for b in &sets[i + 1..] {
                let (ra, rb) = (a.seeds(usize::MAX), b.seeds(usize::MAX));
                assert!(
                    ra.end <= rb.start || rb.end <= ra.start,
                    "{a:?} overlaps {b:?}"
                );
            }
        }
    }

    #[test]
    fn dart_records_the_clean_increment_and_executes_a_noisy_one() {
        let phantom = PhantomConfig::default();
        let camera = CameraConfig::default();
        let seed = 3;
        let clean_op = Demonstrator::new(OperatorKind::Experienced);
        let noisy_op = Demonstrator {
            dart_sigma_fraction: 0.3,
            ..clean_op
        };
        let clean = demonstration(&phantom, &camera, &clean_op, seed).unwrap();
        let noisy = demonstration(&phantom, &camera, &noisy_op, seed).unwrap();
        // The noise moved the robot: the poses part ways after the first step.
        let drift = clean
            .steps
            .iter()
            .zip(&noisy.steps)
            .map(|(a, b)| (a.pose.x_m - b.pose.x_m).abs() + (a.pose.z_m - b.pose.z_m).abs())
            .fold(0.0, f64::max);
        assert!(
            drift > 1e-4,
            "DART noise did not move the robot (drift {drift} m)"
        );
        // Each recorded action is the operator's clean increment, not what was executed:
        // the executed one is the next pose minus this one, and differs by the noise.
        let limits = phantom.control.limits;
        let mut differ = 0;
        for w in noisy.steps.windows(2) {
            assert!(w[0].action.within(&limits));
            let executed = w[0].pose.increment_to(&w[1].pose);
            if (executed.dx_m - w[0].action.dx_m).abs() > 1e-5 {
                differ += 1;
            }
        }
        assert!(
            differ > noisy.steps.len() / 4,
            "only {differ} steps differ from the executed increment"
        );
        assert!(NoisyExecution::new(
            ScriptedOperator::new(OperatorKind::Experienced, 1),
            &phantom,
            f64::NAN,
            1
        )
        .is_err());
    }
}
