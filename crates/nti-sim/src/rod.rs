//! The tube as a 2-D discrete elastic rod, solved quasi-statically.
//!
//! The free part of the tube (from the gripper to the tip) is `n` segments of
//! length `ds`, described by their angles `φ_i` (from +x towards +z), so that
//! inextensibility is exact: node `k` sits at
//! `p_k = p_clamp + ds Σ_{i<k} (cos φ_i, sin φ_i)`. The gripper clamps node 0
//! in position and the tube's direction there in angle (`φ_{-1} = φ_clamp`).
//!
//! Energy, minimised at every physics sub-step:
//!
//! ```text
//! E(φ) = Σ_j  EI / (2 l_j) (φ_j − φ_{j−1} − Δφ0_j)²        bending (Δφ0: Magill preform)
//!      + Σ_k Σ_w  ½ k_w ds (r − d_kw)²₊                     penalty contact, node k, wall w
//!      + Σ_k Σ_w  μ λ⁻_kw ε h(u_kw / ε)                     regularised Coulomb friction
//!      − F_tip · p_n                                        optional tip load (tests)
//! ```
//!
//! with `l_j = ds` inside and `ds/2` at the clamp (the clamp joint's Voronoi
//! length), `d_kw` the signed distance of node `k` from wall `w`, `r` the
//! tube's outer radius, `λ⁻` the normal force of the previous sub-step
//! (lagged, so friction is a convex potential), `u` the slip along the wall
//! since the previous sub-step and `h` the Huber function (stick below a slip
//! of `ε`, sliding with force `μλ` above).
//!
//! The minimiser is a damped Newton method (exact bending Hessian, the
//! Gauss-Newton contact Hessian plus the geometric stiffness of the nodal
//! forces, Levenberg-Marquardt damping when the Hessian is not positive
//! definite, a cap on nodal displacement per iteration and an Armijo line
//! search). The walls are polylines (1 mm facets), so the contact energy has
//! kinks where a node's nearest facet changes; a minimum on such a kink has
//! a non-zero gradient (its subgradient holds zero). The solver therefore
//! accepts a state where the energy has stopped decreasing (or Newton
//! zig-zags along a kink) while touching a wall if the residual is below
//! [`SolverConfig::kink_tolerance_nm`]; anything else that misses
//! [`SolverConfig::tolerance_nm`] (no contact, a residual above the kink
//! bound, a non-finite value) returns [`SimError::SolverDiverged`] rather than
//! a shape out of equilibrium. Tests check the accepted states against beam
//! theory and virtual work.

use crate::airway::Airway;
use crate::contact::{ContactConfig, WallKind};
use crate::SimError;
use serde::{Deserialize, Serialize};

/// The tube (a nasotracheal tube of PVC) and how the gripper holds it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TubeConfig {
    /// Outer radius, metres (9.0 mm outer diameter).
    pub outer_radius_m: f64,
    /// Inner radius, metres (7.0 mm inner diameter).
    pub inner_radius_m: f64,
    /// Total tube length, metres.
    pub length_m: f64,
    /// Length of tube between the gripper and the tip, metres.
    pub grip_from_tip_m: f64,
    /// Rod segment length, metres.
    pub segment_m: f64,
    /// Bending stiffness EI, N·m² (PVC near body temperature).
    pub bending_stiffness_nm2: f64,
    /// Radius of the preformed (Magill) curve when unloaded, metres.
    pub preform_radius_m: f64,
    /// Length of the preformed curve, measured from the tip, metres; the
    /// rest of the tube up to the gripper is straight.
    pub preform_length_m: f64,
}

impl Default for TubeConfig {
    fn default() -> Self {
        Self {
            outer_radius_m: 0.0045,
            inner_radius_m: 0.0035,
            length_m: 0.300,
            grip_from_tip_m: 0.255,
            segment_m: 0.005,
            bending_stiffness_nm2: 0.005,
            preform_radius_m: 0.150,
            preform_length_m: 0.130,
        }
    }
}

