//! The coarse segmenter chosen at run time ([`Segmenter`]) and its name on the
//! command line ([`SegmenterSpec`]: `hsv` or `repvit-sam:PATH`, the examples'
//! `--segmenter` flag).

use std::fmt;
use std::path::PathBuf;
use std::str::FromStr;

use image::RgbImage;

use crate::coarse::{CoarseSegmenter, HsvSegmenter, HsvSegmenterConfig};
use crate::mask::{BinaryMask, PixelBox};
use crate::SegError;

/// Which coarse segmenter to build, as `--segmenter` spells it: `hsv` (the default)
/// or `repvit-sam:PATH`.
///
/// PATH is a RepViT-SAM checkpoint converted with `scripts/convert_repvit_sam.py`
/// (the released model's shape), or a directory holding `weights.safetensors` and the
/// `model.json` of its shape (the layout of `scripts/make_repvit_sam_goldens.py`, e.g.
/// `testdata/repvit_sam`); see [`RepVitSam::open`](crate::RepVitSam::open).
///
/// ```
/// use nti_seg::SegmenterSpec;
/// let spec: SegmenterSpec = "repvit-sam:weights/repvit_sam.safetensors".parse().unwrap();
/// assert_eq!(spec.to_string(), "repvit-sam:weights/repvit_sam.safetensors");
/// assert_eq!("hsv".parse::<SegmenterSpec>().unwrap(), SegmenterSpec::Hsv);
/// assert!("sam".parse::<SegmenterSpec>().is_err());
/// ```
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum SegmenterSpec {
    /// The classical colour segmenter ([`HsvSegmenter`]).
    #[default]
    Hsv,
    /// RepViT-SAM from this checkpoint (or goldens-layout directory).
    RepVitSam(PathBuf),
}

impl FromStr for SegmenterSpec {
    type Err = SegError;

    fn from_str(s: &str) -> Result<Self, SegError> {
        match s.split_once(':') {
            None if s == "hsv" => Ok(Self::Hsv),
            Some(("repvit-sam", path)) if !path.is_empty() => {
                Ok(Self::RepVitSam(PathBuf::from(path)))
            }
            _ => Err(SegError::Config(format!(
                "segmenter: want hsv or repvit-sam:PATH, not {s:?}"
            ))),
        }
    }
}

impl fmt::Display for SegmenterSpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Hsv => f.write_str("hsv"),
            Self::RepVitSam(path) => write!(f, "repvit-sam:{}", path.display()),
        }
    }
}

impl SegmenterSpec {
    /// Builds the segmenter. `hsv` configures the HSV segmenter, and for RepViT-SAM
    /// the first frame's box when `initial_box` is `None` (the HSV mask's box grown
    /// by the margin); later frames follow the tracked tube
    /// ([`TrackingPrompt::default`](crate::TrackingPrompt)'s 24-px margin). A
    /// checkpoint that does not load is an error naming the file and, where one is
    /// at fault, the tensor.
    pub fn build(
        &self,
        hsv: &HsvSegmenterConfig,
        initial_box: Option<PixelBox>,
    ) -> Result<Segmenter, SegError> {
        match self {
            Self::Hsv => Ok(Segmenter::Hsv(HsvSegmenter::new(hsv.clone()))),
            #[cfg(feature = "repvit-sam")]
            Self::RepVitSam(path) => {
                use crate::repvit_sam::{
                    InitialBox, RepVitSam, RepVitSamSegmenter, TrackingPrompt,
                };
                let model = RepVitSam::open(path)?;
                let initial = match initial_box {
                    Some(b) => InitialBox::Fixed(b),
                    None => InitialBox::Hsv(hsv.clone()),
                };
                let prompt = TrackingPrompt {
                    initial,
                    ..TrackingPrompt::default()
                };
                Ok(Segmenter::RepVitSam(RepVitSamSegmenter::new(
                    std::sync::Arc::new(model),
                    prompt,
                )))
            }
            #[cfg(not(feature = "repvit-sam"))]
            Self::RepVitSam(_) => {
                let _ = initial_box;
                Err(SegError::Config(
                    "repvit-sam: nti-seg was built without its `repvit-sam` feature".into(),
                ))
            }
        }
    }
}

