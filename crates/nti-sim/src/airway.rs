//! The airway: a 2-D lumen in the sagittal plane (phantom frame: origin at
//! the nostril opening, +x posterior along the nasal floor, +z up).
//!
//! The lumen is built from a centreline (straight nasal passage, a circular
//! nasopharyngeal bend turning from +x to -z, a straight pharynx) with a
//! half-width profile, closed by three wall polylines:
//!
//! * the *posterior* wall (face above the nostril, nostril roof, nasal roof
//!   with the F1 sensor near the sphenoid, the outside of the bend and the
//!   posterior pharyngeal wall with the F2 sensor, then the posterior wall of
//!   the oesophagus);
//! * the *anterior* wall (face below the nostril, nostril floor, nasal floor,
//!   the inside of the bend (soft palate), the anterior pharynx, then the
//!   anterior wall of the trachea);
//! * the *septum* between trachea (anterior) and oesophagus (posterior), whose
//!   apex is the fork.
//!
//! Every wall segment carries the normal that points into the free space
//! (the lumen, or the room outside the face) and a [`WallKind`] that sets its
//! stiffness and the sensor it belongs to. Contact queries go through a
//! uniform grid so that a rod node looks at a handful of segments only.

use crate::contact::{ContactConfig, WallKind};
use serde::{Deserialize, Serialize};

/// Dimensions of the airway, metres. Defaults are adult anatomy as in
/// PHANTOM.md; the episode sampler scales them by about ±10 %.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct AirwayConfig {
    /// Where the nostril ring starts along x (the face plane), metres.
    pub nostril_start_m: f64,
    /// Where the nostril ring ends along x, metres.
    pub nostril_end_m: f64,
    /// Half-width of the nostril ring, metres (narrower than the tube's radius).
    pub nostril_half_width_m: f64,
    /// Half-width of the inferior meatus, metres.
    pub nasal_half_width_m: f64,
    /// x where the nasal passage ends and the bend begins, metres.
    pub nasal_end_m: f64,
    /// Centreline radius of the nasopharyngeal bend, metres.
    pub bend_radius_m: f64,
    /// Half-width of the lumen in the bend, metres (roomy).
    pub bend_half_width_m: f64,
    /// Half-width of the oro/laryngopharynx, metres.
    pub pharynx_half_width_m: f64,
    /// z of the fork (the septum apex between glottis and oesophagus), metres.
    pub fork_z_m: f64,
    /// How far posterior of the pharynx centreline the septum apex sits, metres.
    pub septum_offset_m: f64,
    /// Half-width of the glottis and trachea, metres.
    pub glottis_half_width_m: f64,
    /// Half-width of the collapsed oesophagus, metres.
    pub oesophagus_half_width_m: f64,
    /// How far the glottis lies below the fork, metres.
    pub glottis_below_fork_m: f64,
    /// Length of trachea and oesophagus modelled below the fork, metres.
    pub trachea_length_m: f64,
    /// How far the trachea's axis leans anteriorly (towards −x) from the
    /// vertical pharynx below the fork, radians: the laryngeal inlet and the
    /// trachea lie in front of the oesophagus, so the airway curves
    /// anteriorly into them (the curve the Magill preform follows).
    pub trachea_tilt_rad: f64,
    /// F1 sensor extent along x on the nasal roof, metres (start, end).
    pub f1_x_m: [f64; 2],
    /// F2 sensor extent on the posterior wall, as the turn of the centreline
    /// heading in the bend where it starts (radians past +x), and the z where
    /// it ends on the pharyngeal wall below the bend, metres.
    pub f2_from_turn_rad: f64,
    /// Lower end of F2 on the posterior pharyngeal wall, metres (z).
    pub f2_to_z_m: f64,
}

