//! Steps 4 and 5 of the post-processing: skeleton analysis with
//! 8-connectivity ([`analyze_skeleton`]), filtering with reasons
//! ([`FilterConfig::check`]) and selection ([`select_largest_mean_x`]).

use crate::label::{ComponentStats, Labels};
use crate::mask::{BinaryMask, PixelBox};
use crate::SegError;
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::BinaryHeap;
use std::fmt;

const SQRT_2: f64 = std::f64::consts::SQRT_2;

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

/// Euclidean distance from `(x, y)` to the nearest image pixel for which
/// `inside` is false, searched in square rings of growing radius from
/// `first_ring` on (the caller knows the rings inside it hold no outside
/// pixel), exact: the search stops once no farther ring can hold a closer
/// pixel. Pixels
/// beyond the image border do not count, as in
/// `scipy.ndimage.distance_transform_edt`. `None` when every pixel is inside.
fn distance_to_outside(
    width: u32,
    height: u32,
    x: u32,
    y: u32,
    first_ring: i64,
    inside: impl Fn(u32, u32) -> bool,
) -> Option<f64> {
    if !inside(x, y) {
        return Some(0.0);
    }
    let (w, h) = (i64::from(width), i64::from(height));
    let (cx, cy) = (i64::from(x), i64::from(y));
    let max_k = w.max(h);
    let mut best: Option<i64> = None;
    let probe = |px: i64, py: i64, best: &mut Option<i64>| {
        if px >= 0 && py >= 0 && px < w && py < h && !inside(px as u32, py as u32) {
            let d2 = (px - cx).pow(2) + (py - cy).pow(2);
            if best.is_none_or(|b| d2 < b) {
                *best = Some(d2);
            }
        }
    };
    for k in first_ring.max(1)..=max_k {
        for t in -k..=k {
            probe(cx + t, cy - k, &mut best);
            probe(cx + t, cy + k, &mut best);
        }
        for t in -k + 1..k {
            probe(cx - k, cy + t, &mut best);
            probe(cx + k, cy + t, &mut best);
        }
        if let Some(b) = best {
            // Every pixel on ring k + 1 or beyond is at least k + 1 away.
            if b <= (k + 1) * (k + 1) {
                break;
            }
        }
    }
    best.map(|b| (b as f64).sqrt())
}