/// A coarse segmenter chosen at run time: the HSV segmenter or RepViT-SAM with its
/// tracking prompt. Cloning it shares RepViT-SAM's weights and copies the prompt's
/// state.
#[derive(Debug, Clone)]
pub enum Segmenter {
    /// The classical colour segmenter.
    Hsv(HsvSegmenter),
    /// RepViT-SAM with a box prompt that follows the tube.
    #[cfg(feature = "repvit-sam")]
    RepVitSam(crate::repvit_sam::RepVitSamSegmenter),
}

impl Default for Segmenter {
    /// The HSV segmenter with its default configuration.
    fn default() -> Self {
        Self::Hsv(HsvSegmenter::new(HsvSegmenterConfig::default()))
    }
}

impl CoarseSegmenter for Segmenter {
    fn segment(&self, frame: &RgbImage) -> Result<BinaryMask, SegError> {
        match self {
            Self::Hsv(s) => s.segment(frame),
            #[cfg(feature = "repvit-sam")]
            Self::RepVitSam(s) => s.segment(frame),
        }
    }

    fn segment_into(&self, frame: &RgbImage, out: &mut BinaryMask) -> Result<(), SegError> {
        match self {
            Self::Hsv(s) => s.segment_into(frame, out),
            #[cfg(feature = "repvit-sam")]
            Self::RepVitSam(s) => s.segment_into(frame, out),
        }
    }

    fn observe_tube(&self, tube_box: PixelBox, frame_width: u32, frame_height: u32) {
        match self {
            Self::Hsv(s) => s.observe_tube(tube_box, frame_width, frame_height),
            #[cfg(feature = "repvit-sam")]
            Self::RepVitSam(s) => {
                CoarseSegmenter::observe_tube(s, tube_box, frame_width, frame_height)
            }
        }
    }

    fn reset(&self) {
        match self {
            Self::Hsv(s) => s.reset(),
            #[cfg(feature = "repvit-sam")]
            Self::RepVitSam(s) => CoarseSegmenter::reset(s),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_round_trip_and_bad_ones_say_what_is_wanted() {
        for s in ["hsv", "repvit-sam:a/b.safetensors", "repvit-sam:C:/w.st"] {
            assert_eq!(s.parse::<SegmenterSpec>().unwrap().to_string(), s);
        }
        for s in ["", "HSV", "repvit-sam", "repvit-sam:", "sam:x"] {
            let e = s.parse::<SegmenterSpec>().unwrap_err().to_string();
            assert!(e.contains("hsv or repvit-sam:PATH"), "{s}: {e}");
        }
    }

    #[test]
    fn the_hsv_choice_segments_as_the_hsv_segmenter() {
        let frame = RgbImage::from_fn(64, 48, |x, y| {
            if (20..24).contains(&x) && y > 4 {
                image::Rgb([30, 60, 220])
            } else {
                image::Rgb([120, 110, 100])
            }
        });
        let cfg = HsvSegmenterConfig::default();
        let chosen = SegmenterSpec::Hsv.build(&cfg, None).unwrap();
        let direct = HsvSegmenter::new(cfg).segment(&frame).unwrap();
        assert!(direct.count() > 0);
        assert_eq!(chosen.segment(&frame).unwrap(), direct);
        let mut out = BinaryMask::new(1, 1).unwrap();
        chosen.segment_into(&frame, &mut out).unwrap();
        assert_eq!(out, direct);
    }

    #[test]
    fn a_missing_checkpoint_is_an_error_naming_it() {
        let spec = SegmenterSpec::RepVitSam(PathBuf::from("/nonexistent/repvit_sam.safetensors"));
        let e = spec
            .build(&HsvSegmenterConfig::default(), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/repvit_sam.safetensors"), "{e}");
    }
}
