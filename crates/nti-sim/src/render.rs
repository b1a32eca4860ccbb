//! Camera 1: a side view (along −y) of the tube outside the prosthesis.
//!
//! The picture holds a cluttered background, the nose of the prosthesis, a
//! white box occluding the rest of the face, the gripper, and the tube:
//! transparent PVC (the background shows through its rims), a blue
//! radiopaque line along its middle and a specular highlight on one side, so
//! its colour is not uniform. Lighting, camera scale and offset, and noise
//! vary per episode; the renderer also returns the ground-truth mask of the
//! visible tube (255 on tube pixels).
//!
//! Rendering is a per-pixel distance test against the tube's segments in
//! their bounding boxes only, on a pre-drawn background, so a frame costs a
//! few milliseconds.

use crate::phantom::Phantom;
use image::{GrayImage, Luma, Rgb, RgbImage};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Camera settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CameraConfig {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Nominal scale, pixels per metre in the sagittal plane.
    pub px_per_m: f64,
    /// Phantom-frame point (x, z) at the image centre, metres.
    pub view_centre_m: [f64; 2],
    /// Standard deviation of the pixel noise, grey levels (uniform-equivalent).
    pub noise_levels: f64,
    /// Per-episode relative spread of the scale.
    pub scale_spread: f64,
    /// Per-episode spread of the view centre, metres.
    pub centre_spread_m: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            px_per_m: 1400.0,
            view_centre_m: [-0.165, -0.075],
            noise_levels: 4.0,
            scale_spread: 0.05,
            centre_spread_m: 0.006,
        }
    }
}

/// The camera of one episode.
#[derive(Debug, Clone)]
pub struct Camera {
    config: CameraConfig,
    scale: f64,
    centre: [f64; 2],
    light: [f32; 3],
    background: RgbImage,
    noise: Vec<i8>,
    seed: u64,
}

const FACE_X_M: f64 = -0.005;
/// Extra noise-table entries, so each frame can start at its own offset.
const NOISE_SLACK: usize = 8192;

type DiscFn<'a> = dyn FnMut(&mut RgbImage, [f64; 2], f64, [u8; 3]) + 'a;

