//! LBR iiwa 7 R800 and iiwa 14 R820 kinematics from the public data sheets.
//!
//! # Frames
//!
//! The base frame has z up along A1 and x pointing forwards, so that with
//! A1 = A3 = A5 = A7 = 0 the arm moves in the base x-z plane (the paper's
//! sagittal plane). At zero joint angles the arm stands straight up and the
//! flange frame is the base frame shifted up by the arm's height. The joint
//! axes in that configuration are, A1..A7: `+z, +y, +z, -y, +z, +y, +z`
//! (the KUKA convention: a positive A2 leans the arm towards +x, a positive
//! A4 folds the forearm back).
//!
//! Joint frames sit at the three spherical centres (shoulder A1/A2/A3 at
//! `d_bs`, elbow A3/A4/A5 at `d_bs + d_se`, wrist A5/A6/A7 at
//! `d_bs + d_se + d_ew`), frame `i` being rotated by joints `1..=i`; A1's
//! frame is at the base origin. The flange lies `d_wf` along the last frame's
//! z; the tool centre point (TCP) is a fixed [`TcpOffset`] from the flange.
//!
//! A [`PlanarPose`] of the TCP is its position `(x_m, z_m)` in the base x-z
//! plane and `theta_rad`, the rotation of the TCP frame about the base y axis
//! (a positive angle turns the tool's z axis from +z towards +x; zero is the
//! tool pointing up when the tool has no pitch).

use crate::IiwaError;
use nalgebra::{
    Isometry3, Matrix3, Matrix6, SMatrix, SVector, Translation3, UnitQuaternion, Vector3, Vector6,
};
use nti_core::{Force3, PlanarPose};
use serde::{Deserialize, Serialize};

/// The 6x7 geometric Jacobian: rows 0..3 linear velocity of the TCP, rows
/// 3..6 angular velocity, both in the base frame.
pub type Jacobian = SMatrix<f64, 6, 7>;

/// The two LBR iiwa models of the data sheets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum LbrModel {
    /// LBR iiwa 7 R800 (7 kg payload, 800 mm reach).
    Iiwa7R800,
    /// LBR iiwa 14 R820 (14 kg payload, 820 mm reach).
    Iiwa14R820,
}

/// Which of the two planar elbow solutions to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Elbow {
    /// The elbow lies above the shoulder-wrist line (towards +z for a
    /// forward reach; precisely, `(W − S) × (E − S)` has a positive y
    /// component in the x-z coordinates, `wx·ez − wz·ex ≥ 0`).
    Up,
    /// The elbow lies below the shoulder-wrist line.
    Down,
}

/// A fixed tool (TCP) offset from the flange, in the flange frame.
///
/// For the planar kinematics the offset may have any `y_m` (it only moves
/// the TCP out of the plane by a constant); `pitch_rad` turns the TCP frame
/// about the flange y axis.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct TcpOffset {
    /// Offset along the flange x axis, metres.
    pub x_m: f64,
    /// Offset along the flange y axis, metres.
    pub y_m: f64,
    /// Offset along the flange z axis, metres.
    pub z_m: f64,
    /// Rotation of the TCP frame about the flange y axis, radians.
    pub pitch_rad: f64,
}

impl TcpOffset {
    /// A straight tool of `length_m` along the flange z axis (the tube
    /// gripper's shape).
    pub const fn straight(length_m: f64) -> Self {
        Self {
            x_m: 0.0,
            y_m: 0.0,
            z_m: length_m,
            pitch_rad: 0.0,
        }
    }

    /// The offset as an isometry from the flange frame to the TCP frame.
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.x_m, self.y_m, self.z_m),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.pitch_rad),
        )
    }
}

/// Joint position and velocity limits of A1..A7.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointLimits {
    /// Symmetric position limits `±position_rad[i]`, radians.
    pub position_rad: [f64; 7],
    /// Largest joint speed `|q̇_i|`, radians per second.
    pub velocity_rad_s: [f64; 7],
}

