//! Scripted operators: `experienced`, `doctor` and `novice`.
//!
//! An operator watches privileged state as the paper's human operators
//! watched the force monitors: how much tube is past the nostril, the five
//! prosthesis channels, and where the tip is. It feeds the tube along the
//! *feed trajectory* ([`Phantom::feed_pose`]: the gripper pose that keeps
//! the tube outside the nose in its unloaded shape while it slides in along
//! the nasal axis), keeping a lead of commanded over actual insertion, and
//! backs off when a force passes its comfort level. Human-like variability
//! is seeded: noise on the feed speed, hesitations, a slow drift of the
//! wrist angle and of the height, and (novice) a delayed reaction to forces.

use crate::phantom::Phantom;
use nti_core::{PlanarPose, PoseIncrement};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::str::FromStr;

/// Which scripted operator.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum OperatorKind {
    /// Careful, about 8–14 s: the source of training demonstrations.
    Experienced,
    /// Fast and low-force.
    Doctor,
    /// Delayed reactions, overshoot, noisy velocity.
    Novice,
}

impl OperatorKind {
    /// All three, in the order above.
    pub const ALL: [OperatorKind; 3] = [
        OperatorKind::Experienced,
        OperatorKind::Doctor,
        OperatorKind::Novice,
    ];

    /// The operator's name (`experienced`, `doctor`, `novice`).
    pub fn name(self) -> &'static str {
        match self {
            OperatorKind::Experienced => "experienced",
            OperatorKind::Doctor => "doctor",
            OperatorKind::Novice => "novice",
        }
    }

    /// The calibrated behaviour of this operator.
    pub fn profile(self) -> OperatorProfile {
        match self {
            OperatorKind::Experienced => OperatorProfile {
                feed_speed_m_s: 0.036,
                speed_noise_frac: 0.25,
                max_lead_m: 0.008,
                comfort_force_n: 2.8,
                back_off_m: 0.004,
                reaction_delay_steps: 1,
                hesitation_per_s: 0.08,
                hesitation_s: [0.2, 0.6],
                wrist_drift_rad: 0.8_f64.to_radians(),
                height_drift_m: 0.0008,
                wiggle_rad: 4.0_f64.to_radians(),
                entry_tilt_rad: 0.0,
                flex_force_n: 1.6,
                flex_rad: 10.0_f64.to_radians(),
                flex_rate_rad_s: 15.0_f64.to_radians(),
                centring_rad_per_n_s: 4.0_f64.to_radians(),
            },
            OperatorKind::Doctor => OperatorProfile {
                feed_speed_m_s: 0.050,
                speed_noise_frac: 0.15,
                max_lead_m: 0.008,
                comfort_force_n: 2.5,
                back_off_m: 0.003,
                reaction_delay_steps: 0,
                hesitation_per_s: 0.05,
                hesitation_s: [0.1, 0.3],
                wrist_drift_rad: 0.5_f64.to_radians(),
                height_drift_m: 0.0005,
                wiggle_rad: 3.0_f64.to_radians(),
                entry_tilt_rad: 0.0,
                flex_force_n: 1.4,
                flex_rad: 10.0_f64.to_radians(),
                flex_rate_rad_s: 20.0_f64.to_radians(),
                centring_rad_per_n_s: 4.0_f64.to_radians(),
            },
            OperatorKind::Novice => OperatorProfile {
                feed_speed_m_s: 0.024,
                speed_noise_frac: 0.7,
                max_lead_m: 0.015,
                comfort_force_n: 5.0,
                back_off_m: 0.008,
                reaction_delay_steps: 5,
                hesitation_per_s: 0.4,
                hesitation_s: [0.3, 1.5],
                wrist_drift_rad: 4.0_f64.to_radians(),
                height_drift_m: 0.004,
                wiggle_rad: 6.0_f64.to_radians(),
                entry_tilt_rad: 0.0,
                flex_force_n: 3.5,
                flex_rad: 6.0_f64.to_radians(),
                flex_rate_rad_s: 6.0_f64.to_radians(),
                centring_rad_per_n_s: 0.0,
            },
        }
    }
}

