//! The command guard: every target on its way to the robot passes here.
//!
//! The caller (a policy or a teleoperation handle at 5–30 Hz) hands planar
//! targets to [`CommandGuard::set_target`]; the robot's cycle (1–10 ms)
//! calls [`CommandGuard::step`] and sends the joints it returns. Between
//! them, in this order:
//!
//! 1. **Increment limit** — the target may move at most
//!    [`GuardConfig::increment_limits`] from the previously accepted target
//!    per call (the paper's 3 mm / 1.5° per step), per component.
//! 2. **Workspace box** — the accepted target is clamped into
//!    [`WorkspaceBox`].
//! 3. **Interpolation** — three cascaded first-order filters with time
//!    constant τ take the accepted target into the robot's cycle:
//!    `y_k ← y_k + a (y_{k-1} − y_k)`, `a = 1 − e^{−dt/τ}`. The output has
//!    continuous velocity and acceleration and a jerk bounded by
//!    [`CommandGuard::jerk_bound_m_s3`] (an L1 bound of the filter's
//!    response; no overshoot).
//! 4. **Planar IK** with the elbow of the initial configuration; an
//!    unreachable setpoint holds the last joints.
//! 5. **Joint position limits** with a margin, then **joint velocity** and
//!    **acceleration** limits per cycle, then the position limits again (a
//!    position limit is never traded for smoothness).
//! 6. **Watchdog** — when no target has arrived for
//!    [`GuardConfig::watchdog_timeout_s`], the guard holds the current
//!    setpoint until the next target.

use crate::arm::{Arm, ArmState};
use crate::kinematics::{wrap_pi, Elbow, Lbr};
use crate::IiwaError;
use nti_core::{IncrementLimits, PlanarPose};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Bounds of the accepted planar target, base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorkspaceBox {
    /// Smallest x, metres.
    pub x_min_m: f64,
    /// Largest x, metres.
    pub x_max_m: f64,
    /// Smallest z, metres.
    pub z_min_m: f64,
    /// Largest z, metres.
    pub z_max_m: f64,
    /// Smallest θ, radians (θ is not wrapped: the range may exceed ±π).
    pub theta_min_rad: f64,
    /// Largest θ, radians.
    pub theta_max_rad: f64,
}

impl Default for WorkspaceBox {
    /// A box in front of an iiwa 7 standing on the table, with the tool
    /// between pointing up (θ = 0) and pointing down (θ = π) through pointing
    /// forwards (θ = π/2, the nasal insertion direction +x).
    fn default() -> Self {
        Self {
            x_min_m: 0.25,
            x_max_m: 0.85,
            z_min_m: 0.05,
            z_max_m: 0.95,
            theta_min_rad: 0.0,
            theta_max_rad: PI,
        }
    }
}

impl WorkspaceBox {
    /// Whether `pose` lies in the box (inclusive).
    pub fn contains(&self, pose: &PlanarPose) -> bool {
        self.clamp(pose) == *pose
    }

    /// `pose` clamped into the box, per coordinate.
    pub fn clamp(&self, pose: &PlanarPose) -> PlanarPose {
        PlanarPose::new(
            pose.x_m.clamp(self.x_min_m, self.x_max_m),
            pose.z_m.clamp(self.z_min_m, self.z_max_m),
            pose.theta_rad.clamp(self.theta_min_rad, self.theta_max_rad),
        )
    }

    /// `theta_rad` shifted by a multiple of 2π to lie closest to the centre
    /// of the box's θ range (so a measured angle in (−π, π] meets the box's
    /// unwrapped range).
    pub fn unwrap_theta(&self, theta_rad: f64) -> f64 {
        let centre = 0.5 * (self.theta_min_rad + self.theta_max_rad);
        centre + wrap_pi(theta_rad - centre)
    }

    fn check(&self) -> Result<(), IiwaError> {
        let ok = self.x_min_m <= self.x_max_m
            && self.z_min_m <= self.z_max_m
            && self.theta_min_rad <= self.theta_max_rad
            && [
                self.x_min_m,
                self.x_max_m,
                self.z_min_m,
                self.z_max_m,
                self.theta_min_rad,
                self.theta_max_rad,
            ]
            .iter()
            .all(|v| v.is_finite());
        if ok {
            Ok(())
        } else {
            Err(IiwaError::Config(format!(
                "workspace box needs finite min <= max on every axis, got {self:?}"
            )))
        }
    }
}

