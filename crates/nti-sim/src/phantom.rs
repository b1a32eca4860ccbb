//! The phantom: airway, tube, gripper, sensors and the control loop.
//!
//! One [`Phantom`] owns the whole simulated bench. It is advanced by
//! [`Phantom::step`], one control period (default 100 ms) per call: the
//! increment is clamped to the per-step limits, the gripper follows the
//! commanded pose with a first-order lag, and the tube is re-solved at every
//! physics sub-step (default 10 per control step, so the prosthesis channels
//! are sampled at 100 Hz). The device traits are implemented on
//! [`crate::devices`] handles that share one phantom.

use crate::airway::{Airway, AirwayConfig, Region};
use crate::contact::{ContactConfig, WallKind};
use crate::rod::{Rod, SolverConfig, TubeConfig};
use crate::SimError;
use nti_core::{Force3, IncrementLimits, PlanarPose, PoseIncrement, ProsthesisSample, Stamped};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

/// Sensor models.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensorConfig {
    /// Standard deviation of the white noise on each prosthesis channel, newtons.
    pub prosthesis_noise_n: f64,
    /// Range of the lateral coupling `Fy = c |(Fx, Fz)|` drawn per episode
    /// (the tube enters the nostril with a small lateral misalignment).
    pub fy_coupling: [f64; 2],
    /// Standard deviation of the white noise on each end-effector force axis, newtons.
    pub ee_noise_n: f64,
    /// Stationary standard deviation of the end-effector bias drift, newtons.
    pub ee_drift_n: f64,
    /// Correlation time of the bias drift (Ornstein-Uhlenbeck), seconds.
    pub ee_drift_time_s: f64,
}

impl Default for SensorConfig {
    fn default() -> Self {
        Self {
            prosthesis_noise_n: 0.01,
            fy_coupling: [0.45, 0.75],
            ee_noise_n: 0.02,
            ee_drift_n: 0.05,
            ee_drift_time_s: 20.0,
        }
    }
}

/// The control loop and the episode's limits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ControlConfig {
    /// Control rate, hertz (one [`Phantom::step`] per period).
    pub control_rate_hz: f64,
    /// Physics sub-steps per control step (also the prosthesis samples per step).
    pub substeps: usize,
    /// Time constant of the gripper's first-order lag behind the command, seconds.
    pub lag_time_s: f64,
    /// Per-step increment limits (default 3 mm, 1.5°).
    pub limits: IncrementLimits,
    /// The gripper is kept at least this far in front of the face plane, metres.
    pub min_gripper_gap_m: f64,
    /// Episode timeout, seconds (the paper's safety limit is 20 s).
    pub timeout_s: f64,
    /// Hard abort when any prosthesis channel exceeds this, newtons.
    pub force_abort_n: f64,
    /// Success: tip this far below the glottis inside the trachea, metres.
    pub success_depth_m: f64,
    /// Failure: tip this far below the fork inside the oesophagus, metres.
    pub oesophagus_depth_m: f64,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            control_rate_hz: 10.0,
            substeps: 10,
            lag_time_s: 0.05,
            limits: IncrementLimits::default(),
            min_gripper_gap_m: 0.012,
            timeout_s: 20.0,
            force_abort_n: 10.0,
            success_depth_m: 0.025,
            oesophagus_depth_m: 0.020,
        }
    }
}

/// How much each episode differs from the nominal phantom.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RandomisationConfig {
    /// Relative spread (uniform ±) of the airway's dimensions.
    pub dimension_frac: f64,
    /// Relative spread of the tube's bending stiffness.
    pub tube_stiffness_frac: f64,
    /// Relative spread of the wall stiffnesses.
    pub wall_stiffness_frac: f64,
    /// Range of the friction coefficient.
    pub friction: [f64; 2],
    /// Spread of the initial gripper position, metres (uniform ±, each axis).
    pub initial_position_m: f64,
    /// Spread of the initial gripper angle, radians (uniform ±).
    pub initial_angle_rad: f64,
}

impl Default for RandomisationConfig {
    fn default() -> Self {
        Self {
            dimension_frac: 0.10,
            tube_stiffness_frac: 0.20,
            wall_stiffness_frac: 0.30,
            friction: [0.2, 0.3],
            initial_position_m: 0.0015,
            initial_angle_rad: 2_f64.to_radians(),
        }
    }
}

