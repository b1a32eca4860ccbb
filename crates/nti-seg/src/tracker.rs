//! The whole pipeline behind one configuration: [`TubeTracker`] and its
//! result, [`TubeObservation`].

use crate::analysis::{analyze_component, AnalysisConfig};
use crate::coarse::{CoarseSegmenter, HsvSegmenter, HsvSegmenterConfig};
use crate::distance::ComponentRows;
use crate::filter::{select_largest_mean_x, FilterConfig, Rejection};
use crate::fit::{curvature_score, QuadraticFit};
use crate::label::{Connectivity, RunLabeling};
use crate::mask::{BinaryMask, PixelBox};
use crate::skeleton::Thinner;
use crate::SegError;
use image::RgbImage;
use serde::{Deserialize, Serialize};
use std::fmt;
use std::sync::Mutex;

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

/// The image-sized buffers of one post-processing run, kept by a
/// [`TubeTracker`] between frames so that a frame allocates (and clears)
/// nothing in proportion to the image: the run labelling, the padded
/// thinning image and the per-component spans.
#[derive(Debug, Clone)]
struct Workspace {
    runs: RunLabeling,
    thinner: Thinner,
    rows: ComponentRows,
    /// The coarse mask of the last frame.
    coarse: BinaryMask,
    /// The stage images of the last run that asked for them.
    stages: TrackStages,
    /// The buffer of the last selected-component image.
    spare_selected: Option<BinaryMask>,
    /// The ranges of pixels (row-major indices) the last frame set in
    /// `stages.cleaned` and `stages.skeleton` (its kept runs), which the
    /// next frame clears instead of the whole images.
    stage_runs: Vec<(usize, usize)>,
    /// The same for the selected-component image (in `stages.selected` or
    /// `spare_selected`).
    selected_runs: Vec<(usize, usize)>,
}

/// Gives `mask` the size `width x height` with every pixel 0, where
/// `written` lists the ranges of pixels that can be set: a mask of the same
/// size has only those cleared.
fn clear_written(mask: &mut BinaryMask, width: u32, height: u32, written: &[(usize, usize)]) {
    if mask.width() != width || mask.height() != height {
        mask.resize_to(width, height);
        mask.data_mut().fill(0);
    } else {
        let data = mask.data_mut();
        for &(a, b) in written {
            data[a..b].fill(0);
        }
    }
}

impl Default for Workspace {
    fn default() -> Self {
        Self {
            runs: RunLabeling::default(),
            thinner: Thinner::default(),
            rows: ComponentRows::default(),
            coarse: BinaryMask::placeholder(),
            stages: TrackStages {
                cleaned: BinaryMask::placeholder(),
                skeleton: BinaryMask::placeholder(),
                selected: None,
            },
            spare_selected: None,
            stage_runs: Vec::new(),
            selected_runs: Vec::new(),
        }
    }
}

/// Runs coarse segmentation (for frames), the five post-processing steps,
/// the fit and the score with one [`TrackerConfig`].
///
/// The tracker owns its working buffers (label runs, the thinning image):
/// the first frame sizes them and later frames of the same size reuse them,
/// touching only the pixels of the foreground. They sit behind a mutex, so
/// `track_*` take `&self`; a call that finds them in use by another thread
/// works with fresh buffers instead of waiting.
#[derive(Debug)]
pub struct TubeTracker<S: CoarseSegmenter = HsvSegmenter> {
    config: TrackerConfig,
    segmenter: S,
    workspace: Mutex<Workspace>,
}

impl<S: CoarseSegmenter + Clone> Clone for TubeTracker<S> {
    fn clone(&self) -> Self {
        Self::with_segmenter(self.config.clone(), self.segmenter.clone())
    }
}

impl TubeTracker<HsvSegmenter> {
    /// A tracker with the classical HSV segmenter of `config.segmenter`.
    pub fn new(config: TrackerConfig) -> Self {
        let segmenter = HsvSegmenter::new(config.segmenter.clone());
        Self::with_segmenter(config, segmenter)
    }
}

