//! The episode model: what one demonstration step and one demonstration
//! hold in memory.

use image::RgbImage;
use nti_core::{Force3, PlanarPose, PoseIncrement, ProsthesisSample};
use serde::{Deserialize, Serialize};

/// The full 6-D end-effector pose where the arm reports it: position in the
/// robot base frame and orientation as a rotation vector (axis times angle).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose6 {
    /// Position `[x, y, z]`, metres, base frame.
    pub position_m: [f64; 3],
    /// Orientation as a rotation vector `[rx, ry, rz]`, radians, base frame.
    pub rotation_vector_rad: [f64; 3],
}

impl Pose6 {
    /// The pose as the six numbers of the `observation.pose6d` feature.
    pub fn to_array(&self) -> [f64; 6] {
        let p = self.position_m;
        let r = self.rotation_vector_rad;
        [p[0], p[1], p[2], r[0], r[1], r[2]]
    }

    /// A pose from the six numbers of the `observation.pose6d` feature.
    pub fn from_array(a: [f64; 6]) -> Self {
        Self {
            position_m: [a[0], a[1], a[2]],
            rotation_vector_rad: [a[3], a[4], a[5]],
        }
    }
}

/// The numeric part of one step (everything but the frame).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepValues {
    /// Time since the episode's start, seconds.
    pub time_s: f64,
    /// Measured end-effector pose in the x-z plane (`observation.state`).
    pub pose: PlanarPose,
    /// The full 6-D pose where known (`observation.pose6d`). Within one
    /// episode either every step has it or none.
    pub pose6: Option<Pose6>,
    /// Measured end-effector force, newtons (`observation.ee_force`).
    pub ee_force: Force3,
    /// The increment commanded at this step (`action`).
    pub action: PoseIncrement,
    /// The five prosthesis channels, newtons (`prosthesis.forces`); for
    /// filtering and evaluation only, never a model input.
    pub prosthesis: ProsthesisSample,
}

/// One recorded step: the numbers and the Camera-1 frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Step {
    /// The numeric values.
    pub values: StepValues,
    /// The Camera-1 frame (`observation.images.cam1`).
    pub frame: RgbImage,
}

/// How a demonstration ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Outcome {
    /// The tube reached the target.
    Success,
    /// The attempt ended without reaching the target.
    Failure,
    /// The recording was stopped (operator, safety monitor, source fault).
    Aborted,
}

/// Who recorded an episode and with which seed; given when it starts.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct EpisodeSource {
    /// The operator's name or identifier (a person, or a scripted operator
    /// such as `experienced`).
    pub operator: String,
    /// The seed of the phantom or scripted operator, where there is one.
    pub seed: Option<u64>,
}

/// An episode held in memory: its steps and who recorded it.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    /// Operator and seed.
    pub source: EpisodeSource,
    /// How it ended.
    pub outcome: Outcome,
    /// The steps in time order.
    pub steps: Vec<Step>,
}
