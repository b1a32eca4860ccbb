//! Step 4 of the post-processing: skeleton analysis with 8-connectivity
//! ([`analyze_skeleton`]). The skeleton graph lives in
//! [`crate::skeleton_graph`], the distances in [`crate::distance`], filtering
//! and selection in [`crate::filter`] (re-exported here under their former
//! paths).

use crate::distance::ComponentRows;
use crate::label::{ComponentStats, Labels};
use crate::mask::{BinaryMask, PixelBox};
use crate::skeleton_graph::{PixelKind, SkeletonGraph};
use crate::SegError;
use serde::{Deserialize, Serialize};

pub use crate::distance::distance_to_background;
pub use crate::filter::{select_largest_mean_x, FilterConfig, Rejection};
pub use crate::skeleton_graph::ordered_path;

/// Settings of the skeleton analysis (spur pruning).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AnalysisConfig {
    /// A branch from an end point to a junction is a spur, and is pruned,
    /// when its length is below `spur_length_factor × width_px` (thinning a
    /// tube of width w leaves forks and stubs about w long at its ends and
    /// bumps; the skeleton branch also runs half a width inside the tube
    /// before it leaves it). Default 1.5.
    pub spur_length_factor: f64,
    /// Spurs shorter than this are pruned whatever the width. Default 3 px.
    pub min_spur_length_px: f64,
    /// At most this many pruning rounds (each round prunes every spur of the
    /// current skeleton, which can expose new ones). Default 4.
    pub max_pruning_rounds: usize,
}

impl Default for AnalysisConfig {
    fn default() -> Self {
        Self {
            spur_length_factor: 1.5,
            min_spur_length_px: 3.0,
            max_pruning_rounds: 4,
        }
    }
}

/// What the analysis of one component's skeleton found (after spur pruning).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkeletonAnalysis {
    /// The component's label in the mask labelling.
    pub label: u32,
    /// Pixels of the component (in the mask, not the skeleton).
    pub area_px: usize,
    /// Mean column of the component's mask pixels (step 5 selects on it).
    pub mean_x_px: f64,
    /// Bounding box of the component in the mask.
    pub bbox: PixelBox,
    /// Skeleton pixels left after pruning, `(x, y)`, in raster order.
    pub skeleton: Vec<(u32, u32)>,
    /// End points (crossing number 1 and fewer than 4 neighbours), `(x, y)`.
    pub ends: Vec<(u32, u32)>,
    /// Junctions: junction pixels (crossing number ≥ 3, or ≥ 4 neighbours)
    /// that touch (8-adjacency) count once.
    pub junctions: usize,
    /// Branches: 8-connected pieces of the skeleton once every junction
    /// pixel and its 8 neighbours are taken out (a simple curve or a loop
    /// has 1, a T has 3; arms of one pixel are not counted).
    pub branches: usize,
    /// Spurs removed by pruning.
    pub pruned_spurs: usize,
    /// The longest geodesic path through the skeleton, `(x, y)`, from one end
    /// to the other (see [`ordered_path`]).
    pub path: Vec<(u32, u32)>,
    /// Length of `path`: 1 per orthogonal step, √2 per diagonal step.
    pub length_px: f64,
    /// Width `2·mean(d) − 1`, with `d` the Euclidean distance transform of
    /// the component (distance to the nearest pixel outside it, as
    /// `scipy.ndimage.distance_transform_edt`) at the pixels of `path`; exact
    /// for an odd-width band. Infinite when the image has no pixel outside.
    /// (Spur pruning uses the same measure on a sample of the unpruned
    /// skeleton.)
    pub width_px: f64,
}

/// Step 4: analyse the skeleton of component `label` of `labels`.
///
/// Reads the skeleton pixels inside the component (`skeleton` is the
/// thinning of the cleaned mask, see [`crate::skeletonize`]), measures the
/// width from the distance transform, prunes spurs (end-to-junction branches
/// shorter than `max(min_spur_length_px, spur_length_factor × width)`),
/// then counts ends, junctions and branches of what is left and extracts the
/// ordered path and its length. All neighbourhoods are 8-connected.
///
/// Errors when the two images differ in size or `label` is not a component.
pub fn analyze_skeleton(
    labels: &Labels,
    skeleton: &BinaryMask,
    label: u32,
    config: &AnalysisConfig,
) -> Result<SkeletonAnalysis, SegError> {
    skeleton.ensure_same_size(labels.width(), labels.height())?;
    let stats = *labels
        .components()
        .get((label as usize).wrapping_sub(1))
        .ok_or_else(|| {
            SegError::Config(format!(
                "label {label} is not a component (there are {})",
                labels.count()
            ))
        })?;
    let bbox = stats.bbox;
    let w = labels.width() as usize;
    let raw_labels = labels.as_raw();
    let raw_skel = skeleton.as_raw();
    let mut rows = ComponentRows::default();
    rows.reset(labels.width(), labels.height(), bbox.y_min);
    let mut pixels: Vec<(u32, u32)> = Vec::new();
    for y in bbox.y_min..=bbox.y_max {
        let row = &raw_labels[y as usize * w..(y as usize + 1) * w];
        let mut x = bbox.x_min;
        while x <= bbox.x_max {
            if row[x as usize] != label {
                x += 1;
                continue;
            }
            let x0 = x;
            while x <= bbox.x_max && row[x as usize] == label {
                if raw_skel[y as usize * w + x as usize] != 0 {
                    pixels.push((x, y));
                }
                x += 1;
            }
            rows.push(y, x0, x);
        }
    }
    Ok(analyze_component(&stats, pixels, &rows, config))
}

