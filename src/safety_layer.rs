//! The safety layer that is always on during autonomous intubation.
//!
//! Each control step it is shown what the step saw — the end-effector
//! force, the policy's confidence, whether the camera found the tube, and
//! how fresh the arm's state and the prosthesis forces are — and answers
//! continue or halt, with the reason. A device that fails (the arm's state,
//! a command, the camera, the policy, the force source) is reported to it
//! with [`SafetyLayer::fault`] and halts the loop the same way. Every
//! [`HaltReason`] says what the loop does next ([`HaltReason::response`]):
//! stop in place, or retract and hold. After a halt, [`Retractor`] plans
//! the way back out: the executed increments in reverse, newest first,
//! until the configured distance has been undone (the tube leaves the
//! airway the way it came in), and [`SafetyLayer::check_retraction`] checks
//! every retraction step as any motion is checked.
//!
//! Every limit is validated when the layer is made
//! ([`SafetyLayerConfig::validate`], also on deserialisation): a NaN or
//! out-of-range limit is an error naming the field, never a layer that
//! cannot halt.

use crate::Error;
use nti_core::{Force3, IncrementLimits, PoseIncrement};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::fmt;

/// The range a setting must lie in: finite, between `min` and `max`, each
/// end open or closed, in `unit`. Used for validation and for the message
/// that names a wrong setting.
///
/// ```
/// use nti::safety_layer::SettingRange;
/// let r = SettingRange::open_closed(0.0, 100.0, "N");
/// assert_eq!(r.to_string(), "(0, 100] N");
/// assert!(r.contains(8.0) && !r.contains(0.0) && !r.contains(f64::NAN));
/// assert_eq!(r.parse("8").unwrap(), 8.0);
/// assert!(r.parse("NaN").unwrap_err().contains("(0, 100] N"));
/// ```
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettingRange {
    /// Lower end.
    pub min: f64,
    /// Whether `min` itself is excluded.
    pub min_open: bool,
    /// Upper end.
    pub max: f64,
    /// Whether `max` itself is excluded.
    pub max_open: bool,
    /// The unit, for messages (empty for none).
    pub unit: &'static str,
}

impl SettingRange {
    /// `[min, max]`.
    pub const fn closed(min: f64, max: f64, unit: &'static str) -> Self {
        Self {
            min,
            min_open: false,
            max,
            max_open: false,
            unit,
        }
    }

    /// `(min, max]`.
    pub const fn open_closed(min: f64, max: f64, unit: &'static str) -> Self {
        Self {
            min,
            min_open: true,
            max,
            max_open: false,
            unit,
        }
    }

    /// Whether `value` is finite and inside the range.
    pub fn contains(&self, value: f64) -> bool {
        let above = if self.min_open {
            value > self.min
        } else {
            value >= self.min
        };
        let below = if self.max_open {
            value < self.max
        } else {
            value <= self.max
        };
        value.is_finite() && above && below
    }

    /// `value` when it is inside the range, otherwise [`Error::Setting`]
    /// naming `field`.
    pub fn check(&self, field: &str, value: f64) -> Result<f64, Error> {
        if self.contains(value) {
            Ok(value)
        } else {
            Err(Error::Setting {
                field: field.to_string(),
                value: value.to_string(),
                range: self.to_string(),
            })
        }
    }

    /// A count (`usize`) inside the range, otherwise [`Error::Setting`].
    pub fn check_count(&self, field: &str, value: usize) -> Result<usize, Error> {
        // Counts are compared exactly: every bound used is a small integer.
        if self.contains(value as f64) {
            Ok(value)
        } else {
            Err(Error::Setting {
                field: field.to_string(),
                value: value.to_string(),
                range: self.to_string(),
            })
        }
    }

    /// Parse a command-line value and check it (for `clap`'s
    /// `value_parser`, which then names the flag and exits with status 2).
    pub fn parse(&self, text: &str) -> Result<f64, String> {
        let value: f64 = text
            .trim()
            .parse()
            .map_err(|_| format!("'{text}' is not a number; expected a value in {self}"))?;
        if self.contains(value) {
            Ok(value)
        } else {
            Err(format!("{value} is not in {self} (finite values only)"))
        }
    }
}

/// `(0, 100] N`, `[1, 1000]`.
impl fmt::Display for SettingRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}{}, {}{}",
            if self.min_open { '(' } else { '[' },
            self.min,
            self.max,
            if self.max_open { ')' } else { ']' }
        )?;
        if !self.unit.is_empty() {
            write!(f, " {}", self.unit)?;
        }
        Ok(())
    }
}

