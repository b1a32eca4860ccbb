//! Vocabulary types of the nti toolkit for learned, low-contact robotic
//! nasotracheal intubation (and any other tube or endoscope insertion).
//!
//! Every crate of nti speaks these types, so that a lab can take one crate
//! without the others and still exchange data with them. There is no logic
//! here beyond conversions and the arithmetic users need.
//!
//! Units are SI and part of every field name: metres (`_m`), radians
//! (`_rad`), newtons (`_n`), seconds (`_s`). Poses live in the x-z plane of
//! the robot base frame; `theta_rad` is the rotation about the base y axis
//! (right-handed, so a positive angle turns +z towards +x).
//!
//! ```
//! use nti_core::{Channel, Force3, IncrementLimits, PlanarPose, PoseIncrement, ProsthesisSample};
//!
//! // Compose a clamped policy increment onto the current end-effector pose.
//! let pose = PlanarPose::new(0.50, 0.30, 0.0);
//! let limits = IncrementLimits::default(); // 3 mm and 1.5 deg per step
//! let step = PoseIncrement::new(0.010, -0.001, 0.0).clamped(&limits);
//! assert_eq!(step.dx_m, 0.003);
//! let next = pose.compose(&step);
//! assert!((next.x_m - 0.503).abs() < 1e-12);
//!
//! // Forces and prosthesis channels.
//! let f = Force3::new(3.0, 0.0, 4.0);
//! assert_eq!(f.norm_n(), 5.0);
//! let mut sample = ProsthesisSample::zero();
//! sample[Channel::F2] = 1.8;
//! assert_eq!(sample.max_abs_n(), 1.8);
//! assert_eq!("F2".parse::<Channel>().unwrap(), Channel::F2);
//! ```

use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::{Add, Index, IndexMut, Mul, Neg, Sub};
use std::str::FromStr;

/// Errors of the vocabulary crate.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CoreError {
    /// A string did not name one of the five prosthesis channels.
    #[error("unknown prosthesis channel '{0}': expected one of Fx, Fy, Fz, F1, F2")]
    UnknownChannel(String),
    /// A value that must be finite was NaN or infinite.
    #[error("{what} is not finite ({value})")]
    NotFinite {
        /// Which quantity was not finite.
        what: &'static str,
        /// The offending value.
        value: f64,
    },
}

/// A pose of the end effector restricted to the x-z plane of the robot base
/// frame, as the paper's teleoperation and policy use it.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PlanarPose {
    /// Position along the base x axis, metres.
    pub x_m: f64,
    /// Position along the base z axis (up), metres.
    pub z_m: f64,
    /// Rotation about the base y axis, radians.
    pub theta_rad: f64,
}

impl PlanarPose {
    /// A pose from its three coordinates (metres, metres, radians).
    pub const fn new(x_m: f64, z_m: f64, theta_rad: f64) -> Self {
        Self {
            x_m,
            z_m,
            theta_rad,
        }
    }

    /// The pose after applying `increment`. Increments are expressed in the
    /// base frame (as the paper's handle and policy command them), so
    /// composition is component-wise addition.
    pub fn compose(&self, increment: &PoseIncrement) -> Self {
        Self {
            x_m: self.x_m + increment.dx_m,
            z_m: self.z_m + increment.dz_m,
            theta_rad: self.theta_rad + increment.dtheta_rad,
        }
    }

    /// The increment that takes `self` to `target`
    /// (`self.compose(&self.increment_to(target)) == target` up to rounding).
    pub fn increment_to(&self, target: &PlanarPose) -> PoseIncrement {
        PoseIncrement {
            dx_m: target.x_m - self.x_m,
            dz_m: target.z_m - self.z_m,
            dtheta_rad: target.theta_rad - self.theta_rad,
        }
    }

    /// The pose as `[x_m, z_m, theta_rad]`, the order used in datasets and
    /// policy state vectors.
    pub const fn to_array(&self) -> [f64; 3] {
        [self.x_m, self.z_m, self.theta_rad]
    }

    /// A pose from `[x_m, z_m, theta_rad]`.
    pub const fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }

    /// Whether all three coordinates are finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// A change of [`PlanarPose`] per control step, in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseIncrement {
    /// Change along the base x axis, metres.
    pub dx_m: f64,
    /// Change along the base z axis, metres.
    pub dz_m: f64,
    /// Change of rotation about the base y axis, radians.
    pub dtheta_rad: f64,
}

