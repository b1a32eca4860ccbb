//! Step 3 of the post-processing: thinning a mask to a one-pixel-wide
//! skeleton, pixel for pixel as `skimage.morphology.skeletonize` does on 2-D
//! input ([`skeletonize`]).

use crate::label::scan_row;
use crate::mask::BinaryMask;

/// Removal classes of the thinning, indexed by the 8-neighbourhood code
/// `Σ wᵢ·nᵢ` with weights
///
/// ```text
///   1   2   4
/// 128   .   8
///  64  32  16
/// ```
///
/// `1`: removable in the first sub-iteration, `2`: in the second, `3`: in
/// both, `0`: never.
///
/// **Provenance.** The table was derived by `scripts/seg_skeleton_lut.py`,
/// which treats `skimage.morphology.skeletonize` as a black box: it runs it
/// on images it makes and compares the outputs with a simulation of a
/// parallel two-sub-iteration thinning driven by a partly known table. Every
/// code met in an output is an entry 0 (the last iteration removes
/// nothing); the other entries are narrowed by probes designed around a
/// centre pixel with each neighbourhood (branching over the values still
/// possible and keeping those that reproduce scikit-image's output), then by
/// random probes. 255 of the 256 entries are pinned down that way. Entry 10
/// (north and east neighbours only) is removable, but no probe tells in
/// which sub-iteration: all three values 1, 2, 3 reproduce every output
/// probed, although such pixels are met thousands of times in each
/// sub-iteration; the script takes 3 there. The derived table
/// (`testdata/seg/skeleton_lut.json`, which a test checks against this
/// constant) reproduces scikit-image on 400 random validation masks, and
/// `tests/golden.rs` checks this crate's `skeletonize` against
/// scikit-image's output on the golden shapes and on 120 more seeded random
/// masks. It departs from the textbook conditions of Zhang and Suen (1984)
/// in a few dozen neighbourhoods, mostly two-neighbour line ends and
/// staircase corners.
const REMOVAL_TABLE: [u8; 256] = [
    0, 0, 0, 1, 0, 0, 1, 3, 0, 0, 3, 1, 1, 0, 1, 3, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 2, 0, 3, 0, 3, 3,
    0, 0, 0, 0, 0, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 3, 0, 2, 2,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0, 3, 0, 0, 0, 3, 0, 2, 0,
    0, 0, 3, 1, 0, 0, 1, 3, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1,
    3, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 3, 1, 3, 0, 0, 1, 3, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 3, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 3, 3, 0, 1, 0, 0, 0, 0, 2, 2, 0, 0, 2, 0, 0, 0,
];

// Interior pixels (code 255) are never listed as candidates: this needs
// their entry to be 0.
const _: () = assert!(REMOVAL_TABLE[255] == 0);

/// Thin every component of `mask` to a skeleton one pixel wide, identical to
/// `skimage.morphology.skeletonize(mask)` (Zhang and Suen, "A fast parallel
/// algorithm for thinning digital patterns", CACM 27(3), 1984, with the
/// removal table derived from scikit-image's behaviour, see `REMOVAL_TABLE`
/// in this file's source and `docs/seg.md`).
///
/// The image is treated as surrounded by background, so objects touching the
/// border thin exactly as scikit-image thins them. Each iteration runs two
/// sub-iterations; within one, every decision reads the image as it was at
/// the sub-iteration's start (a parallel step). The loop stops after an
/// iteration that removes nothing.
///
/// Unlike a full raster sweep per sub-iteration, only contour pixels are
/// visited: a pixel whose eight neighbours are all set has code 255, which
/// is never removable, so the work per sub-iteration is proportional to the
/// current contour, not the image. A pixel that survives two sub-iterations
/// in a row with an unchanged neighbourhood is dropped from the list until a
/// neighbour is removed (its code's entry is 0), so finished skeleton
/// branches cost nothing while thicker parts are still thinning.
///
/// ```
/// use nti_seg::{skeletonize, BinaryMask};
/// // A 3-pixel-thick horizontal bar thins to (about) its middle row.
/// let bar = BinaryMask::from_fn(9, 5, |x, y| (1..8).contains(&x) && (1..4).contains(&y)).unwrap();
/// let skeleton = skeletonize(&bar);
/// assert!(skeleton.get(4, 2) && !skeleton.get(4, 1) && !skeleton.get(4, 3));
/// assert!(skeleton.count() < bar.count() / 2);
/// ```
pub fn skeletonize(mask: &BinaryMask) -> BinaryMask {
    Skeletonizer::new().skeletonize(mask)
}

