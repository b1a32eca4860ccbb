//! nti: learned, low-contact robotic nasotracheal intubation.
//!
//! The umbrella crate re-exports every crate of the toolkit under one name
//! and holds the pieces that compose them into the paper's system:
//! [`perception`] (frame and arm state to the policy's observation),
//! [`safety_layer`] (always on during autonomous control) and [`system`]
//! (collect demonstrations, build training episodes, run an autonomous
//! trial over the device traits). The examples in `examples/` are thin
//! binaries over these.
//!
//! ```
//! use nti::perception::downsample_mask;
//! use nti::seg::BinaryMask;
//! // The policy sees the selected tube's mask as a 64x48 coverage image.
//! let mask = BinaryMask::from_fn(640, 480, |x, _| x < 320).unwrap();
//! let image = downsample_mask(&mask, 64, 48);
//! assert_eq!(image[0], 1.0);
//! assert_eq!(image[63], 0.0);
//! ```

pub use nti_core as core;
pub use nti_data as data;
pub use nti_forces as forces;
pub use nti_iiwa as iiwa;
pub use nti_policy as policy;
pub use nti_seg as seg;
pub use nti_sim as sim;
pub use nti_teleop as teleop;

pub mod benchmark;
pub mod console;
pub mod demos;
pub mod diagnosis;
pub mod dry_run;
pub mod evaluation;
pub mod experiment;
pub mod hardware;
pub mod main_job;
pub mod observe;
pub mod perception;
pub mod policy_study;
pub mod report;
#[cfg(feature = "rerun")]
pub mod rerun_log;
pub mod safety_layer;
pub mod system;
pub mod training;

/// Errors of the composed system: whichever crate failed, with its message.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The phantom.
    #[error("phantom: {0}")]
    Sim(#[from] nti_sim::SimError),
    /// The dataset.
    #[error("dataset: {0}")]
    Data(#[from] nti_data::DataError),
    /// The policy.
    #[error("policy: {0}")]
    Policy(#[from] nti_policy::PolicyError),
    /// The arm.
    #[error("arm: {0}")]
    Arm(#[from] nti_iiwa::IiwaError),
    /// The camera or segmentation.
    #[error("camera: {0}")]
    Camera(#[from] nti_seg::SegError),
    /// Force metrics or sources.
    #[error("forces: {0}")]
    Forces(#[from] nti_forces::ForceError),
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The error.
        #[source]
        source: std::io::Error,
    },
    /// A setting or an argument is wrong.
    #[error("{0}")]
    Config(String),
    /// A setting is not finite or lies outside its stated range.
    #[error("{field} = {value} is not in {range} (finite values only)")]
    Setting {
        /// The setting's name (a dotted path for nested configurations).
        field: String,
        /// Its value, as written.
        value: String,
        /// The range it must lie in, with its unit.
        range: String,
    },
}