/// Limits of the safety layer. Each field states its range; see
/// [`SafetyLayerConfig::validate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SafetyLayerConfigFile")]
pub struct SafetyLayerConfig {
    /// Halt when |end-effector force| reaches this, newtons, in
    /// [`SafetyLayerConfig::MAX_EE_FORCE_N`].
    pub max_ee_force_n: f64,
    /// The policy's confidence counts as collapsed below this, in
    /// [`SafetyLayerConfig::MIN_CONFIDENCE`] (0 never collapses).
    pub min_confidence: f64,
    /// Halt after this many consecutive steps of collapsed confidence, in
    /// [`SafetyLayerConfig::PATIENCE_STEPS`].
    pub confidence_patience_steps: usize,
    /// Halt after this many consecutive frames without a tube, in
    /// [`SafetyLayerConfig::PATIENCE_STEPS`].
    pub lost_tube_patience_steps: usize,
    /// Halt when the arm's state is older than this, seconds (a stalled
    /// robot link), in [`SafetyLayerConfig::MAX_AGE_S`].
    pub max_state_age_s: f64,
    /// Halt when no new prosthesis force sample arrived for this long,
    /// seconds, in [`SafetyLayerConfig::MAX_AGE_S`]; `None` for a setup
    /// without a prosthesis (a patient, a dry run), where no force source
    /// is expected to deliver.
    pub max_prosthesis_age_s: Option<f64>,
    /// How far to retract after a halt, metres of path, in
    /// [`SafetyLayerConfig::RETRACT_DISTANCE_M`] (0: hold in place).
    pub retract_distance_m: f64,
    /// A retraction stops (and the arm is stopped in place) when
    /// |end-effector force| reaches this multiple of `max_ee_force_n`, in
    /// [`SafetyLayerConfig::RETRACT_FORCE_FACTOR`] (pulling back out must
    /// lower the force; a force that keeps rising means it does not).
    pub retract_force_factor: f64,
}

impl Default for SafetyLayerConfig {
    /// Defaults for the phantom and the shipped small RACCT: 8 N at the end
    /// effector (the phantom's careful demonstrations reach about 6 N at the
    /// gripper), a confidence floor of 0.001 held for 5 steps (the small
    /// model's ensembled confidence is not calibrated in absolute terms: it
    /// runs between about 0.005 and 0.2 on successful trials, so the floor
    /// catches a collapse, not a merely low value), 5 frames without a tube,
    /// 0.5 s of stale arm state or prosthesis forces, 30 mm of retraction,
    /// stopped if the force reaches 1.5 × 8 N = 12 N on the way out.
    fn default() -> Self {
        Self {
            max_ee_force_n: 8.0,
            min_confidence: 0.001,
            confidence_patience_steps: 5,
            lost_tube_patience_steps: 5,
            max_state_age_s: 0.5,
            max_prosthesis_age_s: Some(0.5),
            retract_distance_m: 0.03,
            retract_force_factor: 1.5,
        }
    }
}

/// The fields of [`SafetyLayerConfig`] as a file holds them, before validation
/// (missing fields take the defaults).
#[derive(Deserialize)]
#[serde(default)]
struct SafetyLayerConfigFile {
    max_ee_force_n: f64,
    min_confidence: f64,
    confidence_patience_steps: usize,
    lost_tube_patience_steps: usize,
    max_state_age_s: f64,
    max_prosthesis_age_s: Option<f64>,
    retract_distance_m: f64,
    retract_force_factor: f64,
}

impl Default for SafetyLayerConfigFile {
    fn default() -> Self {
        let d = SafetyLayerConfig::default();
        Self {
            max_ee_force_n: d.max_ee_force_n,
            min_confidence: d.min_confidence,
            confidence_patience_steps: d.confidence_patience_steps,
            lost_tube_patience_steps: d.lost_tube_patience_steps,
            max_state_age_s: d.max_state_age_s,
            max_prosthesis_age_s: d.max_prosthesis_age_s,
            retract_distance_m: d.retract_distance_m,
            retract_force_factor: d.retract_force_factor,
        }
    }
}

/// Validated on load: a configuration file cannot switch the layer off
/// with a NaN or an out-of-range limit.
impl TryFrom<SafetyLayerConfigFile> for SafetyLayerConfig {
    type Error = Error;
    fn try_from(file: SafetyLayerConfigFile) -> Result<Self, Self::Error> {
        let config = Self {
            max_ee_force_n: file.max_ee_force_n,
            min_confidence: file.min_confidence,
            confidence_patience_steps: file.confidence_patience_steps,
            lost_tube_patience_steps: file.lost_tube_patience_steps,
            max_state_age_s: file.max_state_age_s,
            max_prosthesis_age_s: file.max_prosthesis_age_s,
            retract_distance_m: file.retract_distance_m,
            retract_force_factor: file.retract_force_factor,
        };
        config.validate()?;
        Ok(config)
    }
}

