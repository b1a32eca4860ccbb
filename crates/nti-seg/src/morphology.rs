//! Binary morphology with a square (L∞) structuring element on bit-packed
//! rows: [`dilate`] and [`erode`], identical to imageproc's
//! `morphology::{dilate, erode}` with `Norm::LInf` (which the coarse
//! segmenter used before and which its tests keep as the reference).
//!
//! A row of the image is a run of 64-bit words, one bit per pixel, so one
//! word operation handles 64 pixels. The square of radius `k` is separable:
//! a horizontal pass (the row OR-ed, or AND-ed, with itself shifted by
//! `-k..=k` pixels) then a vertical pass over the `2k + 1` rows around each
//! row. Pixels beyond the border are background for a dilation and do not
//! count for an erosion (an object touching the border is not eaten from
//! that side), as with imageproc's distance transform.
//!
//! imageproc caps its distances at `min(width + height, 255)`: a radius at
//! least that large dilates every image to all foreground and erodes every
//! image to all background, even an empty one. These functions do the same.

use crate::mask::BinaryMask;

/// A binary image, one bit per pixel: row `y` is the words
/// `words[y * stride..(y + 1) * stride]`, pixel `x` bit `x % 64` of word
/// `x / 64`. Bits past the width in a row's last word are always 0.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub(crate) struct BitMask {
    width: usize,
    height: usize,
    stride: usize,
    words: Vec<u64>,
}

/// For each byte value `b`, the eight bytes (little-endian) whose byte `j`
/// is bit `j` of `b`.
const BYTES_OF_BITS: [u64; 256] = {
    let mut table = [0u64; 256];
    let mut b = 0;
    while b < 256 {
        let mut j = 0;
        while j < 8 {
            table[b] |= ((b as u64 >> j) & 1) << (8 * j);
            j += 1;
        }
        b += 1;
    }
    table
};

/// Which way a morphological pass combines the pixels under the element.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Op {
    Dilate,
    Erode,
}

impl BitMask {
    /// An all-background image of `width x height` (either may be 0).
    pub(crate) fn new(width: usize, height: usize) -> Self {
        let stride = width.div_ceil(64);
        Self {
            width,
            height,
            stride,
            words: vec![0; stride * height],
        }
    }

    /// Gives the image the size `width x height`, all background.
    pub(crate) fn reset(&mut self, width: usize, height: usize) {
        self.width = width;
        self.height = height;
        self.stride = width.div_ceil(64);
        self.words.clear();
        self.words.resize(self.stride * height, 0);
    }

    /// Gives the image the size `width x height` without clearing it when
    /// the size is unchanged: the contents are then the last writer's, so
    /// callers must overwrite every word (keeping the bits past the width 0,
    /// as every writer does).
    pub(crate) fn resize_for_overwrite(&mut self, width: usize, height: usize) {
        if self.width != width || self.height != height || self.words.len() != self.stride * height
        {
            self.reset(width, height);
        }
    }

    /// Makes `self` a copy of `source`, reusing its buffer.
    pub(crate) fn copy_from(&mut self, source: &BitMask) {
        self.width = source.width;
        self.height = source.height;
        self.stride = source.stride;
        self.words.clear();
        self.words.extend_from_slice(&source.words);
    }

    /// Words per row.
    pub(crate) fn stride(&self) -> usize {
        self.stride
    }

    /// All words, row after row.
    pub(crate) fn words(&self) -> &[u64] {
        &self.words
    }

    /// All words, row after row (callers keep the bits past the width 0).
    pub(crate) fn words_mut(&mut self) -> &mut [u64] {
        &mut self.words
    }

    /// The bit image of a byte mask.
    pub(crate) fn from_mask(mask: &BinaryMask) -> Self {
        let (w, h) = (mask.width() as usize, mask.height() as usize);
        let mut out = Self::new(w, h);
        for (row, words) in mask
            .as_raw()
            .chunks_exact(w)
            .zip(out.words.chunks_exact_mut(out.stride))
        {
            for (chunk, word) in row.chunks(64).zip(words.iter_mut()) {
                *word = chunk
                    .iter()
                    .enumerate()
                    .fold(0u64, |acc, (i, &v)| acc | (u64::from(v != 0) << i));
            }
        }
        out
    }

    /// Writes the image as 0/1 bytes into `out` (`width * height` long).
    pub(crate) fn write_bytes(&self, out: &mut [u8]) {
        if self.width == 0 {
            return;
        }
        for (row, words) in out
            .chunks_exact_mut(self.width)
            .zip(self.words.chunks_exact(self.stride))
        {
            for (chunk, &word) in row.chunks_mut(64).zip(words) {
                if word == 0 {
                    chunk.fill(0);
                } else {
                    // Eight bits at a time, each to its 0/1 byte.
                    for (j, eight) in chunk.chunks_mut(8).enumerate() {
                        let bytes =
                            BYTES_OF_BITS[((word >> (8 * j)) & 0xff) as usize].to_le_bytes();
                        eight.copy_from_slice(&bytes[..eight.len()]);
                    }
                }
            }
        }
    }