/// [`skeletonize`] with its image-sized buffers kept between calls, for a
/// stream of frames: after the first frame of a size, a call allocates
/// nothing and clears only the pixels the previous frame set. The result is
/// the same as [`skeletonize`]'s.
///
/// ```
/// use nti_seg::{skeletonize, BinaryMask, Skeletonizer};
/// let mut thinning = Skeletonizer::new();
/// let mut out = BinaryMask::new(1, 1).unwrap();
/// for r in 1..4u32 {
///     let disc = BinaryMask::from_fn(20, 20, |x, y| {
///         (x as i64 - 10).pow(2) + (y as i64 - 10).pow(2) <= i64::from(r * r)
///     })
///     .unwrap();
///     thinning.skeletonize_into(&disc, &mut out);
///     assert_eq!(out, skeletonize(&disc));
/// }
/// ```
#[derive(Debug, Default, Clone)]
pub struct Skeletonizer {
    thinner: Thinner,
}

impl Skeletonizer {
    /// Empty buffers (sized by the first frame).
    pub fn new() -> Self {
        Self::default()
    }

    /// The thinning of `mask`, as [`skeletonize`].
    pub fn skeletonize(&mut self, mask: &BinaryMask) -> BinaryMask {
        let mut out = BinaryMask::placeholder();
        self.skeletonize_into(mask, &mut out);
        out
    }

    /// The thinning of `mask` written into `out` (resized to the mask's size
    /// when it differs).
    pub fn skeletonize_into(&mut self, mask: &BinaryMask, out: &mut BinaryMask) {
        let w = mask.width() as usize;
        let thinner = &mut self.thinner;
        thinner.reset(mask.width(), mask.height());
        for (y, row) in mask.as_raw().chunks_exact(w).enumerate() {
            let mut x = 0;
            loop {
                let x0 = scan_row(row, x, true);
                if x0 >= w {
                    break;
                }
                let x1 = scan_row(row, x0, false);
                thinner.add_run(y as u32, x0 as u32, x1 as u32);
                x = x1;
            }
        }
        thinner.thin();
        out.resize_to(mask.width(), mask.height());
        thinner.write_to(out.data_mut());
    }
}

/// The thinning with its buffers kept between frames: a zero-padded copy of
/// the image (so that every pixel has eight readable neighbours) whose bytes
/// also say whether a pixel is in the candidate list, the neighbourhood code
/// of every pixel (computed once when loaded, then updated as neighbours go:
/// a removal clears one bit in each of its eight neighbours' codes, so an
/// evaluation is one table lookup), and the candidate lists. Clearing
/// after a frame touches only the pixels the frame set.
#[derive(Debug, Default, Clone)]
pub(crate) struct Thinner {
    width: usize,
    height: usize,
    /// Padded row length, `width + 2`.
    pw: usize,
    /// Padded image, `pw * (height + 2)` bytes: 0 on the background, an odd
    /// state on the foreground (bit 0 is the pixel; see the `FG_*` states).
    buf: Vec<u8>,
    /// Neighbourhood code of every foreground pixel, kept up to date as
    /// pixels go (entries off the foreground are meaningless).
    codes: Vec<u8>,
    candidates: Vec<usize>,
    next: Vec<usize>,
    removed: Vec<usize>,
    /// Every padded index set since the last reset (the runs loaded).
    loaded: Vec<(usize, usize)>,
}

