//! Coarse segmentation: RGB frame in, binary mask out ([`CoarseSegmenter`]),
//! and the classical colour/brightness implementation ([`HsvSegmenter`]).

use crate::mask::{BinaryMask, PixelBox};
use crate::morphology::BitMask;
use crate::SegError;
use image::RgbImage;
use serde::{Deserialize, Serialize};

/// Anything that turns a camera frame into a coarse tube mask (a classical
/// colour segmenter today, a foundation-model segmenter later).
pub trait CoarseSegmenter {
    /// The coarse mask of `frame`, the same size as the frame.
    fn segment(&self, frame: &RgbImage) -> Result<BinaryMask, SegError>;

    /// [`CoarseSegmenter::segment`] into `out` (resized to the frame), so
    /// that a stream of frames can reuse one buffer. The default calls
    /// `segment`; implementations may write in place.
    fn segment_into(&self, frame: &RgbImage, out: &mut BinaryMask) -> Result<(), SegError> {
        *out = self.segment(frame)?;
        Ok(())
    }

    /// Told the bounding box of the tube the tracker found in the frame just
    /// segmented (`frame_width × frame_height` pixels), so that a segmenter that
    /// tracks its prompt ([`RepVitSamSegmenter`](crate::RepVitSamSegmenter))
    /// prompts the next frame with it. [`TubeTracker`](crate::TubeTracker) calls it
    /// after every frame in which it found a tube. The default ignores it.
    fn observe_tube(&self, _tube_box: PixelBox, _frame_width: u32, _frame_height: u32) {}