/// Everything that defines the phantom; `Default` is the calibrated bench.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
pub struct PhantomConfig {
    /// Nominal airway dimensions.
    pub airway: AirwayConfig,
    /// Nominal tube.
    pub tube: TubeConfig,
    /// Nominal contact and friction.
    pub contact: ContactConfig,
    /// Rod solver.
    pub solver: SolverConfig,
    /// Sensor models.
    pub sensors: SensorConfig,
    /// Control loop and episode limits.
    pub control: ControlConfig,
    /// Per-episode randomisation.
    pub randomisation: RandomisationConfig,
    /// Pose of the phantom frame in the robot base frame.
    pub phantom_in_base: PhantomMount,
}

impl PhantomConfig {
    /// Check the values a phantom cannot run with, naming the first bad one.
    pub fn validate(&self) -> Result<(), SimError> {
        let positive = [
            ("control.control_rate_hz", self.control.control_rate_hz),
            ("control.lag_time_s", self.control.lag_time_s),
            ("control.timeout_s", self.control.timeout_s),
            ("tube.outer_radius_m", self.tube.outer_radius_m),
            ("tube.segment_m", self.tube.segment_m),
            ("tube.grip_from_tip_m", self.tube.grip_from_tip_m),
            (
                "tube.bending_stiffness_nm2",
                self.tube.bending_stiffness_nm2,
            ),
            ("tube.preform_radius_m", self.tube.preform_radius_m),
            (
                "contact.rigid_stiffness_n_per_m2",
                self.contact.rigid_stiffness_n_per_m2,
            ),
            (
                "contact.nostril_stiffness_n_per_m2",
                self.contact.nostril_stiffness_n_per_m2,
            ),
            ("contact.stick_slip_m", self.contact.stick_slip_m),
            (
                "airway.nostril_half_width_m",
                self.airway.nostril_half_width_m,
            ),
            ("airway.bend_radius_m", self.airway.bend_radius_m),
        ];
        for (name, v) in positive {
            if v.is_nan() || v <= 0.0 {
                return Err(SimError::Config(format!(
                    "{name} must be positive, got {v}"
                )));
            }
        }
        if self.control.substeps == 0 {
            return Err(SimError::Config(
                "control.substeps must be at least 1".into(),
            ));
        }
        if !self.phantom_in_base.pose.is_finite() {
            return Err(SimError::Config(format!(
                "phantom_in_base.pose {:?} is not finite",
                self.phantom_in_base.pose
            )));
        }
        Ok(())
    }
}

/// Where the phantom frame sits in the robot base frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PhantomMount {
    /// The phantom origin (the nostril opening) in the base frame, and the
    /// rotation of the phantom frame about the base y axis.
    pub pose: PlanarPose,
}

impl Default for PhantomMount {
    fn default() -> Self {
        Self {
            pose: PlanarPose::new(0.55, 0.25, 0.0),
        }
    }
}

impl PhantomMount {
    /// A phantom-frame point (x, z) in the base frame.
    pub fn to_base(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.pose.theta_rad.sin_cos();
        [
            self.pose.x_m + c * p[0] + s * p[1],
            self.pose.z_m - s * p[0] + c * p[1],
        ]
    }

    /// A base-frame point (x, z) in the phantom frame.
    pub fn to_phantom(&self, p: [f64; 2]) -> [f64; 2] {
        let (s, c) = self.pose.theta_rad.sin_cos();
        let d = [p[0] - self.pose.x_m, p[1] - self.pose.z_m];
        [c * d[0] - s * d[1], s * d[0] + c * d[1]]
    }

    /// The end-effector pose (base frame) of a gripper at `clamp` holding the
    /// tube along direction `angle_rad` (phantom frame, from +x towards +z).
    /// The end-effector x axis is the tube's direction, so `θ = −φ`.
    pub fn pose_of_clamp(&self, clamp: [f64; 2], angle_rad: f64) -> PlanarPose {
        let b = self.to_base(clamp);
        PlanarPose::new(b[0], b[1], -angle_rad + self.pose.theta_rad)
    }

    /// The clamp point and tube direction (phantom frame) of an end-effector pose.
    pub fn clamp_of_pose(&self, pose: &PlanarPose) -> ([f64; 2], f64) {
        (
            self.to_phantom([pose.x_m, pose.z_m]),
            -(pose.theta_rad - self.pose.theta_rad),
        )
    }
}

