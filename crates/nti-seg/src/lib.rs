//! Tube segmentation and tracking (work in progress).
#![deny(missing_docs)]

pub mod source;
pub use source::FrameSource;

/// Errors of nti-seg.
#[derive(Debug, thiserror::Error)]
pub enum SegError {
    /// A frame source could not deliver a frame.
    #[error("frame source: {0}")]
    Source(String),
}