impl JointLimits {
    /// Position limits of both models: ±170, ±120, ±170, ±120, ±170, ±120, ±175 deg.
    pub fn position_limits_rad() -> [f64; 7] {
        [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0].map(f64::to_radians)
    }

    /// Data-sheet limits of `model`. Speeds (deg/s): iiwa 7 R800
    /// 98, 98, 100, 130, 140, 180, 180; iiwa 14 R820 85, 85, 100, 75, 130, 135, 135.
    pub fn for_model(model: LbrModel) -> Self {
        let deg_s: [f64; 7] = match model {
            LbrModel::Iiwa7R800 => [98.0, 98.0, 100.0, 130.0, 140.0, 180.0, 180.0],
            LbrModel::Iiwa14R820 => [85.0, 85.0, 100.0, 75.0, 130.0, 135.0, 135.0],
        };
        Self {
            position_rad: Self::position_limits_rad(),
            velocity_rad_s: deg_s.map(f64::to_radians),
        }
    }

    /// The first joint (0-based) of `q` outside `±(limit - margin_rad)`, if any,
    /// with its value and the bound it broke.
    pub fn first_violation(&self, q: &[f64; 7], margin_rad: f64) -> Option<(usize, f64, f64)> {
        (0..7).find_map(|i| {
            let bound = self.position_rad[i] - margin_rad;
            (q[i].is_nan() || q[i].abs() > bound).then_some((i, q[i], bound))
        })
    }

    /// `q` with every joint clamped into `±(limit - margin_rad)`.
    pub fn clamp(&self, q: &[f64; 7], margin_rad: f64) -> [f64; 7] {
        let mut out = *q;
        for (i, v) in out.iter_mut().enumerate() {
            let bound = (self.position_rad[i] - margin_rad).max(0.0);
            *v = v.clamp(-bound, bound);
        }
        out
    }
}

/// Settings of the damped least-squares IK ([`Lbr::ik`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DlsConfig {
    /// Damping λ far from the target; it shrinks with the error so that the
    /// last iterations are Gauss-Newton steps.
    pub damping: f64,
    /// Largest number of iterations.
    pub max_iterations: usize,
    /// Position tolerance, metres.
    pub tolerance_m: f64,
    /// Orientation tolerance, radians.
    pub tolerance_rad: f64,
    /// Largest joint change per iteration, radians (keeps steps local).
    pub max_step_rad: f64,
}

impl Default for DlsConfig {
    fn default() -> Self {
        Self {
            damping: 0.05,
            max_iterations: 200,
            tolerance_m: 1e-11,
            tolerance_rad: 1e-11,
            max_step_rad: 0.2,
        }
    }
}

/// A force and torque, in a frame stated by whoever hands it out.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Wrench {
    /// Force, newtons.
    pub force: Force3,
    /// Torque about x, y, z, newton metres.
    pub torque_nm: [f64; 3],
}

/// Joint axes at zero angles, A1..A7, in the parent joint frame.
const AXES: [[f64; 3]; 7] = [
    [0.0, 0.0, 1.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.0, -1.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
];

/// An LBR iiwa arm: link lengths, limits and tool.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Lbr {
    /// Which data sheet the numbers come from.
    pub model: LbrModel,
    /// Base to shoulder (A2 axis), metres.
    pub d_bs_m: f64,
    /// Shoulder to elbow (A4 axis), metres.
    pub d_se_m: f64,
    /// Elbow to wrist (A6 axis), metres.
    pub d_ew_m: f64,
    /// Wrist to flange, metres.
    pub d_wf_m: f64,
    /// Joint limits.
    pub limits: JointLimits,
    /// Tool centre point relative to the flange.
    pub tcp: TcpOffset,
}

impl Lbr {
    /// LBR iiwa 7 R800: 0.34 / 0.40 / 0.40 / 0.126 m, flange at 1.266 m.
    pub fn iiwa7() -> Self {
        Self {
            model: LbrModel::Iiwa7R800,
            d_bs_m: 0.34,
            d_se_m: 0.40,
            d_ew_m: 0.40,
            d_wf_m: 0.126,
            limits: JointLimits::for_model(LbrModel::Iiwa7R800),
            tcp: TcpOffset::default(),
        }
    }

