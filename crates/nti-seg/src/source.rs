//! Where camera frames come from: the [`FrameSource`] trait.

use crate::SegError;
use image::RgbImage;
use nti_core::Stamped;

/// A camera: anything that hands out RGB frames stamped with monotonic time.
pub trait FrameSource {
    /// The next frame, stamped in seconds. `Ok(None)` means the source is
    /// exhausted (the end of an image sequence); live cameras never return it.
    fn next_frame(&mut self) -> Result<Option<Stamped<RgbImage>>, SegError>;
}
