//! LBR iiwa kinematics, safe planar control and FRI (work in progress).
#![deny(missing_docs)]

pub mod arm;
pub use arm::{Arm, ArmState};

/// Errors of nti-iiwa.
#[derive(Debug, thiserror::Error)]
pub enum IiwaError {
    /// The arm could not be read or commanded.
    #[error("arm: {0}")]
    Arm(String),
}
