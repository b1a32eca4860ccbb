//! From a Camera-1 frame and the arm's state to the policy's observation:
//! coarse segmentation, the tube tracker's five steps, the selected tube's
//! mask downsampled to the model's resolution, and the state vector
//! (end-effector pose, then end-effector 3-D force).
//!
//! The same function builds the observations of training and of autonomous
//! control, so the model sees at run time exactly what it was trained on.

use image::RgbImage;
use nti_core::{Force3, PlanarPose};
use nti_policy::{Observation, PolicyConfig};
use nti_seg::{
    BinaryMask, CoarseSegmenter, HsvSegmenter, Segmenter, SegmenterSpec, TrackerConfig,
    TubeObservation, TubeTracker,
};
use serde::{Deserialize, Serialize};

/// Resolution of the model's image and the tracker's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PerceptionConfig {
    /// The tube tracker's configuration.
    pub tracker: TrackerConfig,
    /// Width of the model image, pixels.
    pub image_width: usize,
    /// Height of the model image, pixels.
    pub image_height: usize,
    /// Channels of the model image: the one-channel mask image repeated, for a
    /// model that takes RGB-shaped input (the paper preset's ResNet-18); 1 by
    /// default.
    pub image_channels: usize,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            tracker: TrackerConfig::default(),
            image_width: 64,
            image_height: 48,
            image_channels: 1,
        }
    }
}

impl PerceptionConfig {
    /// The default tracker with the image a policy's model takes (width,
    /// height and channels of its configuration).
    pub fn for_model(config: &PolicyConfig) -> Self {
        Self {
            image_width: config.image_width,
            image_height: config.image_height,
            image_channels: config.image_channels,
            ..Self::default()
        }
    }
}

/// What perception made of one frame.
#[derive(Debug, Clone)]
pub struct Perceived {
    /// The model image, (1, H, W) row-major, values in [0, 1]: the fraction
    /// of each cell covered by the selected tube (or, when no tube passed
    /// the filters, by the cleaned coarse mask).
    pub image: Vec<f32>,
    /// The tracked tube, when one was selected.
    pub tube: Option<TubeObservation>,
    /// Why no tube was selected, when none was.
    pub failure: Option<String>,
}

impl Perceived {
    /// Whether a tube was found.
    pub fn tube_found(&self) -> bool {
        self.tube.is_some()
    }
}

/// Frame-to-observation perception with a tube tracker over a coarse
/// segmenter: by default a [`Segmenter`] chosen at run time (HSV, or
/// RepViT-SAM with its tracking box prompt), or any other
/// [`CoarseSegmenter`] through [`Perception::with_segmenter`].
///
/// A segmenter with a tracking prompt keeps state from frame to frame (the
/// last tracked tube's box); [`Perception::reset`] clears it, and the
/// control loop and the training episodes call it before each trial or
/// episode.
#[derive(Debug, Clone)]
pub struct Perception<S: CoarseSegmenter = Segmenter> {
    tracker: TubeTracker<S>,
    config: PerceptionConfig,
}

impl Perception {
    /// Perception with the default classical segmenter (HSV, configured by
    /// `config.tracker.segmenter`).
    pub fn new(config: PerceptionConfig) -> Self {
        let hsv = HsvSegmenter::new(config.tracker.segmenter.clone());
        Self::with_segmenter(config, Segmenter::Hsv(hsv))
    }

    /// Perception with the segmenter `spec` names (`hsv`, or
    /// `repvit-sam:PATH`: RepViT-SAM prompted on the first frame with the box
    /// of the HSV mask of `config.tracker.segmenter`, later with the last
    /// tracked tube's box grown by 24 px; one image embedding per frame).
    /// A checkpoint that does not load is an error naming the file and the
    /// tensor at fault.
    pub fn open(config: PerceptionConfig, spec: &SegmenterSpec) -> Result<Self, crate::Error> {
        let segmenter = spec
            .build(&config.tracker.segmenter, None)
            .map_err(|e| crate::Error::Config(format!("segmenter {spec}: {e}")))?;
        Ok(Self::with_segmenter(config, segmenter))
    }
}

impl<S: CoarseSegmenter> Perception<S> {
    /// Perception with another coarse segmenter.
    pub fn with_segmenter(config: PerceptionConfig, segmenter: S) -> Self {
        Self {
            tracker: TubeTracker::with_segmenter(config.tracker.clone(), segmenter),
            config,
        }
    }

    /// The configuration.
    pub fn config(&self) -> &PerceptionConfig {
        &self.config
    }