impl<S: CoarseSegmenter> TubeTracker<S> {
    /// A tracker with any coarse segmenter.
    pub fn with_segmenter(config: TrackerConfig, segmenter: S) -> Self {
        Self {
            config,
            segmenter,
            workspace: Mutex::new(Workspace::default()),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The coarse segmenter.
    pub fn segmenter(&self) -> &S {
        &self.segmenter
    }

    /// Segments `frame` coarsely, then tracks the mask. A found tube's box goes to
    /// the segmenter ([`CoarseSegmenter::observe_tube`]) for the next frame.
    pub fn track_frame(&self, frame: &RgbImage) -> Result<TubeObservation, SegError> {
        self.with_workspace(|ws| {
            let mut coarse = std::mem::replace(&mut ws.coarse, BinaryMask::placeholder());
            let result = match self.segmenter.segment_into(frame, &mut coarse) {
                Ok(()) => self.run_in(ws, &coarse, false),
                Err(e) => Err(e),
            };
            self.tell_segmenter(frame, &result);
            ws.coarse = coarse;
            result
        })
    }

    /// Segments `frame` coarsely, tracks the mask, and hands the stage
    /// images and the result to `f`, all in buffers the tracker keeps
    /// between frames (so that a stream of frames allocates nothing in
    /// proportion to the image). A frame the segmenter rejects gives `f`
    /// the error and 1×1 empty stage images. A found tube's box goes to the
    /// segmenter ([`CoarseSegmenter::observe_tube`]) for the next frame.
    ///
    /// ```
    /// use nti_seg::{TrackerConfig, TubeTracker};
    /// let tracker = TubeTracker::new(TrackerConfig::default());
    /// let frame = image::RgbImage::from_pixel(64, 48, image::Rgb([20, 20, 20]));
    /// let (covered, found) = tracker.track_frame_with(&frame, |stages, result| {
    ///     (stages.cleaned.count(), result.is_ok())
    /// });
    /// assert_eq!((covered, found), (0, false));
    /// ```
    pub fn track_frame_with<R>(
        &self,
        frame: &RgbImage,
        f: impl FnOnce(&TrackStages, Result<TubeObservation, SegError>) -> R,
    ) -> R {
        self.with_workspace(|ws| {
            let mut coarse = std::mem::replace(&mut ws.coarse, BinaryMask::placeholder());
            let result = match self.segmenter.segment_into(frame, &mut coarse) {
                Ok(()) => {
                    let result = self.run_in(ws, &coarse, true);
                    self.tell_segmenter(frame, &result);
                    f(&ws.stages, result)
                }
                Err(e) => f(&Workspace::default().stages, Err(e)),
            };
            ws.coarse = coarse;
            result
        })
    }

    /// Hands a found tube's box to the segmenter ([`CoarseSegmenter::observe_tube`]).
    fn tell_segmenter(&self, frame: &RgbImage, result: &Result<TubeObservation, SegError>) {
        if let Ok(tube) = result {
            self.segmenter
                .observe_tube(tube.bbox, frame.width(), frame.height());
        }
    }

    /// Tracks the tube in a coarse mask.
    pub fn track_mask(&self, mask: &BinaryMask) -> Result<TubeObservation, SegError> {
        self.with_workspace(|ws| self.run_in(ws, mask, false))
    }

    /// Like [`TubeTracker::track_mask`], also returning the stage images
    /// (they exist even when no tube is found).
    pub fn track_mask_staged(
        &self,
        mask: &BinaryMask,
    ) -> (TrackStages, Result<TubeObservation, SegError>) {
        self.with_workspace(|ws| {
            let result = self.run_in(ws, mask, true);
            (ws.stages.clone(), result)
        })
    }

    fn with_workspace<R>(&self, f: impl FnOnce(&mut Workspace) -> R) -> R {
        match self.workspace.try_lock() {
            Ok(mut ws) => f(&mut ws),
            // Poisoned (a panic elsewhere) or busy: the buffers hold no
            // state that matters between frames, so start from fresh ones.
            Err(_) => f(&mut Workspace::default()),
        }
    }

    /// The five steps, the fit and the score on `mask`; with `want_stages`
    /// the stage images are left in `ws.stages` (otherwise those are
    /// stale).
    fn run_in(
        &self,
        ws: &mut Workspace,
        mask: &BinaryMask,
        want_stages: bool,
    ) -> Result<TubeObservation, SegError> {
        let cfg = &self.config;
        let (width, height) = (mask.width(), mask.height());
        let removes = cfg.max_small_area_px > 0;
        let kept = |area_px: usize| !removes || area_px > cfg.max_small_area_px;
        // Steps 1 and 2: label the runs; a component is kept or removed whole.
        ws.runs
            .label(mask.as_raw(), width as usize, cfg.connectivity);
        // Step 3, on the kept runs only.
        ws.thinner.reset(width, height);
        for (run, &label) in ws.runs.runs.iter().zip(&ws.runs.run_label) {
            if kept(ws.runs.components[label as usize - 1].area_px) {
                ws.thinner.add_run(run.y, run.x0, run.x1);
            }
        }
        ws.thinner.thin();
        if want_stages {
            let stages = &mut ws.stages;
            // Both images had their pixels set only in the last frame's
            // kept runs.
            let mut written = std::mem::take(&mut ws.stage_runs);
            clear_written(&mut stages.skeleton, width, height, &written);
            clear_written(&mut stages.cleaned, width, height, &written);
            written.clear();
            let cleaned = stages.cleaned.data_mut();
            for (run, &label) in ws.runs.runs.iter().zip(&ws.runs.run_label) {
                if kept(ws.runs.components[label as usize - 1].area_px) {
                    let start = run.y as usize * width as usize;
                    cleaned[start + run.x0 as usize..start + run.x1 as usize].fill(1);
                }
            }
            // The thinning's loaded runs are the kept runs.
            ws.thinner
                .write_runs_to(stages.skeleton.data_mut(), &mut written);
            ws.stage_runs = written;
            // Keep the selected image's buffer for the next frame.
            if let Some(selected) = stages.selected.take() {
                ws.spare_selected = Some(selected);
            }
        }
        if ws.runs.runs.is_empty() {
            return Err(SegError::EmptyMask { width, height });
        }
        if let Some(scale) = cfg.mm_per_px {
            if !(scale.is_finite() && scale > 0.0) {
                return Err(SegError::Config(format!(
                    "mm_per_px must be positive, got {scale}"
                )));
            }
        }
        // Step 4.
        let mut analyses = Vec::new();
        let mut candidates = Vec::new();
        for comp in &ws.runs.components {
            if !kept(comp.area_px) {
                continue;
            }
            ws.rows.reset(width, height, comp.bbox.y_min);
            let mut pixels = Vec::new();
            for run in ws.runs.component_runs(comp.label) {
                ws.rows.push(run.y, run.x0, run.x1);
                for x in run.x0..run.x1 {
                    if ws.thinner.get(x, run.y) {
                        pixels.push((x, run.y));
                    }
                }
            }
            let analysis = analyze_component(comp, pixels, &ws.rows, &cfg.analysis);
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
            return Err(SegError::NoTube { candidates });
        };
        if want_stages {
            let mut selected = ws
                .spare_selected
                .take()
                .unwrap_or_else(BinaryMask::placeholder);
            clear_written(&mut selected, width, height, &ws.selected_runs);
            ws.selected_runs.clear();
            let data = selected.data_mut();
            for run in ws.runs.component_runs(best.label) {
                let start = run.y as usize * width as usize;
                let range = (start + run.x0 as usize, start + run.x1 as usize);
                data[range.0..range.1].fill(1);
                ws.selected_runs.push(range);
            }
            ws.stages.selected = Some(selected);
        }
        let fit = QuadraticFit::from_path(&best.path)?;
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
        Ok(observation)
    }
}