impl SafetyLayerConfig {
    /// Range of `max_ee_force_n`: (0, 100] N.
    pub const MAX_EE_FORCE_N: SettingRange = SettingRange::open_closed(0.0, 100.0, "N");
    /// Range of `min_confidence`: [0, 1].
    pub const MIN_CONFIDENCE: SettingRange = SettingRange::closed(0.0, 1.0, "");
    /// Range of the two patience counts: [1, 1000] steps.
    pub const PATIENCE_STEPS: SettingRange = SettingRange::closed(1.0, 1000.0, "steps");
    /// Range of the two ages: (0, 10] s.
    pub const MAX_AGE_S: SettingRange = SettingRange::open_closed(0.0, 10.0, "s");
    /// Range of `retract_distance_m`: [0, 0.2] m.
    pub const RETRACT_DISTANCE_M: SettingRange = SettingRange::closed(0.0, 0.2, "m");
    /// Range of `retract_force_factor`: [1, 10].
    pub const RETRACT_FORCE_FACTOR: SettingRange = SettingRange::closed(1.0, 10.0, "");

    /// Check every limit against its range; the error names the first
    /// field that is not finite or out of range.
    ///
    /// ```
    /// use nti::safety_layer::SafetyLayerConfig;
    /// assert!(SafetyLayerConfig::default().validate().is_ok());
    /// let bad = SafetyLayerConfig { max_ee_force_n: f64::NAN, ..Default::default() };
    /// assert!(bad.validate().unwrap_err().to_string().contains("max_ee_force_n"));
    /// ```
    pub fn validate(&self) -> Result<(), Error> {
        Self::MAX_EE_FORCE_N.check("max_ee_force_n", self.max_ee_force_n)?;
        Self::MIN_CONFIDENCE.check("min_confidence", self.min_confidence)?;
        Self::PATIENCE_STEPS
            .check_count("confidence_patience_steps", self.confidence_patience_steps)?;
        Self::PATIENCE_STEPS
            .check_count("lost_tube_patience_steps", self.lost_tube_patience_steps)?;
        Self::MAX_AGE_S.check("max_state_age_s", self.max_state_age_s)?;
        if let Some(age) = self.max_prosthesis_age_s {
            Self::MAX_AGE_S.check("max_prosthesis_age_s", age)?;
        }
        Self::RETRACT_DISTANCE_M.check("retract_distance_m", self.retract_distance_m)?;
        Self::RETRACT_FORCE_FACTOR.check("retract_force_factor", self.retract_force_factor)?;
        Ok(())
    }
}

/// What one control step saw.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepObservation {
    /// Measured end-effector force, newtons.
    pub ee_force: Force3,
    /// The policy's (ensembled) confidence for the action of this step;
    /// `None` for policies without a confidence head.
    pub confidence: Option<f64>,
    /// Whether segmentation found the tube in this frame.
    pub tube_found: bool,
    /// Age of the arm state used, seconds (now minus the state's time).
    pub state_age_s: f64,
}

/// What is known as soon as the arm's state is read, before any frame:
/// how fresh the links are and the end-effector force. Checked by
/// [`SafetyLayer::check_links`] at the start of every step and by
/// [`SafetyLayer::check_retraction`] before every retraction step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkObservation {
    /// Measured end-effector force, newtons.
    pub ee_force: Force3,
    /// Age of the arm state, seconds.
    pub state_age_s: f64,
    /// Time since the last new prosthesis sample, seconds (ignored when the
    /// configuration expects no prosthesis).
    pub prosthesis_age_s: Option<f64>,
}

/// A device that failed, with what it said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Fault {
    /// Reading the arm's state failed (for example the FRI connection was
    /// lost).
    ArmState(String),
    /// The arm refused or failed a command.
    Command(String),
    /// The camera failed, or stopped delivering frames.
    Camera(String),
    /// The policy failed, or returned a non-finite action or confidence.
    Policy(String),
    /// The prosthesis force source failed.
    ForceSource(String),
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Fault::ArmState(e) => write!(f, "arm state fault: {e}"),
            Fault::Command(e) => write!(f, "arm command fault: {e}"),
            Fault::Camera(e) => write!(f, "camera fault: {e}"),
            Fault::Policy(e) => write!(f, "policy fault: {e}"),
            Fault::ForceSource(e) => write!(f, "force source fault: {e}"),
        }
    }
}