impl PoseIncrement {
    /// The zero increment: hold the pose.
    pub const ZERO: Self = Self::new(0.0, 0.0, 0.0);

    /// An increment from its three components (metres, metres, radians).
    pub const fn new(dx_m: f64, dz_m: f64, dtheta_rad: f64) -> Self {
        Self {
            dx_m,
            dz_m,
            dtheta_rad,
        }
    }

    /// Each component clamped independently to `±limits`; NaN components
    /// become zero (a NaN must never reach a robot).
    pub fn clamped(&self, limits: &IncrementLimits) -> Self {
        fn clamp(v: f64, max: f64) -> f64 {
            if v.is_nan() {
                0.0
            } else {
                v.clamp(-max.abs(), max.abs())
            }
        }
        Self {
            dx_m: clamp(self.dx_m, limits.max_translation_m),
            dz_m: clamp(self.dz_m, limits.max_translation_m),
            dtheta_rad: clamp(self.dtheta_rad, limits.max_rotation_rad),
        }
    }

    /// Whether every component lies within `±limits` (inclusive).
    pub fn within(&self, limits: &IncrementLimits) -> bool {
        self.dx_m.abs() <= limits.max_translation_m
            && self.dz_m.abs() <= limits.max_translation_m
            && self.dtheta_rad.abs() <= limits.max_rotation_rad
    }

    /// Every component multiplied by `factor` (for example a rate in
    /// per-second units times a step duration).
    pub fn scaled(&self, factor: f64) -> Self {
        Self::new(
            self.dx_m * factor,
            self.dz_m * factor,
            self.dtheta_rad * factor,
        )
    }

    /// The increment as `[dx_m, dz_m, dtheta_rad]`, the order of the `action`
    /// feature in datasets and policies.
    pub const fn to_array(&self) -> [f64; 3] {
        [self.dx_m, self.dz_m, self.dtheta_rad]
    }

    /// An increment from `[dx_m, dz_m, dtheta_rad]`.
    pub const fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }

    /// Whether all three components are finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

impl Add for PoseIncrement {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(
            self.dx_m + o.dx_m,
            self.dz_m + o.dz_m,
            self.dtheta_rad + o.dtheta_rad,
        )
    }
}

impl Neg for PoseIncrement {
    type Output = Self;
    fn neg(self) -> Self {
        self.scaled(-1.0)
    }
}

/// Per-step bounds on a [`PoseIncrement`], applied per component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IncrementLimits {
    /// Largest |dx| and |dz| per step, metres.
    pub max_translation_m: f64,
    /// Largest |dθ| per step, radians.
    pub max_rotation_rad: f64,
}

impl Default for IncrementLimits {
    /// The phantom's default control limits: 3 mm and 1.5° per step.
    fn default() -> Self {
        Self {
            max_translation_m: 0.003,
            max_rotation_rad: 1.5_f64.to_radians(),
        }
    }
}

/// A 3-D force, newtons, in a frame stated by whoever hands it out.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Force3 {
    /// Component along x, newtons.
    pub x_n: f64,
    /// Component along y, newtons.
    pub y_n: f64,
    /// Component along z, newtons.
    pub z_n: f64,
}

impl Force3 {
    /// The zero force.
    pub const ZERO: Self = Self::new(0.0, 0.0, 0.0);

    /// A force from its components, newtons.
    pub const fn new(x_n: f64, y_n: f64, z_n: f64) -> Self {
        Self { x_n, y_n, z_n }
    }

    /// The magnitude, newtons.
    pub fn norm_n(&self) -> f64 {
        (self.x_n * self.x_n + self.y_n * self.y_n + self.z_n * self.z_n).sqrt()
    }

    /// The components as `[x_n, y_n, z_n]`.
    pub const fn to_array(&self) -> [f64; 3] {
        [self.x_n, self.y_n, self.z_n]
    }

    /// A force from `[x_n, y_n, z_n]`.
    pub const fn from_array(a: [f64; 3]) -> Self {
        Self::new(a[0], a[1], a[2])
    }