/// Newton solver settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SolverConfig {
    /// Converged when every generalised force |∂E/∂φ_i| is below this, N·m.
    pub tolerance_nm: f64,
    /// Iterations before giving up with [`SimError::SolverDiverged`].
    pub max_iterations: usize,
    /// Largest nodal displacement per Newton iteration, metres.
    pub max_node_step_m: f64,
    /// Residual accepted when no descent direction remains (a minimum on a
    /// kink of the wall polylines' distance field), N·m.
    pub kink_tolerance_nm: f64,
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            tolerance_nm: 1.0e-8,
            max_iterations: 60,
            max_node_step_m: 0.002,
            kink_tolerance_nm: 5.0e-2,
        }
    }
}

/// One active contact of a rod node with a wall, after a solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Contact {
    /// Rod node (1 = next to the gripper, `n` = tip).
    pub node: usize,
    /// Wall index (0 posterior, 1 anterior, 2 septum).
    pub wall: usize,
    /// Material and sensor of the wall.
    pub kind: WallKind,
    /// Closest wall point (x, z), metres, phantom frame.
    pub point: [f64; 2],
    /// Wall normal into free space.
    pub normal: [f64; 2],
    /// Normal force magnitude, newtons (≥ 0).
    pub normal_force_n: f64,
    /// Total force of the wall on the tube (normal + friction), newtons.
    pub force_on_tube_n: [f64; 2],
}

/// Counters of one solve.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct SolveReport {
    /// Newton iterations used.
    pub iterations: usize,
    /// Final max |∂E/∂φ_i|, N·m.
    pub residual_nm: f64,
}

/// The rod and its solver state.
#[derive(Debug, Clone)]
pub struct Rod {
    /// Segment length, metres.
    pub ds_m: f64,
    /// Bending stiffness, N·m².
    pub ei_nm2: f64,
    /// Outer radius, metres.
    pub radius_m: f64,
    /// Rest turn at each joint (joint j between segment j−1 and j; joint 0 at the clamp), radians.
    pub rest_turn_rad: Vec<f64>,
    /// Segment angles, radians.
    pub phi: Vec<f64>,
    /// Clamp position (x, z), metres, phantom frame.
    pub clamp: [f64; 2],
    /// Tube direction at the clamp, radians from +x towards +z.
    pub clamp_angle_rad: f64,
    /// A point load on the tip, newtons (zero in the phantom; used by tests).
    pub tip_load_n: [f64; 2],
    /// Contacts of the last successful solve.
    pub contacts: Vec<Contact>,
    prev_pos: Vec<[f64; 2]>,
    prev_lambda: Vec<[f64; 3]>,
    prev_tangent: Vec<[[f64; 2]; 3]>,
    prev_kind: Vec<[WallKind; 3]>,
}

struct Eval {
    /// Whether any node touches a wall (only then can the energy have kinks).
    touching: bool,
    energy: f64,
    grad: Vec<f64>,
    hess: Vec<f64>,
}

impl Rod {
    /// A rod for `tube`, clamped at `clamp` with direction `clamp_angle_rad`,
    /// in its unloaded (preformed) shape.
    pub fn new(tube: &TubeConfig, clamp: [f64; 2], clamp_angle_rad: f64) -> Result<Self, SimError> {
        let n = (tube.grip_from_tip_m / tube.segment_m).round() as usize;
        if n < 2
            || tube.bending_stiffness_nm2.is_nan()
            || tube.bending_stiffness_nm2 <= 0.0
            || tube.segment_m.is_nan()
            || tube.segment_m <= 0.0
        {
            return Err(SimError::Config(format!(
                "tube needs at least 2 segments and EI > 0 (grip {} m, segment {} m, EI {} N·m²)",
                tube.grip_from_tip_m, tube.segment_m, tube.bending_stiffness_nm2
            )));
        }
        let ds = tube.grip_from_tip_m / n as f64;
        // Clockwise preform (towards -z when the tube points along +x), on
        // the distal `preform_length_m`.
        let rest_turn_rad = (0..n)
            .map(|j| {
                let from_tip = (n - j) as f64 * ds;
                if j > 0
                    && from_tip <= tube.preform_length_m + 1e-12
                    && tube.preform_radius_m.is_finite()
                {
                    -ds / tube.preform_radius_m
                } else {
                    0.0
                }
            })
            .collect::<Vec<_>>();
        let mut rod = Self {
            ds_m: ds,
            ei_nm2: tube.bending_stiffness_nm2,
            radius_m: tube.outer_radius_m,
            rest_turn_rad,
            phi: vec![0.0; n],
            clamp,
            clamp_angle_rad,
            tip_load_n: [0.0; 2],
            contacts: Vec::new(),
            prev_pos: Vec::new(),
            prev_lambda: vec![[0.0; 3]; n + 1],
            prev_tangent: vec![[[0.0; 2]; 3]; n + 1],
            prev_kind: vec![[WallKind::Rigid; 3]; n + 1],
        };
        rod.reset_to_rest_shape();
        rod.prev_pos = rod.positions();
        Ok(rod)
    }