    /// Forgets what earlier frames taught (a new trial or episode starts): the
    /// next frame is segmented as a first one. The default does nothing.
    fn reset(&self) {}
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
///
/// The hue lies in `[0, 360]` (360 and `-0.0` can occur through rounding),
/// saturation and value in `[0, 1]`.
pub fn rgb_to_hsv(rgb: [u8; 3]) -> (f32, f32, f32) {
    let [r, g, b] = rgb.map(|c| f32::from(c) / 255.0);
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let delta = max - min;
    let hue = if delta <= 0.0 {
        0.0
    } else if max == r {
        // `((g - b) / delta).rem_euclid(6.0)` without the call to `fmodf`:
        // the quotient lies in [-1, 1], where `% 6.0` is the identity.
        let q = (g - b) / delta;
        60.0 * if q < 0.0 { q + 6.0 } else { q }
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
///
/// Fast and exact. The colour test is [`rgb_to_hsv`]'s arithmetic, operation
/// for operation in `f32`, written without branches so that the compiler
/// runs it on 4 to 16 pixels at once (with AVX2 or AVX-512 when the CPU has
/// them, detected at run time; IEEE arithmetic gives the same bits on every
/// path). The morphology works on bit-packed rows ([`crate::morphology`]).
/// The mask is, pixel for pixel, the one the direct per-pixel conversion and
/// imageproc's L∞ morphology give: `tests/coarse.rs` checks every one of
/// the 2²⁴ colours, random ranges, and random and phantom frames against
/// that reference.
///
/// The segmenter keeps its bit images between frames (behind a mutex: a
/// call that finds them in use by another thread works with fresh ones), so
/// a stream of frames of one size allocates and clears nothing.
#[derive(Debug, Default)]
pub struct HsvSegmenter {
    config: HsvSegmenterConfig,
    /// Boxed: the images' headers would make the segmenter (and every
    /// enum holding one) large.
    scratch: std::sync::Mutex<Box<Scratch>>,
}

impl Clone for HsvSegmenter {
    fn clone(&self) -> Self {
        Self::new(self.config.clone())
    }
}

/// The working images of one [`HsvSegmenter::segment_into`], kept between
/// frames. They hold nothing that matters from one frame to the next.
#[derive(Default)]
struct Scratch {
    line: BitMask,
    bright: BitMask,
    mask: BitMask,
    a: BitMask,
    tmp: BitMask,
    /// One row of 0/1 line bytes and highlight bytes for the threshold.
    line_bytes: Vec<u8>,
    bright_bytes: Vec<u8>,
}

impl std::fmt::Debug for Scratch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // The images themselves say nothing useful.
        f.debug_struct("Scratch")
            .field("words", &self.line.words().len())
            .finish_non_exhaustive()
    }
}

impl HsvSegmenter {
    /// A segmenter with `config`.
    pub fn new(config: HsvSegmenterConfig) -> Self {
        Self {
            config,
            scratch: std::sync::Mutex::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &HsvSegmenterConfig {
        &self.config
    }
}

/// The bounds of both ranges as plain numbers, for [`classify_pixels`].
#[derive(Debug, Clone, Copy)]
struct LaneBounds {
    /// Hue min, hue max, saturation min, max, value min, max.
    line: [f32; 6],
    line_wraps: bool,
    bright: [f32; 6],
    bright_wraps: bool,
    has_bright: bool,
}

impl LaneBounds {
    fn new(cfg: &HsvSegmenterConfig) -> Self {
        let bounds = |r: &HsvRange| {
            [
                r.hue_min_deg,
                r.hue_max_deg,
                r.sat_min,
                r.sat_max,
                r.val_min,
                r.val_max,
            ]
        };
        // Without a highlight range, `has_bright` keeps every pixel out.
        let bright = cfg.highlight.unwrap_or(cfg.line);
        // As in `HsvRange::contains`: wrapping unless min <= max (so also
        // when a bound is NaN).
        let wraps = |r: &HsvRange| {
            !matches!(
                r.hue_min_deg.partial_cmp(&r.hue_max_deg),
                Some(std::cmp::Ordering::Less | std::cmp::Ordering::Equal)
            )
        };
        Self {
            line: bounds(&cfg.line),
            line_wraps: wraps(&cfg.line),
            bright: bounds(&bright),
            bright_wraps: wraps(&bright),
            has_bright: cfg.highlight.is_some(),
        }
    }
}

/// `HsvRange::contains` on plain bounds, without short-circuits.
#[inline(always)]
fn in_range(bounds: &[f32; 6], wraps: bool, h: f32, s: f32, v: f32) -> bool {
    let hue_ok = if wraps {
        (h >= bounds[0]) | (h <= bounds[1])
    } else {
        (h >= bounds[0]) & (h <= bounds[1])
    };
    hue_ok & (s >= bounds[2]) & (s <= bounds[3]) & (v >= bounds[4]) & (v <= bounds[5])
}

/// `c / 255` in `f32` for a byte `c`, as [`rgb_to_hsv`] computes it. (A
/// multiplication in `f64`, which rounds to the same `f32` for every byte,
/// was no faster with AVX-512 and slower with AVX2 and SSE2.)
#[inline(always)]
fn unit(c: u8) -> f32 {
    f32::from(c) / 255.0
}

/// For each pixel of `pixels` (RGB bytes), 1 in `line` when
/// `bounds.line` contains its [`rgb_to_hsv`], and 1 in `bright` when the
/// highlight range does and the line's does not.
///
/// The same operations as [`rgb_to_hsv`] without branches: plain
/// comparisons for `f32::max`/`f32::min` (the same results without NaN),
/// selects for the hue's cases, and `q + 6` for `q.rem_euclid(6.0)` with
/// `q` in `[-1, 0)` (the only negative quotients). A zero `delta` or `max`
/// gives NaN in the unused lanes of the selects, never in the result. The
/// hue can differ from [`rgb_to_hsv`]'s only as `+0.0` against `-0.0`,
/// which compare alike.
#[inline(always)]
fn classify_pixels(bounds: &LaneBounds, pixels: &[u8], line: &mut [u8], bright: &mut [u8]) {
    for ((p, l), br) in pixels
        .chunks_exact(3)
        .zip(line.iter_mut())
        .zip(bright.iter_mut())
    {
        let (r, g, b) = (unit(p[0]), unit(p[1]), unit(p[2]));
        let rg_max = if r >= g { r } else { g };
        let max = if rg_max >= b { rg_max } else { b };
        let rg_min = if r <= g { r } else { g };
        let min = if rg_min <= b { rg_min } else { b };
        let delta = max - min;
        let is_r = max == r;
        let is_g = !is_r & (max == g);
        let num = if is_r {
            g - b
        } else if is_g {
            b - r
        } else {
            r - g
        };
        let q = num / delta;
        let offset = if is_r {
            if q < 0.0 {
                6.0
            } else {
                0.0
            }
        } else if is_g {
            2.0
        } else {
            4.0
        };
        let hue = if delta <= 0.0 {
            0.0
        } else {
            60.0 * (q + offset)
        };
        let sat = if max <= 0.0 { 0.0 } else { delta / max };
        let is_line = in_range(&bounds.line, bounds.line_wraps, hue, sat, max);
        let is_bright =
            bounds.has_bright & in_range(&bounds.bright, bounds.bright_wraps, hue, sat, max);
        *l = u8::from(is_line);
        *br = u8::from(is_bright & !is_line);
    }
}

/// Packs up to 64 bytes of 0/1 into a word (byte `i` to bit `i`).
#[inline(always)]
fn pack_bits(bytes: &[u8]) -> u64 {
    // The multiplication gathers the low bit of each of eight bytes into
    // the top byte: byte i's bit (at 8i) times the constant's bit 7(8 - i)
    // lands at 56 + i, and no other pair of bits meets in the top byte.
    let gather =
        |eight: [u8; 8]| u64::from_le_bytes(eight).wrapping_mul(0x0102_0408_1020_4080) >> 56;
    let mut word = 0u64;
    let mut chunks = bytes.chunks_exact(8);
    for (k, chunk) in (&mut chunks).enumerate() {
        let mut eight = [0u8; 8];
        eight.iter_mut().zip(chunk).for_each(|(e, &b)| *e = b);
        word |= gather(eight) << (8 * k);
    }
    let rest = chunks.remainder();
    if !rest.is_empty() {
        let mut eight = [0u8; 8];
        eight.iter_mut().zip(rest).for_each(|(e, &b)| *e = b);
        word |= gather(eight) << (8 * (bytes.len() / 8));
    }
    word
}

/// The line and highlight-candidate bits of every row of `rgb` (`width`
/// pixels a row) into `line` and `bright` (`stride` words a row).
#[inline(always)]
fn threshold_rows(
    bounds: &LaneBounds,
    rgb: &[u8],
    width: usize,
    stride: usize,
    line: &mut [u64],
    bright: &mut [u64],
    row_bytes: (&mut [u8], &mut [u8]),
) {
    // Whole rows at a time: long vector loops, then 64 bytes to a word.
    let (line_bytes, bright_bytes) = row_bytes;
    let rows = rgb.chunks_exact(3 * width);
    let line_rows = line.chunks_exact_mut(stride);
    let bright_rows = bright.chunks_exact_mut(stride);
    for ((row, line_words), bright_words) in rows.zip(line_rows).zip(bright_rows) {
        classify_pixels(bounds, row, line_bytes, bright_bytes);
        for (word, bytes) in line_words.iter_mut().zip(line_bytes.chunks(64)) {
            *word = pack_bits(bytes);
        }
        for (word, bytes) in bright_words.iter_mut().zip(bright_bytes.chunks(64)) {
            *word = pack_bits(bytes);
        }
    }
}

/// [`threshold_rows`] compiled for AVX-512 (16 lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512dq,avx2")]
fn threshold_rows_avx512(
    bounds: &LaneBounds,
    rgb: &[u8],
    width: usize,
    stride: usize,
    line: &mut [u64],
    bright: &mut [u64],
    row_bytes: (&mut [u8], &mut [u8]),
) {
    threshold_rows(bounds, rgb, width, stride, line, bright, row_bytes);
}

/// [`threshold_rows`] compiled for AVX2 (8 lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn threshold_rows_avx2(
    bounds: &LaneBounds,
    rgb: &[u8],
    width: usize,
    stride: usize,
    line: &mut [u64],
    bright: &mut [u64],
    row_bytes: (&mut [u8], &mut [u8]),
) {
    threshold_rows(bounds, rgb, width, stride, line, bright, row_bytes);
}

/// Which compilation of [`threshold_rows`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kernel {
    /// The target's baseline (SSE2 on x86-64).
    Portable,
    /// AVX2, when the CPU has it.
    #[cfg(target_arch = "x86_64")]
    Avx2,
    /// AVX-512, when the CPU has it.
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Kernel {
    /// The widest one this CPU runs.
    fn best() -> Self {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f")
                && std::arch::is_x86_feature_detected!("avx512bw")
                && std::arch::is_x86_feature_detected!("avx512vl")
                && std::arch::is_x86_feature_detected!("avx512dq")
                && std::arch::is_x86_feature_detected!("avx2")
            {
                return Self::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") {
                return Self::Avx2;
            }
        }
        Self::Portable
    }