/// Settings of the [`CommandGuard`]. Every limit is finite and in the
/// range [`GuardConfig::validate`] states; [`CommandGuard::new`] and
/// deserialisation refuse anything else, naming the field.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "GuardConfigFile")]
pub struct GuardConfig {
    /// Largest change of the target per caller step (paper: 3 mm, 1.5°).
    pub increment_limits: IncrementLimits,
    /// Box the accepted target must stay in.
    pub workspace: WorkspaceBox,
    /// Distance kept from every joint position limit, radians (default 5°).
    pub joint_margin_rad: f64,
    /// Fraction of the data-sheet joint speeds allowed (default 0.25).
    pub velocity_scale: f64,
    /// Largest joint acceleration, rad/s² (default 10; the interpolation
    /// of full increments stays well below it).
    pub max_joint_acceleration_rad_s2: f64,
    /// Time constant τ of each of the three interpolation filters, seconds
    /// (default 0.05 s: a full increment settles in about 0.3 s, with peak
    /// speed 0.27·A/τ and acceleration 0.23·A/τ²).
    pub smoothing_time_constant_s: f64,
    /// Hold when no target arrived for this long, seconds (default 0.5 s,
    /// i.e. several periods of a 5–30 Hz caller).
    pub watchdog_timeout_s: f64,
    /// The robot cycle the [`GuardedArm`] steps the guard with, seconds
    /// (default 0.005 s).
    pub cycle_s: f64,
    /// Elbow solution; `None` keeps the initial configuration's.
    pub elbow: Option<Elbow>,
}

impl Default for GuardConfig {
    fn default() -> Self {
        Self {
            increment_limits: IncrementLimits::default(),
            workspace: WorkspaceBox::default(),
            joint_margin_rad: 5f64.to_radians(),
            velocity_scale: 0.25,
            max_joint_acceleration_rad_s2: 10.0,
            smoothing_time_constant_s: 0.05,
            watchdog_timeout_s: 0.5,
            cycle_s: 0.005,
            elbow: None,
        }
    }
}

/// The fields of [`GuardConfig`] as a file holds them, before validation.
#[derive(Deserialize)]
struct GuardConfigFile {
    increment_limits: IncrementLimits,
    workspace: WorkspaceBox,
    joint_margin_rad: f64,
    velocity_scale: f64,
    max_joint_acceleration_rad_s2: f64,
    smoothing_time_constant_s: f64,
    watchdog_timeout_s: f64,
    cycle_s: f64,
    elbow: Option<Elbow>,
}

/// Validated on load: a file cannot widen or switch off a limit.
impl TryFrom<GuardConfigFile> for GuardConfig {
    type Error = IiwaError;
    fn try_from(file: GuardConfigFile) -> Result<Self, Self::Error> {
        let config = Self {
            increment_limits: file.increment_limits,
            workspace: file.workspace,
            joint_margin_rad: file.joint_margin_rad,
            velocity_scale: file.velocity_scale,
            max_joint_acceleration_rad_s2: file.max_joint_acceleration_rad_s2,
            smoothing_time_constant_s: file.smoothing_time_constant_s,
            watchdog_timeout_s: file.watchdog_timeout_s,
            cycle_s: file.cycle_s,
            elbow: file.elbow,
        };
        config.validate()?;
        Ok(config)
    }
}