impl Default for AirwayConfig {
    fn default() -> Self {
        Self {
            nostril_start_m: -0.005,
            nostril_end_m: 0.010,
            nostril_half_width_m: 0.0042,
            nasal_half_width_m: 0.0060,
            nasal_end_m: 0.070,
            bend_radius_m: 0.040,
            bend_half_width_m: 0.0115,
            pharynx_half_width_m: 0.009,
            fork_z_m: -0.100,
            septum_offset_m: 0.0035,
            glottis_half_width_m: 0.0065,
            oesophagus_half_width_m: 0.003,
            glottis_below_fork_m: 0.004,
            trachea_length_m: 0.090,
            trachea_tilt_rad: 30_f64.to_radians(),
            f1_x_m: [0.050, 0.072],
            f2_from_turn_rad: 35_f64.to_radians(),
            f2_to_z_m: -0.068,
        }
    }
}

impl AirwayConfig {
    /// x of the pharynx centreline (the end of the bend), metres.
    pub fn pharynx_x_m(&self) -> f64 {
        self.nasal_end_m + self.bend_radius_m
    }

    /// z of the glottis, metres.
    pub fn glottis_z_m(&self) -> f64 {
        self.fork_z_m - self.glottis_below_fork_m
    }

    /// z of the lowest modelled point, metres.
    pub fn bottom_z_m(&self) -> f64 {
        self.fork_z_m - self.trachea_length_m
    }

    /// x of the septum at height `z_m` (its trachea-side face and its
    /// oesophagus-side face), metres; `None` above the apex. The apex is a
    /// rounded cap of radius `SEPTUM_CAP_M` whose top is at `fork_z_m`.
    pub fn septum_faces_x_m(&self, z_m: f64) -> Option<[f64; 2]> {
        if z_m > self.fork_z_m {
            return None;
        }
        let xc = self.pharynx_x_m();
        let apex = xc + self.septum_offset_m;
        let rho = SEPTUM_CAP_M;
        let zc = self.fork_z_m - rho;
        if z_m > zc {
            let half = (rho * rho - (z_m - zc).powi(2)).max(0.0).sqrt();
            return Some([apex - half, apex + half]);
        }
        let tr = xc - self.pharynx_half_width_m + 2.0 * self.glottis_half_width_m;
        let oe = self.posterior_wall_x_m(z_m) - 2.0 * self.oesophagus_half_width_m;
        let t = smoothstep((zc - z_m) / SEPTUM_RAMP_M);
        Some([
            (apex - rho) + (tr + self.trachea_shift_m(z_m) - (apex - rho)) * t,
            (apex + rho) + (oe - (apex + rho)) * t,
        ])
    }

    /// Anterior shift of the trachea's walls at height `z_m`, metres (≤ 0;
    /// the lean of [`AirwayConfig::trachea_tilt_rad`], eased in over the
    /// first `TRACHEA_EASE_M` below the fork so the wall has no corner).
    pub fn trachea_shift_m(&self, z_m: f64) -> f64 {
        let d = (self.fork_z_m - z_m).max(0.0);
        let e = TRACHEA_EASE_M;
        let run = if d < e {
            d * d / (2.0 * e)
        } else {
            d - 0.5 * e
        };
        -self.trachea_tilt_rad.tan() * run
    }

    /// x of the posterior (oesophagus) wall below the fork, metres.
    fn posterior_wall_x_m(&self, z_m: f64) -> f64 {
        let xc = self.pharynx_x_m();
        let t = smoothstep((self.fork_z_m - z_m) / SEPTUM_RAMP_M);
        xc + self.pharynx_half_width_m + OESOPHAGUS_FLARE_M * t
    }

