//! The operator's handle for robotic intubation: teleoperation devices and
//! the mapping from their axes to per-step increments of the planar
//! end-effector pose (x, z, rotation about y), as the RACCT paper's
//! operators drove the robot.
//!
//! - [`TeleopDevice`] is the one trait every handle implements: poll it for
//!   its current axes (each in `[-1, 1]`) and buttons.
//! - Devices: [`ScriptedDevice`] (tests, replays of operator input kept by
//!   [`RecordingDevice`]), [`keyboard`] (a terminal in raw mode, no system library),
//!   and behind off-by-default cargo features `gamepad` (gilrs; needs
//!   libudev on Linux) and `spacemouse` (3Dconnexion over Linux hidraw, pure
//!   Rust). The SpaceMouse report parser is always available.
//! - [`IncrementMapper`] turns a [`DeviceInput`] into a clamped
//!   [`nti_core::PoseIncrement`]: dead-zone, expo curve, per-axis scale in
//!   mm/s and deg/s, step duration, per-step clamp, dead-man button. Stale
//!   input, disconnects and malformed readings give zero motion and a
//!   reported fault — never a replay of the last value.
//!
//! ```
//! use nti_teleop::{DeviceInput, IncrementMapper, MapStatus, MapperConfig, ScriptedDevice};
//!
//! let config = MapperConfig::default(); // 10 Hz steps, dead-man on button 0
//! let mut mapper = IncrementMapper::new(config).unwrap();
//! // Full deflection of axis 0 (x) with the dead-man button held.
//! let mut device = ScriptedDevice::new(vec![DeviceInput {
//!     time_s: 0.0,
//!     axes: [1.0, 0.0, 0.0, 0.0, 0.0, 0.0],
//!     buttons: 0b1,
//! }]);
//! let out = mapper.poll(&mut device, 0.0);
//! assert_eq!(out.status, MapStatus::Moving);
//! // 20 mm/s for 0.1 s = 2 mm, inside the 3 mm per-step limit.
//! assert!((out.increment.dx_m - 0.002).abs() < 1e-12);
//! // The script is over: the device reports a disconnect, the mapper stops.
//! let out = mapper.poll(&mut device, 0.1);
//! assert!(out.fault().is_some());
//! assert_eq!(out.increment, nti_core::PoseIncrement::ZERO);
//! ```

pub mod device;
#[cfg(feature = "gamepad")]
pub mod gamepad;
pub mod keyboard;
pub mod mapper;
pub mod recording;
pub mod scripted;
pub mod spacemouse;

pub use device::{DeviceInput, TeleopDevice};
pub use keyboard::{KeyBinding, KeyboardConfig, KeyboardState};
pub use mapper::{
    IncrementMapper, MapStatus, MappedInput, MapperConfig, RotationAxis, TranslationAxis,
};
pub use recording::RecordingDevice;
pub use scripted::ScriptedDevice;

/// Errors of nti-teleop.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TeleopError {
    /// The device could not be read.
    #[error("teleoperation device: {0}")]
    Device(String),
    /// The device is gone (unplugged, closed, or the end of a script).
    #[error("teleoperation device disconnected: {0}")]
    Disconnected(String),
    /// The reading is older than the configured staleness limit.
    #[error("stale teleoperation input: reading from {reading_time_s:.3} s is {age_s:.3} s old at {now_s:.3} s (limit {limit_s:.3} s)")]
    Stale {
        /// The reading's time stamp, seconds.
        reading_time_s: f64,
        /// The mapper's clock when it saw the reading, seconds.
        now_s: f64,
        /// How old the reading was, seconds.
        age_s: f64,
        /// The configured limit, seconds.
        limit_s: f64,
    },
    /// The reading's time stamp did not advance past the previous one: the
    /// device is repeating an old value.
    #[error("repeated teleoperation input: time stamp {time_s:.6} s does not advance past the previous {previous_s:.6} s")]
    Repeated {
        /// The reading's time stamp, seconds.
        time_s: f64,
        /// The previous reading's time stamp, seconds.
        previous_s: f64,
    },
    /// A reading was malformed: a non-finite or out-of-range axis, a
    /// non-finite time stamp, a short HID report.
    #[error("malformed teleoperation input: {0}")]
    Malformed(String),
    /// A configuration value is unusable.
    #[error("invalid teleoperation configuration: {0}")]
    Config(String),
}