/// Step 4 on one component given its skeleton pixels (raster order) and its
/// spans: the body of [`analyze_skeleton`], shared with the tracker.
pub(crate) fn analyze_component(
    stats: &ComponentStats,
    pixels: Vec<(u32, u32)>,
    rows: &ComponentRows,
    config: &AnalysisConfig,
) -> SkeletonAnalysis {
    let label = stats.label;
    let bbox = stats.bbox;
    // Width estimate for the spur threshold, from a sample of the skeleton.
    let step = (pixels.len() / 64).max(1);
    let mut sum_d = 0.0;
    let mut sampled = 0usize;
    let mut unbounded = false;
    for &(x, y) in pixels.iter().step_by(step) {
        match rows.distance(x, y) {
            Some(d) => sum_d += d,
            None => unbounded = true,
        }
        sampled += 1;
    }
    let width_estimate_px = if unbounded {
        f64::INFINITY
    } else if sampled == 0 {
        0.0
    } else {
        2.0 * sum_d / sampled as f64 - 1.0
    };

    let mut graph = SkeletonGraph::new(&pixels);
    let spur_limit = config
        .min_spur_length_px
        .max(config.spur_length_factor * width_estimate_px.min(1e9));
    let mut visited = vec![false; pixels.len()];
    let mut is_junction = vec![false; pixels.len()];
    let mut pruned_spurs = 0usize;
    for _ in 0..config.max_pruning_rounds {
        let live = graph.live();
        let mut ends = Vec::new();
        for &i in &live {
            let kind = graph.kind(i);
            is_junction[i] = kind == PixelKind::Junction;
            if kind == PixelKind::End {
                ends.push(i);
            }
        }
        let mut to_remove: Vec<usize> = Vec::new();
        for &e in &ends {
            let (chain, at_junction, len) = graph.walk_branch(&is_junction, e, &mut visited);
            if at_junction && len < spur_limit {
                to_remove.extend(chain);
                pruned_spurs += 1;
            }
        }
        if to_remove.is_empty() {
            break;
        }
        for i in to_remove {
            graph.alive[i] = false;
        }
    }

    // Final topology.
    let live = graph.live();
    is_junction.fill(false);
    let mut ends = Vec::new();
    for &i in &live {
        match graph.kind(i) {
            PixelKind::End => ends.push(graph.pts[i]),
            PixelKind::Junction => is_junction[i] = true,
            PixelKind::Curve => {}
        }
    }
    let junctions = graph.count_groups(|i| is_junction[i]);
    // Arms leaving a junction touch each other diagonally next to it, so a
    // branch is what is left once each junction and its 8 neighbours go.
    let mut near_junction = is_junction.clone();
    for &i in &live {
        if is_junction[i] {
            for k in 0..8 {
                if let Some(j) = graph.neighbour(i, k) {
                    near_junction[j] = true;
                }
            }
        }
    }
    let branches = graph.count_groups(|i| !near_junction[i]);
    let skeleton_pixels: Vec<(u32, u32)> = live.iter().map(|&i| graph.pts[i]).collect();
    let (path, length_px) = graph.longest_path();
    let width_px = if unbounded {
        f64::INFINITY
    } else if path.is_empty() {
        width_estimate_px
    } else {
        let mut sum = 0.0;
        for &(x, y) in &path {
            match rows.distance(x, y) {
                Some(d) => sum += d,
                None => {
                    sum = f64::INFINITY;
                    break;
                }
            }
        }
        2.0 * sum / path.len() as f64 - 1.0
    };
    SkeletonAnalysis {
        label,
        area_px: stats.area_px,
        mean_x_px: stats.mean_x_px(),
        bbox,
        skeleton: skeleton_pixels,
        ends,
        junctions,
        branches,
        pruned_spurs,
        path,
        length_px,
        width_px,
    }
}
