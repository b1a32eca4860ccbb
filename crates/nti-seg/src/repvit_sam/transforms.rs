//! SAM's image and mask transforms: `ResizeLongestSide` (the frame's longest side to
//! the model's input side, with Pillow's bilinear filter as `SamPredictor.set_image`
//! applies it through torchvision), pixel normalisation and zero padding to a square
//! (`Sam.preprocess`), and the mask post-processing (`Sam.postprocess_masks`: bilinear
//! upsampling to the input side, crop of the padding, bilinear resize to the frame).

use image::RgbImage;

use super::kernels::FeatureMap;

/// SAM's pixel mean (RGB, 0–255 scale).
pub const PIXEL_MEAN: [f32; 3] = [123.675, 116.28, 103.53];
/// SAM's pixel standard deviation (RGB, 0–255 scale).
pub const PIXEL_STD: [f32; 3] = [58.395, 57.12, 57.375];

/// `ResizeLongestSide.get_preprocess_shape`: the `(height, width)` with the longest
/// side `long_side`, rounded half up.
pub fn preprocess_shape(height: u32, width: u32, long_side: u32) -> (u32, u32) {
    let scale = f64::from(long_side) / f64::from(height.max(width));
    let h = (f64::from(height) * scale + 0.5) as u32;
    let w = (f64::from(width) * scale + 0.5) as u32;
    (h, w)
}

/// Pillow's fixed-point precision for 8-bit resampling.
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// Per output pixel, the first input index and the fixed-point weights (Pillow's
/// `precompute_coeffs` with the bilinear filter, then `normalize_coeffs_8bpc`).
fn pillow_coefficients(in_size: usize, out_size: usize) -> Vec<(usize, Vec<i32>)> {
    let scale = in_size as f64 / out_size as f64;
    let filterscale = scale.max(1.0);
    let support = filterscale; // the bilinear filter's support is 1
    (0..out_size)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let ss = 1.0 / filterscale;
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(in_size as i64) as usize;
            let n = xmax.saturating_sub(xmin);
            let mut k: Vec<f64> = (0..n)
                .map(|x| {
                    let t = ((x + xmin) as f64 - center + 0.5) * ss;
                    (1.0 - t.abs()).max(0.0)
                })
                .collect();
            let total: f64 = k.iter().sum();
            if total != 0.0 {
                k.iter_mut().for_each(|w| *w /= total);
            }
            let one = f64::from(1u32 << PRECISION_BITS);
            let fixed = k
                .iter()
                .map(|&w| {
                    if w < 0.0 {
                        (-0.5 + w * one) as i32
                    } else {
                        (0.5 + w * one) as i32
                    }
                })
                .collect();
            (xmin, fixed)
        })
        .collect()
}