impl GuardConfig {
    /// Check every limit: `increment_limits` translation in (0, 0.01] m and
    /// rotation in (0, 0.1] rad, the workspace box finite with min ≤ max
    /// (x and z in [-2, 2] m, θ in [-2π, 2π] rad), `joint_margin_rad` in
    /// [0, 0.5], `velocity_scale` in (0, 1], `max_joint_acceleration_rad_s2`
    /// in (0, 100], `smoothing_time_constant_s` in (0, 1] s,
    /// `watchdog_timeout_s` in (0, 600] s, `cycle_s` in (0, 0.1] s. The
    /// error names the first field out of range.
    pub fn validate(&self) -> Result<(), IiwaError> {
        // (field, value, lower end, lower end included, upper end)
        let w = &self.workspace;
        let fields = [
            (
                "increment_limits.max_translation_m",
                self.increment_limits.max_translation_m,
                0.0,
                false,
                0.01,
            ),
            (
                "increment_limits.max_rotation_rad",
                self.increment_limits.max_rotation_rad,
                0.0,
                false,
                0.1,
            ),
            ("workspace.x_min_m", w.x_min_m, -2.0, true, 2.0),
            ("workspace.x_max_m", w.x_max_m, -2.0, true, 2.0),
            ("workspace.z_min_m", w.z_min_m, -2.0, true, 2.0),
            ("workspace.z_max_m", w.z_max_m, -2.0, true, 2.0),
            ("workspace.theta_min_rad", w.theta_min_rad, -TAU, true, TAU),
            ("workspace.theta_max_rad", w.theta_max_rad, -TAU, true, TAU),
            ("joint_margin_rad", self.joint_margin_rad, 0.0, true, 0.5),
            ("velocity_scale", self.velocity_scale, 0.0, false, 1.0),
            (
                "max_joint_acceleration_rad_s2",
                self.max_joint_acceleration_rad_s2,
                0.0,
                false,
                100.0,
            ),
            (
                "smoothing_time_constant_s",
                self.smoothing_time_constant_s,
                0.0,
                false,
                1.0,
            ),
            (
                "watchdog_timeout_s",
                self.watchdog_timeout_s,
                0.0,
                false,
                600.0,
            ),
            ("cycle_s", self.cycle_s, 0.0, false, 0.1),
        ];
        for (field, v, lo, lo_included, hi) in fields {
            let above = if lo_included { v >= lo } else { v > lo };
            if !(v.is_finite() && above && v <= hi) {
                return Err(IiwaError::Config(format!(
                    "guard {field} = {v} is not in {}{lo}, {hi}] (finite values only)",
                    if lo_included { '[' } else { '(' }
                )));
            }
        }
        w.check()
    }
}

/// What the guard changed, for logs and tests.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GuardFlags {
    /// The last target was clipped to the increment limits.
    pub increment_clamped: bool,
    /// The last target was clipped to the workspace box.
    pub workspace_clamped: bool,
    /// The IK solution was clipped to the joint limits minus the margin.
    pub joint_limited: bool,
    /// A joint speed was clipped this cycle.
    pub velocity_limited: bool,
    /// A joint acceleration was clipped this cycle.
    pub acceleration_limited: bool,
    /// The setpoint had no IK solution; the last joints were held.
    pub unreachable: bool,
    /// The watchdog is holding because targets stopped arriving.
    pub watchdog_hold: bool,
}

/// One cycle's command for the robot.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GuardOutput {
    /// Joint positions to send, radians.
    pub joints_rad: [f64; 7],
    /// Their planar TCP pose (θ unwrapped next to the setpoint's).
    pub pose: PlanarPose,
    /// What was limited.
    pub flags: GuardFlags,
}

/// The guard between a slow planar caller and the robot's cycle (see the
/// module docs for the order of the limits).
#[derive(Debug, Clone)]
pub struct CommandGuard {
    lbr: Lbr,
    cfg: GuardConfig,
    elbow: Elbow,
    accepted: PlanarPose,
    filter: [PlanarPose; 3],
    q: [f64; 7],
    v: [f64; 7],
    last_target_s: f64,
    holding: bool,
    stopped: bool,
    target_flags: GuardFlags,
    last: GuardOutput,
}

impl CommandGuard {
    /// A guard for `lbr` starting at the measured planar joints `q0`
    /// (A1, A3, A5, A7 within 1e-3 rad of 0) at time `now_s`.
    pub fn new(lbr: Lbr, cfg: GuardConfig, q0: [f64; 7], now_s: f64) -> Result<Self, IiwaError> {
        cfg.validate()?;
        if q0.iter().any(|v| !v.is_finite()) {
            return Err(IiwaError::NotFinite {
                what: "initial joints",
            });
        }
        for j in [0usize, 2, 4, 6] {
            if q0[j].abs() > 1e-3 {
                return Err(IiwaError::NotPlanar {
                    joint: j + 1,
                    value_rad: q0[j],
                });
            }
        }
        let elbow = cfg.elbow.unwrap_or_else(|| lbr.elbow_of(&q0));
        let mut pose = lbr.fk_planar(&q0);
        pose.theta_rad = cfg.workspace.unwrap_theta(pose.theta_rad);
        let out = GuardOutput {
            joints_rad: q0,
            pose,
            flags: GuardFlags::default(),
        };
        Ok(Self {
            lbr,
            cfg,
            elbow,
            accepted: pose,
            filter: [pose; 3],
            q: q0,
            v: [0.0; 7],
            last_target_s: now_s,
            holding: false,
            stopped: false,
            target_flags: GuardFlags::default(),
            last: out,
        })
    }