/// The values drawn for one episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeParams {
    /// The episode's seed.
    pub seed: u64,
    /// Airway dimensions.
    pub airway: AirwayConfig,
    /// Tube.
    pub tube: TubeConfig,
    /// Contact and friction.
    pub contact: ContactConfig,
    /// Lateral coupling of the nostril sensor (`Fy = c |(Fx, Fz)|`).
    pub fy_coupling: f64,
    /// Initial end-effector pose, base frame.
    pub initial_pose: PlanarPose,
}

impl EpisodeParams {
    /// Draw the episode of `seed` from `config`.
    pub fn sample(config: &PhantomConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_a1e5_0000_0001);
        let r = config.randomisation;
        let mut u = |frac: f64| 1.0 + rng.random_range(-1.0..=1.0) * frac;
        let mut a = config.airway;
        let d = r.dimension_frac;
        a.nostril_half_width_m *= u(d * 0.3);
        a.nasal_half_width_m *= u(d * 0.5);
        a.nasal_end_m *= u(d);
        a.bend_radius_m *= u(d);
        a.bend_half_width_m *= u(d * 0.5);
        a.pharynx_half_width_m *= u(d * 0.5);
        let fork = u(d);
        a.fork_z_m *= fork;
        a.f2_to_z_m *= fork;
        a.f1_x_m = [
            a.f1_x_m[0] * a.nasal_end_m / config.airway.nasal_end_m,
            a.f1_x_m[1] * a.nasal_end_m / config.airway.nasal_end_m,
        ];
        a.glottis_half_width_m *= u(d * 0.5);
        let mut t = config.tube;
        t.bending_stiffness_nm2 *= u(r.tube_stiffness_frac);
        t.preform_radius_m *= u(d);
        let mut c = config.contact;
        let w = r.wall_stiffness_frac;
        c.rigid_stiffness_n_per_m2 *= u(w);
        c.nostril_stiffness_n_per_m2 *= u(w);
        c.oesophagus_stiffness_n_per_m2 *= u(w);
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed_a1e5_0000_0002);
        c.friction_coefficient = rng.random_range(r.friction[0]..=r.friction[1]);
        // The nostril's friction varies with the same lubrication draw.
        c.nostril_friction_coefficient *=
            c.friction_coefficient / (0.5 * (r.friction[0] + r.friction[1])).max(1e-9);
        let fy_coupling =
            rng.random_range(config.sensors.fy_coupling[0]..=config.sensors.fy_coupling[1]);
        // Initial pose: the unloaded tube with its tip 12 mm in front of the
        // nostril, pointing along the nasal axis, then jittered.
        let rest_turn = -(t.preform_length_m.min(t.grip_from_tip_m)) / t.preform_radius_m;
        let angle = -rest_turn + rng.random_range(-r.initial_angle_rad..=r.initial_angle_rad);
        let offset = Rod::new(&t, [0.0, 0.0], angle).map_or([-t.grip_from_tip_m, 0.0], |p| {
            let tip = p.tip();
            [-tip[0], -tip[1]]
        });
        let j = r.initial_position_m;
        let clamp = [
            -0.012 + offset[0] + rng.random_range(-j..=j),
            offset[1] + rng.random_range(-j..=j),
        ];
        let initial_pose = config.phantom_in_base.pose_of_clamp(clamp, angle);
        Self {
            seed,
            airway: a,
            tube: t,
            contact: c,
            fy_coupling,
            initial_pose,
        }
    }
}

/// The forces of one physics sub-step, before sensor noise.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TrueForces {
    /// Resultant on the nostril ring (phantom x, z), newtons: force of the tube on the prosthesis.
    pub nostril_n: [f64; 2],
    /// Normal force on the F1 roof segment, newtons.
    pub f1_n: f64,
    /// Normal force on the F2 posterior pharyngeal wall segment, newtons.
    pub f2_n: f64,
    /// Force of the tube on the gripper (phantom x, z), newtons: the sum of
    /// all wall forces on the tube.
    pub gripper_n: [f64; 2],
}

/// Privileged state for scripted operators and pictures.
#[derive(Debug, Clone, PartialEq)]
pub struct PrivilegedState {
    /// Tube node positions (phantom frame), gripper first, tip last.
    pub nodes: Vec<[f64; 2]>,
    /// Tip region.
    pub region: Region,
    /// Noise-free forces of the last sub-step.
    pub forces: TrueForces,
    /// Centreline arc length of the tip's progress along the airway, metres
    /// (0 at the face plane; negative outside).
    pub tip_progress_m: f64,
}

