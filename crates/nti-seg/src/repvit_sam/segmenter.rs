//! RepViT-SAM as a [`CoarseSegmenter`], prompted with a box that tracks the tube: on
//! the first frame a configured box or the box of the HSV segmenter's mask, on later
//! frames the box of the last tracked tube grown by a margin.

use std::sync::{Arc, Mutex};

use image::RgbImage;
use serde::{Deserialize, Serialize};

use super::{Prompt, RepVitSam};
use crate::coarse::{CoarseSegmenter, HsvSegmenter, HsvSegmenterConfig};
use crate::mask::{BinaryMask, PixelBox};
use crate::tracker::TubeObservation;
use crate::SegError;

/// Where the first frame's box comes from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum InitialBox {
    /// A box given by the user (frame pixels, inclusive).
    Fixed(PixelBox),
    /// The bounding box of the HSV segmenter's mask of the first frame.
    Hsv(HsvSegmenterConfig),
}

/// How [`RepVitSamSegmenter`] prompts the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrackingPrompt {
    /// The first frame's box.
    pub initial: InitialBox,
    /// Pixels added on every side of the last tracked box (clamped to the frame).
    /// Default 24.
    pub margin_px: u32,
}

impl Default for TrackingPrompt {
    fn default() -> Self {
        Self {
            initial: InitialBox::Hsv(HsvSegmenterConfig::default()),
            margin_px: 24,
        }
    }
}

/// A box grown by `margin` on every side, inside a `width × height` frame.
fn grow(b: PixelBox, margin: u32, width: u32, height: u32) -> PixelBox {
    PixelBox {
        x_min: b.x_min.saturating_sub(margin),
        y_min: b.y_min.saturating_sub(margin),
        x_max: b.x_max.saturating_add(margin).min(width - 1),
        y_max: b.y_max.saturating_add(margin).min(height - 1),
    }
}

/// The bounding box of a mask's foreground, if any.
fn mask_box(mask: &BinaryMask) -> Option<PixelBox> {
    let (w, h) = (mask.width() as usize, mask.height() as usize);
    let mut b: Option<PixelBox> = None;
    for (i, &v) in mask.as_raw().iter().enumerate() {
        if v == 0 {
            continue;
        }
        let (x, y) = ((i % w) as u32, (i / w) as u32);
        b = Some(match b {
            None => PixelBox {
                x_min: x,
                y_min: y,
                x_max: x,
                y_max: y,
            },
            Some(b) => PixelBox {
                x_min: b.x_min.min(x),
                y_min: b.y_min.min(y),
                x_max: b.x_max.max(x),
                y_max: b.y_max.max(y),
            },
        });
    }
    debug_assert!(b.is_none_or(|b| (b.y_max as usize) < h));
    b
}

/// RepViT-SAM behind the [`CoarseSegmenter`] interface, one image embedding per frame.
///
/// Each [`segment`](CoarseSegmenter::segment) prompts the model with the current box
/// (multimask output), keeps the mask with the highest predicted IoU, and makes that
/// mask's bounding box grown by the margin the next frame's box. A
/// [`TubeTracker`](crate::TubeTracker) over it hands each tube it finds back
/// ([`CoarseSegmenter::observe_tube`], or [`RepVitSamSegmenter::observe`] by hand),
/// which makes the tracked tube's box (grown by the margin) the next prompt instead, so
/// that clutter the coarse mask caught does not widen the prompt. An empty mask keeps
/// the box. [`CoarseSegmenter::reset`] starts again from the initial box.
#[derive(Debug)]
pub struct RepVitSamSegmenter {
    model: Arc<RepVitSam>,
    prompt: TrackingPrompt,
    /// The next frame's box, once there has been a frame.
    next_box: Mutex<Option<PixelBox>>,
}

impl Clone for RepVitSamSegmenter {
    fn clone(&self) -> Self {
        Self {
            model: Arc::clone(&self.model),
            prompt: self.prompt.clone(),
            next_box: Mutex::new(self.next_box()),
        }
    }
}

impl RepVitSamSegmenter {
    /// A segmenter over `model` (shared, so that clones reuse the weights).
    pub fn new(model: Arc<RepVitSam>, prompt: TrackingPrompt) -> Self {
        Self {
            model,
            prompt,
            next_box: Mutex::new(None),
        }
    }

    /// The model.
    pub fn model(&self) -> &RepVitSam {
        &self.model
    }