    /// Whether all three components are finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

impl Add for Force3 {
    type Output = Self;
    fn add(self, o: Self) -> Self {
        Self::new(self.x_n + o.x_n, self.y_n + o.y_n, self.z_n + o.z_n)
    }
}

impl Sub for Force3 {
    type Output = Self;
    fn sub(self, o: Self) -> Self {
        Self::new(self.x_n - o.x_n, self.y_n - o.y_n, self.z_n - o.z_n)
    }
}

impl Neg for Force3 {
    type Output = Self;
    fn neg(self) -> Self {
        Self::new(-self.x_n, -self.y_n, -self.z_n)
    }
}

impl Mul<f64> for Force3 {
    type Output = Self;
    fn mul(self, k: f64) -> Self {
        Self::new(self.x_n * k, self.y_n * k, self.z_n * k)
    }
}

/// A value with the monotonic time at which it was measured or commanded.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Stamped<T> {
    /// Monotonic time, seconds (the origin is the source's, e.g. episode start).
    pub time_s: f64,
    /// The stamped value.
    pub value: T,
}

impl<T> Stamped<T> {
    /// Stamp `value` with `time_s`.
    pub const fn new(time_s: f64, value: T) -> Self {
        Self { time_s, value }
    }

    /// Transform the value, keeping the stamp.
    pub fn map<U>(self, f: impl FnOnce(T) -> U) -> Stamped<U> {
        Stamped::new(self.time_s, f(self.value))
    }
}

/// The five channels of the force-sensing nasal prosthesis.
///
/// `Fx`, `Fy`, `Fz`: the 3-D sensor at the nostril (x along the nasal axis,
/// y lateral, z vertical). `F1`: the 1-D sensor in the nasal-cavity roof near
/// the sphenoid. `F2`: the 1-D sensor in the posterior pharyngeal wall.
/// They are for filtering and evaluation only, never a model input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum Channel {
    /// Nostril sensor, along the nasal axis.
    Fx,
    /// Nostril sensor, lateral.
    Fy,
    /// Nostril sensor, vertical.
    Fz,
    /// Nasal-cavity roof near the sphenoid.
    F1,
    /// Posterior pharyngeal wall.
    F2,
}

impl Channel {
    /// All five channels in the paper's (Table I) order.
    pub const ALL: [Channel; 5] = [
        Channel::Fx,
        Channel::Fy,
        Channel::Fz,
        Channel::F1,
        Channel::F2,
    ];

    /// The channel's name as printed in the paper and in CSV headers.
    pub const fn name(self) -> &'static str {
        match self {
            Channel::Fx => "Fx",
            Channel::Fy => "Fy",
            Channel::Fz => "Fz",
            Channel::F1 => "F1",
            Channel::F2 => "F2",
        }
    }

    /// The channel's position in [`Channel::ALL`] (0..5).
    pub const fn index(self) -> usize {
        self as usize
    }
}

impl fmt::Display for Channel {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Channel {
    type Err = CoreError;
    /// Parses a channel name, ignoring ASCII case and surrounding space.
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let t = s.trim();
        Channel::ALL
            .into_iter()
            .find(|c| c.name().eq_ignore_ascii_case(t))
            .ok_or_else(|| CoreError::UnknownChannel(s.to_string()))
    }
}

/// One reading of the five prosthesis channels, newtons, indexed by
/// [`Channel`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct ProsthesisSample {
    /// Forces in [`Channel::ALL`] order, newtons.
    pub forces_n: [f64; 5],
}

impl ProsthesisSample {
    /// All channels zero.
    pub const fn zero() -> Self {
        Self { forces_n: [0.0; 5] }
    }

    /// A sample from forces in [`Channel::ALL`] order, newtons.
    pub const fn new(forces_n: [f64; 5]) -> Self {
        Self { forces_n }
    }

    /// The largest |F| over the five channels, newtons.
    pub fn max_abs_n(&self) -> f64 {
        self.forces_n.iter().fold(0.0_f64, |m, f| m.max(f.abs()))
    }

    /// The first channel whose value is not finite, if any.
    pub fn first_non_finite(&self) -> Option<Channel> {
        Channel::ALL.into_iter().find(|c| !self[*c].is_finite())
    }

    /// Channels paired with their values, in [`Channel::ALL`] order.
    pub fn iter(&self) -> impl Iterator<Item = (Channel, f64)> + '_ {
        Channel::ALL.into_iter().map(move |c| (c, self[c]))
    }
}

