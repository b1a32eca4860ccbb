//! A physics phantom of the nasal airway with an elastic tube, force sensors,
//! a rendered camera and scripted operators: the hardware-free default of nti.
//!
//! With it, collect → filter → train → intubate → evaluate runs on any
//! machine without the lab's robot, prosthesis, camera or handle. It is
//! judged on physical plausibility, not looks:
//!
//! * [`airway`] — the sagittal lumen (phantom frame: origin at the nostril,
//!   +x posterior, +z up): nostril ring (soft, narrower than the tube), nasal
//!   passage with F1 in the roof, the nasopharyngeal bend with F2 on its
//!   posterior wall, the pharynx, and the fork into trachea (anterior) and a
//!   collapsed, soft oesophagus (posterior), as wall polylines with materials.
//! * [`rod`] — the tube as a 2-D discrete elastic rod (5 mm segments,
//!   inextensible by construction, Magill preform, clamped in position and
//!   angle at the gripper), solved quasi-statically at every physics sub-step
//!   by damped Newton on bending + penalty contact + lagged, regularised
//!   Coulomb friction; a solve that does not converge is an error.
//! * [`phantom`] — the bench: per-episode randomisation, the gripper's
//!   first-order lag behind a clamped [`nti_core::PoseIncrement`] per 10 Hz
//!   control step, 10 physics sub-steps (the 100 Hz prosthesis rate), the
//!   five prosthesis channels, the end-effector force with noise and drift.
//! * [`render`] — Camera 1 (640×480): clutter, nose, white occluding box,
//!   gripper, a transparent tube with a blue line and highlights, and the
//!   ground-truth mask; plus [`render::schematic`] pictures for people.
//! * [`operator`] — scripted `experienced`, `doctor` and `novice` operators.
//! * [`episode`] — [`run_episode`]: operator → phantom → outcome (success,
//!   [`FailureMode`], nti-forces metrics and assessment) + recorded steps.
//! * [`calibration`] — per-operator statistics of N episodes (the `sim_stats`
//!   example) and the JSON overrides of a configuration.
//! * [`devices`] — `Arm`, `ForceSource`, `FrameSource`, `TeleopDevice` on a
//!   shared phantom (`Rc<RefCell<Phantom>>`); every `Arm::command` advances
//!   one control period.
//!
//! ```
//! use nti_sim::{run_episode, EpisodeOptions, OperatorKind, PhantomConfig, ScriptedOperator};
//!
//! let config = PhantomConfig::default();
//! let mut operator = ScriptedOperator::new(OperatorKind::Doctor, 4);
//! let options = EpisodeOptions { render: false, ..EpisodeOptions::default() };
//! let record = run_episode(&config, 4, &mut operator, &options)?;
//! assert!(record.outcome.success);
//! // The nostril sensor is never silent: the ring is narrower than the tube.
//! assert!(record.outcome.metrics.channel(nti_core::Channel::Fx).peak_n > 0.1);
//! // One observation per 100 ms control step, 10 prosthesis samples per step.
//! assert_eq!(record.samples.len(), 1 + 10 * record.steps.len());
//! # Ok::<(), nti_sim::SimError>(())
//! ```
//!
//! # Limits
//!
//! The phantom is planar (the sagittal x-z plane) with three degrees of
//! freedom at the gripper (x, z, rotation about y). A real tube is steered
//! into the trachea by turning it about its own axis, by a directional tip
//! or by the patient's head position, none of which is a motion in that
//! plane, so the wrist changes the forces (it moves load between F1, Fz and
//! the nostril ring) but does not steer the tip: which branch the tip takes
//! is set by the anatomy ([`AirwayConfig::septum_offset_m`] and the
//! oesophagus's width), and the presets end in the trachea or a
//! [`FailureMode::Timeout`] / [`FailureMode::ForceAbort`] rather than in the
//! oesophagus.
//!
//! How each value in the `Default`s was chosen, the measurements behind it
//! and how the phantom compares with the paper's Table I: `docs/phantom.md`
//! in the repository.

pub mod airway;
pub mod calibration;
pub mod contact;
pub mod devices;
pub mod episode;
pub mod operator;
pub mod phantom;
pub mod render;
pub mod rod;

pub use airway::{Airway, AirwayConfig, Region};
pub use contact::{ContactConfig, WallKind};
pub use devices::{
    share, PhantomArm, PhantomCamera, PhantomForceSensor, ScriptedTeleop, SharedPhantom,
};
pub use episode::{
    run_episode, termination, EpisodeOptions, EpisodeOutcome, EpisodeRecord, EpisodeStep,
    FailureMode,
};
pub use operator::{Controller, OperatorKind, OperatorProfile, ScriptedOperator};
pub use phantom::{
    ControlConfig, EpisodeParams, Phantom, PhantomConfig, PhantomMount, PrivilegedState,
    RandomisationConfig, SensorConfig, TrueForces,
};
pub use render::{Camera, CameraConfig};
pub use rod::{Contact, Rod, SolveReport, SolverConfig, TubeConfig};

/// Errors of nti-sim.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The quasi-static rod solver did not reach equilibrium.
    #[error("rod solver did not converge after {iterations} iterations (residual {residual_nm:.3e} N·m)")]
    SolverDiverged {
        /// Iterations used.
        iterations: usize,
        /// Largest generalised force left, N·m.
        residual_nm: f64,
    },
    /// The physics stopped earlier with this error and cannot go on.
    #[error("the phantom halted after an earlier error: {0}")]
    Halted(String),
    /// A configuration value is out of range.
    #[error("invalid phantom configuration: {0}")]
    Config(String),
}
