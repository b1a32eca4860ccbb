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
    /// Append [`tube_shape_state`] to the state vector (a model's
    /// [`PolicyConfig::tube_shape_state`]); off by default.
    pub tube_shape_state: bool,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        Self {
            tracker: TrackerConfig::default(),
            image_width: 64,
            image_height: 48,
            image_channels: 1,
            tube_shape_state: false,
        }
    }
}

impl PerceptionConfig {
    /// The default tracker with the inputs a policy's model takes (the width,
    /// height and channels of its image, and whether its state carries the
    /// tube's shape).
    pub fn for_model(config: &PolicyConfig) -> Self {
        Self {
            image_width: config.image_width,
            image_height: config.image_height,
            image_channels: config.image_channels,
            tube_shape_state: config.tube_shape_state,
            ..Self::default()
        }
    }

    /// Length of the state vector this perception builds: [`STATE_DIM`], plus
    /// [`TUBE_SHAPE_STATE`] with [`PerceptionConfig::tube_shape_state`].
    pub fn state_dim(&self) -> usize {
        STATE_DIM
            + if self.tube_shape_state {
                TUBE_SHAPE_STATE
            } else {
                0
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
    /// [`state_vector`], followed by [`tube_shape_state`] when the
    /// configuration asks for it. Training examples and the control loop both
    /// build their observations here.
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
        let mut state = state_vector(pose, ee_force);
        if self.config.tube_shape_state {
            state.extend(tube_shape_state(perceived.tube.as_ref()));
        }
        Observation {
            image_shape: self.image_shape(),
            image,
            state,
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

/// Length of [`state_vector`].
pub const STATE_DIM: usize = 6;

/// Length of [`tube_shape_state`].
pub const TUBE_SHAPE_STATE: usize = 2;

/// Makes `config` a model whose state carries [`tube_shape_state`]: sets
/// [`PolicyConfig::tube_shape_state`] and widens the state by
/// [`TUBE_SHAPE_STATE`], once (a model that has it already is left as it is).
pub fn add_tube_shape_state(config: &mut PolicyConfig) {
    if !config.tube_shape_state {
        config.tube_shape_state = true;
        config.state_dim += TUBE_SHAPE_STATE;
    }
}

/// Largest slack [`tube_shape_state`] reports (a skeleton that folds back on
/// itself would give any value).
pub const MAX_SLACK: f64 = 2.0;

/// Features of the tube's shape outside the nose, from Camera 1's tracker:
/// `[length_px / 100, slack]`, both zero when no tube was selected.
///
/// - `length_px / 100`: the skeleton's path length (hundreds of pixels): the
///   tube that is still outside.
/// - `slack`: the path length over the straight distance between the path's
///   two ends, minus one, at most [`MAX_SLACK`]: 0 for a straight tube,
///   growing as it bows. A tube whose tip stalls in the nose while the arm
///   advances bows outside it, which the arm's pose does not show (on the
///   phantom: 0.03–0.08 while a tube slides in, rising to 0.5 as one stalls).
///
/// The tracker's curvature score is not used: it barely moves (0.98–1.0 on
/// the phantom), and a feature of almost no spread is amplified by the
/// normalisation. Nor is a "found" flag, which is 1 in nearly every training
/// frame for the same reason.
///
/// ```
/// use nti::perception::{tube_shape_state, TUBE_SHAPE_STATE};
/// assert_eq!(tube_shape_state(None), [0.0; TUBE_SHAPE_STATE]);
/// ```
pub fn tube_shape_state(tube: Option<&TubeObservation>) -> [f32; TUBE_SHAPE_STATE] {
    let Some(t) = tube else {
        return [0.0; TUBE_SHAPE_STATE];
    };
    let [(x0, y0), (x1, y1)] = t.ends;
    let chord_px = (f64::from(x1) - f64::from(x0)).hypot(f64::from(y1) - f64::from(y0));
    let slack = if chord_px >= 1.0 && t.length_px.is_finite() {
        (t.length_px / chord_px - 1.0).clamp(0.0, MAX_SLACK)
    } else {
        0.0
    };
    let length = if t.length_px.is_finite() {
        t.length_px / 100.0
    } else {
        0.0
    };
    [length as f32, slack as f32]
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

    /// A 320 × 240 grey frame with a blue tube 9 px wide along the polyline `points`.
    fn frame_with_tube(points: &[(f64, f64)]) -> RgbImage {
        let mut img = RgbImage::from_pixel(320, 240, image::Rgb([90, 90, 90]));
        for pair in points.windows(2) {
            let ((x0, y0), (x1, y1)) = (pair[0], pair[1]);
            let n = ((x1 - x0).hypot(y1 - y0) * 4.0) as usize;
            for i in 0..=n {
                let t = i as f64 / n as f64;
                let (x, y) = (x0 + t * (x1 - x0), y0 + t * (y1 - y0));
                for dy in -4i32..=4 {
                    for dx in -4i32..=4 {
                        let (px, py) = (x.round() as i32 + dx, y.round() as i32 + dy);
                        img.put_pixel(px as u32, py as u32, image::Rgb([30, 60, 200]));
                    }
                }
            }
        }
        img
    }

    #[test]
    fn a_straight_tube_has_no_slack_and_its_length_is_the_skeletons() {
        let p = Perception::new(PerceptionConfig::default());
        let perceived = p.perceive(&frame_with_tube(&[(40.0, 120.0), (280.0, 120.0)]));
        let tube = perceived.tube.as_ref().expect("the bar is a tube");
        let [length, slack] = tube_shape_state(Some(tube));
        assert!(slack.abs() < 0.02, "slack {slack}");
        assert_eq!(length, (tube.length_px / 100.0) as f32);
        // The drawn bar is 240 px plus 4 px at each end; its skeleton runs within it,
        // shortened at most by the bar's width.
        assert!((2.39..=2.48).contains(&length), "length {length}");
    }

    #[test]
    fn a_tube_bent_at_a_right_angle_has_the_slack_of_its_geometry() {
        // Two 45° legs of 100√2 px each: path 2·100√2 over a chord of 200 px, so the
        // slack is √2 − 1 (diagonal skeleton steps count √2, so the path is exact
        // but for the rounded corner and the ends).
        let p = Perception::new(PerceptionConfig::default());
        let frame = frame_with_tube(&[(60.0, 170.0), (160.0, 70.0), (260.0, 170.0)]);
        let perceived = p.perceive(&frame);
        let [_, slack] = tube_shape_state(perceived.tube.as_ref());
        let expected = std::f32::consts::SQRT_2 - 1.0;
        assert!(
            (slack - expected).abs() < 0.04,
            "slack {slack}, expected {expected}"
        );
    }

    #[test]
    fn the_tube_shape_follows_the_pose_and_force_in_the_state_when_asked_for() {
        let frame = frame_with_tube(&[(40.0, 120.0), (280.0, 120.0)]);
        let (pose, force) = (PlanarPose::new(0.1, 0.2, 0.3), Force3::new(1.0, 2.0, 3.0));
        let plain = Perception::new(PerceptionConfig::default());
        let perceived = plain.perceive(&frame);
        assert_eq!(plain.config().state_dim(), STATE_DIM);
        assert_eq!(
            plain.observation(&perceived, &pose, &force).state,
            state_vector(&pose, &force)
        );
        let config = PerceptionConfig {
            tube_shape_state: true,
            ..PerceptionConfig::default()
        };
        let shaped = Perception::new(config);
        let state = shaped.observation(&perceived, &pose, &force).state;
        assert_eq!(state.len(), shaped.config().state_dim());
        assert_eq!(state[..STATE_DIM], state_vector(&pose, &force)[..]);
        assert_eq!(
            state[STATE_DIM..],
            tube_shape_state(perceived.tube.as_ref())
        );
        assert!(state[STATE_DIM] > 0.0);
        // No tube: zeros, not a failure.
        let blank = shaped.perceive(&RgbImage::from_pixel(320, 240, image::Rgb([90, 90, 90])));
        let state = shaped.observation(&blank, &pose, &force).state;
        assert_eq!(state[STATE_DIM..], [0.0; TUBE_SHAPE_STATE]);
    }

    #[test]
    fn a_model_with_the_tube_shape_gets_a_perception_that_adds_it() {
        let mut cfg = PolicyConfig::small(nti_policy::Variant::Racct);
        assert!(!PerceptionConfig::for_model(&cfg).tube_shape_state);
        cfg.tube_shape_state = true;
        assert!(PerceptionConfig::for_model(&cfg).tube_shape_state);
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