impl Index<Channel> for ProsthesisSample {
    type Output = f64;
    fn index(&self, c: Channel) -> &f64 {
        &self.forces_n[c.index()]
    }
}

impl IndexMut<Channel> for ProsthesisSample {
    fn index_mut(&mut self, c: Channel) -> &mut f64 {
        &mut self.forces_n[c.index()]
    }
}

/// Check that `value` is finite, naming it in the error otherwise.
pub fn ensure_finite(what: &'static str, value: f64) -> Result<f64, CoreError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(CoreError::NotFinite { what, value })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn compose_then_increment_to_round_trips() {
        let a = PlanarPose::new(0.4, 0.2, 0.1);
        let b = PlanarPose::new(0.41, 0.18, -0.05);
        let back = a.compose(&a.increment_to(&b));
        assert!((back.x_m - b.x_m).abs() < 1e-15);
        assert!((back.z_m - b.z_m).abs() < 1e-15);
        assert!((back.theta_rad - b.theta_rad).abs() < 1e-15);
    }

    #[test]
    fn clamp_is_per_component_and_symmetric() {
        let l = IncrementLimits {
            max_translation_m: 0.002,
            max_rotation_rad: 0.01,
        };
        let c = PoseIncrement::new(-0.01, 0.001, 0.5).clamped(&l);
        assert_eq!(c, PoseIncrement::new(-0.002, 0.001, 0.01));
        assert!(c.within(&l));
        assert!(!PoseIncrement::new(0.0021, 0.0, 0.0).within(&l));
    }

    #[test]
    fn clamp_turns_nan_into_zero() {
        let c = PoseIncrement::new(f64::NAN, 0.001, f64::NAN).clamped(&IncrementLimits::default());
        assert_eq!(c, PoseIncrement::new(0.0, 0.001, 0.0));
    }

    #[test]
    fn default_limits_are_three_mm_and_one_and_a_half_degrees() {
        let l = IncrementLimits::default();
        assert_eq!(l.max_translation_m, 0.003);
        assert!((l.max_rotation_rad - std::f64::consts::PI * 1.5 / 180.0).abs() < 1e-15);
    }

    #[test]
    fn force_arithmetic() {
        let a = Force3::new(1.0, 2.0, 2.0);
        assert_eq!(a.norm_n(), 3.0);
        assert_eq!(a + (-a), Force3::ZERO);
        assert_eq!(a - a * 2.0, -a);
    }

    #[test]
    fn channel_names_parse_and_order() {
        for (i, c) in Channel::ALL.into_iter().enumerate() {
            assert_eq!(c.index(), i);
            assert_eq!(c.name().parse::<Channel>().unwrap(), c);
            assert_eq!(c.name().to_lowercase().parse::<Channel>().unwrap(), c);
        }
        assert_eq!(
            "F3".parse::<Channel>(),
            Err(CoreError::UnknownChannel("F3".into()))
        );
    }

    #[test]
    fn prosthesis_sample_indexing_and_faults() {
        let mut s = ProsthesisSample::zero();
        s[Channel::Fz] = -2.5;
        assert_eq!(s.forces_n[2], -2.5);
        assert_eq!(s.max_abs_n(), 2.5);
        assert_eq!(s.first_non_finite(), None);
        s[Channel::F1] = f64::NAN;
        assert_eq!(s.first_non_finite(), Some(Channel::F1));
    }

    #[test]
    fn serde_round_trip_keeps_units_in_names() {
        let p = PlanarPose::new(0.1, 0.2, 0.3);
        let j = serde_json::to_string(&p).unwrap();
        assert_eq!(j, r#"{"x_m":0.1,"z_m":0.2,"theta_rad":0.3}"#);
        let s = Stamped::new(1.5, Force3::new(1.0, 0.0, 0.0));
        let back: Stamped<Force3> =
            serde_json::from_str(&serde_json::to_string(&s).unwrap()).unwrap();
        assert_eq!(back, s);
        let c: Channel = serde_json::from_str("\"F2\"").unwrap();
        assert_eq!(c, Channel::F2);
    }

    #[test]
    fn ensure_finite_names_the_quantity() {
        assert_eq!(ensure_finite("x", 1.0), Ok(1.0));
        let e = ensure_finite("force", f64::INFINITY).unwrap_err();
        assert!(e.to_string().contains("force"));
    }
}
