//! Contact-force metrics, safety assessment and force sources (work in progress).
#![deny(missing_docs)]

pub mod source;
pub use source::ForceSource;

/// Errors of nti-forces.
#[derive(Debug, thiserror::Error)]
pub enum ForceError {
    /// A force source could not deliver a sample.
    #[error("force source: {0}")]
    Source(String),
}
