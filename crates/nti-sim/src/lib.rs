//! A physics phantom of the nasal airway with an elastic tube, force sensors,
//! a rendered camera and scripted operators: the hardware-free default of nti.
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