    /// The coarse segmenter.
    pub fn segmenter(&self) -> &S {
        self.tracker.segmenter()
    }

    /// Forgets what earlier frames taught the segmenter (RepViT-SAM's
    /// tracked box): the next frame is perceived as a first one.
    pub fn reset(&self) {
        self.tracker.segmenter().reset();
    }

    /// The model image's shape `[C, H, W]`.
    pub fn image_shape(&self) -> [usize; 3] {
        [
            self.config.image_channels.max(1),
            self.config.image_height,
            self.config.image_width,
        ]
    }

    /// The policy's observation of a perceived frame and the arm's pose and
    /// force: the mask image (repeated to the model's channels) and
    /// [`state_vector`]. Training examples and the control loop both build
    /// their observations here.
    pub fn observation(
        &self,
        perceived: &Perceived,
        pose: &PlanarPose,
        ee_force: &Force3,
    ) -> Observation {
        let [channels, _, _] = self.image_shape();
        let image = if channels == 1 {
            perceived.image.clone()
        } else {
            perceived.image.repeat(channels)
        };
        Observation {
            image_shape: self.image_shape(),
            image,
            state: state_vector(pose, ee_force),
        }
    }

    /// Segment and track one frame. Never fails: a frame the segmenter
    /// cannot handle gives an empty image and the reason.
    pub fn perceive(&self, frame: &RgbImage) -> Perceived {
        self.perceive_with(frame, |_, perceived| perceived)
    }

    /// [`Perception::perceive`], also handing `f` the frame-sized mask the
    /// model image was made from (the selected tube, or the cleaned coarse
    /// mask; 1×1 and empty when the segmenter rejected the frame).
    pub fn perceive_with<R>(
        &self,
        frame: &RgbImage,
        f: impl FnOnce(&BinaryMask, Perceived) -> R,
    ) -> R {
        let (w, h) = (self.config.image_width, self.config.image_height);
        // The tracker's own buffers hold the coarse mask and the stage
        // images, so a stream of frames allocates nothing frame-sized. A
        // frame the segmenter rejects comes with 1x1 empty stage images,
        // which downsample to an empty image.
        self.tracker
            .track_frame_with(frame, |stages, result| match result {
                Ok(tube) => {
                    let mask = stages.selected.as_ref().unwrap_or(&stages.cleaned);
                    let perceived = Perceived {
                        image: downsample_mask(mask, w, h),
                        tube: Some(tube),
                        failure: None,
                    };
                    f(mask, perceived)
                }
                Err(e) => {
                    let perceived = Perceived {
                        image: downsample_mask(&stages.cleaned, w, h),
                        tube: None,
                        failure: Some(e.to_string()),
                    };
                    f(&stages.cleaned, perceived)
                }
            })
    }
}

/// The policy's state vector: `[x_m, z_m, theta_rad, fx_n, fy_n, fz_n]`.
pub fn state_vector(pose: &PlanarPose, ee_force: &Force3) -> Vec<f32> {
    let mut v: Vec<f32> = pose.to_array().iter().map(|&x| x as f32).collect();
    v.extend(ee_force.to_array().iter().map(|&x| x as f32));
    v
}

