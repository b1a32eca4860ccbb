//! [`IncrementMapper`]: device axes to a clamped [`PoseIncrement`] per step.
//!
//! For each output axis (x, z, θ) the mapper takes one device axis `v`
//! (optionally inverted) and computes, in order:
//!
//! 1. dead-zone with rescaling, so the output starts from zero at the edge
//!    of the zone: `u = sign(v) · max(|v| − d, 0) / (1 − d)`;
//! 2. expo curve (the radio-control blend of linear and cubic; fine control
//!    near the centre, full speed at full deflection): `y = (1 − e) u + e u³`;
//! 3. scale: `y · speed · Δt` with the speed in mm/s (x, z) or deg/s (θ) and
//!    `Δt` the control step, converted to metres and radians;
//! 4. clamp to the per-step [`IncrementLimits`] (the robot's 3 mm / 1.5°).
//!
//! No motion at all is produced unless the dead-man button is held (where
//! one is configured), and none when the reading is stale, repeated,
//! malformed, or the device failed: the fault is reported beside the zero
//! increment. The mapper never substitutes the last good reading.

use crate::{DeviceInput, TeleopDevice, TeleopError};
use nti_core::{IncrementLimits, PoseIncrement};
use serde::{Deserialize, Serialize};

/// How one device axis drives a translation (x or z) of the end effector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TranslationAxis {
    /// Index of the device axis (0..6), `None` to leave this output still.
    pub device_axis: Option<usize>,
    /// Flip the sign of the device axis.
    pub invert: bool,
    /// Speed at full deflection, millimetres per second.
    pub speed_mm_s: f64,
}

/// How one device axis drives the rotation about y of the end effector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RotationAxis {
    /// Index of the device axis (0..6), `None` to leave this output still.
    pub device_axis: Option<usize>,
    /// Flip the sign of the device axis.
    pub invert: bool,
    /// Angular rate at full deflection, degrees per second.
    pub rate_deg_s: f64,
}

/// Configuration of an [`IncrementMapper`] (serde, so a lab keeps one file
/// per device).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MapperConfig {
    /// The x (posterior, along the nasal floor) translation.
    pub x: TranslationAxis,
    /// The z (up) translation.
    pub z: TranslationAxis,
    /// The rotation about y (tip flexion).
    pub theta: RotationAxis,
    /// Dead-zone as a fraction of full deflection, in `[0, 1)`.
    pub dead_zone: f64,
    /// Expo blend in `[0, 1]`: 0 linear, 1 purely cubic.
    pub expo: f64,
    /// Duration of one control step, seconds (the phantom and robot run
    /// at 10 Hz).
    pub step_s: f64,
    /// Per-step clamp of the increment.
    pub limits: IncrementLimits,
    /// Bit index of the dead-man button that must be held for any motion;
    /// `None` disables the dead-man check (scripted operators only).
    pub dead_man_button: Option<u32>,
    /// A reading older than this (mapper clock minus reading time) is
    /// stale, seconds.
    pub stale_after_s: f64,
}

impl Default for MapperConfig {
    /// x on axis 0, z on axis 1, θ on axis 2; 20 mm/s and 10 deg/s at full
    /// deflection, 10 Hz steps (2 mm and 1° per step, inside the default
    /// 3 mm / 1.5° limits), 10 % dead-zone, expo 0.3, dead-man on button 0,
    /// readings stale after 0.25 s.
    fn default() -> Self {
        Self {
            x: TranslationAxis {
                device_axis: Some(0),
                invert: false,
                speed_mm_s: 20.0,
            },
            z: TranslationAxis {
                device_axis: Some(1),
                invert: false,
                speed_mm_s: 20.0,
            },
            theta: RotationAxis {
                device_axis: Some(2),
                invert: false,
                rate_deg_s: 10.0,
            },
            dead_zone: 0.1,
            expo: 0.3,
            step_s: 0.1,
            limits: IncrementLimits::default(),
            dead_man_button: Some(0),
            stale_after_s: 0.25,
        }
    }
}