impl FromStr for OperatorKind {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        OperatorKind::ALL
            .into_iter()
            .find(|k| k.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| {
                format!("unknown operator '{s}': expected experienced, doctor or novice")
            })
    }
}

/// The behaviour of a scripted operator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OperatorProfile {
    /// Mean feed speed of the tube, m/s.
    pub feed_speed_m_s: f64,
    /// Relative noise of the feed speed (per step, multiplicative).
    pub speed_noise_frac: f64,
    /// Most commanded insertion ahead of the actual one (how hard the
    /// operator pushes a stuck tube), metres.
    pub max_lead_m: f64,
    /// Force on any channel above which the operator backs off, newtons.
    pub comfort_force_n: f64,
    /// How far the operator pulls back on discomfort, metres.
    pub back_off_m: f64,
    /// Control steps between a force and the operator's reaction.
    pub reaction_delay_steps: usize,
    /// Rate of hesitations (pauses), per second.
    pub hesitation_per_s: f64,
    /// Range of a hesitation's length, seconds.
    pub hesitation_s: [f64; 2],
    /// Spread of the slow drift of the wrist angle, radians.
    pub wrist_drift_rad: f64,
    /// Spread of the slow drift of the gripper height, metres.
    pub height_drift_m: f64,
    /// Amplitude of the wrist rocking used to free a stuck tube, radians.
    pub wiggle_rad: f64,
    /// How far the operator tilts the tube down at the nostril (gripper
    /// higher) to keep it off the nasal roof, radians. 0 in the presets: 6°
    /// and 12° lowered F1 by 0.2–0.5 N but raised F2, Fz and the time.
    pub entry_tilt_rad: f64,
    /// F1 or F2 level (as felt, after the reaction delay) above which the
    /// operator flexes: turns the wrist so the tube inside rotates towards
    /// the nasal floor (the outside part up), moving load from the nasal
    /// roof and the posterior wall onto the nostril ring, newtons.
    pub flex_force_n: f64,
    /// Largest flex, radians.
    pub flex_rad: f64,
    /// How fast the flex grows while a channel is above `flex_force_n`, rad/s
    /// (it relaxes at a third of this rate once the channels fall back).
    pub flex_rate_rad_s: f64,
    /// How fast the operator turns the wrist against the nostril's vertical
    /// monitor Fz to keep the tube centred in the ring, rad/(N·s) (0: never).
    pub centring_rad_per_n_s: f64,
}

impl OperatorProfile {
    /// This profile without its random terms: no speed noise, no hesitations, no
    /// wrist or height drift. Everything the operator does is then a function of
    /// the phantom's state (its reactions to the monitors, the flex, the centring,
    /// the wiggle of a stuck tube stay), so the seed no longer matters. A
    /// diagnostic for learning from demonstrations: it separates what a policy
    /// cannot learn because the operator is random from what it cannot learn
    /// because it does not see what the operator reacts to.
    ///
    /// ```
    /// use nti_sim::OperatorKind;
    /// let steady = OperatorKind::Experienced.profile().steady();
    /// assert_eq!(steady.speed_noise_frac, 0.0);
    /// assert_eq!(steady.hesitation_per_s, 0.0);
    /// assert_eq!(steady.comfort_force_n, OperatorKind::Experienced.profile().comfort_force_n);
    /// ```
    pub fn steady(self) -> Self {
        Self {
            speed_noise_frac: 0.0,
            hesitation_per_s: 0.0,
            wrist_drift_rad: 0.0,
            height_drift_m: 0.0,
            ..self
        }
    }
}

/// Anything that chooses the next increment from the phantom's state: the
/// scripted operators, or a policy wrapper written by a user.
pub trait Controller {
    /// The increment for the next control step.
    fn act(&mut self, phantom: &Phantom) -> PoseIncrement;
}

/// A scripted operator with its seeded variability.
#[derive(Debug, Clone)]
pub struct ScriptedOperator {
    kind: OperatorKind,
    profile: OperatorProfile,
    rng: ChaCha8Rng,
    commanded_insertion_m: Option<f64>,
    pause_s: f64,
    wrist_offset_rad: f64,
    height_offset_m: f64,
    felt: VecDeque<[f64; 5]>,
    flex_rad: f64,
    centring_rad: f64,
    aim_m: f64,
    best_insertion_m: f64,
    stuck_s: f64,
}

