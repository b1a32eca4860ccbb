//! Steps 4 and 5 of the post-processing after the analysis: the bounds a
//! component must meet ([`FilterConfig::check`], with a [`Rejection`] for
//! every failed one) and the selection among the passing components
//! ([`select_largest_mean_x`]).

use crate::analysis::SkeletonAnalysis;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Why a component is not the tube.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Rejection {
    /// Thinner than `FilterConfig::min_width_px`.
    TooThin {
        /// Measured width.
        width_px: f64,
        /// Bound.
        min_width_px: f64,
    },
    /// Wider than `FilterConfig::max_width_px` (also when the component
    /// covers the whole image, so that its width is unbounded).
    TooWide {
        /// Measured width.
        width_px: f64,
        /// Bound.
        max_width_px: f64,
    },
    /// Shorter than `FilterConfig::min_length_px`.
    TooShort {
        /// Measured length.
        length_px: f64,
        /// Bound.
        min_length_px: f64,
    },
    /// Length / width below `FilterConfig::min_elongation`.
    NotElongated {
        /// Measured length / width.
        elongation: f64,
        /// Bound.
        min_elongation: f64,
    },
    /// Number of end points outside `[min_ends, max_ends]`.
    EndCount {
        /// Measured.
        ends: usize,
        /// Lower bound.
        min_ends: usize,
        /// Upper bound.
        max_ends: usize,
    },
    /// More junctions than `FilterConfig::max_junctions`.
    TooManyJunctions {
        /// Measured.
        junctions: usize,
        /// Bound.
        max_junctions: usize,
    },
}

impl fmt::Display for Rejection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Rejection::TooThin {
                width_px,
                min_width_px,
            } => write!(f, "width {width_px:.1} px < min {min_width_px:.1} px"),
            Rejection::TooWide {
                width_px,
                max_width_px,
            } => write!(f, "width {width_px:.1} px > max {max_width_px:.1} px"),
            Rejection::TooShort {
                length_px,
                min_length_px,
            } => write!(f, "length {length_px:.1} px < min {min_length_px:.1} px"),
            Rejection::NotElongated {
                elongation,
                min_elongation,
            } => write!(f, "length/width {elongation:.2} < min {min_elongation:.2}"),
            Rejection::EndCount {
                ends,
                min_ends,
                max_ends,
            } => write!(f, "{ends} end point(s), need {min_ends}..={max_ends}"),
            Rejection::TooManyJunctions {
                junctions,
                max_junctions,
            } => write!(f, "{junctions} junction(s) > max {max_junctions}"),
        }
    }
}

/// Bounds a component's skeleton must meet to count as the tube (step 4).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct FilterConfig {
    /// Minimum width. Default 2 px.
    pub min_width_px: f64,
    /// Maximum width. Default 60 px (a 9 mm tube seen from ~0.3 m at 640×480
    /// is 15–30 px wide).
    pub max_width_px: f64,
    /// Minimum path length. Default 40 px.
    pub min_length_px: f64,
    /// Minimum length / width; keeps blobs out. Default 4.
    pub min_elongation: f64,
    /// Minimum number of end points. Default 2.
    pub min_ends: usize,
    /// Maximum number of end points. Default 2 (a tube after spur pruning).
    pub max_ends: usize,
    /// Maximum number of junctions after pruning. Default 0.
    pub max_junctions: usize,
}

impl Default for FilterConfig {
    fn default() -> Self {
        Self {
            min_width_px: 2.0,
            max_width_px: 60.0,
            min_length_px: 40.0,
            min_elongation: 4.0,
            min_ends: 2,
            max_ends: 2,
            max_junctions: 0,
        }
    }
}

impl FilterConfig {
    /// Every bound `analysis` violates; empty when it passes.
    pub fn check(&self, analysis: &SkeletonAnalysis) -> Vec<Rejection> {
        let mut out = Vec::new();
        let w = analysis.width_px;
        if w.is_nan() || w < self.min_width_px {
            out.push(Rejection::TooThin {
                width_px: w,
                min_width_px: self.min_width_px,
            });
        } else if w > self.max_width_px {
            out.push(Rejection::TooWide {
                width_px: w,
                max_width_px: self.max_width_px,
            });
        }
        if analysis.length_px < self.min_length_px {
            out.push(Rejection::TooShort {
                length_px: analysis.length_px,
                min_length_px: self.min_length_px,
            });
        }
        let elongation = analysis.length_px / w.max(1.0);
        if elongation.is_nan() || elongation < self.min_elongation {
            out.push(Rejection::NotElongated {
                elongation,
                min_elongation: self.min_elongation,
            });
        }
        let ends = analysis.ends.len();
        if ends < self.min_ends || ends > self.max_ends {
            out.push(Rejection::EndCount {
                ends,
                min_ends: self.min_ends,
                max_ends: self.max_ends,
            });
        }
        if analysis.junctions > self.max_junctions {
            out.push(Rejection::TooManyJunctions {
                junctions: analysis.junctions,
                max_junctions: self.max_junctions,
            });
        }
        out
    }
}

/// Step 5: among `passing`, the component with the largest mean x (the tube
/// enters the image from the right in the paper's Camera 1). Ties keep the
/// first. `None` when `passing` is empty.
pub fn select_largest_mean_x<'a>(
    passing: impl IntoIterator<Item = &'a SkeletonAnalysis>,
) -> Option<&'a SkeletonAnalysis> {
    passing.into_iter().fold(None, |best, a| match best {
        Some(b) if b.mean_x_px >= a.mean_x_px => Some(b),
        _ => Some(a),
    })
}