impl MapperConfig {
    /// Check every field, naming the first unusable one.
    pub fn validate(&self) -> Result<(), TeleopError> {
        let bad = |what: String| Err(TeleopError::Config(what));
        if !(self.dead_zone >= 0.0 && self.dead_zone < 1.0) {
            return bad(format!("dead_zone {} not in [0, 1)", self.dead_zone));
        }
        if !(0.0..=1.0).contains(&self.expo) {
            return bad(format!("expo {} not in [0, 1]", self.expo));
        }
        if !(self.step_s.is_finite() && self.step_s > 0.0) {
            return bad(format!("step_s {} must be positive", self.step_s));
        }
        if !(self.stale_after_s.is_finite() && self.stale_after_s > 0.0) {
            return bad(format!(
                "stale_after_s {} must be positive",
                self.stale_after_s
            ));
        }
        for (name, axis, speed) in [
            ("x", self.x.device_axis, self.x.speed_mm_s),
            ("z", self.z.device_axis, self.z.speed_mm_s),
            ("theta", self.theta.device_axis, self.theta.rate_deg_s),
        ] {
            if let Some(a) = axis {
                if a >= 6 {
                    return bad(format!("{name}: device axis {a} out of 0..6"));
                }
            }
            if !(speed.is_finite() && speed >= 0.0) {
                return bad(format!("{name}: speed {speed} must be finite and >= 0"));
            }
        }
        if let Some(b) = self.dead_man_button {
            if b >= 32 {
                return bad(format!("dead_man_button {b} out of 0..32"));
            }
        }
        let l = &self.limits;
        let usable = |v: f64| v.is_finite() && v >= 0.0;
        if !usable(l.max_translation_m) || !usable(l.max_rotation_rad) {
            return bad(format!("limits {l:?} must be finite and >= 0"));
        }
        Ok(())
    }
}

/// What the mapper made of one reading.
#[derive(Debug, Clone, PartialEq)]
pub enum MapStatus {
    /// The dead-man button is held and at least one axis is outside the
    /// dead-zone.
    Moving,
    /// The dead-man button is held but every axis is inside the dead-zone.
    Idle,
    /// The dead-man button is released: no motion.
    DeadManReleased,
    /// The reading could not be used (device error, disconnect, stale,
    /// repeated or malformed input): no motion.
    Fault(TeleopError),
}

/// The increment for one control step and how it came about.
#[derive(Debug, Clone, PartialEq)]
pub struct MappedInput {
    /// The increment to command, already clamped; zero unless
    /// `status == Moving`.
    pub increment: PoseIncrement,
    /// Why the increment is what it is.
    pub status: MapStatus,
}

impl MappedInput {
    fn still(status: MapStatus) -> Self {
        Self {
            increment: PoseIncrement::ZERO,
            status,
        }
    }

    /// The fault, if the reading could not be used.
    pub fn fault(&self) -> Option<&TeleopError> {
        match &self.status {
            MapStatus::Fault(e) => Some(e),
            _ => None,
        }
    }
}

/// Maps device readings to per-step increments; see the module docs for the
/// chain of operations.
#[derive(Debug, Clone)]
pub struct IncrementMapper {
    config: MapperConfig,
    last_time_s: Option<f64>,
}

