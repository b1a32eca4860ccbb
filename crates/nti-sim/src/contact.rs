//! What the walls are made of and how the tube touches them: the
//! [`WallKind`] of every wall segment (its material and the sensor it
//! belongs to) and the [`ContactConfig`] that gives each kind its penalty
//! stiffness and friction. The airway builds its walls with these settings
//! and the rod solver applies them; neither module depends on the other for
//! them.

use serde::{Deserialize, Serialize};

/// What a wall segment is made of and which sensor, if any, it belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum WallKind {
    /// The face around the nostril (skin over bone); not sensed.
    Face,
    /// The nostril ring (soft silicone, Shore 30A); carries the 3-D sensor.
    Nostril,
    /// Rigid printed wall, not sensed.
    Rigid,
    /// Nasal-cavity roof near the sphenoid: the 1-D sensor F1 (rigid).
    Sphenoid,
    /// Posterior pharyngeal wall on the outside of the bend: the 1-D sensor F2 (rigid).
    PosteriorPharynx,
    /// The collapsed oesophagus (soft).
    Oesophagus,
}

/// Contact and friction parameters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContactConfig {
    /// Penalty stiffness of rigid printed walls per metre of tube, N/m².
    pub rigid_stiffness_n_per_m2: f64,
    /// Penalty stiffness of the soft silicone nostril per metre of tube, N/m².
    pub nostril_stiffness_n_per_m2: f64,
    /// Penalty stiffness of the collapsed oesophagus per metre of tube, N/m².
    pub oesophagus_stiffness_n_per_m2: f64,
    /// Penalty stiffness of the face (skin) per metre of tube, N/m².
    pub face_stiffness_n_per_m2: f64,
    /// Coulomb friction coefficient of the lubricated tube on the printed
    /// walls, the face and the oesophagus.
    pub friction_coefficient: f64,
    /// Coulomb friction coefficient of the tube in the soft silicone nostril
    /// ring (silicone grips PVC more than the printed resin does).
    pub nostril_friction_coefficient: f64,
    /// Slip below which friction acts as a stiff spring (stick), metres.
    pub stick_slip_m: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            rigid_stiffness_n_per_m2: 2.0e7,
            nostril_stiffness_n_per_m2: 2.0e5,
            oesophagus_stiffness_n_per_m2: 4.0e5,
            face_stiffness_n_per_m2: 2.0e6,
            friction_coefficient: 0.25,
            nostril_friction_coefficient: 0.5,
            stick_slip_m: 1.0e-4,
        }
    }
}

impl ContactConfig {
    /// Friction coefficient against a wall of `kind`.
    pub fn friction_for(&self, kind: WallKind) -> f64 {
        match kind {
            WallKind::Nostril => self.nostril_friction_coefficient,
            _ => self.friction_coefficient,
        }
    }

    /// Stiffness per metre of tube for a wall of `kind`, N/m².
    pub fn stiffness_for(&self, kind: WallKind) -> f64 {
        match kind {
            WallKind::Nostril => self.nostril_stiffness_n_per_m2,
            WallKind::Oesophagus => self.oesophagus_stiffness_n_per_m2,
            WallKind::Face => self.face_stiffness_n_per_m2,
            WallKind::Rigid | WallKind::Sphenoid | WallKind::PosteriorPharynx => {
                self.rigid_stiffness_n_per_m2
            }
        }
    }
}