/// The phantom.
#[derive(Debug, Clone)]
pub struct Phantom {
    config: PhantomConfig,
    params: EpisodeParams,
    airway: Airway,
    rod: Rod,
    time_s: f64,
    pose: PlanarPose,
    commanded: PlanarPose,
    stopped: bool,
    last_sample: Stamped<ProsthesisSample>,
    samples: Vec<Stamped<ProsthesisSample>>,
    last_forces: TrueForces,
    ee_bias: [f64; 3],
    noise_rng: ChaCha8Rng,
    failed: Option<String>,
}

impl Phantom {
    /// A phantom for episode `seed` of `config`.
    pub fn new(config: PhantomConfig, seed: u64) -> Result<Self, SimError> {
        let params = EpisodeParams::sample(&config, seed);
        Self::with_params(config, params)
    }

    /// A phantom for given episode parameters.
    pub fn with_params(config: PhantomConfig, params: EpisodeParams) -> Result<Self, SimError> {
        config.validate()?;
        let airway = Airway::new(params.airway, params.tube.outer_radius_m, &params.contact);
        let (clamp, angle) = config.phantom_in_base.clamp_of_pose(&params.initial_pose);
        let mut rod = Rod::new(&params.tube, clamp, angle)?;
        rod.clear_friction_history();
        rod.solve(&airway, &params.contact, &config.solver)?;
        let mut p = Self {
            config,
            params,
            airway,
            rod,
            time_s: 0.0,
            pose: params.initial_pose,
            commanded: params.initial_pose,
            stopped: false,
            last_sample: Stamped::new(0.0, ProsthesisSample::zero()),
            samples: Vec::new(),
            last_forces: TrueForces::default(),
            ee_bias: [0.0; 3],
            noise_rng: ChaCha8Rng::seed_from_u64(params.seed ^ 0x5eed_a1e5_0000_0003),
            failed: None,
        };
        p.last_forces = p.true_forces();
        let s = p.sample_prosthesis();
        p.last_sample = Stamped::new(0.0, s);
        Ok(p)
    }

    /// The configuration.
    pub fn config(&self) -> &PhantomConfig {
        &self.config
    }

    /// The episode's drawn parameters.
    pub fn params(&self) -> &EpisodeParams {
        &self.params
    }

    /// The airway of this episode.
    pub fn airway(&self) -> &Airway {
        &self.airway
    }

    /// The tube rod (read-only).
    pub fn rod(&self) -> &Rod {
        &self.rod
    }

    /// Simulated time since the start, seconds.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Control period, seconds.
    pub fn control_period_s(&self) -> f64 {
        1.0 / self.config.control.control_rate_hz
    }

    /// Measured end-effector pose, base frame.
    pub fn pose(&self) -> PlanarPose {
        self.pose
    }

    /// Commanded end-effector pose, base frame.
    pub fn commanded_pose(&self) -> PlanarPose {
        self.commanded
    }

    /// Whether the arm was stopped.
    pub fn is_stopped(&self) -> bool {
        self.stopped
    }

    /// The solver error that ended the physics, if any.
    pub fn failure(&self) -> Option<&str> {
        self.failed.as_deref()
    }

    /// The latest prosthesis sample.
    pub fn last_prosthesis(&self) -> Stamped<ProsthesisSample> {
        self.last_sample
    }

    /// Prosthesis samples recorded since the last call (drained).
    pub fn drain_samples(&mut self) -> Vec<Stamped<ProsthesisSample>> {
        std::mem::take(&mut self.samples)
    }

    /// Noise-free forces of the last sub-step.
    pub fn true_forces(&self) -> TrueForces {
        let mut f = TrueForces::default();
        for c in &self.rod.contacts {
            let on_wall = [-c.force_on_tube_n[0], -c.force_on_tube_n[1]];
            match c.kind {
                WallKind::Nostril => {
                    f.nostril_n[0] += on_wall[0];
                    f.nostril_n[1] += on_wall[1];
                }
                WallKind::Sphenoid => f.f1_n += c.normal_force_n,
                WallKind::PosteriorPharynx => f.f2_n += c.normal_force_n,
                _ => {}
            }
        }
        f.gripper_n = self.rod.total_contact_force_n();
        f
    }

