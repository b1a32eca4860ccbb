//! The device traits of nti, implemented on a shared phantom.
//!
//! One [`Phantom`] is the whole bench; the device handles share it through
//! [`SharedPhantom`] (`Rc<RefCell<Phantom>>`), so code written against the
//! traits (`Arm`, `ForceSource`, `FrameSource`, `TeleopDevice`) runs on the
//! phantom by changing constructors only. The phantom is lock-stepped to the
//! control loop: **every `Arm::command` or `Arm::hold` advances simulated
//! time by one control period** (the target is reached through the
//! first-order lag, clamped to the per-step limits). The force source hands
//! out the samples recorded since the last read, one per call, and when
//! none is queued it returns the latest sample again (a live sensor polled
//! faster than it samples). The camera renders the current state.

use crate::operator::{Controller, ScriptedOperator};
use crate::phantom::Phantom;
use crate::render::{Camera, CameraConfig};
use image::RgbImage;
use nti_core::{ProsthesisSample, Stamped};
use nti_forces::{ForceError, ForceSource};
use nti_iiwa::{Arm, ArmState, IiwaError};
use nti_seg::{FrameSource, SegError};
use nti_teleop::{DeviceInput, TeleopDevice, TeleopError};
use std::cell::RefCell;
use std::collections::VecDeque;
use std::rc::Rc;

/// A phantom shared by several device handles.
pub type SharedPhantom = Rc<RefCell<Phantom>>;

/// Wrap a phantom for sharing.
pub fn share(phantom: Phantom) -> SharedPhantom {
    Rc::new(RefCell::new(phantom))
}

/// The robot arm of the phantom ([`Arm`]).
#[derive(Debug, Clone)]
pub struct PhantomArm {
    phantom: SharedPhantom,
}

impl PhantomArm {
    /// An arm handle on `phantom`.
    pub fn new(phantom: SharedPhantom) -> Self {
        Self { phantom }
    }
}

impl Arm for PhantomArm {
    fn state(&mut self) -> Result<ArmState, IiwaError> {
        let mut p = self.phantom.borrow_mut();
        Ok(ArmState {
            time_s: p.time_s(),
            pose: p.pose(),
            commanded_pose: p.commanded_pose(),
            joint_positions_rad: None,
            ee_force: p.ee_force(),
        })
    }

    fn command(&mut self, target: nti_core::PlanarPose) -> Result<(), IiwaError> {
        let mut p = self.phantom.borrow_mut();
        if !target.is_finite() {
            return Err(IiwaError::Arm(format!(
                "phantom arm: target {target:?} is not finite"
            )));
        }
        if p.is_stopped() {
            return Err(IiwaError::Arm(
                "phantom arm is stopped; create a new phantom to restart".into(),
            ));
        }
        let inc = p.commanded_pose().increment_to(&target);
        p.step(inc)
            .map(|_| ())
            .map_err(|e| IiwaError::Arm(format!("phantom: {e}")))
    }

    fn hold(&mut self) -> Result<(), IiwaError> {
        let mut p = self.phantom.borrow_mut();
        p.hold();
        p.step(nti_core::PoseIncrement::ZERO)
            .map(|_| ())
            .map_err(|e| IiwaError::Arm(format!("phantom: {e}")))
    }

    fn stop(&mut self) -> Result<(), IiwaError> {
        self.phantom.borrow_mut().stop();
        Ok(())
    }
}

/// The prosthesis force monitor of the phantom ([`ForceSource`]).
#[derive(Debug, Clone)]
pub struct PhantomForceSensor {
    phantom: SharedPhantom,
    queue: VecDeque<Stamped<ProsthesisSample>>,
}

impl PhantomForceSensor {
    /// A force-monitor handle on `phantom`.
    pub fn new(phantom: SharedPhantom) -> Self {
        Self {
            phantom,
            queue: VecDeque::new(),
        }
    }
}