    /// The mask of the bits past the width in a row's last word.
    fn tail_mask(&self) -> u64 {
        match self.width % 64 {
            0 => 0,
            r => !0u64 << r,
        }
    }

    /// Whether imageproc's capped distances make a radius-`k` operation
    /// cover the whole image (see the module documentation).
    fn radius_covers_everything(&self, k: u8) -> bool {
        u64::from(k) >= (self.width as u64 + self.height as u64).min(255)
    }

    /// `self` with every pixel set to `on` (bits past the width stay 0).
    fn fill(&mut self, on: bool) {
        let tail = self.tail_mask();
        let stride = self.stride;
        for row in self.words.chunks_exact_mut(stride) {
            row.fill(if on { !0 } else { 0 });
            if let Some(last) = row.last_mut() {
                *last &= !tail;
            }
        }
    }

    /// The dilation (`op == Dilate`) or erosion of `self` by the square of
    /// radius `k`, written into `out`; `tmp` is scratch.
    fn square(&self, k: u8, op: Op, out: &mut BitMask, tmp: &mut BitMask) {
        // Every branch below writes every word of `out` (and of `tmp`).
        out.resize_for_overwrite(self.width, self.height);
        if self.width == 0 || self.height == 0 {
            return;
        }
        if k == 0 {
            out.words.copy_from_slice(&self.words);
            return;
        }
        if self.radius_covers_everything(k) {
            out.fill(op == Op::Dilate);
            return;
        }
        tmp.resize_for_overwrite(self.width, self.height);
        let tail = self.tail_mask();
        let stride = self.stride;
        // Horizontal pass, one row at a time: k steps of radius 1, the
        // first from the source row.
        for (src, dst) in self
            .words
            .chunks_exact(stride)
            .zip(tmp.words.chunks_exact_mut(stride))
        {
            match op {
                Op::Dilate => {
                    dilate_row_by_one(src, dst, tail);
                    for _ in 1..k {
                        dilate_row_by_one_in_place(dst, tail);
                    }
                }
                Op::Erode => {
                    erode_row_by_one(src, dst, tail);
                    for _ in 1..k {
                        erode_row_by_one_in_place(dst, tail);
                    }
                }
            }
        }
        // Vertical pass: each row from the 2k + 1 rows around it that lie
        // in the image, combined a whole row at a time.
        let k = usize::from(k);
        let rows = &tmp.words;
        for (y, dst) in out.words.chunks_exact_mut(stride).enumerate() {
            let lo = y.saturating_sub(k);
            let hi = (y + k).min(self.height - 1);
            let mut window = rows[lo * stride..(hi + 1) * stride].chunks_exact(stride);
            if let Some(first) = window.next() {
                dst.iter_mut().zip(first).for_each(|(d, &w)| *d = w);
            }
            for row in window {
                match op {
                    Op::Dilate => dst.iter_mut().zip(row).for_each(|(d, &w)| *d |= w),
                    Op::Erode => dst.iter_mut().zip(row).for_each(|(d, &w)| *d &= w),
                }
            }
        }
    }

    /// Dilation by the square of radius `k` into `out` (`tmp` is scratch).
    pub(crate) fn dilate_into(&self, k: u8, out: &mut BitMask, tmp: &mut BitMask) {
        self.square(k, Op::Dilate, out, tmp);
    }

    /// Erosion by the square of radius `k` into `out` (`tmp` is scratch).
    pub(crate) fn erode_into(&self, k: u8, out: &mut BitMask, tmp: &mut BitMask) {
        self.square(k, Op::Erode, out, tmp);
    }
}

/// One word of a radius-1 step: the word `w` OR-ed (dilation) or AND-ed
/// (erosion) with itself shifted one pixel each way, `left` being bit 63 of
/// the word before and `right` bit 0 of the word after (in place).
#[inline(always)]
fn step_word(op: Op, w: u64, left: u64, right: u64) -> u64 {
    let from_left = (w << 1) | left;
    let from_right = (w >> 1) | (right << 63);
    match op {
        Op::Dilate => w | from_left | from_right,
        Op::Erode => w & from_left & from_right,
    }
}

/// A radius-1 step of the row `src` into `dst`. Beyond both ends of the
/// row lies background for a dilation and foreground for an erosion (which
/// then does not eat objects from the border); the bits past the width read
/// the same way and are 0 again in `dst`.
#[inline(always)]
fn row_step(op: Op, src: &[u64], dst: &mut [u64], tail: u64) {
    let outside = match op {
        Op::Dilate => 0,
        Op::Erode => !0u64,
    };
    let n = src.len();
    let word = |i: usize| {
        if i + 1 == n {
            // Past the width: what lies beyond the row.
            (src[i] & !tail) | (outside & tail)
        } else {
            src[i]
        }
    };
    let mut left = outside & 1;
    for (i, d) in dst.iter_mut().enumerate() {
        let w = word(i);
        let right = if i + 1 < n {
            word(i + 1) & 1
        } else {
            outside & 1
        };
        *d = step_word(op, w, left, right);
        left = w >> 63;
    }
    if let Some(last) = dst.last_mut() {
        *last &= !tail;
    }
}