    /// Half-width of the lumen at centreline arc length `s_m` (the centreline
    /// starts at the face plane, `x = nostril_start_m`).
    fn half_width_at(&self, s_m: f64) -> f64 {
        let x = s_m + self.nostril_start_m;
        let bend_len = self.bend_radius_m * std::f64::consts::FRAC_PI_2;
        let s_bend = self.nasal_end_m - self.nostril_start_m;
        if s_m < s_bend {
            // Nasal passage: nostril ring, ramp to the meatus, ramp out into the nasopharynx.
            let ramp_in = NOSTRIL_RAMP_M;
            let ramp_out = 0.012;
            if x < self.nostril_start_m + NOSTRIL_FUNNEL_M {
                // The nostril opening is rounded: a short funnel guides the tip in.
                lerp(
                    self.nostril_half_width_m + NOSTRIL_FLARE_M,
                    self.nostril_half_width_m,
                    smoothstep((x - self.nostril_start_m) / NOSTRIL_FUNNEL_M),
                )
            } else if x <= self.nostril_end_m {
                self.nostril_half_width_m
            } else if x < self.nostril_end_m + ramp_in {
                lerp(
                    self.nostril_half_width_m,
                    self.nasal_half_width_m,
                    smoothstep((x - self.nostril_end_m) / ramp_in),
                )
            } else if x < self.nasal_end_m - ramp_out {
                self.nasal_half_width_m
            } else {
                lerp(
                    self.nasal_half_width_m,
                    self.bend_half_width_m,
                    smoothstep((x - (self.nasal_end_m - ramp_out)) / ramp_out),
                )
            }
        } else if s_m < s_bend + bend_len {
            self.bend_half_width_m
        } else {
            let d = s_m - s_bend - bend_len;
            lerp(
                self.bend_half_width_m,
                self.pharynx_half_width_m,
                smoothstep(d / 0.015),
            )
        }
    }
}

const SEPTUM_RAMP_M: f64 = 0.012;
const TRACHEA_EASE_M: f64 = 0.020;
const SEPTUM_CAP_M: f64 = 0.002;
const NOSTRIL_FUNNEL_M: f64 = 0.006;
const NOSTRIL_FLARE_M: f64 = 0.004;
const NOSTRIL_RAMP_M: f64 = 0.008;
const OESOPHAGUS_FLARE_M: f64 = 0.003;
const FACE_HEIGHT_M: f64 = 0.060;
const WALL_STEP_M: f64 = 0.001;
/// Vertices (1 mm apart) over which a change of wall stiffness is blended, each side.
const STIFFNESS_BLEND: usize = 3;

fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

fn smoothstep(t: f64) -> f64 {
    let t = t.clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// One straight piece of a wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallSegment {
    /// Start point (x, z), metres.
    pub a: [f64; 2],
    /// End point (x, z), metres.
    pub b: [f64; 2],
    /// Unit normal pointing into free space.
    pub normal: [f64; 2],
    /// Material and sensor.
    pub kind: WallKind,
    /// Penalty stiffness per metre of tube at `a` and at `b`, N/m². It is
    /// blended along the wall (log-linearly over a few millimetres) where
    /// the material changes, so that the contact energy stays continuous.
    pub stiffness_n_per_m2: [f64; 2],
}

/// A wall polyline (segments in order, sharing vertices).
#[derive(Debug, Clone, PartialEq)]
pub struct Wall {
    /// The wall's name, for pictures and errors.
    pub name: &'static str,
    /// Segments in order.
    pub segments: Vec<WallSegment>,
}

/// The contact of a point with the nearest segment of one wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallHit {
    /// Signed distance from the wall, metres (positive in free space).
    pub distance_m: f64,
    /// Unit normal into free space at the closest point.
    pub normal: [f64; 2],
    /// The closest point on the wall.
    pub point: [f64; 2],
    /// Material and sensor of the closest segment.
    pub kind: WallKind,
    /// Penalty stiffness per metre of tube at the closest point, N/m².
    pub stiffness_n_per_m2: f64,
    /// Gradient of that stiffness with respect to the query point, N/m³
    /// (non-zero only inside a segment whose ends differ).
    pub stiffness_gradient: [f64; 2],
}

/// Where the tube tip is, for outcomes and for F2's test.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Region {
    /// In front of the face.
    Outside,
    /// In the nostril ring or the nasal passage.
    Nasal,
    /// In the nasopharyngeal bend.
    Bend,
    /// In the pharynx above the fork.
    Pharynx,
    /// Below the fork, anterior of the septum (glottis, trachea).
    Trachea,
    /// Below the fork, posterior of the septum.
    Oesophagus,
}

