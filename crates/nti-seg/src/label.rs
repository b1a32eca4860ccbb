//! Step 1 and 2 of the post-processing: connected components of a mask
//! ([`label_components`]) and small-component removal
//! ([`remove_small_components`]).

use crate::mask::{BinaryMask, PixelBox};
use serde::{Deserialize, Serialize};

/// Which neighbours join two foreground pixels into one component.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Connectivity {
    /// Edge neighbours only (up, down, left, right): the paper's
    /// "1-connectivity", `scipy.ndimage.label`'s default structure.
    #[default]
    Four,
    /// Edge and corner neighbours: scikit-image's `connectivity=2`.
    Eight,
}

/// Area, extent and centroid sums of one labelled component.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ComponentStats {
    /// The component's label, `1..=count`.
    pub label: u32,
    /// Number of pixels.
    pub area_px: usize,
    /// Bounding box.
    pub bbox: PixelBox,
    /// Sum of the pixels' column indices (for the mean x of step 5).
    pub sum_x: u64,
    /// Sum of the pixels' row indices.
    pub sum_y: u64,
}

impl ComponentStats {
    /// Mean column of the component's pixels.
    pub fn mean_x_px(&self) -> f64 {
        self.sum_x as f64 / self.area_px as f64
    }

    /// Mean row of the component's pixels.
    pub fn mean_y_px(&self) -> f64 {
        self.sum_y as f64 / self.area_px as f64
    }
}

/// A label image: `0` on the background, `1..=count` on the components,
/// numbered in the raster order of each component's first pixel (the order
/// `scipy.ndimage.label` uses).
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    width: u32,
    height: u32,
    labels: Vec<u32>,
    components: Vec<ComponentStats>,
}

impl Labels {
    /// Number of components.
    pub fn count(&self) -> usize {
        self.components.len()
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The row-major label image.
    pub fn as_raw(&self) -> &[u32] {
        &self.labels
    }

    /// The label at `(x, y)`, `0` for background or outside the image.
    pub fn get(&self, x: i64, y: i64) -> u32 {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return 0;
        }
        self.labels[y as usize * self.width as usize + x as usize]
    }

    /// Statistics of every component, index `label - 1`.
    pub fn components(&self) -> &[ComponentStats] {
        &self.components
    }

    /// The mask of the components whose area is strictly greater than
    /// `max_area_px`: the same rule as [`remove_small_components`].
    pub fn mask_without_small(&self, max_area_px: usize) -> BinaryMask {
        let keep: Vec<u8> = std::iter::once(0)
            .chain(
                self.components
                    .iter()
                    .map(|c| u8::from(c.area_px > max_area_px)),
            )
            .collect();
        let data = self.labels.iter().map(|&l| keep[l as usize]).collect();
        // Sizes come from a valid mask.
        BinaryMask::from_raw(self.width, self.height, data)
            .unwrap_or_else(|_| unreachable_mask(self.width, self.height))
    }

    /// The mask of one component (all background for an unknown label).
    pub fn component_mask(&self, label: u32) -> BinaryMask {
        let data = self
            .labels
            .iter()
            .map(|&l| u8::from(l == label && label != 0))
            .collect();
        BinaryMask::from_raw(self.width, self.height, data)
            .unwrap_or_else(|_| unreachable_mask(self.width, self.height))
    }
}

fn unreachable_mask(width: u32, height: u32) -> BinaryMask {
    // Only reachable for a zero-size image, which `BinaryMask` cannot hold.
    BinaryMask::new(width.max(1), height.max(1))
        .unwrap_or_else(|_| unreachable!("a 1x1 mask is always valid"))
}

/// One horizontal run of foreground pixels, `x0..x1` on row `y`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Run {
    pub(crate) y: u32,
    pub(crate) x0: u32,
    pub(crate) x1: u32, // exclusive
}

fn find(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let grand = parent[parent[i as usize] as usize];
        parent[i as usize] = grand;
        i = grand;
    }
    i
}

fn union(parent: &mut [u32], a: u32, b: u32) {
    let ra = find(parent, a);
    let rb = find(parent, b);
    if ra < rb {
        parent[rb as usize] = ra;
    } else if rb < ra {
        parent[ra as usize] = rb;
    }
}