/// Area-average a mask to `width × height`: each output cell is the
/// fraction of its source pixels that are set (exact box filter, so a
/// 640×480 mask to 64×48 averages 10×10 blocks).
pub fn downsample_mask(mask: &BinaryMask, width: usize, height: usize) -> Vec<f32> {
    let (sw, sh) = (mask.width() as usize, mask.height() as usize);
    let mut out = vec![0.0f32; width * height];
    if sw == 0 || sh == 0 || width == 0 || height == 0 {
        return out;
    }
    let raw = mask.as_raw();
    let bounds = |o: usize, n: usize, s: usize| {
        let a = o * s / n;
        (a, ((o + 1) * s / n).max(a + 1).min(s))
    };
    // Per output row: the set pixels of each source column over the row's band (one
    // pass along whole rows, which vectorises), then each cell sums its columns. The
    // counts, and so the averages, are the same as counting cell by cell.
    let mut column_counts = vec![0u32; sw];
    for oy in 0..height {
        let (y0, y1) = bounds(oy, height, sh);
        column_counts.fill(0);
        for row in raw[y0 * sw..y1 * sw].chunks_exact(sw) {
            for (c, &p) in column_counts.iter_mut().zip(row) {
                *c += u32::from(p != 0);
            }
        }
        for ox in 0..width {
            let (x0, x1) = bounds(ox, width, sw);
            let on: u32 = column_counts[x0..x1].iter().sum();
            out[oy * width + ox] = on as f32 / ((y1 - y0) * (x1 - x0)) as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn downsample_is_the_exact_block_average() {
        // 4x4 mask, left column set: 2x2 output, left cells 0.5, right 0.
        let mask = BinaryMask::from_fn(4, 4, |x, _| x == 0).unwrap();
        assert_eq!(downsample_mask(&mask, 2, 2), vec![0.5, 0.0, 0.5, 0.0]);
        let full = BinaryMask::from_fn(640, 480, |_, _| true).unwrap();
        assert!(downsample_mask(&full, 64, 48).iter().all(|&v| v == 1.0));
    }

    /// The cell-by-cell count, as the function was first written.
    fn downsample_cell_by_cell(mask: &BinaryMask, width: usize, height: usize) -> Vec<f32> {
        let (sw, sh) = (mask.width() as usize, mask.height() as usize);
        let mut out = vec![0.0f32; width * height];
        if sw == 0 || sh == 0 || width == 0 || height == 0 {
            return out;
        }
        for oy in 0..height {
            let y0 = oy * sh / height;
            let y1 = ((oy + 1) * sh / height).max(y0 + 1).min(sh);
            for ox in 0..width {
                let x0 = ox * sw / width;
                let x1 = ((ox + 1) * sw / width).max(x0 + 1).min(sw);
                let mut on = 0usize;
                for y in y0..y1 {
                    for x in x0..x1 {
                        on += usize::from(mask.get(x as i64, y as i64));
                    }
                }
                out[oy * width + ox] = on as f32 / ((y1 - y0) * (x1 - x0)) as f32;
            }
        }
        out
    }

    #[test]
    fn downsample_equals_the_cell_by_cell_count_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let sizes = [
            (640, 480, 64, 48),
            (640, 480, 128, 96),
            (641, 479, 64, 48),
            (7, 5, 3, 2),
            (3, 2, 7, 5),
            (1, 1, 4, 3),
            (100, 1, 10, 10),
        ];
        for (sw, sh, w, h) in sizes {
            for density in [0.0, 0.03, 0.5, 1.0] {
                let mask = BinaryMask::from_fn(sw, sh, |_, _| rng.random_bool(density)).unwrap();
                let (fast, slow) = (
                    downsample_mask(&mask, w, h),
                    downsample_cell_by_cell(&mask, w, h),
                );
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&fast), bits(&slow), "{sw}x{sh} -> {w}x{h}, {density}");
            }
        }
    }

    #[test]
    fn upsampling_a_mask_keeps_its_pixels() {
        let mask = BinaryMask::from_fn(2, 1, |x, _| x == 1).unwrap();
        assert_eq!(
            downsample_mask(&mask, 4, 2),
            vec![0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0]
        );
    }

    #[test]
    fn state_vector_is_pose_then_force() {
        let v = state_vector(
            &PlanarPose::new(0.5, 0.25, 0.125),
            &Force3::new(1.0, 2.0, 3.0),
        );
        assert_eq!(v, vec![0.5, 0.25, 0.125, 1.0, 2.0, 3.0]);
    }

    #[test]
    fn a_three_channel_model_sees_the_mask_image_three_times() {
        let config = PerceptionConfig {
            image_width: 4,
            image_height: 3,
            image_channels: 3,
            ..PerceptionConfig::default()
        };
        let p = Perception::new(config);
        let perceived = Perceived {
            image: (0..12).map(|v| v as f32).collect(),
            tube: None,
            failure: None,
        };
        let pose = PlanarPose::new(0.1, 0.2, 0.3);
        let obs = p.observation(&perceived, &pose, &Force3::new(1.0, 2.0, 3.0));
        assert_eq!(obs.image_shape, [3, 3, 4]);
        assert_eq!(obs.image, perceived.image.repeat(3));
        assert_eq!(obs.state, state_vector(&pose, &Force3::new(1.0, 2.0, 3.0)));
    }

    #[test]
    fn a_frame_without_a_tube_says_why_and_gives_an_image_of_the_right_size() {
        let p = Perception::new(PerceptionConfig::default());
        let frame = RgbImage::from_pixel(160, 120, image::Rgb([20, 20, 20]));
        let out = p.perceive(&frame);
        assert!(!out.tube_found());
        assert!(out.failure.is_some());
        assert_eq!(out.image.len(), 64 * 48);
    }
}
