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

struct Run {
    y: u32,
    x0: u32,
    x1: u32, // exclusive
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
    let width = mask.width();
    let height = mask.height();
    let w = width as usize;
    let data = mask.as_raw();
    let reach = u32::from(connectivity == Connectivity::Eight);

    let mut runs: Vec<Run> = Vec::new();
    let mut parent: Vec<u32> = Vec::new();
    let mut prev_start = 0usize;
    let mut prev_end = 0usize;
    for y in 0..height {
        let row = &data[y as usize * w..(y as usize + 1) * w];
        let row_start = runs.len();
        let mut x = 0usize;
        let mut scan = prev_start;
        while x < w {
            let Some(off) = row[x..].iter().position(|&v| v != 0) else {
                break;
            };
            let x0 = x + off;
            let len = row[x0..].iter().position(|&v| v == 0).unwrap_or(w - x0);
            let x1 = x0 + len;
            let id = runs.len() as u32;
            runs.push(Run {
                y,
                x0: x0 as u32,
                x1: x1 as u32,
            });
            parent.push(id);
            // Previous-row runs that end before this one starts (minus the
            // diagonal reach) can touch no later run either.
            while scan < prev_end && runs[scan].x1 + reach <= x0 as u32 {
                scan += 1;
            }
            let mut k = scan;
            while k < prev_end && runs[k].x0 < x1 as u32 + reach {
                union(&mut parent, id, k as u32);
                k += 1;
            }
            x = x1;
        }
        prev_start = row_start;
        prev_end = runs.len();
    }

    let mut final_label = vec![0u32; runs.len()];
    let mut components: Vec<ComponentStats> = Vec::new();
    let mut labels = vec![0u32; w * height as usize];
    for (i, run) in runs.iter().enumerate() {
        let root = find(&mut parent, i as u32) as usize;
        if final_label[root] == 0 {
            components.push(ComponentStats {
                label: components.len() as u32 + 1,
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
            final_label[root] = components.len() as u32;
        }
        let label = final_label[root];
        final_label[i] = label;
        let c = &mut components[label as usize - 1];
        let len = u64::from(run.x1 - run.x0);
        c.area_px += len as usize;
        c.sum_x += (u64::from(run.x0) + u64::from(run.x1) - 1) * len / 2;
        c.sum_y += u64::from(run.y) * len;
        c.bbox.x_min = c.bbox.x_min.min(run.x0);
        c.bbox.x_max = c.bbox.x_max.max(run.x1 - 1);
        c.bbox.y_max = c.bbox.y_max.max(run.y);
        let start = run.y as usize * w;
        labels[start + run.x0 as usize..start + run.x1 as usize].fill(label);
    }

    Labels {
        width,
        height,
        labels,
        components,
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