/// Index of the first byte of `row` at or after `from` that is non-zero
/// (`want_set`) or zero (`!want_set`); `row.len()` when there is none.
/// Skips eight bytes at a time over the long stretches of background (and
/// of foreground) a mask has.
#[inline]
pub(crate) fn scan_row(row: &[u8], from: usize, want_set: bool) -> usize {
    let mut i = from;
    if want_set {
        // Background: 32 bytes at a time (a fold the compiler vectorises).
        while i + 32 <= row.len() && row[i..i + 32].iter().fold(0u8, |a, &b| a | b) == 0 {
            i += 32;
        }
    }
    // Mask bytes are 0 or 1, so a word of eight foreground bytes is this.
    const ALL_SET: u64 = 0x0101_0101_0101_0101;
    while i + 8 <= row.len() {
        let mut word = [0u8; 8];
        word.copy_from_slice(&row[i..i + 8]);
        let v = u64::from_le_bytes(word);
        if (want_set && v != 0) || (!want_set && v != ALL_SET) {
            break;
        }
        i += 8;
    }
    while i < row.len() && (row[i] != 0) != want_set {
        i += 1;
    }
    i
}

/// Run-based labelling with buffers kept between frames: one union-find
/// node per run, labels in raster order of each component's first pixel.
#[derive(Debug, Default, Clone)]
pub(crate) struct RunLabeling {
    /// Every foreground run, in raster order.
    pub(crate) runs: Vec<Run>,
    /// Final label (`1..=count`) of each run.
    pub(crate) run_label: Vec<u32>,
    /// Statistics of each component, index `label - 1`.
    pub(crate) components: Vec<ComponentStats>,
    /// Run indices grouped by component (raster order within each).
    pub(crate) by_component: Vec<u32>,
    /// `by_component[start[l - 1]..start[l]]` are the runs of label `l`.
    pub(crate) start: Vec<u32>,
    parent: Vec<u32>,
}

impl RunLabeling {
    /// Labels the `width`-wide row-major 0/1 `data`.
    pub(crate) fn label(&mut self, data: &[u8], width: usize, connectivity: Connectivity) {
        self.runs.clear();
        self.parent.clear();
        self.components.clear();
        let reach = u32::from(connectivity == Connectivity::Eight);
        let mut prev_start = 0usize;
        let mut prev_end = 0usize;
        for (y, row) in data.chunks_exact(width).enumerate() {
            let row_start = self.runs.len();
            let mut x = 0usize;
            let mut scan = prev_start;
            loop {
                let x0 = scan_row(row, x, true);
                if x0 >= width {
                    break;
                }
                let x1 = scan_row(row, x0, false);
                let id = self.runs.len() as u32;
                self.runs.push(Run {
                    y: y as u32,
                    x0: x0 as u32,
                    x1: x1 as u32,
                });
                self.parent.push(id);
                // Previous-row runs that end before this one starts (minus
                // the diagonal reach) can touch no later run either.
                while scan < prev_end && self.runs[scan].x1 + reach <= x0 as u32 {
                    scan += 1;
                }
                let mut k = scan;
                while k < prev_end && self.runs[k].x0 < x1 as u32 + reach {
                    union(&mut self.parent, id, k as u32);
                    k += 1;
                }
                x = x1;
            }
            prev_start = row_start;
            prev_end = self.runs.len();
        }

        self.run_label.clear();
        self.run_label.resize(self.runs.len(), 0);
        for i in 0..self.runs.len() {
            let run = self.runs[i];
            let root = find(&mut self.parent, i as u32) as usize;
            // Roots come first in raster order (union keeps the smaller
            // index), so a root's label is set before its members'.
            if self.run_label[root] == 0 {
                self.components.push(ComponentStats {
                    label: self.components.len() as u32 + 1,
                    area_px: 0,
                    bbox: PixelBox {
                        x_min: run.x0,
                        y_min: run.y,
                        x_max: run.x1 - 1,
                        y_max: run.y,
                    },
                    sum_x: 0,
                    sum_y: 0,
                });
                self.run_label[root] = self.components.len() as u32;
            }
            let label = self.run_label[root];
            self.run_label[i] = label;
            let c = &mut self.components[label as usize - 1];
            let len = u64::from(run.x1 - run.x0);
            c.area_px += len as usize;
            c.sum_x += (u64::from(run.x0) + u64::from(run.x1) - 1) * len / 2;
            c.sum_y += u64::from(run.y) * len;
            c.bbox.x_min = c.bbox.x_min.min(run.x0);
            c.bbox.x_max = c.bbox.x_max.max(run.x1 - 1);
            c.bbox.y_max = c.bbox.y_max.max(run.y);
        }

        // Counting sort of the runs by label (stable: raster order kept).
        let n = self.components.len();
        self.start.clear();
        self.start.resize(n + 1, 0);
        for &l in &self.run_label {
            self.start[l as usize] += 1;
        }
        for l in 0..n {
            self.start[l + 1] += self.start[l];
        }
        self.by_component.clear();
        self.by_component.resize(self.runs.len(), 0);
        // Reuse `parent` as the per-label write cursor.
        self.parent.clear();
        self.parent.extend_from_slice(&self.start[..n]);
        for (i, &l) in self.run_label.iter().enumerate() {
            let slot = &mut self.parent[l as usize - 1];
            self.by_component[*slot as usize] = i as u32;
            *slot += 1;
        }
    }