impl IncrementMapper {
    /// A mapper with a validated configuration.
    pub fn new(config: MapperConfig) -> Result<Self, TeleopError> {
        config.validate()?;
        Ok(Self {
            config,
            last_time_s: None,
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &MapperConfig {
        &self.config
    }

    /// Forget the previous reading's time stamp (after re-connecting a
    /// device whose clock restarted).
    pub fn reset(&mut self) {
        self.last_time_s = None;
    }

    /// The shaped value in `[-1, 1]` of one raw axis value: dead-zone with
    /// rescaling, then expo.
    pub fn shape(&self, v: f64) -> f64 {
        let d = self.config.dead_zone;
        let m = v.abs().min(1.0);
        if m <= d {
            return 0.0;
        }
        let u = (m - d) / (1.0 - d);
        let e = self.config.expo;
        ((1.0 - e) * u + e * u * u * u).copysign(v)
    }

    /// Poll `device` and map its reading, with `now_s` the mapper's
    /// monotonic clock (the device's time base). A device error becomes a
    /// [`MapStatus::Fault`] with zero motion.
    pub fn poll<D: TeleopDevice + ?Sized>(&mut self, device: &mut D, now_s: f64) -> MappedInput {
        match device.poll() {
            Ok(input) => self.map(&input, now_s),
            Err(e) => MappedInput::still(MapStatus::Fault(e)),
        }
    }

    /// Map one reading taken from the device, with `now_s` the mapper's
    /// monotonic clock in the device's time base.
    pub fn map(&mut self, input: &DeviceInput, now_s: f64) -> MappedInput {
        match self.check(input, now_s) {
            Err(e) => return MappedInput::still(MapStatus::Fault(e)),
            Ok(()) => self.last_time_s = Some(input.time_s),
        }
        if let Some(b) = self.config.dead_man_button {
            if input.buttons & (1u32 << b) == 0 {
                return MappedInput::still(MapStatus::DeadManReleased);
            }
        }
        let c = &self.config;
        let axis = |index: Option<usize>, invert: bool| -> f64 {
            match index {
                Some(i) => {
                    let v = self.shape(input.axes[i]);
                    if invert {
                        -v
                    } else {
                        v
                    }
                }
                None => 0.0,
            }
        };
        let x = axis(c.x.device_axis, c.x.invert);
        let z = axis(c.z.device_axis, c.z.invert);
        let t = axis(c.theta.device_axis, c.theta.invert);
        if x == 0.0 && z == 0.0 && t == 0.0 {
            return MappedInput::still(MapStatus::Idle);
        }
        let raw = PoseIncrement::new(
            x * c.x.speed_mm_s * 1e-3 * c.step_s,
            z * c.z.speed_mm_s * 1e-3 * c.step_s,
            t * c.theta.rate_deg_s.to_radians() * c.step_s,
        );
        MappedInput {
            increment: raw.clamped(&c.limits),
            status: MapStatus::Moving,
        }
    }

    fn check(&self, input: &DeviceInput, now_s: f64) -> Result<(), TeleopError> {
        if !input.time_s.is_finite() {
            return Err(TeleopError::Malformed(format!(
                "time stamp {} is not finite",
                input.time_s
            )));
        }
        for (i, a) in input.axes.iter().enumerate() {
            if !a.is_finite() || a.abs() > 1.0 + 1e-9 {
                return Err(TeleopError::Malformed(format!(
                    "axis {i} = {a} is not in [-1, 1]"
                )));
            }
        }
        let age_s = now_s - input.time_s;
        // A NaN age (now_s not finite) counts as stale.
        if age_s.is_nan() || age_s > self.config.stale_after_s {
            return Err(TeleopError::Stale {
                reading_time_s: input.time_s,
                now_s,
                age_s,
                limit_s: self.config.stale_after_s,
            });
        }
        if let Some(previous_s) = self.last_time_s {
            if input.time_s <= previous_s {
                return Err(TeleopError::Repeated {
                    time_s: input.time_s,
                    previous_s,
                });
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn input(time_s: f64, axes: [f64; 6], buttons: u32) -> DeviceInput {
        DeviceInput {
            time_s,
            axes,
            buttons,
        }
    }

    fn linear() -> MapperConfig {
        MapperConfig {
            expo: 0.0,
            dead_zone: 0.0,
            ..MapperConfig::default()
        }
    }

    #[test]
    fn dead_zone_gives_zero_inside_and_rescales_outside() {
        let m = IncrementMapper::new(MapperConfig {
            dead_zone: 0.2,
            expo: 0.0,
            ..MapperConfig::default()
        })
        .unwrap();
        assert_eq!(m.shape(0.2), 0.0);
        assert_eq!(m.shape(-0.15), 0.0);
        // Rescaled: 0.6 is halfway between the zone's edge and full deflection.
        assert!((m.shape(0.6) - 0.5).abs() < 1e-12);
        assert!((m.shape(-0.6) + 0.5).abs() < 1e-12);
        assert_eq!(m.shape(1.0), 1.0);
    }

    #[test]
    fn axis_inside_dead_zone_reports_idle_without_motion() {
        let mut m = IncrementMapper::new(MapperConfig::default()).unwrap();
        let out = m.map(&input(0.0, [0.05, -0.09, 0.0, 0.0, 0.0, 0.0], 1), 0.0);
        assert_eq!(out.status, MapStatus::Idle);
        assert_eq!(out.increment, PoseIncrement::ZERO);
    }

    #[test]
    fn expo_follows_the_linear_cubic_blend() {
        let m = IncrementMapper::new(MapperConfig {
            dead_zone: 0.0,
            expo: 0.5,
            ..MapperConfig::default()
        })
        .unwrap();
        // y = 0.5 * 0.5 + 0.5 * 0.125 = 0.3125
        assert!((m.shape(0.5) - 0.3125).abs() < 1e-12);
        assert!((m.shape(-0.5) + 0.3125).abs() < 1e-12);
        assert_eq!(m.shape(1.0), 1.0);
        // Fully cubic.
        let c = IncrementMapper::new(MapperConfig {
            dead_zone: 0.0,
            expo: 1.0,
            ..MapperConfig::default()
        })
        .unwrap();
        assert!((c.shape(0.2) - 0.008).abs() < 1e-12);
    }

    #[test]
    fn scale_converts_mm_per_s_and_deg_per_s_over_one_step() {
        let mut m = IncrementMapper::new(linear()).unwrap();
        let out = m.map(&input(0.0, [0.5, -1.0, 0.25, 0.0, 0.0, 0.0], 1), 0.0);
        assert_eq!(out.status, MapStatus::Moving);
        // 0.5 * 20 mm/s * 0.1 s = 1 mm; -20 mm/s * 0.1 s = -2 mm; 0.25 * 10 deg/s * 0.1 s = 0.25 deg.
        assert!((out.increment.dx_m - 0.001).abs() < 1e-15);
        assert!((out.increment.dz_m + 0.002).abs() < 1e-15);
        assert!((out.increment.dtheta_rad - 0.25_f64.to_radians()).abs() < 1e-15);
    }

    #[test]
    fn increments_are_clamped_to_the_per_step_limits() {
        let mut m = IncrementMapper::new(MapperConfig {
            x: TranslationAxis {
                device_axis: Some(0),
                invert: false,
                speed_mm_s: 100.0,
            },
            theta: RotationAxis {
                device_axis: Some(2),
                invert: true,
                rate_deg_s: 90.0,
            },
            ..linear()
        })
        .unwrap();
        let out = m.map(&input(0.0, [1.0, 0.0, 1.0, 0.0, 0.0, 0.0], 1), 0.0);
        // 10 mm and -9 deg asked for; 3 mm and -1.5 deg allowed.
        assert_eq!(out.increment.dx_m, 0.003);
        assert_eq!(out.increment.dtheta_rad, -1.5_f64.to_radians());
        assert!(out.increment.within(&IncrementLimits::default()));
    }

    #[test]
    fn no_motion_unless_the_dead_man_button_is_held() {
        let mut m = IncrementMapper::new(MapperConfig {
            dead_man_button: Some(3),
            ..linear()
        })
        .unwrap();
        let axes = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0];
        let released = m.map(&input(0.0, axes, 0b0111), 0.0);
        assert_eq!(released.status, MapStatus::DeadManReleased);
        assert_eq!(released.increment, PoseIncrement::ZERO);
        let held = m.map(&input(0.1, axes, 0b1000), 0.1);
        assert_eq!(held.status, MapStatus::Moving);
        assert!(held.increment.dx_m > 0.0);
    }

    #[test]
    fn stale_input_gives_zero_motion_and_a_stale_fault() {
        let mut m = IncrementMapper::new(linear()).unwrap();
        let axes = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert_eq!(m.map(&input(1.0, axes, 1), 1.1).status, MapStatus::Moving);
        let out = m.map(&input(1.2, axes, 1), 1.5);
        assert_eq!(out.increment, PoseIncrement::ZERO);
        match out.fault() {
            Some(TeleopError::Stale { age_s, limit_s, .. }) => {
                assert!((age_s - 0.3).abs() < 1e-12);
                assert_eq!(*limit_s, 0.25);
            }
            other => panic!("expected a stale fault, got {other:?}"),
        }
    }

    #[test]
    fn a_repeated_reading_is_not_replayed() {
        let mut m = IncrementMapper::new(linear()).unwrap();
        let r = input(2.0, [1.0, 0.0, 0.0, 0.0, 0.0, 0.0], 1);
        assert_eq!(m.map(&r, 2.0).status, MapStatus::Moving);
        let again = m.map(&r, 2.1);
        assert_eq!(again.increment, PoseIncrement::ZERO);
        assert_eq!(
            again.fault(),
            Some(&TeleopError::Repeated {
                time_s: 2.0,
                previous_s: 2.0
            })
        );
    }

    #[test]
    fn device_errors_become_faults_with_zero_motion() {
        struct Broken;
        impl TeleopDevice for Broken {
            fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
                Err(TeleopError::Disconnected("unplugged".into()))
            }
        }
        let mut m = IncrementMapper::new(linear()).unwrap();
        let out = m.poll(&mut Broken, 0.0);
        assert_eq!(out.increment, PoseIncrement::ZERO);
        assert_eq!(
            out.fault(),
            Some(&TeleopError::Disconnected("unplugged".into()))
        );
    }

    #[test]
    fn malformed_axes_are_faults() {
        let mut m = IncrementMapper::new(linear()).unwrap();
        let nan = m.map(&input(0.0, [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0], 1), 0.0);
        assert!(matches!(nan.fault(), Some(TeleopError::Malformed(s)) if s.contains("axis 0")));
        let big = m.map(&input(0.0, [0.0, 0.0, 0.0, 0.0, 1.5, 0.0], 1), 0.0);
        assert!(matches!(big.fault(), Some(TeleopError::Malformed(s)) if s.contains("axis 4")));
        assert_eq!(big.increment, PoseIncrement::ZERO);
    }

    #[test]
    fn axis_mapping_selects_and_inverts_device_axes() {
        let mut m = IncrementMapper::new(MapperConfig {
            x: TranslationAxis {
                device_axis: Some(5),
                invert: true,
                speed_mm_s: 10.0,
            },
            z: TranslationAxis {
                device_axis: None,
                invert: false,
                speed_mm_s: 10.0,
            },
            ..linear()
        })
        .unwrap();
        let out = m.map(&input(0.0, [0.0, 1.0, 0.0, 0.0, 0.0, 1.0], 1), 0.0);
        assert!((out.increment.dx_m + 0.001).abs() < 1e-15);
        assert_eq!(out.increment.dz_m, 0.0);
    }

    #[test]
    fn config_round_trips_through_json_and_fills_defaults() {
        let c = MapperConfig::default();
        let back: MapperConfig = serde_json::from_str(&serde_json::to_string(&c).unwrap()).unwrap();
        assert_eq!(back, c);
        let partial: MapperConfig = serde_json::from_str(r#"{"dead_zone": 0.2}"#).unwrap();
        assert_eq!(partial.dead_zone, 0.2);
        assert_eq!(partial.x, c.x);
    }

    #[test]
    fn invalid_configs_are_rejected_with_the_field_named() {
        let e = IncrementMapper::new(MapperConfig {
            dead_zone: 1.0,
            ..MapperConfig::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("dead_zone"));
        let mut c = MapperConfig::default();
        c.theta.device_axis = Some(6);
        assert!(IncrementMapper::new(c)
            .unwrap_err()
            .to_string()
            .contains("theta"));
    }
}