impl ScriptedOperator {
    /// Operator `kind` with variability seeded by `seed`.
    pub fn new(kind: OperatorKind, seed: u64) -> Self {
        Self::with_profile(kind, kind.profile(), seed)
    }

    /// An operator with a custom profile.
    pub fn with_profile(kind: OperatorKind, profile: OperatorProfile, seed: u64) -> Self {
        Self {
            kind,
            profile,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x0be7_a70e_0000_0001),
            commanded_insertion_m: None,
            pause_s: 0.0,
            wrist_offset_rad: 0.0,
            height_offset_m: 0.0,
            felt: VecDeque::new(),
            flex_rad: 0.0,
            centring_rad: 0.0,
            aim_m: 0.0,
            best_insertion_m: f64::NEG_INFINITY,
            stuck_s: 0.0,
        }
    }

    /// Which operator this is.
    pub fn kind(&self) -> OperatorKind {
        self.kind
    }

    /// Keeps the operator's planned insertion at or past `inserted_m`, the tube's
    /// actual inserted length. An operator who only watches another driver (the
    /// expert that labels a policy's own states in DAgger) continues its plan from a
    /// tube that is further in than it planned instead of asking to pull it back;
    /// an operator that drives never needs this (its plan leads the tube). Its
    /// reactions (backing off above its comfort force, flex, centring, the wiggle
    /// of a stuck tube) are untouched.
    ///
    /// ```
    /// use nti_sim::{Controller, OperatorKind, Phantom, PhantomConfig, ScriptedOperator};
    /// let phantom = Phantom::new(PhantomConfig::default(), 1).unwrap();
    /// let mut op = ScriptedOperator::new(OperatorKind::Experienced, 1);
    /// op.keep_up_with(0.05); // no plan yet: the next step plans from the tube
    /// let step = op.act(&phantom);
    /// assert!(step.dx_m.is_finite());
    /// ```
    pub fn keep_up_with(&mut self, inserted_m: f64) {
        if let Some(planned) = self.commanded_insertion_m.as_mut() {
            if inserted_m.is_finite() && *planned < inserted_m {
                *planned = inserted_m;
            }
        }
    }

    /// The pose this operator aims the gripper at for the next step, advancing its
    /// plan, reactions and variability by one step exactly as [`Controller::act`]
    /// does (`act` is the increment from the commanded pose to this target, clamped
    /// to the control limits). A watcher that labels another driver's states with a
    /// correction of its own (rather than a jump to this pose) reads the target here.
    ///
    /// ```
    /// use nti_sim::{Controller, OperatorKind, Phantom, PhantomConfig, ScriptedOperator};
    /// let phantom = Phantom::new(PhantomConfig::default(), 3).unwrap();
    /// let mut a = ScriptedOperator::new(OperatorKind::Experienced, 3);
    /// let mut b = a.clone();
    /// let target = a.next_target(&phantom);
    /// let limits = phantom.config().control.limits;
    /// let step = phantom.commanded_pose().increment_to(&target).clamped(&limits);
    /// assert_eq!(step, b.act(&phantom));
    /// ```
    pub fn next_target(&mut self, phantom: &Phantom) -> PlanarPose {
        self.target(phantom)
    }

    /// The target pose for the next step.
    fn target(&mut self, phantom: &Phantom) -> PlanarPose {
        let p = self.profile;
        let dt = phantom.control_period_s();
        let actual = phantom.inserted_length_m();
        let mut ell = self.commanded_insertion_m.unwrap_or(actual);
        // What the operator feels now is what the monitors showed a few steps ago.
        self.felt
            .push_back(phantom.last_prosthesis().value.forces_n);
        let monitors = if self.felt.len() > p.reaction_delay_steps {
            self.felt.pop_front().unwrap_or([0.0; 5])
        } else {
            [0.0; 5]
        };
        let felt = monitors.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        // Flex while the roof (F1) or posterior-wall (F2) monitor is high.
        let deep = monitors[3].abs().max(monitors[4].abs());
        if deep > p.flex_force_n {
            self.flex_rad = (self.flex_rad + p.flex_rate_rad_s * dt).min(p.flex_rad);
        } else {
            self.flex_rad = (self.flex_rad - p.flex_rate_rad_s * dt / 3.0).max(0.0);
        }
        // Keep the tube centred in the nostril: turn against Fz (a positive
        // tilt presses the tube up into the ring), within the flex range.
        let lim = p.flex_rad.max(1e-9);
        self.centring_rad =
            (self.centring_rad - p.centring_rad_per_n_s * monitors[2] * dt).clamp(-lim, lim);
        // A tube that stops advancing makes the operator push a little harder
        // and work the wrist to free the tip.
        if actual > self.best_insertion_m + 0.002 {
            self.best_insertion_m = actual;
            self.stuck_s = 0.0;
        } else {
            self.stuck_s += dt;
        }
        let comfort = p.comfort_force_n * (1.0 + 0.2 * self.stuck_s.min(3.0));
        if felt > comfort {
            ell = ell.min(actual) - p.back_off_m;
            self.pause_s = self.pause_s.max(0.2);
        } else if self.pause_s > 0.0 {
            self.pause_s -= dt;
        } else {
            if self
                .rng
                .random_bool((p.hesitation_per_s * dt).clamp(0.0, 1.0))
            {
                self.pause_s = self.rng.random_range(p.hesitation_s[0]..=p.hesitation_s[1]);
            }
            let noise = 1.0 + p.speed_noise_frac * self.rng.random_range(-1.0..=1.0);
            // Slow down while a monitor shows more than half the comfort level.
            let care = if felt > 0.5 * comfort { 0.4 } else { 1.0 };
            ell += p.feed_speed_m_s * dt * noise.max(0.0) * care;
        }
        ell = ell.min(actual + p.max_lead_m);
        self.commanded_insertion_m = Some(ell);
        // Slow drifts (first-order random walks towards a random level).
        let a = (-dt / 1.5).exp();
        let w: f64 = self.rng.random_range(-1.0..=1.0);
        self.wrist_offset_rad =
            a * self.wrist_offset_rad + (1.0 - a * a).sqrt() * p.wrist_drift_rad * w * 1.7;
        let h: f64 = self.rng.random_range(-1.0..=1.0);
        self.height_offset_m =
            a * self.height_offset_m + (1.0 - a * a).sqrt() * p.height_drift_m * h * 1.7;
        // The tilt grows once the curved tip is past the nostril.
        let tilt =
            p.entry_tilt_rad * (actual / 0.06).clamp(0.0, 1.0) + self.flex_rad + self.centring_rad;
        let mut target = phantom.feed_pose_tilted(ell, tilt);
        let wiggle = if self.stuck_s > 0.8 {
            p.wiggle_rad * (std::f64::consts::PI * (self.stuck_s - 0.8)).sin()
        } else {
            0.0
        };
        target.theta_rad += self.wrist_offset_rad + wiggle;
        target.z_m += self.height_offset_m;
        // Until the tip is in the nostril, the operator watches it and
        // steers it onto the opening (an integral correction of the tip's
        // height error, half of it per step, in the phantom's z direction).
        if actual < 0.0 {
            let tip = phantom.rod().tip();
            let err_z = tip[1] - phantom.nostril_point()[1];
            self.aim_m = (self.aim_m - 0.5 * err_z).clamp(-0.03, 0.03);
        }
        let mount = phantom.config().phantom_in_base;
        let (o, up) = (mount.to_base([0.0, 0.0]), mount.to_base([0.0, 1.0]));
        target.x_m += (up[0] - o[0]) * self.aim_m;
        target.z_m += (up[1] - o[1]) * self.aim_m;
        target
    }
}

impl Controller for ScriptedOperator {
    fn act(&mut self, phantom: &Phantom) -> PoseIncrement {
        let target = self.target(phantom);
        phantom
            .commanded_pose()
            .increment_to(&target)
            .clamped(&phantom.config().control.limits)
    }
}