/// The airway geometry of one episode, ready for contact queries.
#[derive(Debug, Clone)]
pub struct Airway {
    /// The dimensions it was built from.
    pub config: AirwayConfig,
    /// The three walls: posterior, anterior, septum.
    pub walls: Vec<Wall>,
    /// Centreline points (x, z), metres, from the face plane to the fork.
    pub centreline: Vec<[f64; 2]>,
    grid: Grid,
}

#[derive(Debug, Clone)]
struct Grid {
    origin: [f64; 2],
    cell_m: f64,
    nx: usize,
    nz: usize,
    /// Per cell: (wall index, segment index).
    cells: Vec<Vec<(u16, u16)>>,
}

impl Airway {
    /// Build the walls of `config` for contact with a tube of outer radius
    /// `tube_radius_m`.
    pub fn new(config: AirwayConfig, tube_radius_m: f64, contact: &ContactConfig) -> Self {
        let c = config;
        // Centreline: straight along +x at z = 0, quarter circle turning to -z,
        // straight down to the fork.
        let mut centre = Vec::new(); // (point, heading, s)
        let s_bend = c.nasal_end_m - c.nostril_start_m;
        let bend_len = c.bend_radius_m * std::f64::consts::FRAC_PI_2;
        let s_fork = s_bend + bend_len + (-c.fork_z_m - c.bend_radius_m);
        let n = (s_fork / WALL_STEP_M).ceil() as usize;
        for i in 0..=n {
            let s = s_fork * i as f64 / n as f64;
            let (p, psi) = if s <= s_bend {
                ([c.nostril_start_m + s, 0.0], 0.0)
            } else if s <= s_bend + bend_len {
                let a = (s - s_bend) / c.bend_radius_m;
                (
                    [
                        c.nasal_end_m + c.bend_radius_m * a.sin(),
                        -c.bend_radius_m * (1.0 - a.cos()),
                    ],
                    -a,
                )
            } else {
                let d = s - s_bend - bend_len;
                (
                    [c.pharynx_x_m(), -c.bend_radius_m - d],
                    -std::f64::consts::FRAC_PI_2,
                )
            };
            centre.push((p, psi, s));
        }
        let mut post_pts = vec![([c.nostril_start_m, FACE_HEIGHT_M], WallKind::Face)];
        let mut ant_pts = vec![([c.nostril_start_m, -FACE_HEIGHT_M], WallKind::Face)];
        for &(p, psi, s) in &centre {
            let w = c.half_width_at(s);
            let nrm = [-psi.sin(), psi.cos()];
            let up = [p[0] + w * nrm[0], p[1] + w * nrm[1]];
            let lo = [p[0] - w * nrm[0], p[1] - w * nrm[1]];
            let x = p[0];
            let turn = -psi;
            // The soft silicone ring runs on through the vestibule until the
            // lumen is wider than the tube, so a rigid wall never meets a
            // squeezed tube.
            let soft_end = c.nostril_end_m + NOSTRIL_RAMP_M;
            let post_kind = if x <= soft_end && s < s_bend {
                WallKind::Nostril
            } else if s < s_bend && up[0] >= c.f1_x_m[0] && up[0] <= c.f1_x_m[1] {
                WallKind::Sphenoid
            } else if s >= s_bend && turn >= c.f2_from_turn_rad && up[1] >= c.f2_to_z_m {
                WallKind::PosteriorPharynx
            } else {
                WallKind::Rigid
            };
            let ant_kind = if x <= soft_end && s < s_bend {
                WallKind::Nostril
            } else {
                WallKind::Rigid
            };
            post_pts.push((up, post_kind));
            ant_pts.push((lo, ant_kind));
        }
        // Below the fork: posterior wall flares into the oesophagus, anterior
        // wall runs straight down as the trachea's.
        let xc = c.pharynx_x_m();
        let m = (c.trachea_length_m / WALL_STEP_M).ceil() as usize;
        let mut sept_tr = Vec::new();
        let mut sept_oe = Vec::new();
        for i in 1..=m {
            let z = c.fork_z_m - c.trachea_length_m * i as f64 / m as f64;
            post_pts.push(([c.posterior_wall_x_m(z), z], WallKind::Oesophagus));
            ant_pts.push((
                [xc - c.pharynx_half_width_m + c.trachea_shift_m(z), z],
                WallKind::Rigid,
            ));
        }
        // The septum: its rounded cap sampled by angle, its faces by height.
        let zc = c.fork_z_m - SEPTUM_CAP_M;
        for i in 0..=m {
            let z = zc - (c.trachea_length_m - SEPTUM_CAP_M) * i as f64 / m as f64;
            if let Some([tr, oe]) = c.septum_faces_x_m(z) {
                sept_tr.push(([tr, z], WallKind::Rigid));
                sept_oe.push(([oe, z], WallKind::Oesophagus));
            }
        }
        let apex = c.pharynx_x_m() + c.septum_offset_m;
        let mut cap = Vec::new();
        for i in 1..12 {
            let a = std::f64::consts::PI * (1.0 - i as f64 / 12.0);
            let kind = if i < 6 {
                WallKind::Rigid
            } else {
                WallKind::Oesophagus
            };
            cap.push((
                [apex + SEPTUM_CAP_M * a.cos(), zc + SEPTUM_CAP_M * a.sin()],
                kind,
            ));
        }
        // The septum runs up the trachea side to the apex and down the oesophagus side.
        let mut sept_pts: Vec<_> = sept_tr.into_iter().rev().collect();
        sept_pts.extend(cap);
        sept_pts.extend(sept_oe);
        let walls = vec![
            Wall {
                name: "posterior",
                segments: polyline(&post_pts, -1.0, contact),
            },
            Wall {
                name: "anterior",
                segments: polyline(&ant_pts, 1.0, contact),
            },
            Wall {
                name: "septum",
                segments: polyline(&sept_pts, 1.0, contact),
            },
        ];
        let grid = Grid::build(&walls, tube_radius_m + 0.002);
        Self {
            config,
            walls,
            centreline: centre.iter().map(|(p, _, _)| *p).collect(),
            grid,
        }
    }