    /// LBR iiwa 14 R820: 0.36 / 0.42 / 0.40 / 0.126 m, flange at 1.306 m.
    pub fn iiwa14() -> Self {
        Self {
            model: LbrModel::Iiwa14R820,
            d_bs_m: 0.36,
            d_se_m: 0.42,
            d_ew_m: 0.40,
            d_wf_m: 0.126,
            limits: JointLimits::for_model(LbrModel::Iiwa14R820),
            tcp: TcpOffset::default(),
        }
    }

    /// The arm of `model`.
    pub fn new(model: LbrModel) -> Self {
        match model {
            LbrModel::Iiwa7R800 => Self::iiwa7(),
            LbrModel::Iiwa14R820 => Self::iiwa14(),
        }
    }

    /// The same arm with a tool.
    pub fn with_tcp(mut self, tcp: TcpOffset) -> Self {
        self.tcp = tcp;
        self
    }

    /// Offset along the parent frame's z before joint `i` (0-based).
    fn offset_before(&self, i: usize) -> f64 {
        match i {
            1 => self.d_bs_m,
            3 => self.d_se_m,
            5 => self.d_ew_m,
            _ => 0.0,
        }
    }

    /// Frames of joints A1..A7 (each after its own rotation), the flange and
    /// the TCP, in the base frame: 9 isometries.
    pub fn link_frames(&self, q: &[f64; 7]) -> [Isometry3<f64>; 9] {
        let mut frames = [Isometry3::identity(); 9];
        let mut t = Isometry3::identity();
        for i in 0..7 {
            let axis = nalgebra::Unit::new_unchecked(Vector3::from(AXES[i]));
            t *= Isometry3::from_parts(
                Translation3::new(0.0, 0.0, self.offset_before(i)),
                UnitQuaternion::from_axis_angle(&axis, q[i]),
            );
            frames[i] = t;
        }
        let flange = t * Translation3::new(0.0, 0.0, self.d_wf_m);
        frames[7] = flange;
        frames[8] = flange * self.tcp.isometry();
        frames
    }

    /// Pose of the flange in the base frame.
    pub fn fk_flange(&self, q: &[f64; 7]) -> Isometry3<f64> {
        self.link_frames(q)[7]
    }

    /// Pose of the TCP in the base frame.
    pub fn fk(&self, q: &[f64; 7]) -> Isometry3<f64> {
        self.link_frames(q)[8]
    }

    /// The TCP pose projected onto the base x-z plane: position (x, z) and
    /// the angle of the tool z axis about base y, `atan2(R₀₂, R₂₂)`.
    pub fn fk_planar(&self, q: &[f64; 7]) -> PlanarPose {
        project_planar(&self.fk(q))
    }

    /// The geometric Jacobian at the TCP, base frame:
    /// `J_i = [ω_i × (p_tcp − p_i); ω_i]` for the world axis `ω_i` of joint i
    /// at its origin `p_i`.
    pub fn jacobian(&self, q: &[f64; 7]) -> Jacobian {
        let frames = self.link_frames(q);
        let p_tcp = frames[8].translation.vector;
        let mut j = Jacobian::zeros();
        for i in 0..7 {
            let w = frames[i].rotation * Vector3::from(AXES[i]);
            let p = frames[i].translation.vector;
            let v = w.cross(&(p_tcp - p));
            for r in 0..3 {
                j[(r, i)] = v[r];
                j[(r + 3, i)] = w[r];
            }
        }
        j
    }

