//! Shared by the integration tests and the benches (`#[path]`-included): a
//! synthetic phantom-like camera frame, random frames, and shorthands for
//! the reference implementation (`nti_seg::reference`) that the fast one
//! must match pixel for pixel.
#![allow(dead_code)] // each includer uses part of it

use image::{Rgb, RgbImage};
use nti_seg::reference::ReferenceHsvSegmenter;
use nti_seg::{BinaryMask, CoarseSegmenter, HsvSegmenterConfig};

/// Tiny deterministic generator (xorshift) for clutter and noise.
pub struct Rng(pub u64);

impl Rng {
    /// The next 64 random bits.
    pub fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }

    /// Uniform in `0..n`.
    pub fn below(&mut self, n: u32) -> u32 {
        (self.next() % u64::from(n)) as u32
    }
}

/// Centre line of the synthetic tube: y = 0.0015 (x - 320)^2 + 120 for x in [150, 600].
pub fn centre_y(x: f64) -> f64 {
    0.0015 * (x - 320.0).powi(2) + 120.0
}

/// A 640x480 frame: cluttered background (random rectangles, some white,
/// some reddish, some cyan-green), a white occluding box, and a transparent
/// tube (a faint blend with the background) carrying a blue line 4 px wide,
/// broken by specular highlights, plus noise. Returns the frame and the
/// ground-truth line pixels.
pub fn phantom_frame(seed: u64) -> (RgbImage, Vec<(u32, u32)>) {
    let (w, h) = (640u32, 480u32);
    let mut rng = Rng(seed);
    let mut img = RgbImage::from_pixel(w, h, Rgb([90, 80, 70]));
    for _ in 0..40 {
        let (x0, y0) = (rng.below(w), rng.below(h));
        let (bw, bh) = (10 + rng.below(80), 10 + rng.below(80));
        let colour = match rng.below(4) {
            0 => [235, 235, 235],
            1 => [170, 60, 50],
            2 => [60, 160, 120],
            _ => [120, 110, 40],
        };
        for y in y0..(y0 + bh).min(h) {
            for x in x0..(x0 + bw).min(w) {
                img.put_pixel(x, y, Rgb(colour));
            }
        }
    }
    // The white occluding box, bottom left.
    for y in 300..470 {
        for x in 20..260 {
            img.put_pixel(x, y, Rgb([245, 245, 245]));
        }
    }
    let mut truth = Vec::new();
    for y in 0..h {
        for x in 150..600 {
            let d = (f64::from(y) - centre_y(f64::from(x))).abs();
            let p = img.get_pixel_mut(x, y);
            if d <= 8.0 {
                // Transparent PVC: 85 % background shows through.
                for (c, t) in p.0.iter_mut().zip([200u8, 220, 210]) {
                    *c = (f64::from(*c) * 0.85 + f64::from(t) * 0.15) as u8;
                }
            }
            if d <= 2.0 {
                truth.push((x, y));
                // Highlights every 60 px break the line for 6 px.
                if x % 60 < 6 {
                    p.0 = [250, 252, 255];
                } else {
                    p.0 = [30, 70, 200];
                }
            }
        }
    }
    for p in img.pixels_mut() {
        for c in p.0.iter_mut() {
            let n = rng.below(13) as i32 - 6;
            *c = (i32::from(*c) + n).clamp(0, 255) as u8;
        }
    }
    (img, truth)
}

/// A `w x h` frame of blobs: rectangles of random colours drawn from a
/// palette of line-blue, highlight-white, grey and random colours, over
/// uniform noise, so that every stage of the segmenter (threshold, opening,
/// highlight acceptance, closing, growth) has work at every scale.
pub fn random_frame(w: u32, h: u32, seed: u64) -> RgbImage {
    let mut rng = Rng(seed | 1);
    let mut img = RgbImage::from_fn(w, h, |_, _| {
        let v = rng.next();
        Rgb([v as u8, (v >> 8) as u8, (v >> 16) as u8])
    });
    let blobs = 1 + (u64::from(w) * u64::from(h) / 200).min(400) as u32;
    for _ in 0..blobs {
        let (x0, y0) = (rng.below(w), rng.below(h));
        let (bw, bh) = (1 + rng.below(12), 1 + rng.below(12));
        let colour = match rng.below(5) {
            0 | 1 => [
                rng.below(60) as u8,
                rng.below(120) as u8,
                150 + rng.below(106) as u8,
            ],
            2 => {
                let v = 220 + rng.below(36) as u8;
                [v, v, v]
            }
            3 => {
                let v = rng.below(256) as u8;
                [v, v, v]
            }
            _ => {
                let v = rng.next();
                [v as u8, (v >> 8) as u8, (v >> 16) as u8]
            }
        };
        for y in y0..(y0 + bh).min(h) {
            for x in x0..(x0 + bw).min(w) {
                img.put_pixel(x, y, Rgb(colour));
            }
        }
    }
    img
}

/// The HSV segmenter as first written ([`ReferenceHsvSegmenter`]): the fast
/// `HsvSegmenter` must give exactly this mask.
pub fn reference_segment(cfg: &HsvSegmenterConfig, frame: &RgbImage) -> BinaryMask {
    ReferenceHsvSegmenter::new(cfg.clone())
        .segment(frame)
        .expect("frame is not empty")
}
