//! nti: learned, low-contact robotic nasotracheal intubation.
//!
//! The umbrella crate re-exports every crate of the toolkit under one name.
#![deny(missing_docs)]

pub use nti_core as core;
pub use nti_data as data;
pub use nti_forces as forces;
pub use nti_iiwa as iiwa;
pub use nti_policy as policy;
pub use nti_seg as seg;
pub use nti_sim as sim;
pub use nti_teleop as teleop;

pub mod perception;
pub mod safety_layer;