    /// The box the next frame will be prompted with (`None` before the first frame).
    pub fn next_box(&self) -> Option<PixelBox> {
        self.next_box.lock().map(|b| *b).unwrap_or(None)
    }

    /// Makes the tracked tube's bounding box, grown by the margin, the next prompt
    /// (what [`TubeTracker`](crate::TubeTracker) does after each frame through
    /// [`CoarseSegmenter::observe_tube`]).
    pub fn observe(&self, tube: &TubeObservation, frame_width: u32, frame_height: u32) {
        self.observe_box(tube.bbox, frame_width, frame_height);
    }

    fn observe_box(&self, tube_box: PixelBox, frame_width: u32, frame_height: u32) {
        if frame_width == 0 || frame_height == 0 {
            return;
        }
        let b = grow(tube_box, self.prompt.margin_px, frame_width, frame_height);
        if let Ok(mut next) = self.next_box.lock() {
            *next = Some(b);
        }
    }

    /// Forgets the tracked box: the next frame starts from the initial box again.
    pub fn reset(&self) {
        if let Ok(mut next) = self.next_box.lock() {
            *next = None;
        }
    }

    /// The box for `frame`: the tracked one, or the initial one.
    fn box_for(&self, frame: &RgbImage) -> Result<PixelBox, SegError> {
        let (w, h) = frame.dimensions();
        if let Some(b) = self.next_box() {
            if b.x_max < w && b.y_max < h {
                return Ok(b);
            }
        }
        match &self.prompt.initial {
            InitialBox::Fixed(b) => {
                if b.x_min > b.x_max || b.y_min > b.y_max {
                    return Err(SegError::Config(format!("initial box {b:?} is inverted")));
                }
                Ok(PixelBox {
                    x_min: b.x_min.min(w - 1),
                    y_min: b.y_min.min(h - 1),
                    x_max: b.x_max.min(w - 1),
                    y_max: b.y_max.min(h - 1),
                })
            }
            InitialBox::Hsv(cfg) => {
                let mask = HsvSegmenter::new(cfg.clone()).segment(frame)?;
                mask_box(&mask)
                    .map(|b| grow(b, self.prompt.margin_px, w, h))
                    .ok_or(SegError::EmptyMask {
                        width: w,
                        height: h,
                    })
            }
        }
    }
}

impl CoarseSegmenter for RepVitSamSegmenter {
    fn segment(&self, frame: &RgbImage) -> Result<BinaryMask, SegError> {
        let (w, h) = frame.dimensions();
        if w == 0 || h == 0 {
            return Err(SegError::EmptyImage {
                width: w,
                height: h,
            });
        }
        let b = self.box_for(frame)?;
        let embedding = self.model.embed_image(frame)?;
        let prompt = Prompt::from_box([
            b.x_min as f32,
            b.y_min as f32,
            b.x_max as f32,
            b.y_max as f32,
        ]);
        let mut prediction = self.model.predict(&embedding, &prompt, true)?;
        let best = prediction.best();
        let mask = prediction.masks.swap_remove(best);
        let next = mask_box(&mask).map_or(b, |m| grow(m, self.prompt.margin_px, w, h));
        if let Ok(mut slot) = self.next_box.lock() {
            *slot = Some(next);
        }
        Ok(mask)
    }

    fn observe_tube(&self, tube_box: PixelBox, frame_width: u32, frame_height: u32) {
        self.observe_box(tube_box, frame_width, frame_height);
    }

    fn reset(&self) {
        RepVitSamSegmenter::reset(self);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grow_clamps_to_the_frame() {
        let b = PixelBox {
            x_min: 5,
            y_min: 2,
            x_max: 20,
            y_max: 30,
        };
        let g = grow(b, 10, 25, 35);
        assert_eq!(
            g,
            PixelBox {
                x_min: 0,
                y_min: 0,
                x_max: 24,
                y_max: 34
            }
        );
    }

    #[test]
    fn mask_box_is_the_foreground_extent() {
        let m = BinaryMask::from_fn(10, 8, |x, y| (3..=6).contains(&x) && (2..=4).contains(&y))
            .unwrap();
        assert_eq!(
            mask_box(&m),
            Some(PixelBox {
                x_min: 3,
                y_min: 2,
                x_max: 6,
                y_max: 4
            })
        );
        assert_eq!(mask_box(&BinaryMask::new(4, 4).unwrap()), None);
    }
}