    /// For each wall, the nearest segment to `p` if one lies within the
    /// query reach (tube radius + 2 mm); `out[w]` is `None` otherwise.
    pub fn query(&self, p: [f64; 2], out: &mut [Option<WallHit>; 3]) {
        *out = [None; 3];
        let Some(cell) = self.grid.cell_of(p) else {
            return;
        };
        let mut best = [f64::INFINITY; 3];
        let mut best_seg = [(0usize, 0.0f64); 3];
        for &(w, s) in &self.grid.cells[cell] {
            let (w, s) = (w as usize, s as usize);
            let seg = &self.walls[w].segments[s];
            let (d2, t) = closest_on_segment(p, seg.a, seg.b);
            if d2 < best[w] {
                best[w] = d2;
                best_seg[w] = (s, t);
            }
        }
        for w in 0..3 {
            if !best[w].is_finite() {
                continue;
            }
            let (s, t) = best_seg[w];
            let segs = &self.walls[w].segments;
            let seg = &segs[s];
            let q = [
                seg.a[0] + t * (seg.b[0] - seg.a[0]),
                seg.a[1] + t * (seg.b[1] - seg.a[1]),
            ];
            let v = [p[0] - q[0], p[1] - q[1]];
            let dist = best[w].sqrt();
            let (distance_m, normal) = if t > 0.0 && t < 1.0 {
                let d = v[0] * seg.normal[0] + v[1] * seg.normal[1];
                (d, seg.normal)
            } else {
                // At a vertex: the rim of the polyline is a rounded edge; an
                // inner vertex takes its side from the mean of its two normals.
                let other = if t <= 0.0 {
                    s.checked_sub(1).map(|i| segs[i].normal)
                } else {
                    segs.get(s + 1).map(|g| g.normal)
                };
                let side = match other {
                    Some(o) => {
                        let m = [seg.normal[0] + o[0], seg.normal[1] + o[1]];
                        if v[0] * m[0] + v[1] * m[1] >= 0.0 {
                            1.0
                        } else {
                            -1.0
                        }
                    }
                    None => 1.0,
                };
                if dist > 1e-12 {
                    (side * dist, [side * v[0] / dist, side * v[1] / dist])
                } else {
                    (0.0, seg.normal)
                }
            };
            let [ka, kb] = seg.stiffness_n_per_m2;
            let tc = t.clamp(0.0, 1.0);
            let stiffness_gradient = if t > 0.0 && t < 1.0 && ka != kb {
                let d = [seg.b[0] - seg.a[0], seg.b[1] - seg.a[1]];
                let l2 = d[0] * d[0] + d[1] * d[1];
                [(kb - ka) * d[0] / l2, (kb - ka) * d[1] / l2]
            } else {
                [0.0, 0.0]
            };
            out[w] = Some(WallHit {
                distance_m,
                normal,
                point: q,
                kind: seg.kind,
                stiffness_n_per_m2: ka + (kb - ka) * tc,
                stiffness_gradient,
            });
        }
    }