    /// Number of segments.
    pub fn segments(&self) -> usize {
        self.phi.len()
    }

    /// Put the rod in its unloaded shape for the current clamp.
    pub fn reset_to_rest_shape(&mut self) {
        let mut a = self.clamp_angle_rad;
        for (p, t) in self.phi.iter_mut().zip(&self.rest_turn_rad) {
            a += t;
            *p = a;
        }
    }

    /// Node positions (x, z), metres: node 0 at the clamp, the last at the tip.
    pub fn positions(&self) -> Vec<[f64; 2]> {
        positions_of(self.clamp, &self.phi, self.ds_m)
    }

    /// The tip position, metres.
    pub fn tip(&self) -> [f64; 2] {
        *self.positions().last().unwrap_or(&self.clamp)
    }

    /// Forget friction history (next solve is frictionless).
    pub fn clear_friction_history(&mut self) {
        self.prev_lambda.iter_mut().for_each(|l| *l = [0.0; 3]);
        self.prev_pos = self.positions();
    }

    /// Rigidly move the rod's shape so that the clamp sits at `clamp` with
    /// direction `angle` (a warm start for the next solve).
    pub fn move_clamp(&mut self, clamp: [f64; 2], angle: f64) {
        let d = angle - self.clamp_angle_rad;
        self.phi.iter_mut().for_each(|p| *p += d);
        self.clamp = clamp;
        self.clamp_angle_rad = angle;
    }

    /// Bending moment at the clamp joint, N·m (what the gripper holds, with
    /// the sign of a rotation from +x towards +z).
    pub fn clamp_moment_nm(&self) -> f64 {
        let l = 0.5 * self.ds_m;
        self.ei_nm2 / l * (self.phi[0] - self.clamp_angle_rad - self.rest_turn_rad[0])
    }

    /// The sum of the wall forces on the tube from the last solve, newtons.
    pub fn total_contact_force_n(&self) -> [f64; 2] {
        self.contacts.iter().fold([0.0; 2], |s, c| {
            [s[0] + c.force_on_tube_n[0], s[1] + c.force_on_tube_n[1]]
        })
    }