    /// Privileged state (tube shape, tip region, true forces).
    pub fn privileged(&self) -> PrivilegedState {
        let nodes = self.rod.positions();
        let tip = *nodes.last().unwrap_or(&[0.0, 0.0]);
        PrivilegedState {
            region: self.airway.region(tip),
            forces: self.last_forces,
            tip_progress_m: self.progress_of(tip),
            nodes,
        }
    }

    /// Arc length along the airway of a point's projection on the centreline,
    /// metres (continued straight below the fork).
    pub fn progress_of(&self, p: [f64; 2]) -> f64 {
        let c = &self.airway.config;
        let x0 = c.nostril_start_m;
        let s_bend = c.nasal_end_m - x0;
        let r = c.bend_radius_m;
        let centre = [c.nasal_end_m, -r];
        if p[0] <= c.nasal_end_m {
            p[0] - x0
        } else if p[1] >= -r {
            let a = (p[0] - centre[0]).atan2(p[1] - centre[1]);
            s_bend + r * a.clamp(0.0, std::f64::consts::FRAC_PI_2)
        } else {
            s_bend + r * std::f64::consts::FRAC_PI_2 + (-r - p[1])
        }
    }

    /// The nostril reference point (middle of the ring, on the nasal axis), phantom frame.
    pub fn nostril_point(&self) -> [f64; 2] {
        let c = &self.airway.config;
        [0.5 * (c.nostril_start_m + c.nostril_end_m), 0.0]
    }

    /// Length of tube past the nostril reference point, metres (negative
    /// while the tip is in front of it): the tube length from where the
    /// tube crosses the nostril plane to the tip.
    pub fn inserted_length_m(&self) -> f64 {
        let nodes = self.rod.positions();
        let xn = self.nostril_point()[0];
        let ds = self.rod.ds_m;
        let n = nodes.len() - 1;
        for k in 0..n {
            let (a, b) = (nodes[k], nodes[k + 1]);
            if a[0] <= xn && b[0] > xn {
                let f = (xn - a[0]) / (b[0] - a[0]);
                return (n - k) as f64 * ds - f * ds;
            }
        }
        let tip = nodes[n];
        if tip[0] <= xn {
            tip[0] - xn
        } else {
            n as f64 * ds
        }
    }

    /// The gripper pose (base frame) that holds the tube in its unloaded
    /// shape outside the nose while it passes the nostril reference point
    /// along the nasal axis with `inserted_m` of tube beyond it: the feed
    /// trajectory an operator follows to slide the tube in along itself.
    pub fn feed_pose(&self, inserted_m: f64) -> PlanarPose {
        self.feed_pose_tilted(inserted_m, 0.0)
    }

    /// [`Phantom::feed_pose`] with the whole outside configuration turned
    /// about the nostril reference point by `tilt_rad` (positive: the tube
    /// enters pointing down towards the nasal floor, the gripper higher),
    /// which moves load from the nasal roof to the nostril and the floor.
    pub fn feed_pose_tilted(&self, inserted_m: f64, tilt_rad: f64) -> PlanarPose {
        let ds = self.rod.ds_m;
        let n = self.rod.segments();
        let l = n as f64 * ds;
        let mut anchor = self.nostril_point();
        if inserted_m < 0.0 {
            anchor[0] += inserted_m;
        }
        // The rest shape with clamp heading 0, walked to arc length s_n.
        let s_n = (l - inserted_m).clamp(0.0, l);
        let (mut r, mut psi) = ([0.0_f64, 0.0_f64], 0.0_f64);
        let mut s = 0.0;
        for i in 0..n {
            psi += self.rod.rest_turn_rad[i];
            let h = (s_n - s).min(ds);
            if h <= 0.0 {
                break;
            }
            r[0] += h * psi.cos();
            r[1] += h * psi.sin();
            s += h;
        }
        // Rotate by −ψ so the tube heads along +x at the nostril, translate onto it.
        let (sn, cs) = (-psi - tilt_rad).sin_cos();
        let rr = [cs * r[0] - sn * r[1], sn * r[0] + cs * r[1]];
        let p = [anchor[0] - rr[0], anchor[1] - rr[1]];
        let heading = -psi - tilt_rad;
        self.config.phantom_in_base.pose_of_clamp(p, heading)
    }

