//! Where camera frames come from: the [`FrameSource`] trait, a folder of
//! images ([`ImageSequence`]) and, behind the `v4l` feature, a V4L2 camera
//! (`V4lCamera`).

use crate::SegError;
use image::{DynamicImage, GrayImage, RgbImage};
use nti_core::Stamped;
use std::io::Read;
use std::path::{Path, PathBuf};

/// A camera: anything that hands out RGB frames stamped with monotonic time.
pub trait FrameSource {
    /// The next frame, stamped in seconds. `Ok(None)` means the source is
    /// exhausted (the end of an image sequence); live cameras never return it.
    fn next_frame(&mut self) -> Result<Option<Stamped<RgbImage>>, SegError>;
}

/// Caps on what a frame or mask file may make the decoder allocate. A file's header
/// can declare any size (a 389 KB PNG may declare 20000×20000 pixels, 1.6 GB of RGBA):
/// the declared size is checked against these caps before any pixel is allocated.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameLimits {
    /// Widest accepted image, in pixels.
    pub max_width_px: u32,
    /// Tallest accepted image, in pixels.
    pub max_height_px: u32,
    /// Largest accepted file, in bytes.
    pub max_file_bytes: u64,
}

impl FrameLimits {
    /// 4096×4096 pixels (Camera 1 delivers 640×480) and 64 MiB files.
    pub const DEFAULT: FrameLimits = FrameLimits {
        max_width_px: 4096,
        max_height_px: 4096,
        max_file_bytes: 64 << 20,
    };

    /// The image crate's decoder limits for these caps: the strict dimension limits,
    /// and an allocation budget of 8 bytes per allowed pixel (16-bit RGBA) plus 1 MiB.
    pub fn decoder_limits(&self) -> image::Limits {
        let mut limits = image::Limits::default();
        limits.max_image_width = Some(self.max_width_px);
        limits.max_image_height = Some(self.max_height_px);
        limits.max_alloc =
            Some(u64::from(self.max_width_px) * u64::from(self.max_height_px) * 8 + (1 << 20));
        limits
    }
}

impl Default for FrameLimits {
    fn default() -> Self {
        FrameLimits::DEFAULT
    }
}

/// Decodes an in-memory PNG or JPEG within `limits`; `name` (a file name) is used in
/// errors. The declared dimensions are read from the header and refused when over the
/// caps, before the decoder allocates the image.
pub fn decode_image(
    bytes: &[u8],
    name: &str,
    limits: &FrameLimits,
) -> Result<DynamicImage, SegError> {
    let err = |reason: String| SegError::Image {
        path: name.to_owned(),
        reason,
    };
    if bytes.len() as u64 > limits.max_file_bytes {
        return Err(err(format!(
            "{} bytes, over the limit of {} bytes",
            bytes.len(),
            limits.max_file_bytes
        )));
    }
    let reader = || {
        image::ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| err(e.to_string()))
    };
    let (width, height) = reader()?
        .into_dimensions()
        .map_err(|e| err(e.to_string()))?;
    if width == 0 || height == 0 {
        return Err(SegError::EmptyImage { width, height });
    }
    if width > limits.max_width_px || height > limits.max_height_px {
        return Err(err(format!(
            "declares {width}x{height} pixels, over the limit of {}x{} (FrameLimits)",
            limits.max_width_px, limits.max_height_px
        )));
    }
    let mut reader = reader()?;
    reader.limits(limits.decoder_limits());
    reader.decode().map_err(|e| err(e.to_string()))
}

/// Reads a whole image file within `limits`: only a regular file is opened (a FIFO or
/// a device in place of a frame is an error, not a hang), and no more than
/// `limits.max_file_bytes` are read.
fn read_image_file(path: &Path, limits: &FrameLimits) -> Result<DynamicImage, SegError> {
    let name = path.display().to_string();
    let err = |reason: String| SegError::Image {
        path: name.clone(),
        reason,
    };
    let meta = std::fs::metadata(path).map_err(|e| err(e.to_string()))?;
    if !meta.is_file() {
        return Err(err("not a regular file".to_owned()));
    }
    let file = std::fs::File::open(path).map_err(|e| err(e.to_string()))?;
    let mut bytes = Vec::new();
    file.take(limits.max_file_bytes.saturating_add(1))
        .read_to_end(&mut bytes)
        .map_err(|e| err(e.to_string()))?;
    decode_image(&bytes, &name, limits)
}

/// Reads one image file (PNG or JPEG) as RGB within [`FrameLimits::DEFAULT`], with an
/// error naming the file.
pub fn read_rgb(path: &Path) -> Result<RgbImage, SegError> {
    read_rgb_limited(path, &FrameLimits::DEFAULT)
}

/// [`read_rgb`] within the given caps.
pub fn read_rgb_limited(path: &Path, limits: &FrameLimits) -> Result<RgbImage, SegError> {
    Ok(read_image_file(path, limits)?.to_rgb8())
}

/// Reads one image file (PNG or JPEG) as 8-bit grey (a mask) within the given caps.
pub fn read_gray_limited(path: &Path, limits: &FrameLimits) -> Result<GrayImage, SegError> {
    Ok(read_image_file(path, limits)?.to_luma8())
}

/// A folder of PNG/JPEG frames played back in file-name order, stamped
/// `index / fps` seconds.
#[derive(Debug, Clone)]
pub struct ImageSequence {
    files: Vec<PathBuf>,
    next: usize,
    fps: f64,
    limits: FrameLimits,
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
            limits: FrameLimits::DEFAULT,
        })
    }

    /// The same sequence decoded within other caps (default [`FrameLimits::DEFAULT`]).
    pub fn with_limits(mut self, limits: FrameLimits) -> Self {
        self.limits = limits;
        self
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
        let frame = read_rgb_limited(path, &self.limits)?;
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