    /// Solve for quasi-static equilibrium against `airway` with friction
    /// relative to the previous committed state, starting from the current
    /// shape. On success the contacts are stored and the state becomes the
    /// friction reference of the next solve.
    pub fn solve(
        &mut self,
        airway: &Airway,
        contact: &ContactConfig,
        solver: &SolverConfig,
    ) -> Result<SolveReport, SimError> {
        let n = self.segments();
        let mut lm: f64 = 0.0;
        let mut report = SolveReport::default();
        let mut phi = self.phi.clone();
        let mut stalls = 0;
        let mut energy_history: Vec<f64> = Vec::new();
        let mut last_touching = false;
        for it in 0..solver.max_iterations {
            let ev = self.evaluate(&phi, airway, contact, true);
            last_touching = ev.touching;
            let res = ev.grad.iter().fold(0.0_f64, |m, g| m.max(g.abs()));
            report = SolveReport {
                iterations: it,
                residual_nm: res,
            };
            if !res.is_finite() || !ev.energy.is_finite() {
                break;
            }
            if res < solver.tolerance_nm {
                self.phi = phi;
                self.finish(airway, contact);
                return Ok(report);
            }
            // Damped Newton step: (H + shift·I) Δ = −g, with the smallest
            // shift (at least the line-search damping `lm`) that makes the
            // matrix positive definite.
            let mut step = None;
            let maxdiag = (0..n).map(|i| ev.hess[i * n + i].abs()).fold(0.0, f64::max);
            let mut shift = lm.max(1e-14) * maxdiag;
            for _ in 0..40 {
                let mut h = ev.hess.clone();
                for i in 0..n {
                    h[i * n + i] += shift;
                }
                if cholesky_in_place(&mut h, n) {
                    let mut d: Vec<f64> = ev.grad.iter().map(|g| -g).collect();
                    cholesky_solve(&h, n, &mut d);
                    step = Some(d);
                    break;
                }
                shift = (shift * 10.0).max(1e-10 * maxdiag);
            }
            let Some(mut d) = step else { break };
            // Cap the nodal displacement of this iteration.
            let mut disp = [0.0_f64; 2];
            let mut maxd = 0.0_f64;
            for i in 0..n {
                disp[0] += -self.ds_m * phi[i].sin() * d[i];
                disp[1] += self.ds_m * phi[i].cos() * d[i];
                maxd = maxd.max((disp[0] * disp[0] + disp[1] * disp[1]).sqrt());
            }
            let maxdphi = d.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
            let scale = (solver.max_node_step_m / maxd.max(1e-300))
                .min(0.3 / maxdphi.max(1e-300))
                .min(1.0);
            d.iter_mut().for_each(|v| *v *= scale);
            let slope: f64 = ev.grad.iter().zip(&d).map(|(g, v)| g * v).sum();
            let mut alpha = 1.0;
            let mut accepted = false;
            let mut trial = phi.clone();
            for _ in 0..12 {
                for i in 0..n {
                    trial[i] = phi[i] + alpha * d[i];
                }
                let e = self.evaluate(&trial, airway, contact, false).energy;
                if e <= ev.energy + 1e-4 * alpha * slope
                    || (e - ev.energy).abs() <= 1e-15 * ev.energy.abs().max(1e-12)
                {
                    accepted = true;
                    break;
                }
                alpha *= 0.5;
            }
            if accepted {
                // Stagnation: the energy no longer decreases although the
                // gradient is not zero. The minimum then sits on a kink of the
                // polyline walls' distance field (a non-smooth minimum, whose
                // subgradient holds zero): accept it when the residual is
                // within what a facet's normal jump can cause.
                let e_new = self.evaluate(&trial, airway, contact, false).energy;
                energy_history.push(e_new);
                let m = energy_history.len();
                let stagnant = m > 6 && energy_history[m - 7] - e_new <= 1e-7 * e_new.abs() + 1e-15;
                if ev.touching && (stagnant || lm > 1e3) && res < solver.kink_tolerance_nm {
                    self.phi = trial;
                    self.finish(airway, contact);
                    return Ok(report);
                }
                phi.copy_from_slice(&trial);
                lm *= 0.3;
                if lm < 1e-10 {
                    lm = 0.0;
                }
                stalls = 0;
            } else {
                lm = if lm == 0.0 { 1e-6 } else { lm * 10.0 };
                stalls += 1;
                if stalls > 8 {
                    // No direction lowers the energy: the minimum sits on a kink
                    // of the polyline walls' distance field, where the gradient
                    // cannot vanish. Accept it if the residual is small.
                    if ev.touching && res < solver.kink_tolerance_nm {
                        self.phi = phi;
                        self.finish(airway, contact);
                        return Ok(report);
                    }
                    break;
                }
            }
        }
        // Out of iterations: a residual within the facet-kink tolerance is the
        // zig-zag of Newton along a kink of the polyline walls, not a failure.
        if last_touching
            && report.residual_nm < solver.kink_tolerance_nm
            && report.residual_nm.is_finite()
        {
            self.phi = phi;
            self.finish(airway, contact);
            return Ok(report);
        }
        Err(SimError::SolverDiverged {
            iterations: report.iterations + 1,
            residual_nm: report.residual_nm,
        })
    }