/// Foreground, not in the candidate list.
const FG: u8 = 1;
/// Listed; its neighbourhood changed since it was last evaluated.
const FG_LISTED: u8 = 3;
/// Listed; survived one evaluation with its neighbourhood unchanged.
const FG_SURVIVED: u8 = 5;
/// Listed, neighbourhood changed in this sub-iteration (transient mark).
const FG_CHANGED: u8 = 7;

impl Thinner {
    /// Empties the image and sizes it to `width x height`.
    pub(crate) fn reset(&mut self, width: u32, height: u32) {
        let (w, h) = (width as usize, height as usize);
        if w != self.width || h != self.height {
            self.width = w;
            self.height = h;
            self.pw = w + 2;
            self.buf.clear();
            self.buf.resize(self.pw * (h + 2), 0);
            self.codes.clear();
            self.codes.resize(self.pw * (h + 2), 0);
        } else {
            // Every pixel a frame sets lies in one of its loaded runs.
            for &(a, b) in &self.loaded {
                self.buf[a..b].fill(0);
            }
        }
        self.loaded.clear();
        self.candidates.clear();
    }

    /// Padded index of pixel `(x, y)`.
    #[inline]
    pub(crate) fn index(&self, x: u32, y: u32) -> usize {
        (y as usize + 1) * self.pw + x as usize + 1
    }

    /// Sets the pixels `x0..x1` of row `y` (inside the image).
    pub(crate) fn add_run(&mut self, y: u32, x0: u32, x1: u32) {
        let a = self.index(x0, y);
        let b = a + (x1 - x0) as usize;
        self.buf[a..b].fill(FG);
        self.loaded.push((a, b));
    }

    /// The neighbourhood code of padded index `p` (never on the padding).
    #[inline]
    fn code(buf: &[u8], pw: usize, p: usize) -> u8 {
        // Three bounds checks per pixel instead of eight.
        let up = &buf[p - pw - 1..p - pw + 2];
        let mid = &buf[p - 1..p + 2];
        let down = &buf[p + pw - 1..p + pw + 2];
        (up[0] & 1)
            | (up[1] & 1) << 1
            | (up[2] & 1) << 2
            | (mid[2] & 1) << 3
            | (down[2] & 1) << 4
            | (down[1] & 1) << 5
            | (down[0] & 1) << 6
            | (mid[0] & 1) << 7
    }

    /// Thins the loaded image in place (see [`skeletonize`]).
    pub(crate) fn thin(&mut self) {
        let pw = self.pw;
        let pw_i = pw as isize;
        // Neighbour offsets in the padded buffer, in weight order 1, 2, ..., 128.
        let offsets: [isize; 8] = [-pw_i - 1, -pw_i, -pw_i + 1, 1, pw_i + 1, pw_i, pw_i - 1, -1];
        // A slice, not the Vec: its pointer and length stay in registers
        // across the pushes below.
        let buf: &mut [u8] = &mut self.buf;
        let codes: &mut [u8] = &mut self.codes;
        let candidates = &mut self.candidates;
        let next = &mut self.next;
        let removed = &mut self.removed;
        // Only contour pixels can be removed: a pixel whose eight
        // neighbours are all set has code 255, which is never removable.
        for &(a, b) in &self.loaded {
            for p in a..b {
                let c = Self::code(buf, pw, p);
                codes[p] = c;
                if c != 255 {
                    candidates.push(p);
                    buf[p] = FG_LISTED;
                }
            }
        }
        loop {
            let mut removed_this_iteration = 0usize;
            for class in [1u8, 2u8] {
                // Branch-free: write every candidate, advance on removal.
                removed.clear();
                removed.resize(candidates.len(), 0);
                let mut n_removed = 0usize;
                {
                    let slots: &mut [usize] = removed;
                    for &p in candidates.iter() {
                        slots[n_removed] = p;
                        n_removed += usize::from(REMOVAL_TABLE[codes[p] as usize] & class != 0);
                    }
                }
                removed.truncate(n_removed);
                for &p in removed.iter() {
                    buf[p] = 0;
                }
                removed_this_iteration += removed.len();
                // Neighbours of removed pixels: update their codes, list the
                // unlisted ones, mark every one as changed.
                next.clear();
                for &p in removed.iter() {
                    for (k, off) in offsets.into_iter().enumerate() {
                        let q = p.wrapping_add_signed(off);
                        // p is q's neighbour in the opposite direction.
                        codes[q] &= !(1u8 << ((k + 4) & 7));
                        match buf[q] {
                            FG => {
                                next.push(q);
                                buf[q] = FG_CHANGED;
                            }
                            FG_LISTED | FG_SURVIVED => buf[q] = FG_CHANGED,
                            _ => {}
                        }
                    }
                }
                let newly_listed = next.len();
                // A pixel that survived both sub-iterations with the same
                // neighbourhood has an entry of 0 for its code and stays
                // until a neighbour goes, which lists it again: drop it.
                for &p in candidates.iter() {
                    match buf[p] {
                        FG_CHANGED => {
                            buf[p] = FG_LISTED;
                            next.push(p);
                        }
                        FG_LISTED => {
                            buf[p] = FG_SURVIVED;
                            next.push(p);
                        }
                        FG_SURVIVED => buf[p] = FG,
                        _ => {} // removed
                    }
                }
                for &q in &next[..newly_listed] {
                    buf[q] = FG_LISTED;
                }
                std::mem::swap(candidates, next);
            }
            if removed_this_iteration == 0 {
                break;
            }
        }
    }

