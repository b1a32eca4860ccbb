//! The whole pipeline behind one configuration: [`TubeTracker`] and its
//! result, [`TubeObservation`].

use crate::analysis::{
    analyze_skeleton, select_largest_mean_x, AnalysisConfig, FilterConfig, Rejection,
};
use crate::coarse::{CoarseSegmenter, HsvSegmenter, HsvSegmenterConfig};
use crate::fit::{curvature_score, QuadraticFit};
use crate::label::{label_components, Connectivity};
use crate::mask::{BinaryMask, PixelBox};
use crate::skeleton::skeletonize;
use crate::SegError;
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::fmt;

/// Everything [`TubeTracker`] needs, with defaults for a 640×480 camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrackerConfig {
    /// Connectivity of the mask labelling (step 1). Default
    /// [`Connectivity::Four`], the paper's 1-connectivity.
    pub connectivity: Connectivity,
    /// Components with `area_px <= max_small_area_px` are removed (step 2);
    /// 0 disables removal. Default 50 px.
    pub max_small_area_px: usize,
    /// Skeleton analysis and spur pruning (step 4).
    pub analysis: AnalysisConfig,
    /// Bounds a tube must meet (step 4).
    pub filter: FilterConfig,
    /// Optional millimetres per pixel at the tube's depth; when set, lengths
    /// and widths are also given in mm and curvature is in 1/mm (the score
    /// then uses 1/mm). `None` (default): curvature in 1/px.
    pub mm_per_px: Option<f64>,
    /// The coarse segmenter used by [`TubeTracker::new`].
    pub segmenter: HsvSegmenterConfig,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            connectivity: Connectivity::Four,
            max_small_area_px: 50,
            analysis: AnalysisConfig::default(),
            filter: FilterConfig::default(),
            mm_per_px: None,
            segmenter: HsvSegmenterConfig::default(),
        }
    }
}

/// One component the tracker looked at, and why it was rejected.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateReport {
    /// Label in the mask labelling.
    pub label: u32,
    /// Area in pixels.
    pub area_px: usize,
    /// Mean column.
    pub mean_x_px: f64,
    /// Bounding box.
    pub bbox: PixelBox,
    /// Skeleton path length.
    pub length_px: f64,
    /// Width from the distance transform.
    pub width_px: f64,
    /// End points after pruning.
    pub ends: usize,
    /// Junctions after pruning.
    pub junctions: usize,
    /// Every failed bound; empty for a passing component.
    pub rejections: Vec<Rejection>,
}

impl fmt::Display for CandidateReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "component {} ({} px at x {}..{}, y {}..{}): ",
            self.label,
            self.area_px,
            self.bbox.x_min,
            self.bbox.x_max,
            self.bbox.y_min,
            self.bbox.y_max
        )?;
        let reasons: Vec<String> = self.rejections.iter().map(|r| r.to_string()).collect();
        if reasons.is_empty() {
            write!(f, "passes")
        } else {
            write!(f, "{}", reasons.join(", "))
        }
    }
}

/// Unit of [`TubeObservation::curvature`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum CurvatureUnit {
    /// 1/px (no scale given).
    PerPixel,
    /// 1/mm (`TrackerConfig::mm_per_px` given).
    PerMillimetre,
}

/// The tracked tube.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TubeObservation {
    /// Label of the selected component in the mask labelling.
    pub label: u32,
    /// Area of the selected component, px.
    pub area_px: usize,
    /// Bounding box of the selected component.
    pub bbox: PixelBox,
    /// Ordered skeleton path `(x, y)` from one end to the other.
    pub path: Vec<(u32, u32)>,
    /// The two ends of the path (first, last).
    pub ends: [(u32, u32); 2],
    /// Path length, px (1 per orthogonal, √2 per diagonal step).
    pub length_px: f64,
    /// Width from the distance transform, px.
    pub width_px: f64,
    /// Length in mm when a scale is given.
    pub length_mm: Option<f64>,
    /// Width in mm when a scale is given.
    pub width_mm: Option<f64>,
    /// The quadratic fit (and which axis was fitted).
    pub fit: QuadraticFit,
    /// Curvature at every path point, in `curvature_unit`.
    pub curvature: Vec<f64>,
    /// Unit of `curvature` (and of the score's mean).
    pub curvature_unit: CurvatureUnit,
    /// Mean of `curvature`.
    pub mean_curvature: f64,
    /// `s_κ = 1 / (1 + mean κ)`.
    pub curvature_score: f64,
    /// Spurs pruned from the skeleton.
    pub pruned_spurs: usize,
    /// Every component considered (including the selected one, with no
    /// rejections).
    pub candidates: Vec<CandidateReport>,
}

/// The intermediate images of one run, for inspection (`--dump`).
#[derive(Debug, Clone)]
pub struct TrackStages {
    /// The mask after small-component removal.
    pub cleaned: BinaryMask,
    /// The thinning of `cleaned` (all components).
    pub skeleton: BinaryMask,
    /// The selected component's mask, when one was selected.
    pub selected: Option<BinaryMask>,
}