    /// Closed-form planar IK: the joints with A1 = A3 = A5 = A7 = 0 that put
    /// the TCP at `pose`, using the `elbow` solution.
    ///
    /// With φ = A2 − A4 + A6 the flange rotation about y, the wrist centre is
    /// `W = p_tcp − R_y(φ)·t − d_wf·(sin φ, cos φ)` and A4 follows from the
    /// law of cosines `|W − S|² = d_se² + d_ew² + 2·d_se·d_ew·cos A4`.
    ///
    /// Errors: [`IiwaError::NotFinite`] for a NaN pose,
    /// [`IiwaError::Unreachable`] when the wrist is out of the arm's annulus,
    /// [`IiwaError::JointLimit`] when the solution breaks a joint limit.
    pub fn planar_ik(&self, pose: &PlanarPose, elbow: Elbow) -> Result<[f64; 7], IiwaError> {
        if !pose.is_finite() {
            return Err(IiwaError::NotFinite {
                what: "planar IK target",
            });
        }
        let phi = pose.theta_rad - self.tcp.pitch_rad;
        let (s, c) = phi.sin_cos();
        let t = &self.tcp;
        // Flange position in the plane, then the wrist centre.
        let fx = pose.x_m - (t.x_m * c + t.z_m * s);
        let fz = pose.z_m - (-t.x_m * s + t.z_m * c);
        let wx = fx - self.d_wf_m * s;
        let wz = fz - self.d_wf_m * c - self.d_bs_m;
        let (a, b) = (self.d_se_m, self.d_ew_m);
        let dist = (wx * wx + wz * wz).sqrt();
        let tol = 1e-12;
        if dist > a + b + tol {
            return Err(IiwaError::Unreachable {
                x_m: pose.x_m,
                z_m: pose.z_m,
                reason: format!(
                    "wrist centre {:.4} m from the shoulder, beyond the reach {:.4} m",
                    dist,
                    a + b
                ),
            });
        }
        if dist < (a - b).abs() - tol {
            return Err(IiwaError::Unreachable {
                x_m: pose.x_m,
                z_m: pose.z_m,
                reason: format!(
                    "wrist centre {:.4} m from the shoulder, inside the inner radius {:.4} m",
                    dist,
                    (a - b).abs()
                ),
            });
        }
        let cos4 = ((dist * dist - a * a - b * b) / (2.0 * a * b)).clamp(-1.0, 1.0);
        let base4 = cos4.acos();
        // With q4 > 0 the forearm turns back (towards -x relative to the
        // upper arm); for a forward reach the elbow is then above the
        // shoulder-wrist line. Decide by the cross product to be general.
        let solve = |q4: f64| {
            let q2 = wx.atan2(wz) - (-b * q4.sin()).atan2(a + b * q4.cos());
            let q6 = phi - q2 + q4;
            (q2, q4, q6)
        };
        let cand = [solve(base4), solve(-base4)];
        let above = |q2: f64| {
            // Elbow relative to the shoulder, crossed with the wrist direction.
            let (ex, ez) = (a * q2.sin(), a * q2.cos());
            wx * ez - wz * ex
        };
        let (q2, q4, q6) = match elbow {
            Elbow::Up => {
                if above(cand[0].0) >= above(cand[1].0) {
                    cand[0]
                } else {
                    cand[1]
                }
            }
            Elbow::Down => {
                if above(cand[0].0) < above(cand[1].0) {
                    cand[0]
                } else {
                    cand[1]
                }
            }
        };
        let q = [0.0, q2, 0.0, q4, 0.0, wrap_pi(q6), 0.0];
        if let Some((joint, value_rad, limit_rad)) = self.limits.first_violation(&q, 0.0) {
            return Err(IiwaError::JointLimit {
                joint: joint + 1,
                value_rad,
                limit_rad,
            });
        }
        Ok(q)
    }

    /// The elbow solution a planar configuration `q` is in (by the sign of
    /// the elbow's offset from the shoulder-wrist line).
    pub fn elbow_of(&self, q: &[f64; 7]) -> Elbow {
        let frames = self.link_frames(q);
        let s = frames[1].translation.vector;
        let e = frames[3].translation.vector - s;
        let w = frames[5].translation.vector - s;
        if w.x * e.z - w.z * e.x >= 0.0 {
            Elbow::Up
        } else {
            Elbow::Down
        }
    }

