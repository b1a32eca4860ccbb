//! The [`Arm`] trait: what any planar-controlled robot arm offers.

use crate::IiwaError;
use nti_core::{Force3, PlanarPose};
use serde::{Deserialize, Serialize};

/// A snapshot of the arm.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ArmState {
    /// Monotonic time of the measurement, seconds.
    pub time_s: f64,
    /// Measured end-effector pose in the x-z plane of the base frame.
    pub pose: PlanarPose,
    /// The pose the arm is currently commanded to.
    pub commanded_pose: PlanarPose,
    /// Measured joint positions A1..A7, radians, where the arm has joints
    /// that are known (`None` for an arm that only reports a Cartesian pose).
    pub joint_positions_rad: Option<[f64; 7]>,
    /// Measured end-effector force, newtons, in the end-effector frame.
    pub ee_force: Force3,
}

/// A robot arm driven by planar end-effector targets.
pub trait Arm {
    /// The arm's current state.
    fn state(&mut self) -> Result<ArmState, IiwaError>;
    /// Command a planar end-effector target (base frame). Implementations
    /// apply their own safety limits; the target may be reached over
    /// several of the robot's cycles.
    fn command(&mut self, target: PlanarPose) -> Result<(), IiwaError>;
    /// Hold the current measured pose.
    fn hold(&mut self) -> Result<(), IiwaError>;
    /// Stop: hold and refuse further targets until the arm is restarted.
    fn stop(&mut self) -> Result<(), IiwaError>;
}
