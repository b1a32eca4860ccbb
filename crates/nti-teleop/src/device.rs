//! The [`TeleopDevice`] trait: the operator's handle.

use crate::TeleopError;
use serde::{Deserialize, Serialize};

/// One poll of a teleoperation device.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DeviceInput {
    /// Monotonic time of the reading, seconds.
    pub time_s: f64,
    /// Up to six axes, each normalised to [-1, 1] (a SpaceMouse's
    /// tx, ty, tz, rx, ry, rz; a gamepad's sticks and triggers; unused axes 0).
    pub axes: [f64; 6],
    /// Buttons as a bit mask (bit i set = button i held).
    pub buttons: u32,
}

/// A device the operator moves: poll it for its current axes and buttons.
pub trait TeleopDevice {
    /// The device's current state.
    fn poll(&mut self) -> Result<DeviceInput, TeleopError>;
}
