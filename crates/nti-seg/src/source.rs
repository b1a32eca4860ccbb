//! Where camera frames come from: the [`FrameSource`] trait, a folder of
//! images ([`ImageSequence`]) and, behind the `v4l` feature, a V4L2 camera
//! (`V4lCamera`).

use crate::SegError;
use image::RgbImage;
use nti_core::Stamped;
use std::path::{Path, PathBuf};

/// A camera: anything that hands out RGB frames stamped with monotonic time.
pub trait FrameSource {
    /// The next frame, stamped in seconds. `Ok(None)` means the source is
    /// exhausted (the end of an image sequence); live cameras never return it.
    fn next_frame(&mut self) -> Result<Option<Stamped<RgbImage>>, SegError>;
}

/// Reads one image file (PNG or JPEG) as RGB, with an error naming the file.
pub fn read_rgb(path: &Path) -> Result<RgbImage, SegError> {
    let img = image::open(path).map_err(|e| SegError::Image {
        path: path.display().to_string(),
        reason: e.to_string(),
    })?;
    let rgb = img.to_rgb8();
    if rgb.width() == 0 || rgb.height() == 0 {
        return Err(SegError::EmptyImage {
            width: rgb.width(),
            height: rgb.height(),
        });
    }
    Ok(rgb)
}

/// A folder of PNG/JPEG frames played back in file-name order, stamped
/// `index / fps` seconds.
#[derive(Debug, Clone)]
pub struct ImageSequence {
    files: Vec<PathBuf>,
    next: usize,
    fps: f64,
}

impl ImageSequence {
    /// Every `.png`, `.jpg` and `.jpeg` file (case-insensitive) in `dir`,
    /// sorted by name, played at `fps` frames per second. Errors when the
    /// folder cannot be read, holds no image, or `fps` is not positive.
    pub fn from_dir(dir: impl AsRef<Path>, fps: f64) -> Result<Self, SegError> {
        let dir = dir.as_ref();
        let entries = std::fs::read_dir(dir)
            .map_err(|e| SegError::Source(format!("cannot read folder {}: {e}", dir.display())))?;
        let mut files = Vec::new();
        for entry in entries {
            let path = entry
                .map_err(|e| SegError::Source(format!("listing {}: {e}", dir.display())))?
                .path();
            let is_image = path
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "png" | "jpg" | "jpeg"));
            if is_image && path.is_file() {
                files.push(path);
            }
        }
        files.sort();
        if files.is_empty() {
            return Err(SegError::Source(format!(
                "no .png/.jpg/.jpeg file in {}",
                dir.display()
            )));
        }
        Self::from_files(files, fps)
    }

    /// The given files in the given order.
    pub fn from_files(files: Vec<PathBuf>, fps: f64) -> Result<Self, SegError> {
        if !(fps.is_finite() && fps > 0.0) {
            return Err(SegError::Config(format!(
                "frame rate must be positive, got {fps}"
            )));
        }
        Ok(Self {
            files,
            next: 0,
            fps,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.files.len()
    }

    /// Whether the sequence holds no frame.
    pub fn is_empty(&self) -> bool {
        self.files.is_empty()
    }
}

impl FrameSource for ImageSequence {
    fn next_frame(&mut self) -> Result<Option<Stamped<RgbImage>>, SegError> {
        let Some(path) = self.files.get(self.next) else {
            return Ok(None);
        };
        let frame = read_rgb(path)?;
        let time_s = self.next as f64 / self.fps;
        self.next += 1;
        Ok(Some(Stamped {
            time_s,
            value: frame,
        }))
    }
}

#[cfg(feature = "v4l")]
pub use camera::V4lCamera;

#[cfg(feature = "v4l")]
mod camera {
    use super::FrameSource;
    use crate::SegError;
    use image::RgbImage;
    use nti_core::Stamped;
    use std::time::Instant;
    use v4l::buffer::Type;
    use v4l::io::mmap::Stream;
    use v4l::io::traits::CaptureStream;
    use v4l::video::Capture;
    use v4l::{Device, FourCC};

    /// A V4L2 camera (`/dev/videoN`) delivering RGB24 frames, stamped with
    /// seconds since the camera was opened. Needs the `v4l` feature.
    pub struct V4lCamera {
        stream: Stream<'static>,
        width: u32,
        height: u32,
        opened: Instant,
    }

    impl V4lCamera {
        /// Opens device `index` and asks for `width`×`height` RGB24 frames;
        /// errors when the driver offers another format.
        pub fn open(index: usize, width: u32, height: u32) -> Result<Self, SegError> {
            let err = |what: &str, e: std::io::Error| {
                SegError::Source(format!("/dev/video{index}: {what}: {e}"))
            };
            let device = Device::new(index).map_err(|e| err("open", e))?;
            let mut format = device.format().map_err(|e| err("read format", e))?;
            format.width = width;
            format.height = height;
            format.fourcc = FourCC::new(b"RGB3");
            let format = device
                .set_format(&format)
                .map_err(|e| err("set format", e))?;
            if format.fourcc != FourCC::new(b"RGB3") {
                return Err(SegError::Source(format!(
                    "/dev/video{index}: driver offers {} instead of RGB3 (RGB24)",
                    format.fourcc
                )));
            }
            let stream = Stream::with_buffers(&device, Type::VideoCapture, 4)
                .map_err(|e| err("start stream", e))?;
            Ok(Self {
                stream,
                width: format.width,
                height: format.height,
                opened: Instant::now(),
            })
        }
    }

    impl FrameSource for V4lCamera {
        fn next_frame(&mut self) -> Result<Option<Stamped<RgbImage>>, SegError> {
            let (buf, _meta) = self
                .stream
                .next()
                .map_err(|e| SegError::Source(format!("capture: {e}")))?;
            let time_s = self.opened.elapsed().as_secs_f64();
            let expected = self.width as usize * self.height as usize * 3;
            if buf.len() < expected {
                return Err(SegError::Source(format!(
                    "capture: frame of {} bytes, expected {expected}",
                    buf.len()
                )));
            }
            let frame = RgbImage::from_raw(self.width, self.height, buf[..expected].to_vec())
                .ok_or_else(|| SegError::Source("capture: bad frame buffer".to_owned()))?;
            Ok(Some(Stamped {
                time_s,
                value: frame,
            }))
        }
    }
}
