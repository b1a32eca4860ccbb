//! The binary mask every stage of the pipeline reads and writes: [`BinaryMask`].

use crate::SegError;
use image::GrayImage;

/// A binary image stored as one byte per pixel in row-major order: `1` on the
/// object, `0` on the background.
///
/// Converts losslessly to and from [`image::GrayImage`] (`0`/`255`), the form
/// other crates (and PNG files) use: [`BinaryMask::from_gray`] treats every
/// non-zero pixel as foreground, [`BinaryMask::to_gray`] writes `255`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BinaryMask {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl BinaryMask {
    /// An all-background mask. Errors on a zero width or height.
    pub fn new(width: u32, height: u32) -> Result<Self, SegError> {
        if width == 0 || height == 0 {
            return Err(SegError::EmptyImage { width, height });
        }
        Ok(Self {
            width,
            height,
            data: vec![0; width as usize * height as usize],
        })
    }

    /// A mask from row-major bytes (non-zero = foreground). Errors when the
    /// length is not `width * height` or a side is zero.
    pub fn from_raw(width: u32, height: u32, data: Vec<u8>) -> Result<Self, SegError> {
        if width == 0 || height == 0 {
            return Err(SegError::EmptyImage { width, height });
        }
        let expected = width as usize * height as usize;
        if data.len() != expected {
            return Err(SegError::BufferSize {
                expected,
                actual: data.len(),
            });
        }
        let data = data.into_iter().map(|v| u8::from(v != 0)).collect();
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// A mask whose pixel `(x, y)` is `f(x, y)`.
    pub fn from_fn(
        width: u32,
        height: u32,
        mut f: impl FnMut(u32, u32) -> bool,
    ) -> Result<Self, SegError> {
        let mut mask = Self::new(width, height)?;
        for y in 0..height {
            for x in 0..width {
                mask.data[(y * width + x) as usize] = u8::from(f(x, y));
            }
        }
        Ok(mask)
    }

    /// A mask from a grey image: non-zero pixels are foreground.
    pub fn from_gray(image: &GrayImage) -> Result<Self, SegError> {
        Self::from_raw(image.width(), image.height(), image.as_raw().clone())
    }

    /// The mask as a grey image, `255` on the foreground and `0` elsewhere.
    pub fn to_gray(&self) -> GrayImage {
        let raw = self.data.iter().map(|&v| v * 255).collect();
        // The buffer has exactly width * height bytes by construction.
        GrayImage::from_raw(self.width, self.height, raw)
            .unwrap_or_else(|| GrayImage::new(self.width, self.height))
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The row-major pixels, `0` or `1`.
    pub fn as_raw(&self) -> &[u8] {
        &self.data
    }

    /// Whether `(x, y)` is foreground; `false` outside the image.
    pub fn get(&self, x: i64, y: i64) -> bool {
        x >= 0
            && y >= 0
            && x < i64::from(self.width)
            && y < i64::from(self.height)
            && self.data[(y as usize) * self.width as usize + x as usize] != 0
    }

    /// Sets `(x, y)`; ignores coordinates outside the image.
    pub fn set(&mut self, x: i64, y: i64, on: bool) {
        if x >= 0 && y >= 0 && x < i64::from(self.width) && y < i64::from(self.height) {
            self.data[(y as usize) * self.width as usize + x as usize] = u8::from(on);
        }
    }

    /// Number of foreground pixels.
    pub fn count(&self) -> usize {
        self.data.iter().map(|&v| v as usize).sum()
    }

    /// Intersection over union with `other` (same size): |A ∩ B| / |A ∪ B|, and 1
    /// when both are empty (they agree everywhere).
    ///
    /// ```
    /// use nti_seg::BinaryMask;
    /// let a = BinaryMask::from_fn(4, 1, |x, _| x < 2).unwrap(); // 2 pixels
    /// let b = BinaryMask::from_fn(4, 1, |x, _| x >= 1).unwrap(); // 3 pixels
    /// assert_eq!(a.iou(&b).unwrap(), 0.25); // 1 shared of 4
    /// ```
    pub fn iou(&self, other: &BinaryMask) -> Result<f64, SegError> {
        self.ensure_same_size(other.width, other.height)?;
        let (mut both, mut either) = (0usize, 0usize);
        for (&a, &b) in self.data.iter().zip(&other.data) {
            both += usize::from(a & b);
            either += usize::from(a | b);
        }
        Ok(if either == 0 {
            1.0
        } else {
            both as f64 / either as f64
        })
    }

    /// Errors unless `other` has the same size (for stages that combine masks
    /// or draw a mask over a frame).
    pub fn ensure_same_size(&self, width: u32, height: u32) -> Result<(), SegError> {
        if self.width != width || self.height != height {
            return Err(SegError::SizeMismatch {
                expected: (self.width, self.height),
                actual: (width, height),
            });
        }
        Ok(())
    }

    /// A mask from bytes already 0/1 and of length `width * height` (both
    /// sides at least 1), without re-checking them.
    pub(crate) fn from_binary_vec(width: u32, height: u32, data: Vec<u8>) -> Self {
        debug_assert!(width > 0 && height > 0);
        debug_assert_eq!(data.len(), width as usize * height as usize);
        debug_assert!(data.iter().all(|&v| v <= 1));
        Self {
            width,
            height,
            data,
        }
    }

    /// A 1x1 empty mask standing in for a stage image nobody asked for.
    pub(crate) fn placeholder() -> Self {
        Self {
            width: 1,
            height: 1,
            data: vec![0],
        }
    }

    /// Gives the mask the size `width x height` (contents unspecified when
    /// the size changes; callers overwrite every pixel).
    pub(crate) fn resize_to(&mut self, width: u32, height: u32) {
        if self.width != width || self.height != height {
            self.width = width;
            self.height = height;
            self.data.clear();
            self.data.resize(width as usize * height as usize, 0);
        }
    }

    pub(crate) fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }
}

