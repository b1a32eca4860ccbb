//! Exact Euclidean distances to the background, evaluated only where
//! asked: [`distance_to_background`] on a mask, and `ComponentRows` (one
//! component as spans per row) for the width measure of step 4.

use crate::mask::BinaryMask;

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