impl Camera {
    /// The camera for episode `seed` (its own random stream, so rendering
    /// never changes the physics).
    pub fn new(config: CameraConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xca3e_0000_0000_0001);
        let scale = config.px_per_m * (1.0 + rng.random_range(-1.0..=1.0) * config.scale_spread);
        let j = config.centre_spread_m;
        let centre = [
            config.view_centre_m[0] + rng.random_range(-j..=j),
            config.view_centre_m[1] + rng.random_range(-j..=j),
        ];
        let g: f32 = rng.random_range(0.85..=1.1);
        let warm: f32 = rng.random_range(-0.06..=0.06);
        let light = [g * (1.0 + warm), g, g * (1.0 - warm)];
        let mut cam = Self {
            config,
            scale,
            centre,
            light,
            background: RgbImage::new(config.width.max(1), config.height.max(1)),
            noise: Vec::new(),
            seed,
        };
        let amp = (config.noise_levels * 3f64.sqrt()).clamp(0.0, 100.0);
        if amp > 0.0 {
            let len = (config.width.max(1) * config.height.max(1) * 3) as usize + NOISE_SLACK;
            cam.noise = (0..len)
                .map(|_| rng.random_range(-amp..=amp).round() as i8)
                .collect();
        }
        cam.background = cam.draw_background(&mut rng);
        cam
    }

    /// Pixel coordinates (u right, v down) of a phantom-frame point.
    pub fn project(&self, p: [f64; 2]) -> [f64; 2] {
        [
            0.5 * self.config.width as f64 + (p[0] - self.centre[0]) * self.scale,
            0.5 * self.config.height as f64 - (p[1] - self.centre[1]) * self.scale,
        ]
    }

    fn unproject(&self, u: f64, v: f64) -> [f64; 2] {
        [
            self.centre[0] + (u - 0.5 * self.config.width as f64) / self.scale,
            self.centre[1] - (v - 0.5 * self.config.height as f64) / self.scale,
        ]
    }

    fn draw_background(&self, rng: &mut ChaCha8Rng) -> RgbImage {
        let (w, h) = (self.config.width.max(1), self.config.height.max(1));
        let base: [f32; 3] = [
            rng.random_range(120.0..170.0),
            rng.random_range(110.0..150.0),
            rng.random_range(90.0..130.0),
        ];
        let mut img = RgbImage::from_fn(w, h, |_, v| {
            let t = v as f32 / h as f32;
            Rgb(shade(
                [
                    base[0] * (0.8 + 0.3 * t),
                    base[1] * (0.8 + 0.3 * t),
                    base[2] * (0.8 + 0.25 * t),
                ],
                self.light,
            ))
        });
        // Clutter: boxes, discs and stripes in warm, green and grey hues (no blue,
        // which is the tube line's colour).
        for _ in 0..28 {
            let c = clutter_colour(rng);
            let (x0, y0) = (rng.random_range(0..w) as i64, rng.random_range(0..h) as i64);
            let (sw, sh) = (
                rng.random_range(15..120) as i64,
                rng.random_range(10..90) as i64,
            );
            let disc = rng.random_bool(0.4);
            let stripes = rng.random_bool(0.3);
            for y in (y0 - sh).max(0)..(y0 + sh).min(h as i64) {
                for x in (x0 - sw).max(0)..(x0 + sw).min(w as i64) {
                    let (dx, dy) = ((x - x0) as f64 / sw as f64, (y - y0) as f64 / sh as f64);
                    if disc && dx * dx + dy * dy > 1.0 {
                        continue;
                    }
                    if stripes && ((x + y) / 6) % 2 == 0 {
                        continue;
                    }
                    img.put_pixel(x as u32, y as u32, Rgb(shade(c, self.light)));
                }
            }
        }
        // The prosthesis: skin-coloured face with the nose, then the white box
        // over the rest of the face.
        let skin = [205.0, 160.0, 135.0];
        for v in 0..h {
            for u in 0..w {
                let p = self.unproject(u as f64 + 0.5, v as f64 + 0.5);
                let nose = p[1] > 0.004
                    && p[1] < 0.05
                    && p[0] > FACE_X_M - 0.022 * (1.0 - ((p[1] - 0.02) / 0.03).abs()).max(0.0);
                let lip = p[1] < -0.004 && p[0] > FACE_X_M - 0.004;
                let rim = p[1].abs() <= 0.004 && p[0] > FACE_X_M;
                if nose || lip || rim {
                    let k = if rim { 0.55 } else { 1.0 };
                    img.put_pixel(
                        u,
                        v,
                        Rgb(shade([skin[0] * k, skin[1] * k, skin[2] * k], self.light)),
                    );
                }
                if p[0] > 0.003 {
                    img.put_pixel(u, v, Rgb(shade([236.0, 238.0, 240.0], self.light)));
                }
            }
        }
        img
    }

    /// Render the frame and its ground-truth tube mask.
    pub fn render(&self, phantom: &Phantom) -> (RgbImage, GrayImage) {
        let (w, h) = (self.config.width.max(1), self.config.height.max(1));
        let mut img = self.background.clone();
        let mut mask = GrayImage::new(w, h);
        let rod = phantom.rod();
        let nodes = rod.positions();
        let r_px = phantom.params().tube.outer_radius_m * self.scale;
        // The tube from its proximal end (behind the gripper) to the tip.
        let dir = [rod.clamp_angle_rad.cos(), rod.clamp_angle_rad.sin()];
        let stub =
            (phantom.params().tube.length_m - phantom.params().tube.grip_from_tip_m).max(0.0);
        let mut pts = vec![[nodes[0][0] - stub * dir[0], nodes[0][1] - stub * dir[1]]];
        pts.extend(nodes.iter().copied());
        let px: Vec<[f64; 2]> = pts.iter().map(|p| self.project(*p)).collect();
        // Gripper: a dark block across the tube at the clamp.
        let g = self.project(nodes[0]);
        let (ca, sa) = (dir[0], -dir[1]); // image axes (v down)
        let (half_len, half_wid) = (0.018 * self.scale, 0.013 * self.scale);
        let ext = (half_len + half_wid) as i64 + 2;
        for v in (g[1] as i64 - ext).max(0)..(g[1] as i64 + ext).min(h as i64) {
            for u in (g[0] as i64 - ext).max(0)..(g[0] as i64 + ext).min(w as i64) {
                let (du, dv) = (u as f64 + 0.5 - g[0], v as f64 + 0.5 - g[1]);
                let along = du * ca + dv * sa;
                let across = -du * sa + dv * ca;
                if along.abs() < half_len && across.abs() < half_wid {
                    let k = 0.7 + 0.3 * (across / half_wid).abs() as f32;
                    img.put_pixel(
                        u as u32,
                        v as u32,
                        Rgb(shade([60.0 * k, 62.0 * k, 66.0 * k], self.light)),
                    );
                }
            }
        }
        // Nearest signed distance to the tube's centre line, per pixel in the
        // segments' bounding boxes.
        let n = (w * h) as usize;
        let mut best = vec![f32::INFINITY; n];
        let mut side = vec![0.0f32; n];
        for s in px.windows(2) {
            let (a, b) = (s[0], s[1]);
            let u0 = (a[0].min(b[0]) - r_px - 1.0).floor().max(0.0) as i64;
            let u1 = (a[0].max(b[0]) + r_px + 1.0).ceil().min(w as f64 - 1.0) as i64;
            let v0 = (a[1].min(b[1]) - r_px - 1.0).floor().max(0.0) as i64;
            let v1 = (a[1].max(b[1]) + r_px + 1.0).ceil().min(h as f64 - 1.0) as i64;
            let d = [b[0] - a[0], b[1] - a[1]];
            let l2 = (d[0] * d[0] + d[1] * d[1]).max(1e-12);
            for v in v0..=v1 {
                for u in u0..=u1 {
                    let q = [u as f64 + 0.5 - a[0], v as f64 + 0.5 - a[1]];
                    let t = ((q[0] * d[0] + q[1] * d[1]) / l2).clamp(0.0, 1.0);
                    let e = [q[0] - t * d[0], q[1] - t * d[1]];
                    let dist = (e[0] * e[0] + e[1] * e[1]).sqrt() as f32;
                    let i = (v as u32 * w + u as u32) as usize;
                    if dist < best[i] {
                        best[i] = dist;
                        let cross = d[0] * q[1] - d[1] * q[0];
                        side[i] = if cross >= 0.0 { 1.0 } else { -1.0 };
                    }
                }
            }
        }
        let r = r_px as f32;
        for (i, (&d, &sd)) in best.iter().zip(&side).enumerate() {
            if d > r {
                continue;
            }
            let (u, v) = (i as u32 % w, i as u32 / w);
            // Only the tube outside the face is visible.
            let p = self.unproject(u as f64 + 0.5, v as f64 + 0.5);
            if p[0] > FACE_X_M {
                continue;
            }
            let o = sd * d / r; // −1..1 across the tube
            let bg = img.get_pixel(u, v).0.map(f32::from);
            let c: [f32; 3] = if o.abs() < 0.55 {
                let k = 1.0 - 0.35 * (o / 0.55).powi(2);
                let line = [35.0 * k, 85.0 * k, 205.0 * k];
                mix(line, bg, 0.85)
            } else if o > 0.55 && o < 0.82 {
                [248.0, 248.0, 252.0]
            } else {
                mix([205.0, 220.0, 228.0], bg, 0.25)
            };
            img.put_pixel(u, v, Rgb(shade(c, [1.0; 3])));
            mask.put_pixel(u, v, Luma([255]));
        }
        // Per-frame sensor noise: a window of the camera's noise table at an
        // offset drawn from the episode and the time (cheap and deterministic).
        if !self.noise.is_empty() {
            let mut z = self.seed ^ phantom.time_s().to_bits() ^ 0x9e37_79b9_7f4a_7c15;
            z ^= z << 13;
            z ^= z >> 7;
            z ^= z << 17;
            let offset = (z % NOISE_SLACK as u64) as usize;
            let raw: &mut [u8] = &mut img;
            for (c, n) in raw.iter_mut().zip(&self.noise[offset..]) {
                *c = (i16::from(*c) + i16::from(*n)).clamp(0, 255) as u8;
            }
        }
        (img, mask)
    }
}

