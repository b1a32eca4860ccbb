//! A physics phantom of the nasal airway with an elastic tube, force sensors,
//! a rendered camera and scripted operators: the hardware-free default of nti.
//!
//! With it, collect → filter → train → intubate → evaluate runs on any
//! machine without the lab's robot, prosthesis, camera or handle. It is
//! judged on physical plausibility, not looks:
//!
//! * [`airway`] — the sagittal lumen (phantom frame: origin at the nostril,
//!   +x posterior, +z up): nostril ring (soft, narrower than the tube), nasal
//!   passage with F1 in the roof, the nasopharyngeal bend with F2 on its
//!   posterior wall, the pharynx, and the fork into trachea (anterior) and a
//!   collapsed, soft oesophagus (posterior), as wall polylines with materials.
//! * [`rod`] — the tube as a 2-D discrete elastic rod (5 mm segments,
//!   inextensible by construction, Magill preform, clamped in position and
//!   angle at the gripper), solved quasi-statically at every physics sub-step
//!   by damped Newton on bending + penalty contact + lagged, regularised
//!   Coulomb friction; a solve that does not converge is an error.
//! * [`phantom`] — the bench: per-episode randomisation, the gripper's
//!   first-order lag behind a clamped [`nti_core::PoseIncrement`] per 10 Hz
//!   control step, 10 physics sub-steps (the 100 Hz prosthesis rate), the
//!   five prosthesis channels, the end-effector force with noise and drift.
//! * [`render`] — Camera 1 (640×480): clutter, nose, white occluding box,
//!   gripper, a transparent tube with a blue line and highlights, and the
//!   ground-truth mask; plus [`render::schematic`] pictures for people.
//! * [`operator`] — scripted `experienced`, `doctor` and `novice` operators.
//! * [`episode`] — [`run_episode`]: operator → phantom → outcome (success,
//!   [`FailureMode`], nti-forces metrics and assessment) + recorded steps.
//! * [`devices`] — `Arm`, `ForceSource`, `FrameSource`, `TeleopDevice` on a
//!   shared phantom (`Rc<RefCell<Phantom>>`); every `Arm::command` advances
//!   one control period.
//!
//! ```
//! use nti_sim::{run_episode, EpisodeOptions, OperatorKind, PhantomConfig, ScriptedOperator};
//!
//! let config = PhantomConfig::default();
//! let mut operator = ScriptedOperator::new(OperatorKind::Doctor, 4);
//! let options = EpisodeOptions { render: false, ..EpisodeOptions::default() };
//! let record = run_episode(&config, 4, &mut operator, &options)?;
//! assert!(record.outcome.success);
//! // The nostril sensor is never silent: the ring is narrower than the tube.
//! assert!(record.outcome.metrics.channel(nti_core::Channel::Fx).peak_n > 0.1);
//! // One observation per 100 ms control step, 10 prosthesis samples per step.
//! assert_eq!(record.samples.len(), 1 + 10 * record.steps.len());
//! # Ok::<(), nti_sim::SimError>(())
//! ```
//!
//! # Calibration (the values in `Default`, and why)
//!
//! Starting from PHANTOM.md's anatomy and tube data, these were tuned
//! together (measured with `cargo run --release -p nti-sim --example
//! sim_stats`, seeds 1–50, no rendering) so that the experienced operator
//! lands near Table I's experienced-teleoperation row:
//!
//! * Tube: EI = 0.005 N·m² (the low end of 0.005–0.01: PVC at body
//!   temperature), ±20 % per episode; 0.0065 raised F2 to 2.7 N and its
//!   ln(1 + I) to 0.5. Magill preform R = 150 mm over the distal 130 mm;
//!   shorter preforms (100–115 mm) were faster (11.1–11.7 s) but left the
//!   nasal roof unloaded (F1 0.1–0.4 N); R = 120 mm was slower. The gripper
//!   holds the tube 255 mm from the tip, so the free length shrinks from
//!   about 250 mm to the 12 mm guard in front of the face.
//! * Trachea: leans 30° anteriorly below the fork
//!   ([`AirwayConfig::trachea_tilt_rad`], eased in over 20 mm), as the
//!   larynx and trachea lie in front of the oesophagus. With a vertical
//!   trachea the Magill tip jammed on its anterior wall: the last 25 mm took
//!   4–5 s and bowed the tube into the roof and the posterior wall (F1 3 N,
//!   F2 4 N, ln(1 + I) ≈ 1, so 10 % of demonstrations passed the filter);
//!   at 20° F1/F2 fell to 1.4/2.3 N, at 30° to 1.1/2.2 N with 10 s (both
//!   with the earlier, slipperier nostril).
//! * Nostril: ring half-width 4.2 mm (tube radius 4.5 mm), silicone at
//!   2·10⁵ N/m² per metre of tube, and its own friction coefficient
//!   ([`ContactConfig::nostril_friction_coefficient`] = 0.5, silicone grips
//!   PVC; it follows the episode's lubrication draw). Fx is that friction,
//!   μ times the ring's squeeze; raising the squeeze instead (4.5–6·10⁵ at
//!   μ = 0.25) raised Fz as much as Fx. Fx does not reach the paper's 2 N
//!   on average because the long, curved outside tube pushes only about
//!   0.4–0.6 N before it bows: more ring friction makes the first 30–50 mm
//!   creep at 5–7 mm/s (μ = 0.6: Fx 1.8 N but 12.9 s; a 6·10⁵ ring at μ = 0.25: 16 s
//!   and 40 % timeouts). The soft ring runs on through the vestibule until the
//!   lumen is wider than the tube.
//! * Walls: rigid 2·10⁷ N/m² (penetration ≈ 10 µm at 1 N), oesophagus
//!   4·10⁵ (1·10⁵ let posterior tips into the oesophagus but gave solver
//!   failures in 12–14 % of episodes). Stiffness changes are blended over
//!   ±3 mm so contact energy stays continuous. μ = 0.2–0.3 (lubricated),
//!   stick slip ε = 0.1 mm (pseudo-Huber law).
//! * Nasal half-width 6.0 mm (PHANTOM.md's 5.5–6; 5.5 changed nothing
//!   measurable), bend radius 40 mm with half-width 11.5 mm (45 mm moved F2
//!   to 5.4 N with the vertical trachea: the tip struck the posterior wall
//!   head-on).
//! * Nostril sensor: Fy = c |(Fx, Fz)| with c drawn in 0.45–0.75 per episode.
//! * Operators ([`operator::OperatorKind::profile`], experienced / doctor /
//!   novice): feed 36 / 50 / 24 mm/s (the 3 mm per 100 ms step limit caps
//!   every operator at 30 mm/s, so no one beats about 9 s), push lead
//!   8 / 8 / 15 mm, comfort level 2.8 / 2.5 / 5 N. They *flex* (turn the
//!   wrist so the tube inside rotates towards the nasal floor) while F1 or
//!   F2 reads above 1.6 / 1.4 / 3.5 N, up to 10 / 10 / 6°: measured at an F1
//!   peak, +8° takes 0.5 N off F1 and puts 0.6 N on Fz. The careful two also
//!   turn the wrist against Fz (4°/(N·s)) to keep the tube centred in the
//!   ring; without it Fz (2.0 N) exceeded Fx (1.4 N). All aim the tip at the
//!   nostril while it is outside (without it the novice's wrist drift left
//!   the tip on the face in a third of the seeds). The novice's lead was 30
//!   mm: with the silicone friction that bowed the tube until the tip dug
//!   into the ring floor (5 % success). A stuck tube still raises the
//!   comfort level by 20 %/s (up to +60 %) and makes the operator rock the
//!   wrist (4 / 3 / 6°).
//! * Solver: kink minima accepted up to 0.05 N·m (see [`rod`]).
//!
//! Measured over seeds 1–50 (no rendering; means over the successes; kept:
//! successes that pass the paper's 70 % training filter):
//!
//! | operator | success | time s | peak Fx / Fy / Fz / F1 / F2 N | ln(1+I) Fx / Fy / Fz / F1 / F2 | kept |
//! |---|---|---|---|---|---|
//! | experienced | 0.98 | 11.9 | 1.68 / 1.14 / 1.47 / 1.16 / 2.29 | 0.07 / 0.00 / 0.03 / 0.02 / 0.21 | 0.74 |
//! | doctor | 0.98 | 11.7 | 1.67 / 1.10 / 1.37 / 1.15 / 2.29 | 0.07 / 0.00 / 0.01 / 0.03 / 0.23 | 0.76 |
//! | novice | 0.54 | 16.3 | 2.00 / 2.38 / 3.45 / 1.25 / 2.33 | 0.12 / 0.47 / 1.11 / 0.01 / 0.21 | 0.04 |
//! | paper, experienced teleoperation | 1.00 | 9.87 | 2.14 / 1.12 / 1.36 / 1.97 / 2.28 | 0.30 / 0.00 / 0.04 / 0.08 / 0.33 | |
//!
//! # Where the phantom departs from PHANTOM.md: the wrist cannot steer the tip
//!
//! PHANTOM.md expects the operator to keep the tip out of the oesophagus by
//! flexing it anteriorly with the wrist (rotation about y). With the
//! specified tube in the specified airway this does not happen, and the
//! cause is the tube, not the nasal passage: the tube (EI 0.005 N·m², a 50°
//! preform over its distal 130 mm) must turn 90° through the nasopharyngeal
//! bend, is straighter than the bend, and so rides the posterior pharyngeal
//! wall down to the fork. Holding the outside tube turned by ±7° about the
//! nostril moves the tip 10 mm above the fork by at most 0.4 mm, and the
//! same is true with the nasal passage opened to 14 mm half-width and a
//! loose nostril, where nothing holds the tube's direction before the bend
//! (seeds 1–6, flex and centring switched off; the test
//! `the_posterior_wall_not_the_wrist_sets_the_tip_path_at_the_fork`). A
//! wrist moment is also far too small to lift the tube off that wall: about
//! EI·Δθ/L ≈ 0.01 N·m against the 1–2 N with which the bend presses it there.
//! A real tube is steered into the trachea by turning it about its own axis
//! (which turns the plane of its preform), by a directional-tip tube or by
//! the patient's head position; none of these is a motion in the x-z plane,
//! so the 2-D, 3-DoF phantom has no steering of the tip, and the wrist's
//! effect is on the forces (it moves load between F1, Fz and the ring).
//!
//! Which branch a tip takes is therefore set by the anatomy: the tip arrives
//! 1–5 mm behind the pharynx centreline, and with the default septum apex
//! 3.5 mm behind it the apex's cap deflects every tip into the trachea, so
//! the presets show no oesophageal failures. Where the apex lies anterior of
//! the tip's path and the oesophageal inlet is open
//! ([`AirwayConfig::septum_offset_m`] = −1 mm, `oesophagus_half_width_m` =
//! 4.5 mm), the wall-riding tip goes down the oesophagus and the episode
//! ends with [`FailureMode::Oesophagus`] (the test
//! `a_wall_riding_tip_goes_down_an_oesophagus_that_opens_behind_it`). Between
//! these (apex at +1 to +2 mm) the tip jams on the cap and the episode ends
//! in a timeout or a force abort, so a mixed default was not adopted.
#![deny(missing_docs)]