    fn finish(&mut self, airway: &Airway, contact: &ContactConfig) {
        let pos = self.positions();
        let mut contacts = Vec::new();
        let mut hits = [None; 3];
        let mut lambda = vec![[0.0; 3]; pos.len()];
        let mut tangent = vec![[[0.0; 2]; 3]; pos.len()];
        let mut kinds = vec![[WallKind::Rigid; 3]; pos.len()];
        for (k, p) in pos.iter().enumerate().skip(1) {
            airway.query(*p, &mut hits);
            let len = self.node_length(k);
            for (w, hit) in hits.iter().enumerate() {
                let pen = hit.map_or(0.0, |h| self.radius_m - h.distance_m);
                let fn_ = match hit {
                    Some(h) if pen > 0.0 => h.stiffness_n_per_m2 * len * pen,
                    _ => 0.0,
                };
                let ff = self.friction_force(k, w, *p, contact);
                if fn_ <= 0.0 && ff == [0.0, 0.0] {
                    continue;
                }
                let (normal, point, kind) = match hit {
                    Some(h) => (h.normal, h.point, h.kind),
                    None => (
                        [-self.prev_tangent[k][w][1], self.prev_tangent[k][w][0]],
                        *p,
                        WallKind::Rigid,
                    ),
                };
                if fn_ > 0.0 {
                    lambda[k][w] = fn_;
                    tangent[k][w] = [-normal[1], normal[0]];
                }
                contacts.push(Contact {
                    node: k,
                    wall: w,
                    kind: if fn_ > 0.0 {
                        kind
                    } else {
                        self.prev_kind[k][w]
                    },
                    point,
                    normal,
                    normal_force_n: fn_,
                    force_on_tube_n: [fn_ * normal[0] + ff[0], fn_ * normal[1] + ff[1]],
                });
                if fn_ > 0.0 {
                    kinds[k][w] = kind;
                }
            }
        }
        self.contacts = contacts;
        self.prev_lambda = lambda;
        self.prev_tangent = tangent;
        self.prev_kind = kinds;
        self.prev_pos = pos;
    }

    fn node_length(&self, k: usize) -> f64 {
        if k == self.segments() {
            0.5 * self.ds_m
        } else {
            self.ds_m
        }
    }

    /// Friction force of wall `w` on node `k` at position `p`.
    fn friction_force(&self, k: usize, w: usize, p: [f64; 2], c: &ContactConfig) -> [f64; 2] {
        let lam = self.prev_lambda.get(k).map_or(0.0, |l| l[w]);
        if lam <= 0.0 {
            return [0.0, 0.0];
        }
        let t = self.prev_tangent[k][w];
        let q = self.prev_pos[k];
        let u = (p[0] - q[0]) * t[0] + (p[1] - q[1]) * t[1];
        let x = u / c.stick_slip_m;
        let f = -c.friction_for(self.prev_kind[k][w]) * lam * x / (1.0 + x * x).sqrt();
        [f * t[0], f * t[1]]
    }