/// An axis-aligned pixel box, inclusive on both ends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct PixelBox {
    /// Leftmost column.
    pub x_min: u32,
    /// Topmost row.
    pub y_min: u32,
    /// Rightmost column.
    pub x_max: u32,
    /// Bottom row.
    pub y_max: u32,
}

impl PixelBox {
    /// Width in pixels (`x_max - x_min + 1`).
    pub fn width(&self) -> u32 {
        self.x_max - self.x_min + 1
    }

    /// Height in pixels (`y_max - y_min + 1`).
    pub fn height(&self) -> u32 {
        self.y_max - self.y_min + 1
    }
}

impl std::str::FromStr for PixelBox {
    type Err = SegError;

    /// `X0,Y0,X1,Y1`: pixel indices, inclusive, with `X0 <= X1` and `Y0 <= Y1`.
    ///
    /// ```
    /// use nti_seg::PixelBox;
    /// let b: PixelBox = "40,120, 600,400".parse().unwrap();
    /// assert_eq!((b.x_min, b.y_min, b.x_max, b.y_max), (40, 120, 600, 400));
    /// assert!("600,120,40,400".parse::<PixelBox>().is_err());
    /// ```
    fn from_str(s: &str) -> Result<Self, SegError> {
        let v: Vec<u32> = s
            .split(',')
            .map(|p| p.trim().parse::<u32>())
            .collect::<Result<_, _>>()
            .map_err(|_| SegError::Config(format!("not four pixel indices X0,Y0,X1,Y1: {s}")))?;
        match v.as_slice() {
            &[x_min, y_min, x_max, y_max] if x_min <= x_max && y_min <= y_max => Ok(PixelBox {
                x_min,
                y_min,
                x_max,
                y_max,
            }),
            _ => Err(SegError::Config(format!(
                "want X0,Y0,X1,Y1 with X0<=X1 and Y0<=Y1: {s}"
            ))),
        }
    }
}