/// Why the safety layer halted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum HaltReason {
    /// The end-effector force reached the limit.
    EeForce {
        /// |F|, newtons.
        force_n: f64,
        /// The limit, newtons.
        limit_n: f64,
    },
    /// The end-effector force was not finite (a sensor fault).
    EeForceFault,
    /// The policy's confidence stayed below the floor.
    ConfidenceCollapse {
        /// The last confidence.
        confidence: f64,
        /// The floor.
        floor: f64,
        /// For how many steps.
        steps: usize,
    },
    /// The camera did not find the tube for several frames.
    TubeLost {
        /// For how many steps.
        steps: usize,
    },
    /// The arm's state stopped arriving.
    StalledLink {
        /// Its age, seconds.
        age_s: f64,
        /// The allowed age, seconds.
        limit_s: f64,
    },
    /// No new prosthesis force sample arrived for too long.
    StaleProsthesis {
        /// Time since the last new sample, seconds.
        age_s: f64,
        /// The allowed age, seconds.
        limit_s: f64,
    },
    /// A device failed.
    Fault(Fault),
}

/// What the loop does after a halt.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Response {
    /// Retract along the way in, every step checked by
    /// [`SafetyLayer::check_retraction`], then hold; a retraction step that
    /// fails its check (or a device error on the way out) stops the arm
    /// where it is.
    RetractAndHold,
    /// Stop in place (hold, and refuse further targets): the arm's link or
    /// its force sensing cannot be trusted to check a retraction.
    Stop,
}

impl HaltReason {
    /// The safe state for this halt: stop in place when the robot link,
    /// the arm's commands or its force sensing failed (a retraction could
    /// not be checked or executed); otherwise retract and hold.
    pub fn response(&self) -> Response {
        match self {
            HaltReason::EeForceFault
            | HaltReason::StalledLink { .. }
            | HaltReason::Fault(Fault::ArmState(_) | Fault::Command(_)) => Response::Stop,
            HaltReason::EeForce { .. }
            | HaltReason::ConfidenceCollapse { .. }
            | HaltReason::TubeLost { .. }
            | HaltReason::StaleProsthesis { .. }
            | HaltReason::Fault(Fault::Camera(_) | Fault::Policy(_) | Fault::ForceSource(_)) => {
                Response::RetractAndHold
            }
        }
    }
}

impl fmt::Display for HaltReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            HaltReason::EeForce { force_n, limit_n } => {
                write!(
                    f,
                    "end-effector force {force_n:.2} N reached the {limit_n:.2} N limit"
                )
            }
            HaltReason::EeForceFault => {
                write!(f, "end-effector force sensor returned a non-finite value")
            }
            HaltReason::ConfidenceCollapse {
                confidence,
                floor,
                steps,
            } => write!(
                f,
                "policy confidence collapsed: {confidence:.3} below {floor:.3} for {steps} steps"
            ),
            HaltReason::TubeLost { steps } => {
                write!(f, "camera found no tube for {steps} consecutive frames")
            }
            HaltReason::StalledLink { age_s, limit_s } => {
                write!(
                    f,
                    "robot link stalled: state is {age_s:.3} s old (limit {limit_s:.3} s)"
                )
            }
            HaltReason::StaleProsthesis { age_s, limit_s } => {
                write!(
                    f,
                    "prosthesis forces stale: no new sample for {age_s:.3} s (limit {limit_s:.3} s)"
                )
            }
            HaltReason::Fault(fault) => write!(f, "{fault}"),
        }
    }
}

/// The answer for one step.
#[derive(Debug, Clone, PartialEq)]
pub enum Decision {
    /// Execute the policy's action.
    Continue,
    /// Do not execute it: halt, and go to [`HaltReason::response`].
    Halt(HaltReason),
}

/// The always-on safety layer: feed it every step with [`SafetyLayer::check`]
/// (and the link ages with [`SafetyLayer::check_links`] as soon as they are
/// known), report device failures with [`SafetyLayer::fault`]. A halt is
/// latched until [`SafetyLayer::reset`].
///
/// ```
/// use nti::safety_layer::{Decision, SafetyLayer, SafetyLayerConfig, StepObservation};
/// use nti_core::Force3;
/// let mut layer = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
/// let mut step = StepObservation { ee_force: Force3::new(0.5, 0.0, 0.2), confidence: Some(0.9), tube_found: true, state_age_s: 0.01 };
/// assert_eq!(layer.check(&step), Decision::Continue);
/// step.ee_force = Force3::new(9.0, 0.0, 0.0);
/// assert!(matches!(layer.check(&step), Decision::Halt(_)));
/// ```
#[derive(Debug, Clone)]
pub struct SafetyLayer {
    config: SafetyLayerConfig,
    low_confidence_steps: usize,
    lost_tube_steps: usize,
    halted: Option<HaltReason>,
}

