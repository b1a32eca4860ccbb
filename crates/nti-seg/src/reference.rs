//! The straightforward implementations that the fast paths of this crate
//! must match exactly, kept for tests and for side-by-side timings:
//! [`ReferenceHsvSegmenter`] is the HSV segmenter as first written (a
//! floating-point HSV conversion per pixel with `rem_euclid`, imageproc's
//! distance-transform morphology with `Norm::LInf`).
//!
//! [`crate::HsvSegmenter`] gives the same mask for every frame and
//! configuration (`tests/coarse.rs` checks all 2²⁴ colours, random ranges
//! and random and phantom frames), several times faster.

use crate::coarse::{CoarseSegmenter, HsvSegmenterConfig};
use crate::mask::BinaryMask;
use crate::SegError;
use image::{GrayImage, RgbImage};
use imageproc::distance_transform::Norm;
use imageproc::morphology::{close_mut, dilate, open_mut};

/// [`crate::coarse::rgb_to_hsv`] as first written (with `rem_euclid`).
pub fn rgb_to_hsv(rgb: [u8; 3]) -> (f32, f32, f32) {
    let [r, g, b] = rgb.map(|c| f32::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let hue = if delta <= 0.0 {
        0.0
    } else if max == r {
        60.0 * ((g - b) / delta).rem_euclid(6.0)
    } else if max == g {
        60.0 * ((b - r) / delta + 2.0)
    } else {
        60.0 * ((r - g) / delta + 4.0)
    };
    let sat = if max <= 0.0 { 0.0 } else { delta / max };
    (hue, sat, max)
}

/// The HSV segmenter as first written; see the module documentation.
#[derive(Debug, Clone, Default)]
pub struct ReferenceHsvSegmenter {
    config: HsvSegmenterConfig,
}

impl ReferenceHsvSegmenter {
    /// A reference segmenter with `config`.
    pub fn new(config: HsvSegmenterConfig) -> Self {
        Self { config }
    }
}

impl CoarseSegmenter for ReferenceHsvSegmenter {
    fn segment(&self, frame: &RgbImage) -> Result<BinaryMask, SegError> {
        let (w, h) = frame.dimensions();
        if w == 0 || h == 0 {
            return Err(SegError::EmptyImage {
                width: w,
                height: h,
            });
        }
        let cfg = &self.config;
        let mut line = GrayImage::new(w, h);
        let mut bright = GrayImage::new(w, h);
        for ((p, l), b) in frame.pixels().zip(line.iter_mut()).zip(bright.iter_mut()) {
            let (hue, s, v) = rgb_to_hsv(p.0);
            if cfg.line.contains(hue, s, v) {
                *l = 255;
            } else if cfg.highlight.is_some_and(|r| r.contains(hue, s, v)) {
                *b = 255;
            }
        }
        if cfg.open_radius_px > 0 {
            open_mut(&mut line, Norm::LInf, cfg.open_radius_px);
        }
        let mut mask = line.clone();
        if cfg.highlight.is_some() && cfg.highlight_reach_px > 0 {
            let near = dilate(&line, Norm::LInf, cfg.highlight_reach_px);
            for ((m, n), b) in mask.iter_mut().zip(near.iter()).zip(bright.iter()) {
                if *n != 0 && *b != 0 {
                    *m = 255;
                }
            }
        }
        if cfg.close_radius_px > 0 {
            close_mut(&mut mask, Norm::LInf, cfg.close_radius_px);
        }
        if cfg.grow_px > 0 {
            mask = dilate(&mask, Norm::LInf, cfg.grow_px);
        }
        BinaryMask::from_gray(&mask)
    }
}
