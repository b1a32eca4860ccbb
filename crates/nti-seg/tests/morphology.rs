//! The bit-packed L∞ morphology equals imageproc's distance-transform
//! morphology (the segmenter's first implementation) pixel for pixel.

use image::GrayImage;
use imageproc::distance_transform::Norm;
use nti_seg::{morphology, BinaryMask};

mod support;
use support::Rng;

fn random_mask(rng: &mut Rng, w: u32, h: u32) -> BinaryMask {
    // Densities from sparse speckle to nearly full, plus blocks, so that
    // both operations have work and the border matters.
    let density = rng.below(101);
    let mut mask = BinaryMask::from_fn(w, h, |_, _| rng.below(100) < density).expect("mask");
    for _ in 0..rng.below(4) {
        let (x0, y0) = (rng.below(w), rng.below(h));
        let (bw, bh) = (1 + rng.below(w), 1 + rng.below(h));
        let on = rng.below(2) == 0;
        for y in y0..(y0 + bh).min(h) {
            for x in x0..(x0 + bw).min(w) {
                mask.set(i64::from(x), i64::from(y), on);
            }
        }
    }
    mask
}

fn imageproc_dilate(mask: &BinaryMask, k: u8) -> BinaryMask {
    let out: GrayImage = imageproc::morphology::dilate(&mask.to_gray(), Norm::LInf, k);
    BinaryMask::from_gray(&out).expect("mask")
}

fn imageproc_erode(mask: &BinaryMask, k: u8) -> BinaryMask {
    let out: GrayImage = imageproc::morphology::erode(&mask.to_gray(), Norm::LInf, k);
    BinaryMask::from_gray(&out).expect("mask")
}

#[test]
fn dilation_and_erosion_equal_imageproc_on_random_masks() {
    let mut rng = Rng(0x5eed_0001);
    // Widths around the 64-bit word size and its multiples.
    let widths = [1u32, 2, 3, 5, 17, 63, 64, 65, 127, 128, 129, 200];
    for case in 0..400 {
        let w = widths[case % widths.len()];
        let h = 1 + rng.below(70);
        let mask = random_mask(&mut rng, w, h);
        let cap = (w + h).min(255);
        // Small radii, and radii at imageproc's distance cap.
        let k = match rng.below(6) {
            0 => cap.saturating_sub(1),
            1 => cap,
            _ => rng.below(9),
        }
        .min(255) as u8;
        // Compared as raw bytes, so that a failure prints a short message.
        let same = |a: BinaryMask, b: BinaryMask| a.as_raw() == b.as_raw();
        assert!(
            same(morphology::dilate(&mask, k), imageproc_dilate(&mask, k)),
            "dilate case {case}: {w}x{h}, radius {k}"
        );
        assert!(
            same(morphology::erode(&mask, k), imageproc_erode(&mask, k)),
            "erode case {case}: {w}x{h}, radius {k}"
        );
    }
}

#[test]
fn radius_at_the_cap_fills_or_empties_even_an_empty_image() {
    // imageproc caps distances at min(width + height, 255).
    let empty = BinaryMask::new(3, 2).expect("mask");
    assert_eq!(morphology::dilate(&empty, 4), imageproc_dilate(&empty, 4));
    assert_eq!(morphology::dilate(&empty, 5).count(), 6);
    assert_eq!(morphology::dilate(&empty, 4).count(), 0);
    let full = BinaryMask::from_fn(3, 2, |_, _| true).expect("mask");
    assert_eq!(morphology::erode(&full, 4).count(), 6);
    assert_eq!(morphology::erode(&full, 5).count(), 0);
    assert_eq!(morphology::erode(&full, 5), imageproc_erode(&full, 5));
}

#[test]
fn erosion_does_not_eat_objects_from_the_border() {
    let grid = |rows: &[&str]| {
        BinaryMask::from_fn(rows[0].len() as u32, rows.len() as u32, |x, y| {
            rows[y as usize].as_bytes()[x as usize] == b'#'
        })
        .expect("mask")
    };
    let mask = grid(&[
        "####...", //
        "####...", "####..#", "###....",
    ]);
    let expected = grid(&[
        "###....", //
        "###....", "##.....", "##.....",
    ]);
    assert_eq!(morphology::erode(&mask, 1), expected);
    assert_eq!(imageproc_erode(&mask, 1), expected);
}
