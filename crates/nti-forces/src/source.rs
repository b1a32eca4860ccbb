//! Where prosthesis force samples come from: the [`ForceSource`] trait.

use crate::ForceError;
use nti_core::{ProsthesisSample, Stamped};

/// A source of prosthesis force samples: a force monitor, a replayed trace,
/// or the phantom's embedded sensors.
pub trait ForceSource {
    /// The next sample of the five channels, newtons, stamped with the
    /// source's monotonic time in seconds. `Ok(None)` means the source is
    /// exhausted (the end of a replayed trace); live sources never return it.
    fn read_sample(&mut self) -> Result<Option<Stamped<ProsthesisSample>>, ForceError>;
}