/// Euclidean distance from `(x, y)` to the nearest background pixel of
/// `mask` (0 on the background itself), identical to
/// `scipy.ndimage.distance_transform_edt(mask)[y, x]`: pixels beyond the
/// border are not background. `None` when the mask has no background or
/// `(x, y)` is outside the image.
pub fn distance_to_background(mask: &BinaryMask, x: u32, y: u32) -> Option<f64> {
    if x >= mask.width() || y >= mask.height() {
        return None;
    }
    distance_to_outside(mask.width(), mask.height(), x, y, 1, |px, py| {
        mask.get(i64::from(px), i64::from(py))
    })
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum PixelKind {
    End,
    Junction,
    Curve,
}

const NONE: u32 = u32::MAX;

/// A skeleton as a sparse graph: node `i` is pixel `pts[i]` (raster
/// order), `nbr[i][k]` its neighbour in direction `k` (or `NONE`), the
/// directions clockwise from north: N, NE, E, SE, S, SW, W, NW (even `k`
/// are the orthogonal ones).
/// Pruning clears `alive`. Memory grows with the skeleton, not its
/// bounding box.
struct SkeletonGraph {
    pts: Vec<(u32, u32)>,
    nbr: Vec<[u32; 8]>,
    alive: Vec<bool>,
}

impl SkeletonGraph {
    /// `pixels` must be sorted by `(y, x)` without duplicates.
    ///
    /// Neighbours come from a merge of each row with the rows above and
    /// below (all in raster order), so building the graph is linear in the
    /// number of pixels.
    fn new(pixels: &[(u32, u32)]) -> Self {
        let pts = pixels.to_vec();
        let n = pts.len();
        let mut nbr = vec![[NONE; 8]; n];
        // (y, first, end) of each row of pixels.
        let mut rows: Vec<(u32, usize, usize)> = Vec::new();
        for (i, &(_, y)) in pts.iter().enumerate() {
            match rows.last_mut() {
                Some(r) if r.0 == y => r.2 = i + 1,
                _ => rows.push((y, i, i + 1)),
            }
        }
        for (ri, &(y, s, e)) in rows.iter().enumerate() {
            let up = ri.checked_sub(1).map(|k| rows[k]).filter(|r| r.0 + 1 == y);
            let down = rows.get(ri + 1).copied().filter(|r| r.0 == y + 1);
            let mut cursor_up = up.map_or(0, |r| r.1);
            let mut cursor_down = down.map_or(0, |r| r.1);
            for i in s..e {
                let x = pts[i].0;
                if i > s && pts[i - 1].0 + 1 == x {
                    nbr[i][6] = (i - 1) as u32;
                }
                if i + 1 < e && pts[i + 1].0 == x + 1 {
                    nbr[i][2] = (i + 1) as u32;
                }
                // Directions for dx = -1, 0, 1 in the row above and below.
                for (row, cursor, dirs) in [
                    (up, &mut cursor_up, [7usize, 0, 1]),
                    (down, &mut cursor_down, [5usize, 4, 3]),
                ] {
                    let Some((_, _, end)) = row else {
                        continue;
                    };
                    while *cursor < end && pts[*cursor].0 + 1 < x {
                        *cursor += 1;
                    }
                    let mut k = *cursor;
                    while k < end && pts[k].0 <= x + 1 {
                        nbr[i][dirs[(pts[k].0 + 1 - x) as usize]] = k as u32;
                        k += 1;
                    }
                }
            }
        }
        let alive = vec![true; n];
        Self { pts, nbr, alive }
    }

    fn neighbour(&self, i: usize, k: usize) -> Option<usize> {
        let j = self.nbr[i][k];
        (j != NONE && self.alive[j as usize]).then_some(j as usize)
    }

    fn live(&self) -> Vec<usize> {
        (0..self.pts.len()).filter(|&i| self.alive[i]).collect()
    }

    /// Classifies a live pixel: an end (crossing number 1, i.e. one 0→1
    /// transition around the 8-neighbourhood, and fewer than 4
    /// neighbours), a junction (crossing number ≥ 3, or ≥ 4 neighbours:
    /// the pixels of a thick crossing, which a simple curve never has) or a
    /// curve pixel (crossing number 2, also at staircase corners).
    fn kind(&self, i: usize) -> PixelKind {
        let n: [bool; 8] = std::array::from_fn(|k| self.neighbour(i, k).is_some());
        let neighbours = n.iter().filter(|&&b| b).count();
        let crossings = (0..8).filter(|&k| !n[k] && n[(k + 1) % 8]).count();
        match crossings {
            1 if neighbours < 4 => PixelKind::End,
            c if c >= 3 || neighbours >= 4 => PixelKind::Junction,
            _ => PixelKind::Curve,
        }
    }

    fn adjacent8(&self, a: usize, b: usize) -> bool {
        let (pa, pb) = (self.pts[a], self.pts[b]);
        pa.0.abs_diff(pb.0) <= 1 && pa.1.abs_diff(pb.1) <= 1
    }

    fn step_length(&self, a: usize, b: usize) -> f64 {
        let (pa, pb) = (self.pts[a], self.pts[b]);
        if pa.0 != pb.0 && pa.1 != pb.1 {
            SQRT_2
        } else {
            1.0
        }
    }

    /// Length of a walked chain, skipping a pixel whose predecessor and
    /// successor already touch (the redundant corner of a staircase).
    fn chain_length(&self, chain: &[usize]) -> f64 {
        let mut kept: Vec<usize> = Vec::with_capacity(chain.len());
        for (k, &p) in chain.iter().enumerate() {
            let redundant = k > 0
                && k + 1 < chain.len()
                && kept
                    .last()
                    .is_some_and(|&q| self.adjacent8(q, chain[k + 1]));
            if !redundant {
                kept.push(p);
            }
        }
        kept.windows(2).map(|w| self.step_length(w[0], w[1])).sum()
    }

    /// Walks from end `start` along non-junction pixels. Returns the chain
    /// (without the junction), whether it stopped at a junction, and its
    /// length including the step onto the junction.
    fn walk_branch(
        &self,
        is_junction: &[bool],
        start: usize,
        visited: &mut [bool],
    ) -> (Vec<usize>, bool, f64) {
        let mut chain = vec![start];
        visited[start] = true;
        let mut cur = start;
        let result = loop {
            let mut junction_at = None;
            let mut next = None;
            // Orthogonal neighbours first, so that staircase corners are
            // walked through rather than left behind.
            for k in [0usize, 2, 4, 6, 1, 3, 5, 7] {
                let Some(q) = self.neighbour(cur, k) else {
                    continue;
                };
                if visited[q] {
                    continue;
                }
                if is_junction[q] {
                    junction_at.get_or_insert(q);
                } else if next.is_none() {
                    next = Some(q);
                }
            }
            if let Some(j) = junction_at {
                let mut with_junction = chain.clone();
                with_junction.push(j);
                break (true, self.chain_length(&with_junction));
            }
            match next {
                Some(q) => {
                    visited[q] = true;
                    chain.push(q);
                    cur = q;
                }
                None => break (false, self.chain_length(&chain)),
            }
        };
        for &p in &chain {
            visited[p] = false;
        }
        (chain, result.0, result.1)
    }

    /// Number of 8-connected groups among live nodes satisfying `member`.
    fn count_groups(&self, member: impl Fn(usize) -> bool) -> usize {
        let mut seen = vec![false; self.pts.len()];
        let mut groups = 0;
        let mut stack = Vec::new();
        for s in 0..self.pts.len() {
            if !self.alive[s] || seen[s] || !member(s) {
                continue;
            }
            groups += 1;
            seen[s] = true;
            stack.push(s);
            while let Some(u) = stack.pop() {
                for k in 0..8 {
                    if let Some(v) = self.neighbour(u, k) {
                        if !seen[v] && member(v) {
                            seen[v] = true;
                            stack.push(v);
                        }
                    }
                }
            }
        }
        groups
    }

    /// Dijkstra from node `src` with step costs 1 (orthogonal) and √2
    /// (diagonal) over live nodes. Returns the farthest node (ties: first
    /// in raster order), its distance and the predecessor table.
    fn dijkstra(&self, src: usize) -> (usize, f64, Vec<u32>) {
        let n = self.pts.len();
        let mut dist = vec![f64::INFINITY; n];
        let mut prev = vec![NONE; n];
        let mut heap: BinaryHeap<Reverse<(u64, u32)>> = BinaryHeap::new();
        dist[src] = 0.0;
        heap.push(Reverse((0f64.to_bits(), src as u32)));
        while let Some(Reverse((dbits, u))) = heap.pop() {
            let u = u as usize;
            let d = f64::from_bits(dbits);
            if d > dist[u] {
                continue;
            }
            for k in 0..8 {
                let Some(v) = self.neighbour(u, k) else {
                    continue;
                };
                let nd = d + if k % 2 == 1 { SQRT_2 } else { 1.0 };
                if nd < dist[v] {
                    dist[v] = nd;
                    prev[v] = u as u32;
                    // Non-negative floats order like their bit patterns.
                    heap.push(Reverse((nd.to_bits(), v as u32)));
                }
            }
        }
        let mut far = src;
        for i in 0..n {
            if dist[i].is_finite() && dist[i] > dist[far] {
                far = i;
            }
        }
        (far, dist[far], prev)
    }

    /// The longest shortest path by a double Dijkstra sweep over live nodes.
    fn longest_path(&self) -> (Vec<(u32, u32)>, f64) {
        let live = self.live();
        let Some(&first) = live.first() else {
            return (Vec::new(), 0.0);
        };
        let start = live
            .iter()
            .copied()
            .find(|&i| self.kind(i) == PixelKind::End)
            .unwrap_or(first);
        let (a, _, _) = self.dijkstra(start);
        let (b, len, prev) = self.dijkstra(a);
        let mut path = vec![self.pts[b]];
        let mut cur = b;
        while cur != a {
            cur = prev[cur] as usize;
            path.push(self.pts[cur]);
        }
        let (p0, p1) = (path[0], path[path.len() - 1]);
        if (p1.1, p1.0) < (p0.1, p0.0) {
            path.reverse();
        }
        (path, len)
    }
}

/// The ordered path through an 8-connected set of pixels: the longest
/// shortest path found by a double sweep of Dijkstra's algorithm (from the
/// first end point, or the first pixel when there is none, to the farthest
/// pixel, then from there to the farthest again), with step costs 1 and √2.
/// On a simple curve this is the curve from one end to the other; on a tree
/// it is the longest end-to-end path. Returns the path, `(x, y)`, starting at
/// its end with the smaller `(y, x)`, and its length.
pub fn ordered_path(pixels: &[(u32, u32)]) -> (Vec<(u32, u32)>, f64) {
    let mut sorted = pixels.to_vec();
    sorted.sort_by_key(|&(x, y)| (y, x));
    sorted.dedup();
    SkeletonGraph::new(&sorted).longest_path()
}

/// One component as horizontal spans per row, for exact distances to the
/// nearest pixel outside it (the Euclidean distance transform of the
/// component, evaluated only where asked).
#[derive(Debug, Default, Clone)]
pub(crate) struct ComponentRows {
    width: u32,
    height: u32,
    y_min: u32,
    /// `spans[row_start[r]..row_start[r + 1]]` are the spans of row
    /// `y_min + r`, left to right.
    row_start: Vec<u32>,
    /// `(x0, x1)`, `x1` exclusive.
    spans: Vec<(u32, u32)>,
}

impl ComponentRows {
    /// Starts a component of an image `width x height` whose first row is `y_min`.
    pub(crate) fn reset(&mut self, width: u32, height: u32, y_min: u32) {
        self.width = width;
        self.height = height;
        self.y_min = y_min;
        self.row_start.clear();
        self.row_start.push(0);
        self.spans.clear();
    }

    /// Adds a span; spans must come in raster order.
    pub(crate) fn push(&mut self, y: u32, x0: u32, x1: u32) {
        let r = (y - self.y_min) as usize;
        while self.row_start.len() < r + 2 {
            self.row_start.push(self.spans.len() as u32);
        }
        self.spans.push((x0, x1));
        self.row_start[r + 1] = self.spans.len() as u32;
    }

    /// Squared horizontal distance from `(x, y)` to the nearest pixel of row
    /// `y` outside the component; `None` when the whole row is inside.
    #[inline]
    fn row_gap2(&self, x: u32, y: u32) -> Option<u64> {
        let r = y.wrapping_sub(self.y_min) as usize;
        if r + 1 >= self.row_start.len() {
            return Some(0);
        }
        let spans = &self.spans[self.row_start[r] as usize..self.row_start[r + 1] as usize];
        let Some(&(x0, x1)) = spans.iter().find(|&&(x0, x1)| x0 <= x && x < x1) else {
            return Some(0);
        };
        let left = (x0 > 0).then(|| u64::from(x - x0 + 1));
        let right = (x1 < self.width).then(|| u64::from(x1 - x));
        match (left, right) {
            (Some(l), Some(r)) => Some(l.min(r).pow(2)),
            (Some(d), None) | (None, Some(d)) => Some(d * d),
            (None, None) => None,
        }
    }

    /// Euclidean distance from `(x, y)` to the nearest image pixel outside
    /// the component, exact: the minimum over rows of the row's nearest
    /// outside pixel, visiting rows by growing distance and stopping once
    /// the row distance alone reaches the best found. Pixels beyond the
    /// border do not count (as `scipy.ndimage.distance_transform_edt`).
    /// `None` when every image pixel is inside.
    pub(crate) fn distance(&self, x: u32, y: u32) -> Option<f64> {
        let h = i64::from(self.height);
        let yi = i64::from(y);
        let mut best: Option<u64> = None;
        let mut dy: i64 = 0;
        loop {
            let dy2 = (dy * dy) as u64;
            if best.is_some_and(|b| dy2 >= b) {
                break;
            }
            let (up, down) = (yi - dy, yi + dy);
            if up < 0 && down >= h {
                break;
            }
            for r in [up, down] {
                if r >= 0 && r < h {
                    if let Some(g) = self.row_gap2(x, r as u32) {
                        let d2 = dy2 + g;
                        if best.is_none_or(|b| d2 < b) {
                            best = Some(d2);
                        }
                    }
                }
                if dy == 0 {
                    break;
                }
            }
            dy += 1;
        }
        best.map(|b| (b as f64).sqrt())
    }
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