    /// The settings.
    pub fn config(&self) -> &GuardConfig {
        &self.cfg
    }

    /// The kinematics the guard uses.
    pub fn lbr(&self) -> &Lbr {
        &self.lbr
    }

    /// The target after the increment limit and the box.
    pub fn accepted_target(&self) -> PlanarPose {
        self.accepted
    }

    /// The last output of [`CommandGuard::step`].
    pub fn last_output(&self) -> GuardOutput {
        self.last
    }

    /// Whether [`CommandGuard::stop`] was called (and no restart since).
    pub fn is_stopped(&self) -> bool {
        self.stopped
    }

    /// Offer a new caller target at time `now_s`; returns the accepted target
    /// (clipped to the increment limits and the box). A non-finite target is
    /// refused and does not feed the watchdog.
    pub fn set_target(&mut self, target: PlanarPose, now_s: f64) -> Result<PlanarPose, IiwaError> {
        if self.stopped {
            return Err(IiwaError::Stopped);
        }
        if !target.is_finite() {
            return Err(IiwaError::NotFinite {
                what: "planar target",
            });
        }
        let wanted = self.accepted.increment_to(&target);
        let step = wanted.clamped(&self.cfg.increment_limits);
        let stepped = self.accepted.compose(&step);
        let boxed = self.cfg.workspace.clamp(&stepped);
        self.target_flags.increment_clamped = step != wanted;
        self.target_flags.workspace_clamped = boxed != stepped;
        self.accepted = boxed;
        self.last_target_s = now_s;
        self.holding = false;
        Ok(boxed)
    }

    /// Hold the current setpoint (the filter settles there smoothly).
    pub fn hold(&mut self) {
        self.accepted = self.filter[2];
    }

    /// Hold and refuse targets until [`CommandGuard::restart`].
    pub fn stop(&mut self) {
        self.hold();
        self.stopped = true;
    }

    /// Accept targets again after [`CommandGuard::stop`]; `now_s` restarts
    /// the watchdog.
    pub fn restart(&mut self, now_s: f64) {
        self.stopped = false;
        self.last_target_s = now_s;
    }

    /// Re-align the guard with measured joints `q` (e.g. when the robot
    /// starts commanding after it was moved by someone else): setpoint,
    /// filter and accepted target jump to `q`'s pose, speeds to zero.
    pub fn resync(&mut self, q: [f64; 7]) -> Result<(), IiwaError> {
        let fresh = Self::new(self.lbr, self.cfg, q, self.last_target_s)?;
        let stopped = self.stopped;
        *self = fresh;
        self.stopped = stopped;
        Ok(())
    }

    /// A bound on the setpoint's jerk along x or z, m/s³, for robot cycle
    /// `dt_s` and a caller that sends a target at most every
    /// `caller_period_s`: by superposition of the filter's step response `s`,
    /// `|jerk| ≤ A · max_p Σ_m |Δ³s_{p+mN}| / dt³`, with `A` the largest
    /// translation increment and `N = caller_period_s / dt_s` cycles.
    /// It is of the order `A/τ³`.
    pub fn jerk_bound_m_s3(&self, dt_s: f64, caller_period_s: f64) -> f64 {
        let a = 1.0 - (-dt_s / self.cfg.smoothing_time_constant_s).exp();
        let len = (40.0 * self.cfg.smoothing_time_constant_s / dt_s).ceil() as usize + 10;
        let mut y = [0.0f64; 3];
        let mut hist = [0.0f64; 4];
        let mut d3 = Vec::with_capacity(len);
        for _ in 0..len {
            y[0] += a * (1.0 - y[0]);
            y[1] += a * (y[0] - y[1]);
            y[2] += a * (y[1] - y[2]);
            hist = [hist[1], hist[2], hist[3], y[2]];
            d3.push((hist[3] - 3.0 * hist[2] + 3.0 * hist[1] - hist[0]).abs());
        }
        let n = ((caller_period_s / dt_s).round() as usize).max(1);
        let worst = (0..n.min(len))
            .map(|p| d3.iter().skip(p).step_by(n).sum::<f64>())
            .fold(0.0, f64::max);
        self.cfg.increment_limits.max_translation_m * worst / dt_s.powi(3)
    }