    /// Damped least-squares IK for a full TCP pose, starting from `q0`:
    /// `Δq = Jᵀ (J Jᵀ + λ² I)⁻¹ e`, with `e` the position error and the
    /// rotation error vector, λ shrinking with |e|, joints kept within limits.
    pub fn ik(
        &self,
        target: &Isometry3<f64>,
        q0: &[f64; 7],
        cfg: &DlsConfig,
    ) -> Result<[f64; 7], IiwaError> {
        let mut q = SVector::<f64, 7>::from(*q0);
        if q.iter().any(|v| !v.is_finite()) {
            return Err(IiwaError::NotFinite {
                what: "IK start joints",
            });
        }
        let mut residual = (f64::INFINITY, f64::INFINITY);
        for _ in 0..cfg.max_iterations {
            let qa: [f64; 7] = q.into();
            let pose = self.fk(&qa);
            let dp = target.translation.vector - pose.translation.vector;
            let dr = (target.rotation * pose.rotation.inverse()).scaled_axis();
            residual = (dp.norm(), dr.norm());
            if residual.0 <= cfg.tolerance_m && residual.1 <= cfg.tolerance_rad {
                return Ok(qa);
            }
            let e = Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z);
            let j = self.jacobian(&qa);
            let lambda = cfg.damping * e.norm().min(1.0);
            let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * (lambda * lambda);
            let Some(y) = jjt.lu().solve(&e) else {
                break;
            };
            let mut dq = j.transpose() * y;
            let largest = dq.amax();
            if largest > cfg.max_step_rad {
                dq *= cfg.max_step_rad / largest;
            }
            q += dq;
            let clamped = self.limits.clamp(&q.into(), 0.0);
            q = SVector::from(clamped);
        }
        Err(IiwaError::IkNotConverged {
            iterations: cfg.max_iterations,
            residual_m: residual.0,
            residual_rad: residual.1,
        })
    }

    /// The TCP wrench (base frame) that explains external joint torques:
    /// `w = (J Jᵀ + λ² I)⁻¹ J τ_ext`, the damped pseudo-inverse of Jᵀ
    /// applied to τ_ext (from `τ_ext = Jᵀ w`).
    pub fn wrench_from_external_torque(
        &self,
        q: &[f64; 7],
        tau_ext_nm: &[f64; 7],
        damping: f64,
    ) -> Result<Wrench, IiwaError> {
        if tau_ext_nm.iter().chain(q.iter()).any(|v| !v.is_finite()) {
            return Err(IiwaError::NotFinite {
                what: "joints or external torques",
            });
        }
        let j = self.jacobian(q);
        let tau = SVector::<f64, 7>::from(*tau_ext_nm);
        let jjt: Matrix6<f64> = j * j.transpose() + Matrix6::identity() * (damping * damping);
        let w = jjt
            .lu()
            .solve(&(j * tau))
            .ok_or_else(|| IiwaError::Arm("singular J Jᵀ in the force estimate".into()))?;
        Ok(Wrench {
            force: Force3::new(w[0], w[1], w[2]),
            torque_nm: [w[3], w[4], w[5]],
        })
    }

    /// The TCP force from external joint torques, expressed in the TCP frame
    /// (as [`crate::ArmState::ee_force`] wants it).
    pub fn tcp_force_from_external_torque(
        &self,
        q: &[f64; 7],
        tau_ext_nm: &[f64; 7],
        damping: f64,
    ) -> Result<Force3, IiwaError> {
        let w = self.wrench_from_external_torque(q, tau_ext_nm, damping)?;
        let r: Matrix3<f64> = self.fk(q).rotation.to_rotation_matrix().into_inner();
        let f = r.transpose() * Vector3::from(w.force.to_array());
        Ok(Force3::new(f.x, f.y, f.z))
    }
}

/// Projects a TCP pose onto the base x-z plane (see [`Lbr::fk_planar`]).
pub fn project_planar(pose: &Isometry3<f64>) -> PlanarPose {
    let r = pose.rotation.to_rotation_matrix();
    let m = r.matrix();
    PlanarPose::new(
        pose.translation.x,
        pose.translation.z,
        m[(0, 2)].atan2(m[(2, 2)]),
    )
}

/// `a` wrapped into (−π, π].
pub(crate) fn wrap_pi(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let t = a.rem_euclid(TAU);
    if t > PI {
        t - TAU
    } else {
        t
    }
}