/// [`row_step`] in place.
#[inline(always)]
fn row_step_in_place(op: Op, row: &mut [u64], tail: u64) {
    let outside = match op {
        Op::Dilate => 0,
        Op::Erode => !0u64,
    };
    let n = row.len();
    if let Some(last) = row.last_mut() {
        *last = (*last & !tail) | (outside & tail);
    }
    let mut left = outside & 1;
    for i in 0..n {
        let w = row[i];
        let right = if i + 1 < n {
            row[i + 1] & 1
        } else {
            outside & 1
        };
        row[i] = step_word(op, w, left, right);
        left = w >> 63;
    }
    if let Some(last) = row.last_mut() {
        *last &= !tail;
    }
}

fn dilate_row_by_one(src: &[u64], dst: &mut [u64], tail: u64) {
    row_step(Op::Dilate, src, dst, tail);
}

fn dilate_row_by_one_in_place(row: &mut [u64], tail: u64) {
    row_step_in_place(Op::Dilate, row, tail);
}

fn erode_row_by_one(src: &[u64], dst: &mut [u64], tail: u64) {
    row_step(Op::Erode, src, dst, tail);
}

fn erode_row_by_one_in_place(row: &mut [u64], tail: u64) {
    row_step_in_place(Op::Erode, row, tail);
}

/// The dilation of `mask` by the square of radius `radius_px` (a pixel is
/// set when a set pixel lies within L∞ distance `radius_px`), identical to
/// `imageproc::morphology::dilate(&mask.to_gray(), Norm::LInf, radius_px)`,
/// including its cap: a radius of at least `min(width + height, 255)` sets
/// every pixel.
///
/// ```
/// use nti_seg::{morphology, BinaryMask};
/// let dot = BinaryMask::from_fn(5, 5, |x, y| x == 2 && y == 2).unwrap();
/// let square = morphology::dilate(&dot, 1);
/// assert_eq!(square.count(), 9);
/// assert!(square.get(1, 1) && square.get(3, 3) && !square.get(0, 2));
/// ```
pub fn dilate(mask: &BinaryMask, radius_px: u8) -> BinaryMask {
    apply(mask, radius_px, Op::Dilate)
}

/// The erosion of `mask` by the square of radius `radius_px` (a pixel stays
/// set when every image pixel within L∞ distance `radius_px` is set; pixels
/// beyond the border do not count), identical to
/// `imageproc::morphology::erode(&mask.to_gray(), Norm::LInf, radius_px)`,
/// including its cap: a radius of at least `min(width + height, 255)` clears
/// every pixel.
///
/// ```
/// use nti_seg::{morphology, BinaryMask};
/// // A 3x3 block in the corner of a 5x5 image erodes to its inner corner:
/// // the border does not erode it.
/// let block = BinaryMask::from_fn(5, 5, |x, y| x < 3 && y < 3).unwrap();
/// let eroded = morphology::erode(&block, 1);
/// assert_eq!(eroded.count(), 4);
/// assert!(eroded.get(0, 0) && eroded.get(1, 1) && !eroded.get(2, 2));
/// ```
pub fn erode(mask: &BinaryMask, radius_px: u8) -> BinaryMask {
    apply(mask, radius_px, Op::Erode)
}

fn apply(mask: &BinaryMask, radius_px: u8, op: Op) -> BinaryMask {
    let bits = BitMask::from_mask(mask);
    let mut out = BitMask::default();
    let mut tmp = BitMask::default();
    bits.square(radius_px, op, &mut out, &mut tmp);
    let mut data = vec![0u8; mask.as_raw().len()];
    out.write_bytes(&mut data);
    BinaryMask::from_binary_vec(mask.width(), mask.height(), data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn write_bytes_expands_every_bit() {
        let mut state = 12345u64;
        for width in [1usize, 7, 8, 9, 63, 64, 65, 130] {
            let height = 3;
            let mut bits = BitMask::new(width, height);
            let stride = bits.stride();
            let tail = match width % 64 {
                0 => 0,
                r => !0u64 << r,
            };
            for (i, w) in bits.words_mut().iter_mut().enumerate() {
                state = state
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                *w = state;
                if i % stride == stride - 1 {
                    *w &= !tail;
                }
            }
            let mut bytes = vec![7u8; width * height];
            bits.write_bytes(&mut bytes);
            for y in 0..height {
                for x in 0..width {
                    let bit = (bits.words()[y * stride + x / 64] >> (x % 64)) & 1;
                    assert_eq!(u64::from(bytes[y * width + x]), bit, "{width} ({x}, {y})");
                }
            }
        }
    }
}
