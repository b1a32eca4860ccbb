//! Coarse segmentation: RGB frame in, binary mask out ([`CoarseSegmenter`]),
//! and the classical colour/brightness implementation ([`HsvSegmenter`]).

use crate::mask::BinaryMask;
use crate::SegError;
use image::{GrayImage, RgbImage};
use imageproc::distance_transform::Norm;
use imageproc::morphology::{close_mut, dilate, open_mut};
use serde::{Deserialize, Serialize};

/// Anything that turns a camera frame into a coarse tube mask (a classical
/// colour segmenter today, a foundation-model segmenter later).
pub trait CoarseSegmenter {
    /// The coarse mask of `frame`, the same size as the frame.
    fn segment(&self, frame: &RgbImage) -> Result<BinaryMask, SegError>;
}

/// A box in HSV space. Hue in degrees `[0, 360)`; when `hue_min_deg >
/// hue_max_deg` the range wraps through 0 (reds). Saturation and value in
/// `[0, 1]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HsvRange {
    /// Lower hue, degrees.
    pub hue_min_deg: f32,
    /// Upper hue, degrees.
    pub hue_max_deg: f32,
    /// Lower saturation.
    pub sat_min: f32,
    /// Upper saturation.
    pub sat_max: f32,
    /// Lower value (brightness).
    pub val_min: f32,
    /// Upper value.
    pub val_max: f32,
}

impl HsvRange {
    /// Whether an `(h, s, v)` triple lies in the box.
    pub fn contains(&self, h_deg: f32, s: f32, v: f32) -> bool {
        let hue_ok = if self.hue_min_deg <= self.hue_max_deg {
            h_deg >= self.hue_min_deg && h_deg <= self.hue_max_deg
        } else {
            h_deg >= self.hue_min_deg || h_deg <= self.hue_max_deg
        };
        hue_ok && s >= self.sat_min && s <= self.sat_max && v >= self.val_min && v <= self.val_max
    }
}

/// Converts an 8-bit RGB pixel to `(hue °, saturation, value)`.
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

/// Settings of [`HsvSegmenter`].
///
/// The defaults target the phantom's Camera 1 (and a real tube with a blue
/// radiopaque line): a transparent PVC tube is nearly invisible except for
/// its coloured line and its specular highlights, the background shows
/// through it, and a white box occludes part of the scene. So the segmenter
/// keys on the line's colour, accepts bright unsaturated highlight pixels
/// only close to line pixels (which keeps the white box out), closes the
/// gaps highlights cut into the line, and can grow the result towards the
/// tube's full width.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct HsvSegmenterConfig {
    /// Colour of the radiopaque line. Default blue: hue 190–260°,
    /// saturation ≥ 0.35, value ≥ 0.15.
    pub line: HsvRange,
    /// Colour of specular highlights. Default: saturation ≤ 0.2, value ≥
    /// 0.85. `None` ignores highlights.
    pub highlight: Option<HsvRange>,
    /// A highlight pixel counts only within this many pixels (L∞) of a line
    /// pixel. Default 6.
    pub highlight_reach_px: u8,
    /// Radius of the opening that removes speckle from the line mask (L∞;
    /// 0 = none). Default 1.
    pub open_radius_px: u8,
    /// Radius of the closing that bridges gaps along the tube (L∞; 0 = none).
    /// Default 4.
    pub close_radius_px: u8,
    /// Final dilation towards the tube's full width, for when the line is
    /// narrower than the tube (L∞; 0 = none). Default 2.
    pub grow_px: u8,
}

impl Default for HsvSegmenterConfig {
    fn default() -> Self {
        Self {
            line: HsvRange {
                hue_min_deg: 190.0,
                hue_max_deg: 260.0,
                sat_min: 0.35,
                sat_max: 1.0,
                val_min: 0.15,
                val_max: 1.0,
            },
            highlight: Some(HsvRange {
                hue_min_deg: 0.0,
                hue_max_deg: 360.0,
                sat_min: 0.0,
                sat_max: 0.2,
                val_min: 0.85,
                val_max: 1.0,
            }),
            highlight_reach_px: 6,
            open_radius_px: 1,
            close_radius_px: 4,
            grow_px: 2,
        }
    }
}

/// The classical colour/brightness segmenter: HSV thresholds, highlight
/// acceptance near the line, morphological open and close (see
/// [`HsvSegmenterConfig`]).
#[derive(Debug, Clone, Default)]
pub struct HsvSegmenter {
    config: HsvSegmenterConfig,
}

impl HsvSegmenter {
    /// A segmenter with `config`.
    pub fn new(config: HsvSegmenterConfig) -> Self {
        Self { config }
    }

    /// The configuration.
    pub fn config(&self) -> &HsvSegmenterConfig {
        &self.config
    }
}

impl CoarseSegmenter for HsvSegmenter {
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
