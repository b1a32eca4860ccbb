//! Step 3 of the post-processing: thinning a mask to a one-pixel-wide
//! skeleton, pixel for pixel as `skimage.morphology.skeletonize` does on 2-D
//! input ([`skeletonize`]).

use crate::mask::BinaryMask;

/// Removal classes of scikit-image's Zhang–Suen variant, indexed by the
/// 8-neighbourhood code `Σ wᵢ·nᵢ` with weights
///
/// ```text
///   1   2   4
/// 128   .   8
///  64  32  16
/// ```
///
/// `1`: removable in the first sub-iteration, `2`: in the second, `3`: in
/// both, `0`: never. This is the table scikit-image's `_fast_skeletonize`
/// uses (scikit-image, BSD-3-Clause), kept as data so that the result is
/// pixel-identical; it departs from the textbook conditions of Zhang and Suen
/// (1984) in 25 neighbourhoods, mostly two-neighbour line ends and
/// staircase corners. `tests/golden.rs` checks the whole algorithm against
/// scikit-image's output.
const ZHANG_SUEN_TABLE: [u8; 256] = [
    0, 0, 0, 1, 0, 0, 1, 3, 0, 0, 3, 1, 1, 0, 1, 3, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 2, 0, 3, 0, 3, 3,
    0, 0, 0, 0, 0, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 3, 0, 2, 2,
    0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 2, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0, 3, 0, 0, 0, 3, 0, 2, 0,
    0, 0, 3, 1, 0, 0, 1, 3, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 1,
    3, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 2, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 3, 1, 3, 0, 0, 1, 3, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
    2, 3, 0, 1, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 3, 3, 0, 1, 0, 0, 0, 0, 2, 2, 0, 0, 2, 0, 0, 0,
];

/// Thin every component of `mask` to a skeleton one pixel wide, identical to
/// `skimage.morphology.skeletonize(mask)` (Zhang and Suen, "A fast parallel
/// algorithm for thinning digital patterns", CACM 27(3), 1984, with
/// scikit-image's lookup table).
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
/// current contour, not the image.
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
    let w = mask.width() as usize;
    let h = mask.height() as usize;
    let pw = w + 2;
    let mut buf = vec![0u8; pw * (h + 2)];
    for (y, row) in mask.as_raw().chunks_exact(w).enumerate() {
        buf[(y + 1) * pw + 1..(y + 1) * pw + 1 + w].copy_from_slice(row);
    }
    // Neighbour offsets in the padded buffer, in weight order 1, 2, 4, ..., 128.
    let pw_i = pw as isize;
    let offsets: [isize; 8] = [-pw_i - 1, -pw_i, -pw_i + 1, 1, pw_i + 1, pw_i, pw_i - 1, -1];
    let code = |buf: &[u8], p: usize| -> u8 {
        let mut c = 0u8;
        for (bit, off) in offsets.iter().enumerate() {
            // p is never on the padding ring, so p + off stays in the buffer.
            c |= buf[(p as isize + off) as usize] << bit;
        }
        c
    };

    let mut listed = vec![0u8; buf.len()];
    let mut candidates: Vec<usize> = Vec::new();
    for y in 1..=h {
        let row_start = y * pw + 1;
        let mut x = 0;
        // Skip background quickly: most of a frame is empty.
        while let Some(off) = buf[row_start + x..row_start + w]
            .iter()
            .position(|&v| v != 0)
        {
            let p = row_start + x + off;
            if code(&buf, p) != 255 {
                candidates.push(p);
                listed[p] = 1;
            }
            x += off + 1;
        }
    }

    let mut removed: Vec<usize> = Vec::new();
    let mut next: Vec<usize> = Vec::with_capacity(candidates.len());
    loop {
        let mut removed_this_iteration = 0usize;
        for class in [1u8, 2u8] {
            removed.clear();
            for &p in &candidates {
                let c = ZHANG_SUEN_TABLE[code(&buf, p) as usize];
                if c == class || c == 3 {
                    removed.push(p);
                }
            }
            for &p in &removed {
                buf[p] = 0;
                listed[p] = 0;
            }
            removed_this_iteration += removed.len();
            next.clear();
            next.extend(candidates.iter().copied().filter(|&p| buf[p] != 0));
            for &p in &removed {
                for off in offsets {
                    let q = (p as isize + off) as usize;
                    if buf[q] != 0 && listed[q] == 0 {
                        listed[q] = 1;
                        next.push(q);
                    }
                }
            }
            std::mem::swap(&mut candidates, &mut next);
        }
        if removed_this_iteration == 0 {
            break;
        }
    }

    let mut out = mask.clone();
    for (y, row) in out.data_mut().chunks_exact_mut(w).enumerate() {
        row.copy_from_slice(&buf[(y + 1) * pw + 1..(y + 1) * pw + 1 + w]);
    }
    out
}
