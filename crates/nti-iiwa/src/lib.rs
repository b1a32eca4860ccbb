//! KUKA LBR iiwa support for nti: kinematics of the iiwa 7 R800 and 14 R820,
//! a command guard that makes any planar caller safe for the robot, and a
//! Fast Robot Interface (FRI) client with a robot emulator for dry runs.
//!
//! - [`kinematics`]: forward kinematics of every link, the geometric
//!   Jacobian, closed-form planar IK (x, z, θ) and damped least-squares IK,
//!   end-effector force from external joint torques.
//! - [`guard`]: the [`CommandGuard`] (increment limits, workspace box, joint
//!   position/velocity/acceleration limits, smooth interpolation, watchdog)
//!   and [`GuardedArm`], which wraps any [`Arm`].
//! - [`fri`]: protobuf messages, framing, the real-time client
//!   ([`fri::FriArm`]) and the robot emulator ([`fri::Emulator`]).
//!
//! ```
//! use nti_core::PlanarPose;
//! use nti_iiwa::{Elbow, Lbr};
//!
//! let arm = Lbr::iiwa7();
//! // Straight up: the flange is 0.34 + 0.40 + 0.40 + 0.126 m above the base.
//! assert!((arm.fk_flange(&[0.0; 7]).translation.z - 1.266).abs() < 1e-12);
//!
//! // Planar IK and back.
//! let target = PlanarPose::new(0.55, 0.45, 2.8);
//! let q = arm.planar_ik(&target, Elbow::Up).unwrap();
//! let reached = arm.fk_planar(&q);
//! assert!((reached.x_m - 0.55).abs() < 1e-9 && (reached.z_m - 0.45).abs() < 1e-9);
//! ```

pub mod arm;
pub mod fri;
pub mod guard;
pub mod kinematics;

pub use arm::{Arm, ArmState};
pub use guard::{CommandGuard, GuardConfig, GuardFlags, GuardOutput, GuardedArm, WorkspaceBox};
pub use kinematics::{DlsConfig, Elbow, JointLimits, Lbr, LbrModel, TcpOffset, Wrench};

/// Errors of nti-iiwa.
#[derive(Debug, thiserror::Error)]
pub enum IiwaError {
    /// The arm could not be read or commanded.
    #[error("arm: {0}")]
    Arm(String),
    /// A value that must be finite was NaN or infinite.
    #[error("{what} is not finite")]
    NotFinite {
        /// Which input.
        what: &'static str,
    },
    /// A planar target lies outside the arm's reach.
    #[error("pose (x {x_m:.4} m, z {z_m:.4} m) is unreachable: {reason}")]
    Unreachable {
        /// Target x, metres.
        x_m: f64,
        /// Target z, metres.
        z_m: f64,
        /// Why.
        reason: String,
    },
    /// A joint solution breaks a joint position limit.
    #[error("joint A{joint} at {value_rad:.4} rad breaks its limit ±{limit_rad:.4} rad")]
    JointLimit {
        /// Joint number, 1..=7.
        joint: usize,
        /// The offending joint value, radians.
        value_rad: f64,
        /// The limit, radians.
        limit_rad: f64,
    },
    /// The damped least-squares IK did not reach the tolerance.
    #[error("IK did not converge in {iterations} iterations (residual {residual_m:.3e} m, {residual_rad:.3e} rad)")]
    IkNotConverged {
        /// Iterations run.
        iterations: usize,
        /// Final position error, metres.
        residual_m: f64,
        /// Final orientation error, radians.
        residual_rad: f64,
    },
    /// The joints are not in the plane (A1, A3, A5, A7 must be 0).
    #[error("joints not planar: A{joint} = {value_rad:.4} rad (A1, A3, A5, A7 must be 0)")]
    NotPlanar {
        /// Joint number, 1..=7.
        joint: usize,
        /// Its value, radians.
        value_rad: f64,
    },
    /// The arm was stopped and refuses targets.
    #[error("arm is stopped; restart it before commanding")]
    Stopped,
    /// A configuration value is invalid.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// A received FRI packet could not be decoded.
    #[error("malformed FRI packet: {0}")]
    Malformed(String),
    /// A socket or thread operation failed.
    #[error("I/O: {0}")]
    Io(#[from] std::io::Error),
    /// The FRI session is not in a state that allows the request.
    #[error("FRI session: {0}")]
    Session(String),
}