pub mod airway;
pub mod contact;
pub mod devices;
pub mod episode;
pub mod operator;
pub mod phantom;
pub mod render;
pub mod rod;

pub use airway::{Airway, AirwayConfig, Region};
pub use contact::{ContactConfig, WallKind};
pub use devices::{
    share, PhantomArm, PhantomCamera, PhantomForceSensor, ScriptedTeleop, SharedPhantom,
};
pub use episode::{
    run_episode, termination, EpisodeOptions, EpisodeRecord, FailureMode, Outcome, StepObservation,
};
pub use operator::{Controller, OperatorKind, OperatorProfile, ScriptedOperator};
pub use phantom::{
    ControlConfig, EpisodeParams, Phantom, PhantomConfig, PhantomMount, PrivilegedState,
    RandomisationConfig, SensorConfig, TrueForces,
};
pub use render::{Camera, CameraConfig};
pub use rod::{Contact, Rod, SolveReport, SolverConfig, TubeConfig};

/// Errors of nti-sim.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The quasi-static rod solver did not reach equilibrium.
    #[error("rod solver did not converge after {iterations} iterations (residual {residual_nm:.3e} N·m)")]
    SolverDiverged {
        /// Iterations used.
        iterations: usize,
        /// Largest generalised force left, N·m.
        residual_nm: f64,
    },
    /// The physics stopped earlier with this error and cannot go on.
    #[error("the phantom halted after an earlier error: {0}")]
    Halted(String),
    /// A configuration value is out of range.
    #[error("invalid phantom configuration: {0}")]
    Config(String),
}
