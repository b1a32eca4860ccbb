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
//! # Calibration (the values in `Default`, and why)
//!
//! Starting from PHANTOM.md's anatomy and tube data, these were tuned
//! together so that the experienced operator's peaks land near Table I:
//!
//! * EI = 0.005 N·m² (the low end of 0.005–0.01: PVC at body temperature),
//!   ±20 % per episode. At 0.006–0.008 the curved tube straightened in the
//!   nasal passage and bent round the nasopharynx gave F1/F2 peaks of 4–7 N.
//! * Magill preform R = 150 mm over the distal 130 mm; the gripper holds the
//!   tube 255 mm from the tip, so the free length shrinks from about 250 mm
//!   to the 12 mm guard in front of the face.
//! * Nostril ring half-width 4.2 mm (tube radius 4.5 mm), soft silicone at
//!   1.5·10⁵ N/m² per metre of tube (4·10⁵ jammed the tube: the squeeze
//!   friction beat the buckling load of the long free tube). The soft ring
//!   runs on through the vestibule until the lumen is wider than the tube.
//! * Rigid walls 2·10⁷ N/m² (penetration ≈ 10 µm at 1 N); oesophagus soft.
//!   Stiffness changes are blended over ±3 mm so contact energy stays
//!   continuous (a jump jammed the tube at the end of the nostril).
//! * μ = 0.2–0.3 (lubricated), stick slip ε = 0.1 mm (pseudo-Huber law).
//! * Nasal half-width 6.5 mm, bend radius 40 mm with half-width 11.5 mm (a
//!   roomier 45/13 mm bend let the tip strike the posterior wall head-on:
//!   F2 peaks rose to 5–9 N).
//! * Operators ([`operator::OperatorKind::profile`]): feed 27 / 32 / 24 mm/s,
//!   comfort level 2.8 / 2.8 / 5 N (experienced / doctor / novice), push lead
//!   6 / 6 / 30 mm; a stuck tube raises the comfort level by 20 %/s (up to
//!   +60 %) and makes the operator rock the wrist (4 / 3 / 6°). With less
//!   lead or lower comfort the careful operators timed out on 15–30 % of
//!   seeds; with more, F2 rose past 5 N.
//! * Solver: kink minima accepted up to 0.05 N·m (see [`rod`]).
//!
//! Measured over seeds 1–50 (see the issue report for the table): the
//! experienced operator succeeds in about 90 % with mean times near 14 s;
//! its F1/F2 peaks (about 3–4 N) are higher and its nostril peaks (about
//! 0.5 N) lower than the paper's experienced row.
#![deny(missing_docs)]

pub mod airway;
pub mod devices;
pub mod episode;
pub mod operator;
pub mod phantom;
pub mod render;
pub mod rod;

pub use airway::{Airway, AirwayConfig, Region, WallKind};
pub use devices::{
    share, PhantomArm, PhantomCamera, PhantomForceSensor, ScriptedTeleop, SharedPhantom,
};
pub use episode::{
    run_episode, termination, EpisodeOptions, EpisodeRecord, FailureMode, Outcome, StepObservation,
};
pub use operator::{Controller, OperatorKind, OperatorProfile, ScriptedOperator};
pub use phantom::{
    ControlConfig, EpisodeParams, Phantom, PhantomConfig, PhantomMount, PrivilegedState,
    RandomisationConfig, SensorConfig, TrueForces,
};
pub use render::{Camera, CameraConfig};
pub use rod::{Contact, ContactConfig, Rod, SolveReport, SolverConfig, TubeConfig};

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