    /// Which part of the airway the point `p` (a tube tip) is in.
    pub fn region(&self, p: [f64; 2]) -> Region {
        let c = &self.config;
        if p[0] < c.nostril_start_m && p[1] > -c.bend_radius_m {
            return Region::Outside;
        }
        if p[1] <= c.fork_z_m {
            return match c.septum_faces_x_m(p[1]) {
                Some([tr, oe]) if p[0] > 0.5 * (tr + oe) => Region::Oesophagus,
                _ => Region::Trachea,
            };
        }
        if p[0] <= c.nasal_end_m {
            Region::Nasal
        } else if p[1] >= -c.bend_radius_m {
            Region::Bend
        } else {
            Region::Pharynx
        }
    }
}

fn polyline(pts: &[([f64; 2], WallKind)], side: f64, contact: &ContactConfig) -> Vec<WallSegment> {
    // Vertex stiffness: the material's, then log-averaged over ±STIFFNESS_BLEND
    // vertices so that no contact force jumps where the material changes.
    let ln_k: Vec<f64> = pts
        .iter()
        .map(|(_, k)| contact.stiffness_for(*k).max(1e-9).ln())
        .collect();
    let k_at: Vec<f64> = (0..pts.len())
        .map(|i| {
            let lo = i.saturating_sub(STIFFNESS_BLEND);
            let hi = (i + STIFFNESS_BLEND).min(pts.len() - 1);
            (ln_k[lo..=hi].iter().sum::<f64>() / (hi - lo + 1) as f64).exp()
        })
        .collect();
    let mut out = Vec::with_capacity(pts.len());
    for (i, w) in pts.windows(2).enumerate() {
        let (a, b) = (w[0].0, w[1].0);
        let d = [b[0] - a[0], b[1] - a[1]];
        let l = (d[0] * d[0] + d[1] * d[1]).sqrt();
        if l < 1e-9 {
            continue;
        }
        // Left normal of the direction, flipped by `side`.
        let normal = [-side * d[1] / l, side * d[0] / l];
        // A segment takes the kind of its start, except that a sensed kind wins
        // at a boundary (so sensors keep their full extent).
        let kind = if w[0].1 == WallKind::Rigid {
            w[1].1
        } else {
            w[0].1
        };
        out.push(WallSegment {
            a,
            b,
            normal,
            kind,
            stiffness_n_per_m2: [k_at[i], k_at[i + 1]],
        });
    }
    out
}