impl SafetyLayer {
    /// A layer with no history, once every limit of `config` passed
    /// [`SafetyLayerConfig::validate`].
    pub fn new(config: SafetyLayerConfig) -> Result<Self, Error> {
        config.validate()?;
        Ok(Self {
            config,
            low_confidence_steps: 0,
            lost_tube_steps: 0,
            halted: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SafetyLayerConfig {
        &self.config
    }

    /// Forget the history and clear a latched halt (a new trial).
    pub fn reset(&mut self) {
        self.low_confidence_steps = 0;
        self.lost_tube_steps = 0;
        self.halted = None;
    }

    /// The latched halt, if any.
    pub fn halted(&self) -> Option<&HaltReason> {
        self.halted.as_ref()
    }

    /// Check one step.
    pub fn check(&mut self, step: &StepObservation) -> Decision {
        if let Some(r) = &self.halted {
            return Decision::Halt(r.clone());
        }
        let reason = self.evaluate(step);
        self.latch(reason)
    }

    /// Check what is known before the frame: the arm's state and the
    /// prosthesis forces must be fresh and the end-effector force finite.
    /// Call it as soon as the arm's state is read, so that a stale link or a
    /// failed sensor halts before the slow part of a step (the force limit
    /// itself is checked with the step, by [`SafetyLayer::check`]).
    pub fn check_links(&mut self, links: &LinkObservation) -> Decision {
        if let Some(r) = &self.halted {
            return Decision::Halt(r.clone());
        }
        let reason = self
            .stale(links.state_age_s, links.prosthesis_age_s)
            .or_else(|| (!links.ee_force.is_finite()).then_some(HaltReason::EeForceFault));
        self.latch(reason)
    }

    /// A device failed: halt (latched) for this fault, unless the layer has
    /// already halted for an earlier reason, which is kept.
    pub fn fault(&mut self, fault: Fault) -> HaltReason {
        self.halted.get_or_insert(HaltReason::Fault(fault)).clone()
    }

    /// Check one retraction step after a halt: the arm's state and the
    /// prosthesis forces must be fresh, the end-effector force finite and
    /// below `retract_force_factor × max_ee_force_n`. The reason is for the
    /// retraction's end; the latched halt is not changed.
    pub fn check_retraction(&self, step: &LinkObservation) -> Result<(), HaltReason> {
        if let Some(r) = self.stale(step.state_age_s, step.prosthesis_age_s) {
            return Err(r);
        }
        let c = &self.config;
        force_check(&step.ee_force, c.max_ee_force_n * c.retract_force_factor).map_or(Ok(()), Err)
    }

    fn latch(&mut self, reason: Option<HaltReason>) -> Decision {
        match reason {
            None => Decision::Continue,
            Some(r) => {
                self.halted = Some(r.clone());
                Decision::Halt(r)
            }
        }
    }

    fn stale(&self, state_age_s: f64, prosthesis_age_s: Option<f64>) -> Option<HaltReason> {
        let c = &self.config;
        if state_age_s.is_nan() || state_age_s > c.max_state_age_s {
            return Some(HaltReason::StalledLink {
                age_s: state_age_s,
                limit_s: c.max_state_age_s,
            });
        }
        if let (Some(limit_s), Some(age_s)) = (c.max_prosthesis_age_s, prosthesis_age_s) {
            if age_s.is_nan() || age_s > limit_s {
                return Some(HaltReason::StaleProsthesis { age_s, limit_s });
            }
        }
        None
    }

    fn evaluate(&mut self, step: &StepObservation) -> Option<HaltReason> {
        let c = self.config;
        if let Some(r) = self.stale(step.state_age_s, None) {
            return Some(r);
        }
        if let Some(r) = force_check(&step.ee_force, c.max_ee_force_n) {
            return Some(r);
        }
        self.lost_tube_steps = if step.tube_found {
            0
        } else {
            self.lost_tube_steps + 1
        };
        if self.lost_tube_steps >= c.lost_tube_patience_steps {
            return Some(HaltReason::TubeLost {
                steps: self.lost_tube_steps,
            });
        }
        if let Some(conf) = step.confidence {
            let low = conf.is_nan() || conf < c.min_confidence;
            self.low_confidence_steps = if low {
                self.low_confidence_steps + 1
            } else {
                0
            };
            if self.low_confidence_steps >= c.confidence_patience_steps {
                return Some(HaltReason::ConfidenceCollapse {
                    confidence: conf,
                    floor: c.min_confidence,
                    steps: self.low_confidence_steps,
                });
            }
        }
        None
    }
}

/// A non-finite end-effector force is a sensor fault; one at or above
/// `limit_n` a halt.
fn force_check(ee_force: &Force3, limit_n: f64) -> Option<HaltReason> {
    if !ee_force.is_finite() {
        return Some(HaltReason::EeForceFault);
    }
    let force_n = ee_force.norm_n();
    (force_n >= limit_n).then_some(HaltReason::EeForce { force_n, limit_n })
}

/// Remembers the increments actually executed and, after a halt, hands
/// them back reversed (newest first) until `distance_m` of path has been
/// undone, each clamped to the per-step limits.
///
/// ```
/// use nti::safety_layer::Retractor;
/// use nti_core::{IncrementLimits, PoseIncrement};
/// let mut r = Retractor::new(0.004, IncrementLimits::default());
/// r.record(PoseIncrement::new(0.002, 0.0, 0.0));
/// r.record(PoseIncrement::new(0.0, -0.003, 0.01));
/// assert_eq!(r.next_retract_step(), Some(PoseIncrement::new(0.0, 0.003, -0.01)));
/// assert_eq!(r.next_retract_step(), Some(PoseIncrement::new(-0.001, 0.0, 0.0)));
/// assert_eq!(r.next_retract_step(), None);
/// ```
#[derive(Debug, Clone)]
pub struct Retractor {
    history: VecDeque<PoseIncrement>,
    distance_m: f64,
    remaining_m: f64,
    limits: IncrementLimits,
}

impl Retractor {
    /// A retractor that undoes up to `distance_m` of path.
    pub fn new(distance_m: f64, limits: IncrementLimits) -> Self {
        Self {
            history: VecDeque::new(),
            distance_m,
            remaining_m: distance_m,
            limits,
        }
    }

    /// Record an executed increment.
    pub fn record(&mut self, executed: PoseIncrement) {
        self.history.push_back(executed);
        // Keep only what a retraction could need.
        let mut path: f64 = self.history.iter().map(|i| i.dx_m.hypot(i.dz_m)).sum();
        while self.history.len() > 1 {
            let oldest = self.history[0];
            let len = oldest.dx_m.hypot(oldest.dz_m);
            if path - len < self.distance_m {
                break;
            }
            path -= len;
            self.history.pop_front();
        }
        self.remaining_m = self.distance_m;
    }

    /// The next retraction increment, or `None` when done.
    pub fn next_retract_step(&mut self) -> Option<PoseIncrement> {
        while self.remaining_m > 1e-12 {
            let last = self.history.pop_back()?;
            let len = last.dx_m.hypot(last.dz_m);
            if len < 1e-12 {
                if last.dtheta_rad != 0.0 {
                    return Some((-last).clamped(&self.limits));
                }
                continue;
            }
            let frac = (self.remaining_m / len).min(1.0);
            self.remaining_m -= len * frac;
            return Some((-last).scaled(frac).clamped(&self.limits));
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ok_step() -> StepObservation {
        StepObservation {
            ee_force: Force3::new(0.3, 0.0, 0.1),
            confidence: Some(0.9),
            tube_found: true,
            state_age_s: 0.01,
        }
    }

    #[test]
    fn a_nan_or_out_of_range_limit_is_refused_naming_the_field() {
        let cases: [(SafetyLayerConfig, &str); 9] = [
            (
                SafetyLayerConfig {
                    max_ee_force_n: f64::NAN,
                    ..Default::default()
                },
                "max_ee_force_n",
            ),
            (
                SafetyLayerConfig {
                    max_ee_force_n: f64::INFINITY,
                    ..Default::default()
                },
                "max_ee_force_n",
            ),
            (
                SafetyLayerConfig {
                    max_ee_force_n: 0.0,
                    ..Default::default()
                },
                "max_ee_force_n",
            ),
            (
                SafetyLayerConfig {
                    min_confidence: f64::NAN,
                    ..Default::default()
                },
                "min_confidence",
            ),
            (
                SafetyLayerConfig {
                    min_confidence: 1.5,
                    ..Default::default()
                },
                "min_confidence",
            ),
            (
                SafetyLayerConfig {
                    confidence_patience_steps: 0,
                    ..Default::default()
                },
                "confidence_patience_steps",
            ),
            (
                SafetyLayerConfig {
                    max_state_age_s: -0.1,
                    ..Default::default()
                },
                "max_state_age_s",
            ),
            (
                SafetyLayerConfig {
                    max_prosthesis_age_s: Some(f64::NAN),
                    ..Default::default()
                },
                "max_prosthesis_age_s",
            ),
            (
                SafetyLayerConfig {
                    retract_force_factor: 0.5,
                    ..Default::default()
                },
                "retract_force_factor",
            ),
        ];
        for (config, field) in cases {
            let e = SafetyLayer::new(config).unwrap_err();
            assert!(
                matches!(&e, Error::Setting { field: f, .. } if f == field),
                "{field}: {e}"
            );
        }
        assert!(SafetyLayerConfig {
            max_prosthesis_age_s: None,
            retract_distance_m: 0.0,
            min_confidence: 0.0,
            ..Default::default()
        }
        .validate()
        .is_ok());
    }

    #[test]
    fn a_config_file_that_would_switch_the_layer_off_does_not_load() {
        // 1e300 N is finite JSON but a limit no force reaches.
        let e = serde_json::from_str::<SafetyLayerConfig>(r#"{"max_ee_force_n": 1e300}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_ee_force_n"), "{e}");
        let e = serde_json::from_str::<SafetyLayerConfig>(r#"{"min_confidence": -1}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("min_confidence"), "{e}");
        // Missing fields take the defaults; a valid file round-trips.
        let c: SafetyLayerConfig = serde_json::from_str(r#"{"max_ee_force_n": 6.5}"#).unwrap();
        assert_eq!(c.max_ee_force_n, 6.5);
        assert_eq!(
            c.min_confidence,
            SafetyLayerConfig::default().min_confidence
        );
        let back: SafetyLayerConfig =
            serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn a_command_line_value_is_parsed_into_its_range() {
        let r = SafetyLayerConfig::MAX_EE_FORCE_N;
        assert_eq!(r.parse("8.5"), Ok(8.5));
        for bad in ["NaN", "nan", "inf", "-1", "0", "1e9", "eight", ""] {
            let e = r.parse(bad).unwrap_err();
            assert!(e.contains("(0, 100] N"), "{bad}: {e}");
        }
        let c = SafetyLayerConfig::MIN_CONFIDENCE;
        assert_eq!(c.parse("0"), Ok(0.0));
        assert_eq!(c.parse("1"), Ok(1.0));
        assert!(c.parse("NaN").is_err() && c.parse("1.01").is_err());
    }

    #[test]
    fn a_fault_halts_latched_and_keeps_an_earlier_reason() {
        let mut l = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        let r = l.fault(Fault::Camera("unplugged".into()));
        assert_eq!(r, HaltReason::Fault(Fault::Camera("unplugged".into())));
        assert_eq!(r.response(), Response::RetractAndHold);
        assert_eq!(r.to_string(), "camera fault: unplugged");
        assert_eq!(l.check(&ok_step()), Decision::Halt(r.clone()));
        // A second fault does not replace the first reason.
        assert_eq!(l.fault(Fault::ArmState("gone".into())), r);
        assert_eq!(
            HaltReason::Fault(Fault::ArmState("gone".into())).response(),
            Response::Stop
        );
    }

    #[test]
    fn stale_prosthesis_forces_halt_unless_no_prosthesis_is_expected() {
        let links = |age_s| LinkObservation {
            ee_force: Force3::new(0.3, 0.0, 0.1),
            state_age_s: 0.0,
            prosthesis_age_s: Some(age_s),
        };
        let mut l = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        assert_eq!(l.check_links(&links(0.4)), Decision::Continue);
        assert_eq!(
            l.check_links(&links(0.6)),
            Decision::Halt(HaltReason::StaleProsthesis {
                age_s: 0.6,
                limit_s: 0.5
            })
        );
        let mut none = SafetyLayer::new(SafetyLayerConfig {
            max_prosthesis_age_s: None,
            ..Default::default()
        })
        .unwrap();
        assert_eq!(none.check_links(&links(100.0)), Decision::Continue);
        let nan_force = LinkObservation {
            ee_force: Force3::new(0.0, f64::NAN, 0.0),
            ..links(0.0)
        };
        assert_eq!(
            none.check_links(&nan_force),
            Decision::Halt(HaltReason::EeForceFault)
        );
    }

    #[test]
    fn a_retraction_step_is_checked_like_any_motion() {
        let l = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        let ok = LinkObservation {
            ee_force: Force3::new(9.0, 0.0, 0.0), // above 8 N, below 12 N: pulling out
            state_age_s: 0.0,
            prosthesis_age_s: Some(0.0),
        };
        assert_eq!(l.check_retraction(&ok), Ok(()));
        let rising = LinkObservation {
            ee_force: Force3::new(12.5, 0.0, 0.0),
            ..ok
        };
        assert!(matches!(
            l.check_retraction(&rising),
            Err(HaltReason::EeForce { limit_n, .. }) if limit_n == 12.0
        ));
        let nan = LinkObservation {
            ee_force: Force3::new(f64::NAN, 0.0, 0.0),
            ..ok
        };
        assert_eq!(l.check_retraction(&nan), Err(HaltReason::EeForceFault));
        let stale = LinkObservation {
            state_age_s: 0.7,
            ..ok
        };
        assert!(matches!(
            l.check_retraction(&stale),
            Err(HaltReason::StalledLink { .. })
        ));
        let stale_forces = LinkObservation {
            prosthesis_age_s: Some(0.7),
            ..ok
        };
        assert!(matches!(
            l.check_retraction(&stale_forces),
            Err(HaltReason::StaleProsthesis { .. })
        ));
    }

    #[test]
    fn injected_force_spike_halts_immediately() {
        let mut l = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        assert_eq!(l.check(&ok_step()), Decision::Continue);
        let spike = StepObservation {
            ee_force: Force3::new(0.0, 0.0, -8.5),
            ..ok_step()
        };
        assert!(matches!(
            l.check(&spike),
            Decision::Halt(HaltReason::EeForce { .. })
        ));
        // Latched.
        assert!(matches!(
            l.check(&ok_step()),
            Decision::Halt(HaltReason::EeForce { .. })
        ));
        l.reset();
        assert_eq!(l.check(&ok_step()), Decision::Continue);
    }

    #[test]
    fn nan_force_is_a_fault() {
        let mut l = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        let bad = StepObservation {
            ee_force: Force3::new(f64::NAN, 0.0, 0.0),
            ..ok_step()
        };
        assert_eq!(l.check(&bad), Decision::Halt(HaltReason::EeForceFault));
    }

    #[test]
    fn confidence_collapse_halts_after_the_patience() {
        let cfg = SafetyLayerConfig {
            confidence_patience_steps: 3,
            ..Default::default()
        };
        let mut l = SafetyLayer::new(cfg).unwrap();
        let low = StepObservation {
            confidence: Some(0.0005),
            ..ok_step()
        };
        assert_eq!(l.check(&low), Decision::Continue);
        assert_eq!(l.check(&low), Decision::Continue);
        // A confident step resets the count.
        assert_eq!(l.check(&ok_step()), Decision::Continue);
        assert_eq!(l.check(&low), Decision::Continue);
        assert_eq!(l.check(&low), Decision::Continue);
        assert!(matches!(
            l.check(&low),
            Decision::Halt(HaltReason::ConfidenceCollapse { steps: 3, .. })
        ));
    }

    #[test]
    fn policies_without_confidence_never_collapse() {
        let mut l = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        for _ in 0..100 {
            assert_eq!(
                l.check(&StepObservation {
                    confidence: None,
                    ..ok_step()
                }),
                Decision::Continue
            );
        }
    }

    #[test]
    fn camera_without_tube_halts_after_the_patience() {
        let cfg = SafetyLayerConfig {
            lost_tube_patience_steps: 2,
            ..Default::default()
        };
        let mut l = SafetyLayer::new(cfg).unwrap();
        let lost = StepObservation {
            tube_found: false,
            ..ok_step()
        };
        assert_eq!(l.check(&lost), Decision::Continue);
        assert_eq!(
            l.check(&lost),
            Decision::Halt(HaltReason::TubeLost { steps: 2 })
        );
    }

    #[test]
    fn stalled_link_halts() {
        let mut l = SafetyLayer::new(SafetyLayerConfig::default()).unwrap();
        let stale = StepObservation {
            state_age_s: 2.0,
            ..ok_step()
        };
        assert!(matches!(
            l.check(&stale),
            Decision::Halt(HaltReason::StalledLink { .. })
        ));
    }

    #[test]
    fn retraction_undoes_the_recent_path_in_reverse() {
        let mut r = Retractor::new(0.005, IncrementLimits::default());
        for _ in 0..10 {
            r.record(PoseIncrement::new(0.002, -0.001, 0.0));
        }
        let mut undone = PoseIncrement::ZERO;
        while let Some(s) = r.next_retract_step() {
            assert!(s.within(&IncrementLimits::default()));
            undone = undone + s;
        }
        let len = undone.dx_m.hypot(undone.dz_m);
        assert!((len - 0.005).abs() < 1e-12, "{len}");
        assert!(undone.dx_m < 0.0 && undone.dz_m > 0.0);
    }
}