#[inline]
fn clip8(acc: i32) -> u8 {
    (acc >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Resizes `frame` to `width × height` as Pillow's `Image.resize(.., BILINEAR)` does
/// for an RGB image: horizontal pass then vertical pass, each a normalised triangle
/// filter widened by the scale when shrinking, in 8-bit fixed point.
pub fn resize_bilinear_pillow(frame: &RgbImage, width: u32, height: u32) -> RgbImage {
    let (iw, ih) = (frame.width() as usize, frame.height() as usize);
    let (ow, oh) = (width as usize, height as usize);
    let src = frame.as_raw();
    let horizontal = if ow != iw {
        let coeffs = pillow_coefficients(iw, ow);
        let mut out = vec![0u8; ih * ow * 3];
        for y in 0..ih {
            let row = &src[y * iw * 3..(y + 1) * iw * 3];
            for (x, (xmin, k)) in coeffs.iter().enumerate() {
                let mut acc = [1i32 << (PRECISION_BITS - 1); 3];
                for (i, &w) in k.iter().enumerate() {
                    let p = &row[(xmin + i) * 3..(xmin + i) * 3 + 3];
                    for c in 0..3 {
                        acc[c] += i32::from(p[c]) * w;
                    }
                }
                for c in 0..3 {
                    out[(y * ow + x) * 3 + c] = clip8(acc[c]);
                }
            }
        }
        out
    } else {
        src.clone()
    };
    let vertical = if oh != ih {
        let coeffs = pillow_coefficients(ih, oh);
        let mut out = vec![0u8; oh * ow * 3];
        for (y, (ymin, k)) in coeffs.iter().enumerate() {
            for x in 0..ow {
                let mut acc = [1i32 << (PRECISION_BITS - 1); 3];
                for (i, &w) in k.iter().enumerate() {
                    let p = &horizontal[((ymin + i) * ow + x) * 3..((ymin + i) * ow + x) * 3 + 3];
                    for c in 0..3 {
                        acc[c] += i32::from(p[c]) * w;
                    }
                }
                for c in 0..3 {
                    out[(y * ow + x) * 3 + c] = clip8(acc[c]);
                }
            }
        }
        out
    } else {
        horizontal
    };
    RgbImage::from_raw(width, height, vertical).unwrap_or_else(|| RgbImage::new(width, height))
}

/// `(x − mean) / std` per channel, zero-padded at the bottom and right to
/// `side × side` (`Sam.preprocess`), as a `3 × side × side` map.
pub(crate) fn normalise_and_pad(resized: &RgbImage, side: usize) -> FeatureMap {
    let (w, h) = (resized.width() as usize, resized.height() as usize);
    let mut data = vec![0f32; 3 * side * side];
    for (i, p) in resized.pixels().enumerate() {
        let (y, x) = (i / w, i % w);
        if y >= side || x >= side {
            continue;
        }
        for c in 0..3 {
            data[(c * side + y) * side + x] = (f32::from(p.0[c]) - PIXEL_MEAN[c]) / PIXEL_STD[c];
        }
    }
    let _ = h;
    FeatureMap {
        channels: 3,
        height: side,
        width: side,
        data,
    }
}

/// For each output index, the two input indices and their weights of PyTorch's
/// `F.interpolate(mode="bilinear", align_corners=False)` along one axis.
fn linear_taps(in_size: usize, out_size: usize) -> Vec<(usize, usize, f32, f32)> {
    let scale = in_size as f32 / out_size as f32;
    (0..out_size)
        .map(|i| {
            let src = (scale * (i as f32 + 0.5) - 0.5).max(0.0);
            let i0 = (src as usize).min(in_size - 1);
            let i1 = if i0 + 1 < in_size { i0 + 1 } else { i0 };
            let l1 = (src - i0 as f32).clamp(0.0, 1.0);
            (i0, i1, 1.0 - l1, l1)
        })
        .collect()
}

/// Bilinear resize (`align_corners=False`) of one `in_h × in_w` plane to
/// `out_h × out_w`, keeping only output rows `< keep_h` and columns `< keep_w`.
fn bilinear_plane(
    src: &[f32],
    (in_h, in_w): (usize, usize),
    (out_h, out_w): (usize, usize),
    (keep_h, keep_w): (usize, usize),
) -> Vec<f32> {
    let ty = linear_taps(in_h, out_h);
    let tx = linear_taps(in_w, out_w);
    let mut out = vec![0f32; keep_h * keep_w];
    for (y, &(y0, y1, wy0, wy1)) in ty.iter().take(keep_h).enumerate() {
        let (r0, r1) = (
            &src[y0 * in_w..(y0 + 1) * in_w],
            &src[y1 * in_w..(y1 + 1) * in_w],
        );
        for (x, &(x0, x1, wx0, wx1)) in tx.iter().take(keep_w).enumerate() {
            let top = wx0 * r0[x0] + wx1 * r0[x1];
            let bottom = wx0 * r1[x0] + wx1 * r1[x1];
            out[y * keep_w + x] = wy0 * top + wy1 * bottom;
        }
    }
    out
}

/// `Sam.postprocess_masks` of one low-resolution logit plane (`low × low`): upsampled
/// to `input_side`, cropped to the resized frame (`resized_h × resized_w`), resized to
/// the frame (`frame_h × frame_w`). Logits; threshold at 0 for the mask.
pub fn postprocess_logits(
    low_res: &[f32],
    low: usize,
    input_side: usize,
    (resized_h, resized_w): (usize, usize),
    (frame_h, frame_w): (usize, usize),
) -> Vec<f32> {
    let up = bilinear_plane(
        low_res,
        (low, low),
        (input_side, input_side),
        (resized_h, resized_w),
    );
    bilinear_plane(
        &up,
        (resized_h, resized_w),
        (frame_h, frame_w),
        (frame_h, frame_w),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn preprocess_shape_rounds_half_up_like_the_reference() {
        assert_eq!(preprocess_shape(480, 640, 1024), (768, 1024));
        assert_eq!(preprocess_shape(120, 160, 256), (192, 256));
        assert_eq!(preprocess_shape(1000, 3, 1024), (1024, 3));
        assert_eq!(preprocess_shape(1024, 1024, 1024), (1024, 1024));
    }

    #[test]
    fn pillow_resize_keeps_a_flat_image_flat_and_is_identity_at_equal_size() {
        let flat = RgbImage::from_pixel(7, 5, image::Rgb([10, 200, 255]));
        let big = resize_bilinear_pillow(&flat, 19, 13);
        assert!(big.pixels().all(|p| p.0 == [10, 200, 255]));
        let small = resize_bilinear_pillow(&flat, 3, 2);
        assert!(small.pixels().all(|p| p.0 == [10, 200, 255]));
        let ramp = RgbImage::from_fn(9, 4, |x, y| image::Rgb([x as u8 * 20, y as u8 * 50, 7]));
        assert_eq!(resize_bilinear_pillow(&ramp, 9, 4), ramp);
    }

    #[test]
    fn bilinear_doubling_matches_pytorch_align_corners_false() {
        // F.interpolate(torch.tensor([[[[0., 1.], [2., 3.]]]]), (4, 4), mode="bilinear")
        let want = [
            0.0, 0.25, 0.75, 1.0, 0.5, 0.75, 1.25, 1.5, 1.5, 1.75, 2.25, 2.5, 2.0, 2.25, 2.75, 3.0,
        ];
        let got = bilinear_plane(&[0.0, 1.0, 2.0, 3.0], (2, 2), (4, 4), (4, 4));
        assert_eq!(got, want);
    }
}
