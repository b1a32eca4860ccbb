//! The safety layer that is always on during autonomous intubation.
//!
//! Each control step it is shown what the step saw — the end-effector
//! force, the policy's confidence, whether the camera found the tube, and
//! how fresh the arm's state is — and answers continue or halt, with the
//! reason. After a halt, [`Retractor`] plans the way back out: the executed
//! increments in reverse, newest first, until the configured distance has
//! been undone (the tube leaves the airway the way it came in).

use nti_core::{Force3, IncrementLimits, PoseIncrement};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::fmt;

/// Limits of the safety layer.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SafetyLayerConfig {
    /// Halt when |end-effector force| reaches this, newtons.
    pub max_ee_force_n: f64,
    /// The policy's confidence counts as collapsed below this (0..1).
    pub min_confidence: f64,
    /// Halt after this many consecutive steps of collapsed confidence.
    pub confidence_patience_steps: usize,
    /// Halt after this many consecutive frames without a tube.
    pub lost_tube_patience_steps: usize,
    /// Halt when the arm's state is older than this, seconds (a stalled
    /// robot link).
    pub max_state_age_s: f64,
    /// How far to retract after a halt, metres of path.
    pub retract_distance_m: f64,
}

impl Default for SafetyLayerConfig {
    /// Defaults for the phantom and the shipped small RACCT: 8 N at the end
    /// effector (the phantom's careful demonstrations reach about 6 N at the
    /// gripper), a confidence floor of 0.001 held for 5 steps (the small
    /// model's ensembled confidence is not calibrated in absolute terms: it
    /// runs between about 0.005 and 0.2 on successful trials, so the floor
    /// catches a collapse, not a merely low value), 5 frames without a tube,
    /// 0.5 s of stale arm state, and 30 mm of retraction.
    fn default() -> Self {
        Self {
            max_ee_force_n: 8.0,
            min_confidence: 0.001,
            confidence_patience_steps: 5,
            lost_tube_patience_steps: 5,
            max_state_age_s: 0.5,
            retract_distance_m: 0.03,
        }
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

/// Why the safety layer halted.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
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
}

impl fmt::Display for HaltReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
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
        }
    }
}

/// The answer for one step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Decision {
    /// Execute the policy's action.
    Continue,
    /// Do not execute it: halt (and retract, unless the link stalled).
    Halt(HaltReason),
}

/// The always-on safety layer: feed it every step with [`SafetyLayer::check`].
/// A halt is latched until [`SafetyLayer::reset`].
///
/// ```
/// use nti::safety_layer::{Decision, SafetyLayer, SafetyLayerConfig, StepObservation};
/// use nti_core::Force3;
/// let mut layer = SafetyLayer::new(SafetyLayerConfig::default());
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
    /// A layer with no history.
    pub fn new(config: SafetyLayerConfig) -> Self {
        Self {
            config,
            low_confidence_steps: 0,
            lost_tube_steps: 0,
            halted: None,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &SafetyLayerConfig {
        &self.config
    }

    /// Forget the history and clear a latched halt (a new trial).
    pub fn reset(&mut self) {
        *self = Self::new(self.config);
    }

    /// The latched halt, if any.
    pub fn halted(&self) -> Option<HaltReason> {
        self.halted
    }

    /// Check one step.
    pub fn check(&mut self, step: &StepObservation) -> Decision {
        if let Some(r) = self.halted {
            return Decision::Halt(r);
        }
        let reason = self.evaluate(step);
        self.halted = reason;
        reason.map_or(Decision::Continue, Decision::Halt)
    }

    fn evaluate(&mut self, step: &StepObservation) -> Option<HaltReason> {
        let c = &self.config;
        if step.state_age_s.is_nan() || step.state_age_s > c.max_state_age_s {
            return Some(HaltReason::StalledLink {
                age_s: step.state_age_s,
                limit_s: c.max_state_age_s,
            });
        }
        if !step.ee_force.is_finite() {
            return Some(HaltReason::EeForceFault);
        }
        let force_n = step.ee_force.norm_n();
        if force_n >= c.max_ee_force_n {
            return Some(HaltReason::EeForce {
                force_n,
                limit_n: c.max_ee_force_n,
            });
        }
        self.lost_tube_steps = if step.tube_found {
            0
        } else {
            self.lost_tube_steps + 1
        };
        if self.lost_tube_steps >= c.lost_tube_patience_steps.max(1) {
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
            if self.low_confidence_steps >= c.confidence_patience_steps.max(1) {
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
    fn injected_force_spike_halts_immediately() {
        let mut l = SafetyLayer::new(SafetyLayerConfig::default());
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
        let mut l = SafetyLayer::new(SafetyLayerConfig::default());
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
        let mut l = SafetyLayer::new(cfg);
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
        let mut l = SafetyLayer::new(SafetyLayerConfig::default());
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
        let mut l = SafetyLayer::new(cfg);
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
        let mut l = SafetyLayer::new(SafetyLayerConfig::default());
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