impl ForceSource for PhantomForceSensor {
    fn read_sample(&mut self) -> Result<Option<Stamped<ProsthesisSample>>, ForceError> {
        if self.queue.is_empty() {
            let mut p = self.phantom.borrow_mut();
            self.queue.extend(p.drain_samples());
            if self.queue.is_empty() {
                return Ok(Some(p.last_prosthesis()));
            }
        }
        Ok(self.queue.pop_front())
    }
}

/// Camera 1 of the phantom ([`FrameSource`]).
#[derive(Debug, Clone)]
pub struct PhantomCamera {
    phantom: SharedPhantom,
    camera: Camera,
}

impl PhantomCamera {
    /// A camera handle on `phantom` with the episode's camera.
    pub fn new(phantom: SharedPhantom, config: CameraConfig) -> Self {
        let seed = phantom.borrow().params().seed;
        Self {
            phantom,
            camera: Camera::new(config, seed),
        }
    }

    /// The frame and its ground-truth mask.
    pub fn frame_and_mask(&self) -> Stamped<(RgbImage, image::GrayImage)> {
        let p = self.phantom.borrow();
        Stamped::new(p.time_s(), self.camera.render(&p))
    }
}

impl FrameSource for PhantomCamera {
    fn next_frame(&mut self) -> Result<Option<Stamped<RgbImage>>, SegError> {
        Ok(Some(self.frame_and_mask().map(|(f, _)| f)))
    }
}

/// A scripted operator on the teleoperation interface ([`TeleopDevice`]):
/// axes 0 (x), 1 (z) and 2 (rotation about y), as nti-teleop's default
/// mapping expects, carry the operator's increment divided by the per-step
/// limits (so full scale is the limit); button 0 (the dead-man switch) is
/// held. [`ScriptedTeleop::mapper_config`] is the linear
/// [`nti_teleop::MapperConfig`] that turns these axes back into the
/// operator's increments.
#[derive(Debug, Clone)]
pub struct ScriptedTeleop {
    phantom: SharedPhantom,
    operator: ScriptedOperator,
}

impl ScriptedTeleop {
    /// `operator` driving a handle that looks at `phantom`.
    pub fn new(phantom: SharedPhantom, operator: ScriptedOperator) -> Self {
        Self { phantom, operator }
    }

    /// The increment mapper settings that invert this device's axes:
    /// linear (no dead-zone, no expo), full scale = `limits` per `step_s`.
    pub fn mapper_config(
        limits: nti_core::IncrementLimits,
        step_s: f64,
    ) -> nti_teleop::MapperConfig {
        let mut c = nti_teleop::MapperConfig::default();
        c.x.device_axis = Some(0);
        c.z.device_axis = Some(1);
        c.theta.device_axis = Some(2);
        c.x.invert = false;
        c.z.invert = false;
        c.theta.invert = false;
        c.x.speed_mm_s = limits.max_translation_m * 1e3 / step_s;
        c.z.speed_mm_s = limits.max_translation_m * 1e3 / step_s;
        c.theta.rate_deg_s = limits.max_rotation_rad.to_degrees() / step_s;
        c.dead_zone = 0.0;
        c.expo = 0.0;
        c.step_s = step_s;
        c.limits = limits;
        c.dead_man_button = Some(0);
        c
    }
}

impl TeleopDevice for ScriptedTeleop {
    fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
        let p = self.phantom.borrow();
        let inc = self.operator.act(&p);
        let l = p.config().control.limits;
        let mut axes = [0.0; 6];
        axes[0] = (inc.dx_m / l.max_translation_m).clamp(-1.0, 1.0);
        axes[1] = (inc.dz_m / l.max_translation_m).clamp(-1.0, 1.0);
        axes[2] = (inc.dtheta_rad / l.max_rotation_rad).clamp(-1.0, 1.0);
        Ok(DeviceInput {
            time_s: p.time_s(),
            axes,
            buttons: 1,
        })
    }
}