    /// The end-effector force as the robot's sensor reads it: the tube's
    /// force on the gripper in the end-effector frame, with noise and drift.
    pub fn ee_force(&mut self) -> Force3 {
        let g = self.last_forces.gripper_n;
        let b = self.config.phantom_in_base.pose.theta_rad;
        // Phantom -> base: rotate by the mount; base -> ee: rotate by -θ.
        let (s, c) = b.sin_cos();
        let fb = [c * g[0] + s * g[1], -s * g[0] + c * g[1]];
        let (s, c) = (-self.pose.theta_rad).sin_cos();
        let fe = [c * fb[0] + s * fb[1], -s * fb[0] + c * fb[1]];
        let sd = self.config.sensors.ee_noise_n.max(0.0);
        let v = [fe[0], 0.0, fe[1]];
        let mut out = [0.0; 3];
        for i in 0..3 {
            let z: f64 = self.noise_rng.sample(StandardNormal);
            out[i] = v[i] + self.ee_bias[i] + sd * z;
        }
        Force3::from_array(out)
    }

    /// Advance one control period with `increment` (clamped to the limits).
    /// Returns the increment actually applied to the command.
    pub fn step(&mut self, increment: PoseIncrement) -> Result<PoseIncrement, SimError> {
        if let Some(e) = &self.failed {
            return Err(SimError::Halted(e.clone()));
        }
        let inc = if self.stopped {
            PoseIncrement::ZERO
        } else {
            increment.clamped(&self.config.control.limits)
        };
        let mut target = self.commanded.compose(&inc);
        // Keep the gripper in front of the face.
        let mount = self.config.phantom_in_base;
        let (clamp, angle) = mount.clamp_of_pose(&target);
        let xmax = self.airway.config.nostril_start_m - self.config.control.min_gripper_gap_m;
        if clamp[0] > xmax {
            target = mount.pose_of_clamp([xmax, clamp[1]], angle);
        }
        // Re-clamp so rounding in the guard's subtraction never leaves the limits.
        let applied = self
            .commanded
            .increment_to(&target)
            .clamped(&self.config.control.limits);
        self.commanded = self.commanded.compose(&applied);
        let n = self.config.control.substeps.max(1);
        let dt = self.control_period_s() / n as f64;
        let k = 1.0 - (-dt / self.config.control.lag_time_s.max(1e-9)).exp();
        for _ in 0..n {
            let d = self.pose.increment_to(&self.commanded).scaled(k);
            self.pose = self.pose.compose(&d);
            let (clamp, angle) = mount.clamp_of_pose(&self.pose);
            self.rod.clamp = clamp;
            self.rod.clamp_angle_rad = angle;
            if let Err(e) = self
                .rod
                .solve(&self.airway, &self.params.contact, &self.config.solver)
            {
                self.failed = Some(e.to_string());
                return Err(e);
            }
            self.time_s += dt;
            self.last_forces = self.true_forces();
            self.advance_drift(dt);
            let s = Stamped::new(self.time_s, self.sample_prosthesis());
            self.last_sample = s;
            self.samples.push(s);
        }
        Ok(applied)
    }

    /// Hold: the command stays where it is.
    pub fn hold(&mut self) {
        self.commanded = self.pose;
    }

    /// Stop: hold and refuse further motion.
    pub fn stop(&mut self) {
        self.commanded = self.pose;
        self.stopped = true;
    }

    fn advance_drift(&mut self, dt: f64) {
        let s = self.config.sensors;
        if s.ee_drift_time_s.is_nan()
            || s.ee_drift_time_s <= 0.0
            || s.ee_drift_n.is_nan()
            || s.ee_drift_n <= 0.0
        {
            return;
        }
        let a = (-dt / s.ee_drift_time_s).exp();
        let q = s.ee_drift_n * (1.0 - a * a).sqrt();
        for b in &mut self.ee_bias {
            let z: f64 = self.noise_rng.sample(StandardNormal);
            *b = a * *b + q * z;
        }
    }

    fn sample_prosthesis(&mut self) -> ProsthesisSample {
        let f = self.last_forces;
        let sd = self.config.sensors.prosthesis_noise_n.max(0.0);
        let mut z = || -> f64 {
            let v: f64 = self.noise_rng.sample(StandardNormal);
            v * sd
        };
        let inplane = (f.nostril_n[0].powi(2) + f.nostril_n[1].powi(2)).sqrt();
        ProsthesisSample::new([
            f.nostril_n[0] + z(),
            self.params.fy_coupling * inplane + z(),
            f.nostril_n[1] + z(),
            f.f1_n + z(),
            f.f2_n + z(),
        ])
    }
}