    /// The runs of component `label` in raster order.
    pub(crate) fn component_runs(&self, label: u32) -> impl Iterator<Item = Run> + '_ {
        let l = label as usize;
        let range = if l >= 1 && l < self.start.len() {
            self.start[l - 1] as usize..self.start[l] as usize
        } else {
            0..0
        };
        self.by_component[range]
            .iter()
            .map(|&i| self.runs[i as usize])
    }
}

/// Step 1: label the connected components of `mask`.
///
/// Works on horizontal runs of foreground pixels (one union-find node per
/// run, not per pixel), so its cost grows with the number of runs rather
/// than the image area. Labels are numbered in raster order of each
/// component's first pixel, identical to `scipy.ndimage.label` with its
/// default (4-neighbour) structure for [`Connectivity::Four`] and a full
/// 3×3 structure for [`Connectivity::Eight`].
///
/// Label the *mask*, never a skeleton with 4-connectivity: a one-pixel-wide
/// diagonal skeleton falls apart into single pixels under edge adjacency.
///
/// ```
/// use nti_seg::{label_components, BinaryMask, Connectivity};
/// // Two pixels touching at a corner: two components with 4, one with 8.
/// let mask = BinaryMask::from_fn(2, 2, |x, y| x == y).unwrap();
/// assert_eq!(label_components(&mask, Connectivity::Four).count(), 2);
/// assert_eq!(label_components(&mask, Connectivity::Eight).count(), 1);
/// ```
pub fn label_components(mask: &BinaryMask, connectivity: Connectivity) -> Labels {
    let mut runs = RunLabeling::default();
    runs.label(mask.as_raw(), mask.width() as usize, connectivity);
    let w = mask.width() as usize;
    let mut labels = vec![0u32; mask.as_raw().len()];
    for (run, &label) in runs.runs.iter().zip(&runs.run_label) {
        let start = run.y as usize * w;
        labels[start + run.x0 as usize..start + run.x1 as usize].fill(label);
    }
    Labels {
        width: mask.width(),
        height: mask.height(),
        labels,
        components: runs.components,
    }
}

/// Step 2: remove every component whose area satisfies
/// **`area_px <= max_area_px`** (components of exactly `max_area_px` pixels
/// are removed; `max_area_px = 0` removes nothing). This is the inequality of
/// `skimage.morphology.remove_small_objects(mask, max_size=max_area_px)`.
///
/// ```
/// use nti_seg::{remove_small_components, BinaryMask, Connectivity};
/// // A 3-pixel bar and a lone pixel.
/// let mask = BinaryMask::from_fn(5, 1, |x, _| x != 3).unwrap();
/// let cleaned = remove_small_components(&mask, 1, Connectivity::Four);
/// assert_eq!(cleaned.count(), 3);
/// ```
pub fn remove_small_components(
    mask: &BinaryMask,
    max_area_px: usize,
    connectivity: Connectivity,
) -> BinaryMask {
    if max_area_px == 0 {
        return mask.clone();
    }
    label_components(mask, connectivity).mask_without_small(max_area_px)
}