/// Squared distance from `p` to segment `a`-`b` and the parameter of the
/// closest point (clamped to [0, 1]).
fn closest_on_segment(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> (f64, f64) {
    let d = [b[0] - a[0], b[1] - a[1]];
    let l2 = d[0] * d[0] + d[1] * d[1];
    let t = if l2 > 0.0 {
        (((p[0] - a[0]) * d[0] + (p[1] - a[1]) * d[1]) / l2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let q = [a[0] + t * d[0] - p[0], a[1] + t * d[1] - p[1]];
    (q[0] * q[0] + q[1] * q[1], t)
}

impl Grid {
    fn build(walls: &[Wall], reach_m: f64) -> Self {
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for w in walls {
            for s in &w.segments {
                for p in [s.a, s.b] {
                    for k in 0..2 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
            }
        }
        let cell_m = 0.004;
        let origin = [lo[0] - reach_m - cell_m, lo[1] - reach_m - cell_m];
        let nx = ((hi[0] - origin[0] + reach_m + cell_m) / cell_m).ceil() as usize + 1;
        let nz = ((hi[1] - origin[1] + reach_m + cell_m) / cell_m).ceil() as usize + 1;
        let mut cells = vec![Vec::new(); nx * nz];
        for (wi, w) in walls.iter().enumerate() {
            for (si, s) in w.segments.iter().enumerate() {
                let x0 = s.a[0].min(s.b[0]) - reach_m;
                let x1 = s.a[0].max(s.b[0]) + reach_m;
                let z0 = s.a[1].min(s.b[1]) - reach_m;
                let z1 = s.a[1].max(s.b[1]) + reach_m;
                let i0 = ((x0 - origin[0]) / cell_m).floor().max(0.0) as usize;
                let i1 = (((x1 - origin[0]) / cell_m).floor() as usize).min(nx - 1);
                let k0 = ((z0 - origin[1]) / cell_m).floor().max(0.0) as usize;
                let k1 = (((z1 - origin[1]) / cell_m).floor() as usize).min(nz - 1);
                for k in k0..=k1 {
                    for i in i0..=i1 {
                        cells[k * nx + i].push((wi as u16, si as u16));
                    }
                }
            }
        }
        Self {
            origin,
            cell_m,
            nx,
            nz,
            cells,
        }
    }

    fn cell_of(&self, p: [f64; 2]) -> Option<usize> {
        let i = ((p[0] - self.origin[0]) / self.cell_m).floor();
        let k = ((p[1] - self.origin[1]) / self.cell_m).floor();
        if !(i >= 0.0 && k >= 0.0) {
            return None;
        }
        let (i, k) = (i as usize, k as usize);
        (i < self.nx && k < self.nz).then_some(k * self.nx + i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn airway() -> Airway {
        Airway::new(AirwayConfig::default(), 0.0045, &ContactConfig::default())
    }

    #[test]
    fn nostril_centre_is_squeezed_from_both_sides() {
        let a = airway();
        let mut hits = [None; 3];
        a.query([0.005, 0.0], &mut hits);
        let p = hits[0].expect("posterior wall near the nostril");
        let q = hits[1].expect("anterior wall near the nostril");
        assert!((p.distance_m - 0.0042).abs() < 1e-9);
        assert!((q.distance_m - 0.0042).abs() < 1e-9);
        assert_eq!(p.kind, WallKind::Nostril);
        assert!(p.normal[1] < -0.99 && q.normal[1] > 0.99);
    }

    #[test]
    fn regions_follow_the_anatomy() {
        let a = airway();
        let c = a.config;
        assert_eq!(a.region([-0.02, 0.0]), Region::Outside);
        assert_eq!(a.region([0.03, 0.0]), Region::Nasal);
        assert_eq!(a.region([0.09, -0.02]), Region::Bend);
        assert_eq!(a.region([c.pharynx_x_m(), -0.07]), Region::Pharynx);
        assert_eq!(a.region([c.pharynx_x_m() - 0.004, -0.13]), Region::Trachea);
        assert_eq!(
            a.region([c.pharynx_x_m() + 0.009, -0.13]),
            Region::Oesophagus
        );
    }

    #[test]
    fn a_point_behind_a_wall_has_negative_distance() {
        let a = airway();
        let mut hits = [None; 3];
        // 1 mm above the nasal roof.
        a.query([0.03, a.config.nasal_half_width_m + 0.001], &mut hits);
        let h = hits[0].expect("roof within reach");
        assert!((h.distance_m + 0.001).abs() < 1e-9, "{h:?}");
    }
}