/// Runs coarse segmentation (for frames), the five post-processing steps,
/// the fit and the score with one [`TrackerConfig`].
#[derive(Debug, Clone)]
pub struct TubeTracker<S: CoarseSegmenter = HsvSegmenter> {
    config: TrackerConfig,
    segmenter: S,
}

impl TubeTracker<HsvSegmenter> {
    /// A tracker with the classical HSV segmenter of `config.segmenter`.
    pub fn new(config: TrackerConfig) -> Self {
        let segmenter = HsvSegmenter::new(config.segmenter.clone());
        Self { config, segmenter }
    }
}

impl<S: CoarseSegmenter> TubeTracker<S> {
    /// A tracker with any coarse segmenter.
    pub fn with_segmenter(config: TrackerConfig, segmenter: S) -> Self {
        Self { config, segmenter }
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The coarse segmenter.
    pub fn segmenter(&self) -> &S {
        &self.segmenter
    }

    /// Segments `frame` coarsely, then tracks the mask.
    pub fn track_frame(&self, frame: &RgbImage) -> Result<TubeObservation, SegError> {
        let mask = self.segmenter.segment(frame)?;
        self.track_mask(&mask)
    }

    /// Tracks the tube in a coarse mask.
    pub fn track_mask(&self, mask: &BinaryMask) -> Result<TubeObservation, SegError> {
        self.run(mask, false).1
    }

    /// Like [`TubeTracker::track_mask`], also returning the stage images
    /// (they exist even when no tube is found).
    pub fn track_mask_staged(
        &self,
        mask: &BinaryMask,
    ) -> (TrackStages, Result<TubeObservation, SegError>) {
        self.run(mask, true)
    }

    fn run(
        &self,
        mask: &BinaryMask,
        want_selected: bool,
    ) -> (TrackStages, Result<TubeObservation, SegError>) {
        let cfg = &self.config;
        // Steps 1 and 2.
        let labels = label_components(mask, cfg.connectivity);
        let cleaned = if cfg.max_small_area_px == 0 {
            mask.clone()
        } else {
            labels.mask_without_small(cfg.max_small_area_px)
        };
        // Step 3.
        let skeleton = skeletonize(&cleaned);
        let mut stages = TrackStages {
            cleaned,
            skeleton,
            selected: None,
        };
        if mask.count() == 0 {
            let err = SegError::EmptyMask {
                width: mask.width(),
                height: mask.height(),
            };
            return (stages, Err(err));
        }
        if let Some(scale) = cfg.mm_per_px {
            if !(scale.is_finite() && scale > 0.0) {
                let err = SegError::Config(format!("mm_per_px must be positive, got {scale}"));
                return (stages, Err(err));
            }
        }
        // Step 4.
        let mut analyses = Vec::new();
        let mut candidates = Vec::new();
        for comp in labels.components() {
            if comp.area_px <= cfg.max_small_area_px && cfg.max_small_area_px > 0 {
                continue;
            }
            let analysis =
                match analyze_skeleton(&labels, &stages.skeleton, comp.label, &cfg.analysis) {
                    Ok(a) => a,
                    Err(e) => return (stages, Err(e)),
                };
            let rejections = cfg.filter.check(&analysis);
            candidates.push(CandidateReport {
                label: analysis.label,
                area_px: analysis.area_px,
                mean_x_px: analysis.mean_x_px,
                bbox: analysis.bbox,
                length_px: analysis.length_px,
                width_px: analysis.width_px,
                ends: analysis.ends.len(),
                junctions: analysis.junctions,
                rejections: rejections.clone(),
            });
            if rejections.is_empty() {
                analyses.push(analysis);
            }
        }
        // Step 5.
        let Some(best) = select_largest_mean_x(&analyses) else {
            return (stages, Err(SegError::NoTube { candidates }));
        };
        if want_selected {
            stages.selected = Some(labels.component_mask(best.label));
        }
        let fit = match QuadraticFit::from_path(&best.path) {
            Ok(f) => f,
            Err(e) => return (stages, Err(e)),
        };
        let to_unit = cfg.mm_per_px.map_or(1.0, |s| 1.0 / s);
        let curvature: Vec<f64> = best
            .path
            .iter()
            .map(|&p| fit.curvature_at(fit.parameter_of(p)) * to_unit)
            .collect();
        let mean_curvature = curvature.iter().sum::<f64>() / curvature.len().max(1) as f64;
        let observation = TubeObservation {
            label: best.label,
            area_px: best.area_px,
            bbox: best.bbox,
            ends: [best.path[0], best.path[best.path.len() - 1]],
            path: best.path.clone(),
            length_px: best.length_px,
            width_px: best.width_px,
            length_mm: cfg.mm_per_px.map(|s| best.length_px * s),
            width_mm: cfg.mm_per_px.map(|s| best.width_px * s),
            fit,
            curvature_score: curvature_score(&curvature),
            curvature,
            curvature_unit: if cfg.mm_per_px.is_some() {
                CurvatureUnit::PerMillimetre
            } else {
                CurvatureUnit::PerPixel
            },
            mean_curvature,
            pruned_spurs: best.pruned_spurs,
            candidates,
        };
        (stages, Ok(observation))
    }
}
