//! Tube and catheter tracking in camera images, in pure Rust.
//!
//! nti-seg turns a camera frame into a [`TubeObservation`]: the ordered
//! centre-line path of a deformable linear object (an endotracheal tube, a
//! catheter, a cable), its length and width, a quadratic fit and the
//! curvature score of the RACCT paper (Sec. III-A). The pipeline is
//!
//! 1. a coarse mask from a [`CoarseSegmenter`] (the classical
//!    [`HsvSegmenter`] by default, or RepViT-SAM, `RepVitSamSegmenter`;
//!    [`Segmenter`] is either, chosen at run time by a [`SegmenterSpec`]);
//! 2. connected components of the mask ([`label_components`], 4-connectivity);
//! 3. removal of components of area ≤ a threshold ([`remove_small_components`]);
//! 4. thinning, pixel-identical to scikit-image ([`skeletonize`]);
//! 5. skeleton analysis with 8-connectivity: ends, junctions, branches, spur
//!    pruning, length and width ([`analyze_skeleton`]), filtering with a
//!    reason for every rejection ([`FilterConfig`]);
//! 6. selection of the passing component with the largest mean x
//!    ([`select_largest_mean_x`]);
//! 7. the ordered path, a quadratic fit ([`fit_quadratic`]) and the curvature
//!    score ([`curvature_score`]).
//!
//! [`TubeTracker`] runs steps 2–7 (and 1 when given a frame) with one
//! [`TrackerConfig`]; [`render_overlay`] draws the result for people.
//! Masks are [`BinaryMask`]s, convertible to and from `image::GrayImage`
//! (`0`/`255`).
//!
//! ```
//! use nti_seg::{BinaryMask, TubeTracker, TrackerConfig};
//! // A 7-px-thick parabolic tube y = 0.004 (x - 80)^2 + 20 on a 160x100 mask.
//! let mask = BinaryMask::from_fn(160, 100, |x, y| {
//!     let yc = 0.004 * (x as f64 - 80.0).powi(2) + 20.0;
//!     (10..150).contains(&x) && (y as f64 - yc).abs() <= 3.0
//! })
//! .unwrap();
//! let tracker = TubeTracker::new(TrackerConfig::default());
//! let tube = tracker.track_mask(&mask).unwrap();
//! assert!(tube.length_px > 130.0);
//! assert!((tube.fit.a - 0.004).abs() < 1e-3);
//! assert!(tube.curvature_score > 0.9 && tube.curvature_score < 1.0);
//! ```

pub mod analysis;
pub mod choice;
pub mod coarse;
pub mod distance;
pub mod files;
pub mod filter;
pub mod fit;
pub mod label;
pub mod mask;
pub mod morphology;
pub mod overlay;
pub mod reference;
#[cfg(feature = "repvit-sam")]
pub mod repvit_sam;
pub mod skeleton;
pub mod skeleton_graph;
pub mod source;
pub mod tracker;

pub use analysis::{analyze_skeleton, AnalysisConfig, SkeletonAnalysis};
pub use choice::{Segmenter, SegmenterSpec};
pub use coarse::{CoarseSegmenter, HsvRange, HsvSegmenter, HsvSegmenterConfig};
pub use distance::distance_to_background;
pub use filter::{select_largest_mean_x, FilterConfig, Rejection};
pub use fit::{curvature_at, curvature_score, fit_quadratic, FitAxis, QuadraticFit};
pub use label::{label_components, remove_small_components, ComponentStats, Connectivity, Labels};
pub use mask::{BinaryMask, PixelBox};
pub use overlay::{render_overlay, OverlayStyle};
#[cfg(feature = "repvit-sam")]
pub use repvit_sam::{RepVitSam, RepVitSamConfig, RepVitSamSegmenter, TrackingPrompt};
pub use skeleton::{skeletonize, Skeletonizer};
pub use skeleton_graph::ordered_path;
pub use source::{FrameSource, ImageSequence};
pub use tracker::{CandidateReport, TrackerConfig, TubeObservation, TubeTracker};

/// Errors of nti-seg.
#[derive(Debug, thiserror::Error)]
pub enum SegError {
    /// A frame source could not deliver a frame.
    #[error("frame source: {0}")]
    Source(String),
    /// An image or mask with a zero side.
    #[error("empty image: {width}x{height} pixels (both sides must be at least 1)")]
    EmptyImage {
        /// Width given.
        width: u32,
        /// Height given.
        height: u32,
    },
    /// A raw buffer whose length does not match its dimensions.
    #[error("pixel buffer holds {actual} values, expected width*height = {expected}")]
    BufferSize {
        /// Expected length.
        expected: usize,
        /// Length given.
        actual: usize,
    },
    /// Two images that must match in size do not.
    #[error("image size mismatch: expected {}x{}, got {}x{}", expected.0, expected.1, actual.0, actual.1)]
    SizeMismatch {
        /// Size of the reference image (width, height).
        expected: (u32, u32),
        /// Size of the other image (width, height).
        actual: (u32, u32),
    },
    /// Too few distinct points for a quadratic fit.
    #[error("quadratic fit needs at least 3 points with 3 distinct abscissae, got {points} points with {distinct} distinct")]
    TooFewPoints {
        /// Number of points given.
        points: usize,
        /// Number of distinct abscissae among them.
        distinct: usize,
    },
    /// A non-finite number where a finite one is required.
    #[error("non-finite value in {what}")]
    NonFinite {
        /// Which input held it.
        what: &'static str,
    },
    /// An invalid configuration value.
    #[error("invalid configuration: {0}")]
    Config(String),
    /// The mask has no foreground at all.
    #[error("the mask is empty: no foreground pixel in {width}x{height}")]
    EmptyMask {
        /// Mask width.
        width: u32,
        /// Mask height.
        height: u32,
    },
    /// Components were found but none passed the filter; lists each one.
    #[error("no tube found among {} candidate(s): {}", candidates.len(), format_candidates(candidates))]
    NoTube {
        /// Every candidate component and why it was rejected.
        candidates: Vec<CandidateReport>,
    },
    /// An image file could not be read or decoded.
    #[error("cannot read image {path}: {reason}")]
    Image {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// A file could not be written (or its folder created).
    #[error("cannot write {path}: {reason}")]
    Write {
        /// The file or folder.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// Coarse segmentation of an image file found nothing to track.
    #[error("coarse segmentation found no tube-coloured pixel in {path} (pass --mask for a mask)")]
    NothingSegmented {
        /// The image file.
        path: String,
    },
    /// A model checkpoint that cannot be read at all (missing file, bad header).
    #[error("checkpoint {path}: {reason}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// One tensor of a checkpoint is missing, mis-shaped, of an unusable type, cut
    /// short, or not expected by the model.
    #[error("checkpoint {path}: tensor {tensor}: {reason}")]
    CheckpointTensor {
        /// The file.
        path: String,
        /// The tensor's name, as in the official state dict.
        tensor: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A model computation failed (a Candle error).
    #[error("model: {0}")]
    Model(String),
}

fn format_candidates(candidates: &[CandidateReport]) -> String {
    if candidates.is_empty() {
        return "every component was removed as too small".to_owned();
    }
    candidates
        .iter()
        .map(|c| c.to_string())
        .collect::<Vec<_>>()
        .join("; ")
}