    fn evaluate(
        &self,
        phi: &[f64],
        airway: &Airway,
        c: &ContactConfig,
        want_hessian: bool,
    ) -> Eval {
        let n = phi.len();
        let ds = self.ds_m;
        let mut energy = 0.0;
        let mut grad = vec![0.0; n];
        let mut hess = if want_hessian {
            vec![0.0; n * n]
        } else {
            Vec::new()
        };
        // Bending.
        for j in 0..n {
            let (prev, l) = if j == 0 {
                (self.clamp_angle_rad, 0.5 * ds)
            } else {
                (phi[j - 1], ds)
            };
            let kb = self.ei_nm2 / l;
            let e = phi[j] - prev - self.rest_turn_rad[j];
            energy += 0.5 * kb * e * e;
            grad[j] += kb * e;
            if j > 0 {
                grad[j - 1] -= kb * e;
            }
            if want_hessian {
                hess[j * n + j] += kb;
                if j > 0 {
                    hess[(j - 1) * n + j - 1] += kb;
                    hess[j * n + j - 1] -= kb;
                    hess[(j - 1) * n + j] -= kb;
                }
            }
        }
        // Nodal forces: ∂E/∂p_k, and rank-1 Hessian terms α v vᵀ per node.
        let pos = positions_of(self.clamp, phi, ds);
        let mut gp = vec![[0.0; 2]; n + 1];
        let mut rank1: Vec<(usize, f64, [f64; 2])> = Vec::new();
        let mut hits = [None; 3];
        for k in 1..=n {
            let p = pos[k];
            airway.query(p, &mut hits);
            let len = self.node_length(k);
            for h in hits.iter().flatten() {
                let pen = self.radius_m - h.distance_m;
                if pen <= 0.0 {
                    continue;
                }
                let kc = h.stiffness_n_per_m2 * len;
                energy += 0.5 * kc * pen * pen;
                gp[k][0] +=
                    -kc * pen * h.normal[0] + 0.5 * len * pen * pen * h.stiffness_gradient[0];
                gp[k][1] +=
                    -kc * pen * h.normal[1] + 0.5 * len * pen * pen * h.stiffness_gradient[1];
                rank1.push((k, kc, h.normal));
            }
            // Friction: lagged normal force and slip direction of the previous
            // sub-step, so it is a smooth potential of p alone (it stays on
            // for this sub-step even if the node leaves the wall).
            for w in 0..3 {
                let lam = self.prev_lambda[k][w];
                if lam <= 0.0 {
                    continue;
                }
                let t = self.prev_tangent[k][w];
                let q = self.prev_pos[k];
                let u = (p[0] - q[0]) * t[0] + (p[1] - q[1]) * t[1];
                let eps = c.stick_slip_m;
                let mu_l = c.friction_for(self.prev_kind[k][w]) * lam;
                let x = u / eps;
                let qq = (1.0 + x * x).sqrt();
                energy += mu_l * eps * (qq - 1.0);
                let f = mu_l * x / qq;
                gp[k][0] += f * t[0];
                gp[k][1] += f * t[1];
                rank1.push((k, mu_l / (eps * qq * qq * qq), t));
            }
        }
        if self.tip_load_n != [0.0, 0.0] {
            energy -= self.tip_load_n[0] * pos[n][0] + self.tip_load_n[1] * pos[n][1];
            gp[n][0] -= self.tip_load_n[0];
            gp[n][1] -= self.tip_load_n[1];
        }
        // Chain rule: ∂p_k/∂φ_i = ds (−sin φ_i, cos φ_i) for i < k.
        let mut suffix = [0.0; 2];
        for i in (0..n).rev() {
            suffix[0] += gp[i + 1][0];
            suffix[1] += gp[i + 1][1];
            let (s, co) = phi[i].sin_cos();
            grad[i] += ds * (-s * suffix[0] + co * suffix[1]);
            if want_hessian {
                // Geometric stiffness: ∂²p_k/∂φ_i² = −ds (cos φ_i, sin φ_i).
                hess[i * n + i] += -ds * (co * suffix[0] + s * suffix[1]);
            }
        }
        if want_hessian && !rank1.is_empty() {
            // Σ_k α_k a_k a_kᵀ with a_k[i] = ∂p_k/∂φ_i · v_k (i < k) equals
            // H_ij = t_iᵀ M_max(i,j) t_j with t_i = ∂p/∂φ_i and the 2×2 suffix
            // sums M_m = Σ_{k>m} α_k v_k v_kᵀ: O(n²) instead of O(n² · contacts).
            let mut node_m = vec![[0.0_f64; 3]; n + 1];
            for &(k, alpha, v) in &rank1 {
                node_m[k][0] += alpha * v[0] * v[0];
                node_m[k][1] += alpha * v[0] * v[1];
                node_m[k][2] += alpha * v[1] * v[1];
            }
            let perp: Vec<[f64; 2]> = phi.iter().map(|a| [-ds * a.sin(), ds * a.cos()]).collect();
            let mut suffix_m = [0.0_f64; 3];
            for j in (0..n).rev() {
                for c in 0..3 {
                    suffix_m[c] += node_m[j + 1][c];
                }
                if suffix_m == [0.0; 3] {
                    continue;
                }
                // M t_j, then H_ij = t_i · (M t_j) for i ≤ j.
                let tj = perp[j];
                let mt = [
                    suffix_m[0] * tj[0] + suffix_m[1] * tj[1],
                    suffix_m[1] * tj[0] + suffix_m[2] * tj[1],
                ];
                for (i, ti) in perp.iter().enumerate().take(j + 1) {
                    let hij = ti[0] * mt[0] + ti[1] * mt[1];
                    hess[i * n + j] += hij;
                    if i != j {
                        hess[j * n + i] += hij;
                    }
                }
            }
        }
        Eval {
            touching: !rank1.is_empty(),
            energy,
            grad,
            hess,
        }
    }