    /// Every kernel this CPU runs.
    #[cfg(test)]
    #[allow(unused_mut)] // only x86-64 has more than one
    fn available() -> Vec<Self> {
        let mut out = vec![Self::Portable];
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2") {
                out.push(Self::Avx2);
            }
            if Self::best() == Self::Avx512 {
                out.push(Self::Avx512);
            }
        }
        out
    }
}

/// The line pixels and the highlight candidates of `frame` as bit images:
/// `cfg.line.contains(rgb_to_hsv(p))`, and for a candidate the same with
/// the highlight range and not a line pixel. `scratch`'s row buffers are
/// reused.
fn threshold(kernel: Kernel, cfg: &HsvSegmenterConfig, frame: &RgbImage, scratch: &mut Scratch) {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let Scratch {
        line,
        bright,
        line_bytes,
        bright_bytes,
        ..
    } = scratch;
    // Every word of every row is written below.
    line.resize_for_overwrite(w, h);
    bright.resize_for_overwrite(w, h);
    line_bytes.resize(w, 0);
    bright_bytes.resize(w, 0);
    let stride = line.stride();
    let bounds = LaneBounds::new(cfg);
    let (rgb, l, b) = (frame.as_raw(), line.words_mut(), bright.words_mut());
    let rb = (&mut line_bytes[..w], &mut bright_bytes[..w]);
    match kernel {
        Kernel::Portable => threshold_rows(&bounds, rgb, w, stride, l, b, rb),
        // SAFETY: `Kernel::best` chose these only after detecting the CPU
        // features they are compiled for (and `available` the same).
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx2 => unsafe { threshold_rows_avx2(&bounds, rgb, w, stride, l, b, rb) },
        #[cfg(target_arch = "x86_64")]
        Kernel::Avx512 => unsafe { threshold_rows_avx512(&bounds, rgb, w, stride, l, b, rb) },
    }
}

