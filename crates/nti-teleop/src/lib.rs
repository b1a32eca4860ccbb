//! Teleoperation devices and their mapping to increments (work in progress).
#![deny(missing_docs)]

pub mod device;
pub use device::{DeviceInput, TeleopDevice};

/// Errors of nti-teleop.
#[derive(Debug, thiserror::Error)]
pub enum TeleopError {
    /// The device could not be read.
    #[error("teleoperation device: {0}")]
    Device(String),
}