    /// Total elastic + contact energy of the current shape without friction, joules
    /// (used by tests to check forces by virtual work).
    pub fn potential_energy_j(&self, airway: &Airway, contact: &ContactConfig) -> f64 {
        let mut probe = self.clone();
        probe.prev_lambda.iter_mut().for_each(|l| *l = [0.0; 3]);
        probe.evaluate(&self.phi, airway, contact, false).energy
    }
}

fn positions_of(clamp: [f64; 2], phi: &[f64], ds: f64) -> Vec<[f64; 2]> {
    let mut out = Vec::with_capacity(phi.len() + 1);
    let mut p = clamp;
    out.push(p);
    for a in phi {
        let (s, c) = a.sin_cos();
        p = [p[0] + ds * c, p[1] + ds * s];
        out.push(p);
    }
    out
}

/// In-place Cholesky factorisation of a symmetric n×n matrix (row-major,
/// lower triangle used); false if it is not positive definite.
fn cholesky_in_place(a: &mut [f64], n: usize) -> bool {
    for j in 0..n {
        let mut d = a[j * n + j];
        for k in 0..j {
            d -= a[j * n + k] * a[j * n + k];
        }
        if d.is_nan() || d <= 0.0 {
            return false;
        }
        let d = d.sqrt();
        a[j * n + j] = d;
        for i in j + 1..n {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= a[i * n + k] * a[j * n + k];
            }
            a[i * n + j] = s / d;
        }
    }
    true
}

fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::airway::AirwayConfig;

    fn straight_tube() -> TubeConfig {
        TubeConfig {
            preform_radius_m: f64::INFINITY,
            ..TubeConfig::default()
        }
    }

    /// An airway far away from the rod (no contact possible).
    fn far_airway() -> Airway {
        Airway::new(AirwayConfig::default(), 0.0045, &ContactConfig::default())
    }

    #[test]
    fn cantilever_tip_deflection_matches_beam_theory() {
        let tube = straight_tube();
        let air = far_airway();
        let mut rod = Rod::new(&tube, [-1.0, 1.0], 0.0).unwrap();
        let f = 0.002; // newtons, small deflection
        rod.tip_load_n = [0.0, -f];
        rod.solve(&air, &ContactConfig::default(), &SolverConfig::default())
            .unwrap();
        let l = tube.grip_from_tip_m;
        let expected = f * l.powi(3) / (3.0 * tube.bending_stiffness_nm2);
        let got = 1.0 - rod.tip()[1];
        assert!(
            (got - expected).abs() < 0.05 * expected,
            "deflection {got} m vs F L^3/(3EI) = {expected} m"
        );
    }

    #[test]
    fn unloaded_rod_keeps_its_preformed_radius() {
        let tube = TubeConfig::default();
        let mut rod = Rod::new(&tube, [-1.0, 1.0], 0.0).unwrap();
        rod.solve(
            &far_airway(),
            &ContactConfig::default(),
            &SolverConfig::default(),
        )
        .unwrap();
        let turn = rod.phi.last().unwrap() - rod.phi[0];
        let expected = -(tube.preform_length_m - 0.0) / tube.preform_radius_m;
        assert!((turn - expected).abs() < tube.segment_m / tube.preform_radius_m + 1e-9);
        assert!(rod.contacts.is_empty());
    }

    #[test]
    fn energy_gradient_matches_finite_differences_in_contact() {
        let air = far_airway();
        let tube = TubeConfig::default();
        let c = ContactConfig::default();
        // Straight rod along the nasal axis, pushed 2 mm up into the roof and
        // through the nostril (both walls and friction history active).
        let mut rod = Rod::new(
            &TubeConfig {
                preform_radius_m: f64::INFINITY,
                ..tube
            },
            [-0.2, 0.0015],
            0.0,
        )
        .unwrap();
        rod.phi
            .iter_mut()
            .enumerate()
            .for_each(|(i, p)| *p = 0.004 * (i as f64 * 0.7).sin());
        rod.finish(&air, &c);
        assert!(!rod.contacts.is_empty());
        rod.phi
            .iter_mut()
            .enumerate()
            .for_each(|(i, p)| *p += 1e-3 * (i as f64 * 1.3).cos());
        let ev = rod.evaluate(&rod.phi.clone(), &air, &c, true);
        let n = rod.phi.len();
        let h = 1e-7;
        for i in 0..n {
            let mut a = rod.phi.clone();
            a[i] += h;
            let mut b = rod.phi.clone();
            b[i] -= h;
            let fd = (rod.evaluate(&a, &air, &c, false).energy
                - rod.evaluate(&b, &air, &c, false).energy)
                / (2.0 * h);
            let tol = 1e-5 * ev.grad[i].abs().max(1e-3);
            assert!(
                (fd - ev.grad[i]).abs() < tol.max(1e-6),
                "dE/dphi_{i}: analytic {} vs fd {fd}",
                ev.grad[i]
            );
        }
    }

    #[test]
    fn hessian_matches_finite_differences_of_the_gradient_against_flat_walls() {
        let air = far_airway();
        let c = ContactConfig::default();
        let tube = TubeConfig {
            preform_radius_m: f64::INFINITY,
            ..TubeConfig::default()
        };
        // Tip 40 mm into the nasal passage, pressed up against the flat roof.
        let mut rod = Rod::new(&tube, [-0.215, 0.0], 0.0).unwrap();
        let n = rod.phi.len();
        rod.phi.iter_mut().enumerate().for_each(|(i, p)| {
            *p = if i > n - 9 { 0.012 } else { 0.0 };
        });
        let phi = rod.phi.clone();
        let ev = rod.evaluate(&phi, &air, &c, true);
        assert!(ev.touching);
        let h = 1e-8;
        let scale = ev.hess.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        for j in 0..n {
            let mut a = phi.clone();
            a[j] += h;
            let mut b = phi.clone();
            b[j] -= h;
            let (ga, gb) = (
                rod.evaluate(&a, &air, &c, false).grad,
                rod.evaluate(&b, &air, &c, false).grad,
            );
            for i in 0..n {
                let fd = (ga[i] - gb[i]) / (2.0 * h);
                assert!(
                    (fd - ev.hess[i * n + j]).abs() < 1e-4 * scale,
                    "H[{i},{j}] = {} vs fd {fd}",
                    ev.hess[i * n + j]
                );
            }
        }
    }

    #[test]
    fn cholesky_solves_a_small_system() {
        let mut a = vec![4.0, 2.0, 2.0, 3.0];
        assert!(cholesky_in_place(&mut a, 2));
        let mut b = vec![2.0, 1.0];
        cholesky_solve(&a, 2, &mut b);
        assert!((b[0] - 0.5).abs() < 1e-12 && b[1].abs() < 1e-12);
        let mut bad = vec![1.0, 2.0, 2.0, 1.0];
        assert!(!cholesky_in_place(&mut bad, 2));
    }
}