/// The kernel [`Kernel::best`] picks, detected once.
fn best_kernel() -> Kernel {
    static BEST: std::sync::OnceLock<Kernel> = std::sync::OnceLock::new();
    *BEST.get_or_init(Kernel::best)
}

impl CoarseSegmenter for HsvSegmenter {
    fn segment(&self, frame: &RgbImage) -> Result<BinaryMask, SegError> {
        let mut out = BinaryMask::placeholder();
        self.segment_into(frame, &mut out)?;
        Ok(out)
    }

    fn segment_into(&self, frame: &RgbImage, out: &mut BinaryMask) -> Result<(), SegError> {
        let (w, h) = frame.dimensions();
        if w == 0 || h == 0 {
            return Err(SegError::EmptyImage {
                width: w,
                height: h,
            });
        }
        let cfg = &self.config;
        let mut fresh = None;
        let mut guard = self.scratch.try_lock();
        // Busy (another thread) or poisoned (a panic elsewhere): the buffers
        // hold no state that matters between frames, so use fresh ones.
        let scratch: &mut Scratch = match guard.as_deref_mut() {
            Ok(s) => s,
            Err(_) => fresh.insert(Scratch::default()),
        };
        threshold(best_kernel(), cfg, frame, scratch);
        let Scratch {
            line,
            bright,
            mask,
            a,
            tmp,
            ..
        } = scratch;
        if cfg.open_radius_px > 0 {
            line.erode_into(cfg.open_radius_px, a, tmp);
            a.dilate_into(cfg.open_radius_px, line, tmp);
        }
        mask.copy_from(line);
        if cfg.highlight.is_some() && cfg.highlight_reach_px > 0 {
            line.dilate_into(cfg.highlight_reach_px, a, tmp);
            for ((m, &n), &b) in mask
                .words_mut()
                .iter_mut()
                .zip(a.words())
                .zip(bright.words())
            {
                *m |= n & b;
            }
        }
        if cfg.close_radius_px > 0 {
            mask.dilate_into(cfg.close_radius_px, a, tmp);
            a.erode_into(cfg.close_radius_px, mask, tmp);
        }
        if cfg.grow_px > 0 {
            mask.dilate_into(cfg.grow_px, a, tmp);
            std::mem::swap(mask, a);
        }
        out.resize_to(w, h);
        mask.write_bytes(out.data_mut());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pack_bits_puts_byte_i_at_bit_i() {
        for pattern in 0..=255u64 {
            let bytes: Vec<u8> = (0..8).map(|i| ((pattern >> i) & 1) as u8).collect();
            assert_eq!(pack_bits(&bytes), pattern);
        }
        let mut bytes = [0u8; 64];
        for i in [0, 7, 8, 33, 62, 63] {
            bytes[i] = 1;
        }
        let expected = [0, 7, 8, 33, 62, 63].iter().fold(0u64, |w, &i| w | 1 << i);
        assert_eq!(pack_bits(&bytes), expected);
        assert_eq!(pack_bits(&bytes[..40]), expected & ((1 << 40) - 1));
    }

    #[test]
    fn every_kernel_gives_the_same_bits_for_every_colour() {
        let cfg = HsvSegmenterConfig::default();
        // One 256x256 frame per red value: (x, y) = (green, blue).
        let kernels = Kernel::available();
        for r in 0..=255u8 {
            let frame = RgbImage::from_fn(256, 256, |g, b| image::Rgb([r, g as u8, b as u8]));
            let run = |k: Kernel| {
                let mut scratch = Scratch::default();
                threshold(k, &cfg, &frame, &mut scratch);
                (scratch.line, scratch.bright)
            };
            let portable = run(Kernel::Portable);
            for &k in &kernels {
                assert!(run(k) == portable, "{k:?}, red {r}");
            }
        }
    }
}