fn mix(a: [f32; 3], b: [f32; 3], wa: f32) -> [f32; 3] {
    [
        a[0] * wa + b[0] * (1.0 - wa),
        a[1] * wa + b[1] * (1.0 - wa),
        a[2] * wa + b[2] * (1.0 - wa),
    ]
}

fn shade(c: [f32; 3], light: [f32; 3]) -> [u8; 3] {
    [
        (c[0] * light[0]).clamp(0.0, 255.0) as u8,
        (c[1] * light[1]).clamp(0.0, 255.0) as u8,
        (c[2] * light[2]).clamp(0.0, 255.0) as u8,
    ]
}

fn clutter_colour(rng: &mut ChaCha8Rng) -> [f32; 3] {
    match rng.random_range(0..4) {
        0 => [
            rng.random_range(150.0..230.0),
            rng.random_range(60.0..120.0),
            rng.random_range(40.0..90.0),
        ],
        1 => [
            rng.random_range(60.0..120.0),
            rng.random_range(120.0..180.0),
            rng.random_range(50.0..100.0),
        ],
        2 => {
            let g = rng.random_range(40.0..200.0);
            [g, g * 0.97, g * 0.92]
        }
        _ => [
            rng.random_range(170.0..230.0),
            rng.random_range(150.0..200.0),
            rng.random_range(60.0..110.0),
        ],
    }
}