    /// One robot cycle of length `dt_s` at time `now_s`: the joints to send.
    pub fn step(&mut self, now_s: f64, dt_s: f64) -> GuardOutput {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            self.cfg.cycle_s
        };
        let mut flags = self.target_flags;
        if now_s - self.last_target_s > self.cfg.watchdog_timeout_s && !self.holding {
            self.holding = true;
            self.hold();
        }
        flags.watchdog_hold = self.holding;

        // 3. Interpolation: three cascaded first-order stages.
        let a = 1.0 - (-dt / self.cfg.smoothing_time_constant_s).exp();
        let mut input = self.accepted.to_array();
        for stage in self.filter.iter_mut() {
            let mut s = stage.to_array();
            for (v, u) in s.iter_mut().zip(input) {
                *v += a * (u - *v);
            }
            *stage = PlanarPose::from_array(s);
            input = s;
        }
        let setpoint = self.filter[2];

        // 4. IK; hold the last joints where there is none.
        let q_des = match self.lbr.planar_ik(&setpoint, self.elbow) {
            Ok(q) => q,
            Err(IiwaError::JointLimit { .. }) => {
                flags.joint_limited = true;
                self.clamped_ik(&setpoint).unwrap_or(self.q)
            }
            Err(_) => {
                flags.unreachable = true;
                self.q
            }
        };

        // 5. Position limits with margin, speed, acceleration, position again.
        let margin = self.cfg.joint_margin_rad;
        let limits = self.lbr.limits;
        let mut q_des_c = limits.clamp(&q_des, margin);
        if q_des_c != q_des {
            flags.joint_limited = true;
        }
        let mut q_new = self.q;
        let mut v_new = [0.0; 7];
        for i in 0..7 {
            let vmax = self.cfg.velocity_scale * limits.velocity_rad_s[i];
            let dv = self.cfg.max_joint_acceleration_rad_s2 * dt;
            let v_want = (q_des_c[i] - self.q[i]) / dt;
            let mut v = v_want.clamp(-vmax, vmax);
            if v != v_want {
                flags.velocity_limited = true;
            }
            let v_acc = v.clamp(self.v[i] - dv, self.v[i] + dv);
            if v_acc != v {
                flags.acceleration_limited = true;
                // Never exceed the speed limit while obeying the acceleration.
                v = v_acc.clamp(-vmax, vmax);
            }
            q_new[i] = self.q[i] + v * dt;
            v_new[i] = v;
        }
        q_des_c = limits.clamp(&q_new, margin);
        if q_des_c != q_new {
            flags.joint_limited = true;
            for i in 0..7 {
                v_new[i] = (q_des_c[i] - self.q[i]) / dt;
            }
        }
        self.q = q_des_c;
        self.v = v_new;
        let mut pose = self.lbr.fk_planar(&self.q);
        pose.theta_rad = setpoint.theta_rad + wrap_pi(pose.theta_rad - setpoint.theta_rad);
        self.last = GuardOutput {
            joints_rad: self.q,
            pose,
            flags,
        };
        self.last
    }

    /// The IK of `setpoint` ignoring joint limits (they are clamped after).
    fn clamped_ik(&self, setpoint: &PlanarPose) -> Option<[f64; 7]> {
        let mut free = self.lbr;
        free.limits.position_rad = [TAU; 7];
        free.planar_ik(setpoint, self.elbow).ok()
    }
}

