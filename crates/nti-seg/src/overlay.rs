//! Drawing the tracking result on the frame, for people: [`render_overlay`].

use crate::fit::FitAxis;
use crate::mask::BinaryMask;
use crate::tracker::TubeObservation;
use crate::SegError;
use image::{Rgb, RgbImage};
use imageproc::drawing::{draw_filled_circle_mut, draw_line_segment_mut};
use serde::{Deserialize, Serialize};

/// Colours and opacity of [`render_overlay`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct OverlayStyle {
    /// Tint of the mask. Default green.
    pub mask_rgb: [u8; 3],
    /// Opacity of the mask tint in `[0, 1]`. Default 0.35.
    pub mask_alpha: f32,
    /// Colour of skeleton pixels. Default yellow.
    pub skeleton_rgb: [u8; 3],
    /// Colour of the fitted quadratic. Default magenta.
    pub fit_rgb: [u8; 3],
    /// Colour of the end points. Default red.
    pub end_rgb: [u8; 3],
    /// Radius of the end-point discs, px. Default 4.
    pub end_radius_px: i32,
}

impl Default for OverlayStyle {
    fn default() -> Self {
        Self {
            mask_rgb: [0, 220, 0],
            mask_alpha: 0.35,
            skeleton_rgb: [255, 230, 0],
            fit_rgb: [255, 0, 255],
            end_rgb: [255, 40, 40],
            end_radius_px: 4,
        }
    }
}

/// A copy of `frame` with the mask tinted, the skeleton drawn pixel by
/// pixel and, when a tube was found, the fitted quadratic drawn over the
/// path's parameter range with its two ends marked.
///
/// Errors when a mask differs in size from the frame.
pub fn render_overlay(
    frame: &RgbImage,
    mask: Option<&BinaryMask>,
    skeleton: Option<&BinaryMask>,
    tube: Option<&TubeObservation>,
    style: &OverlayStyle,
) -> Result<RgbImage, SegError> {
    let (w, h) = frame.dimensions();
    let mut out = frame.clone();
    if let Some(mask) = mask {
        mask.ensure_same_size(w, h)?;
        let a = style.mask_alpha.clamp(0.0, 1.0);
        for (p, &m) in out.pixels_mut().zip(mask.as_raw()) {
            if m != 0 {
                for (c, t) in p.0.iter_mut().zip(style.mask_rgb) {
                    *c = (f32::from(*c) * (1.0 - a) + f32::from(t) * a).round() as u8;
                }
            }
        }
    }
    if let Some(skeleton) = skeleton {
        skeleton.ensure_same_size(w, h)?;
        for (p, &s) in out.pixels_mut().zip(skeleton.as_raw()) {
            if s != 0 {
                p.0 = style.skeleton_rgb;
            }
        }
    }
    if let Some(tube) = tube {
        let fit = &tube.fit;
        let ts: Vec<f64> = tube.path.iter().map(|&p| fit.parameter_of(p)).collect();
        let lo = ts.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = ts.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        if lo.is_finite() && hi.is_finite() {
            let point = |t: f64| -> (f32, f32) {
                let v = fit.evaluate(t);
                match fit.axis {
                    FitAxis::YOfX => (t as f32, v as f32),
                    FitAxis::XOfY => (v as f32, t as f32),
                }
            };
            let steps = ((hi - lo) * 2.0).ceil().max(1.0) as usize;
            let mut prev = point(lo);
            for k in 1..=steps {
                let next = point(lo + (hi - lo) * k as f64 / steps as f64);
                draw_line_segment_mut(&mut out, prev, next, Rgb(style.fit_rgb));
                prev = next;
            }
        }
        for &(x, y) in &tube.ends {
            draw_filled_circle_mut(
                &mut out,
                (x as i32, y as i32),
                style.end_radius_px,
                Rgb(style.end_rgb),
            );
        }
    }
    Ok(out)
}