    /// Whether pixel `(x, y)` is set.
    #[inline]
    pub(crate) fn get(&self, x: u32, y: u32) -> bool {
        self.buf[self.index(x, y)] != 0
    }

    /// Copies the pixels of the loaded runs into a `width * height`
    /// row-major buffer whose other pixels are already 0 (every pixel the
    /// thinning keeps lies in a loaded run). `ranges` gets, for each run,
    /// the range of `out` written.
    pub(crate) fn write_runs_to(&self, out: &mut [u8], ranges: &mut Vec<(usize, usize)>) {
        let (w, pw) = (self.width, self.pw);
        for &(a, b) in &self.loaded {
            // Padded index (y + 1) * pw + x + 1 of pixel (x, y).
            let (y, x) = (a / pw - 1, a % pw - 1);
            let start = y * w + x;
            let end = start + (b - a);
            for (o, &v) in out[start..end].iter_mut().zip(&self.buf[a..b]) {
                *o = v & 1;
            }
            ranges.push((start, end));
        }
    }

    /// Copies the image into a `width * height` row-major buffer.
    pub(crate) fn write_to(&self, out: &mut [u8]) {
        let (w, pw) = (self.width, self.pw);
        for (y, row) in out.chunks_exact_mut(w).enumerate() {
            let src = &self.buf[(y + 1) * pw + 1..(y + 1) * pw + 1 + w];
            for (o, &v) in row.iter_mut().zip(src) {
                *o = v & 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::REMOVAL_TABLE;

    #[test]
    fn removal_table_equals_the_one_derived_by_probing_scikit_image() {
        let path = concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../testdata/seg/skeleton_lut.json"
        );
        let text = std::fs::read_to_string(path).expect("skeleton_lut.json");
        let doc: serde_json::Value = serde_json::from_str(&text).expect("valid json");
        let table: Vec<u8> = doc["table"]
            .as_array()
            .expect("table")
            .iter()
            .map(|v| u8::try_from(v.as_u64().expect("entry")).expect("0..=3"))
            .collect();
        assert_eq!(table, REMOVAL_TABLE.to_vec());
        // Entries left undetermined by probing are recorded with the values
        // every probe admits, and the chosen one is among them.
        let undetermined = doc["undetermined"].as_object().expect("undetermined");
        for (code, entry) in undetermined {
            let code: usize = code.parse().expect("code");
            let chosen = entry["chosen"].as_u64().expect("chosen");
            assert_eq!(u64::from(REMOVAL_TABLE[code]), chosen);
            assert!(entry["admissible"]
                .as_array()
                .expect("admissible")
                .iter()
                .any(|v| v.as_u64() == Some(chosen)));
        }
    }
}