/// Any [`Arm`] behind a [`CommandGuard`]: what reaches the inner arm is the
/// guarded setpoint (as a planar pose, the FK of the guarded joints).
///
/// The guard is stepped with [`GuardConfig::cycle_s`] for the time elapsed
/// on the inner arm's clock (`state().time_s`) at every [`Arm::command`]
/// (at least one step) and [`Arm::state`] call, or explicitly with
/// [`GuardedArm::tick`]. So an inner arm that only moves when commanded
/// (a simulator) gets one smooth setpoint per call, and one streamed at the
/// robot cycle gets one per tick.
#[derive(Debug)]
pub struct GuardedArm<A: Arm> {
    inner: A,
    guard: CommandGuard,
    last_tick_s: f64,
    max_catch_up_cycles: usize,
}

impl<A: Arm> GuardedArm<A> {
    /// Wrap `inner`; the guard starts at its measured joints, or at the
    /// planar IK of its measured pose when it reports none.
    pub fn new(mut inner: A, lbr: Lbr, cfg: GuardConfig) -> Result<Self, IiwaError> {
        let s = inner.state()?;
        let q0 = match s.joint_positions_rad {
            Some(q) => q,
            None => lbr.planar_ik(&s.pose, cfg.elbow.unwrap_or(Elbow::Up))?,
        };
        let guard = CommandGuard::new(lbr, cfg, q0, s.time_s)?;
        Ok(Self {
            inner,
            guard,
            last_tick_s: s.time_s,
            max_catch_up_cycles: 200,
        })
    }

    /// The guard (flags, accepted target, configuration).
    pub fn guard(&self) -> &CommandGuard {
        &self.guard
    }

    /// The wrapped arm.
    pub fn inner(&self) -> &A {
        &self.inner
    }

    /// The wrapped arm, mutably (bypassing the guard: take care).
    pub fn inner_mut(&mut self) -> &mut A {
        &mut self.inner
    }

    /// Unwrap.
    pub fn into_inner(self) -> A {
        self.inner
    }

    /// One guard cycle: step and send the setpoint to the inner arm.
    pub fn tick(&mut self) -> Result<GuardOutput, IiwaError> {
        let now = self.inner.state()?.time_s;
        let out = self.guard.step(now, self.guard.cfg.cycle_s);
        self.last_tick_s = now.max(self.last_tick_s + self.guard.cfg.cycle_s);
        self.inner.command(out.pose)?;
        Ok(out)
    }

    /// Steps for the time elapsed since the last one (at least `min_cycles`,
    /// at most 200), sending the final setpoint; returns the inner state.
    fn sync(&mut self, min_cycles: usize) -> Result<ArmState, IiwaError> {
        let s = self.inner.state()?;
        let dt = self.guard.cfg.cycle_s;
        let elapsed = ((s.time_s - self.last_tick_s) / dt).floor();
        let n = if elapsed.is_finite() && elapsed > 0.0 {
            (elapsed as usize).min(self.max_catch_up_cycles)
        } else {
            0
        }
        .max(min_cycles);
        if n == 0 {
            return Ok(s);
        }
        let mut out = self.guard.last_output();
        for k in 0..n {
            out = self.guard.step(self.last_tick_s + (k + 1) as f64 * dt, dt);
        }
        self.last_tick_s = (self.last_tick_s + n as f64 * dt).max(s.time_s - dt);
        self.inner.command(out.pose)?;
        Ok(s)
    }
}

impl<A: Arm> Arm for GuardedArm<A> {
    fn state(&mut self) -> Result<ArmState, IiwaError> {
        self.sync(0)?;
        let mut s = self.inner.state()?;
        s.commanded_pose = self.guard.last_output().pose;
        Ok(s)
    }

    fn command(&mut self, target: PlanarPose) -> Result<(), IiwaError> {
        let now = self.inner.state()?.time_s;
        self.guard.set_target(target, now)?;
        self.sync(1).map(|_| ())
    }

    /// Holds the guard's current setpoint (it settles there smoothly, so
    /// the arm stops within the interpolation's lag of where it is), and the
    /// inner arm.
    fn hold(&mut self) -> Result<(), IiwaError> {
        self.guard.hold();
        self.inner.hold()
    }

    fn stop(&mut self) -> Result<(), IiwaError> {
        self.guard.stop();
        self.inner.stop()
    }
}