/// A schematic picture of the airway (walls coloured by material: grey
/// rigid, pink soft, orange F1, red F2) with tube shapes drawn over it
/// (phantom-frame node lists, earliest lightest), for people to look at the
/// physics. `size_px` is the image width; the height follows the airway.
pub fn schematic(
    airway: &crate::airway::Airway,
    shapes: &[Vec<[f64; 2]>],
    size_px: u32,
) -> RgbImage {
    use crate::contact::WallKind;
    let (x0, x1, z0, z1) = (-0.26, 0.16, airway.config.bottom_z_m() - 0.005, 0.07);
    let s = size_px.max(64) as f64 / (x1 - x0);
    let h = ((z1 - z0) * s).ceil() as u32;
    let mut img = RgbImage::from_pixel(size_px.max(64), h.max(64), Rgb([255, 255, 255]));
    let to_px = |p: [f64; 2]| [(p[0] - x0) * s, (z1 - p[1]) * s];
    let mut disc = |img: &mut RgbImage, c: [f64; 2], r: f64, col: [u8; 3]| {
        let (w, hh) = img.dimensions();
        for v in (c[1] - r).floor() as i64..=(c[1] + r).ceil() as i64 {
            for u in (c[0] - r).floor() as i64..=(c[0] + r).ceil() as i64 {
                if u >= 0 && v >= 0 && (u as u32) < w && (v as u32) < hh {
                    let (du, dv) = (u as f64 - c[0], v as f64 - c[1]);
                    if du * du + dv * dv <= r * r {
                        img.put_pixel(u as u32, v as u32, Rgb(col));
                    }
                }
            }
        }
    };
    let line = |img: &mut RgbImage,
                a: [f64; 2],
                b: [f64; 2],
                r: f64,
                col: [u8; 3],
                disc: &mut DiscFn<'_>| {
        let (pa, pb) = (to_px(a), to_px(b));
        let n = ((pb[0] - pa[0]).hypot(pb[1] - pa[1]) / (0.5 * r.max(0.5)))
            .ceil()
            .max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            disc(
                img,
                [pa[0] + t * (pb[0] - pa[0]), pa[1] + t * (pb[1] - pa[1])],
                r,
                col,
            );
        }
    };
    for w in &airway.walls {
        for seg in &w.segments {
            let col = match seg.kind {
                WallKind::Face => [150, 120, 100],
                WallKind::Nostril | WallKind::Oesophagus => [230, 140, 170],
                WallKind::Sphenoid => [240, 150, 20],
                WallKind::PosteriorPharynx => [220, 30, 30],
                WallKind::Rigid => [90, 90, 90],
            };
            line(&mut img, seg.a, seg.b, 1.5, col, &mut disc);
        }
    }
    let n = shapes.len().max(1);
    for (i, shape) in shapes.iter().enumerate() {
        let k = 1.0 - 0.75 * (i as f64 + 1.0) / n as f64;
        let col = [
            (30.0 + 200.0 * k) as u8,
            (90.0 + 150.0 * k) as u8,
            (200.0 + 50.0 * k) as u8,
        ];
        let r = 0.0045 * s * 0.35;
        for seg in shape.windows(2) {
            line(&mut img, seg[0], seg[1], r, col, &mut disc);
        }
        if let Some(first) = shape.first() {
            let p = to_px(*first);
            for du in -6..=6 {
                for dv in -6..=6 {
                    let (u, v) = (p[0] as i64 + du, p[1] as i64 + dv);
                    if u >= 0 && v >= 0 && (u as u32) < img.width() && (v as u32) < img.height() {
                        img.put_pixel(u as u32, v as u32, Rgb([40, 40, 40]));
                    }
                }
            }
        }
    }
    img
}
