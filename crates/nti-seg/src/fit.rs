//! The quadratic centre-line model and its curvature (paper Sec. III-A):
//! [`fit_quadratic`], [`QuadraticFit`], [`curvature_at`], [`curvature_score`].

use crate::SegError;
use serde::{Deserialize, Serialize};

/// Which coordinate the quadratic gives as a function of the other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FitAxis {
    /// `y = a x² + b x + c` (the paper's form), used when the path is at
    /// least as wide as it is tall.
    YOfX,
    /// `x = a y² + b y + c`, used when the path is taller than wide, so that
    /// a near-vertical tube is still a function of the fitted variable.
    XOfY,
}

/// A least-squares quadratic through a path, in pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct QuadraticFit {
    /// Which coordinate is the dependent one.
    pub axis: FitAxis,
    /// Coefficient of the square term.
    pub a: f64,
    /// Coefficient of the linear term.
    pub b: f64,
    /// Constant term.
    pub c: f64,
    /// Root-mean-square residual of the fitted coordinate, in pixels.
    pub rms_residual_px: f64,
}

impl QuadraticFit {
    /// Fits a path of `(x, y)` pixels: `x(y)` when the path's bounding box is
    /// taller than wide, `y(x)` otherwise.
    pub fn from_path(path: &[(u32, u32)]) -> Result<Self, SegError> {
        let xs: Vec<f64> = path.iter().map(|p| f64::from(p.0)).collect();
        let ys: Vec<f64> = path.iter().map(|p| f64::from(p.1)).collect();
        let extent = |v: &[f64]| {
            v.iter().copied().fold(f64::NEG_INFINITY, f64::max)
                - v.iter().copied().fold(f64::INFINITY, f64::min)
        };
        let (axis, t, v) = if extent(&ys) > extent(&xs) {
            (FitAxis::XOfY, ys, xs)
        } else {
            (FitAxis::YOfX, xs, ys)
        };
        let [a, b, c] = fit_quadratic(&t, &v)?;
        let sse: f64 = t
            .iter()
            .zip(&v)
            .map(|(&t, &v)| (a * t * t + b * t + c - v).powi(2))
            .sum();
        Ok(Self {
            axis,
            a,
            b,
            c,
            rms_residual_px: (sse / t.len() as f64).sqrt(),
        })
    }

    /// The independent coordinate of a path point (`x` for
    /// [`FitAxis::YOfX`], `y` for [`FitAxis::XOfY`]).
    pub fn parameter_of(&self, point: (u32, u32)) -> f64 {
        match self.axis {
            FitAxis::YOfX => f64::from(point.0),
            FitAxis::XOfY => f64::from(point.1),
        }
    }

    /// The fitted coordinate at parameter `t`.
    pub fn evaluate(&self, t: f64) -> f64 {
        (self.a * t + self.b) * t + self.c
    }

    /// Curvature at parameter `t`, in 1/px: [`curvature_at`].
    pub fn curvature_at(&self, t: f64) -> f64 {
        curvature_at(self.a, self.b, t)
    }
}

/// Least-squares coefficients `[a, b, c]` of `v ≈ a t² + b t + c`, equal to
/// `numpy.polyfit(t, v, 2)`.
///
/// Numerically stable: `t` is centred on its mean `m` and scaled by its
/// largest deviation `s` before the 3×3 normal equations are solved (with
/// partial pivoting), so that pixel coordinates in the hundreds do not square
/// the condition number into trouble; the coefficients in `u = (t − m)/s`
/// are then mapped back: `a = α/s²`, `b = β/s − 2αm/s²`,
/// `c = γ − βm/s + αm²/s²`.
///
/// Errors on mismatched lengths, non-finite values, or fewer than three
/// distinct `t`.
///
/// ```
/// let t = [0.0, 1.0, 2.0, 3.0];
/// let v: Vec<f64> = t.iter().map(|t| 2.0 * t * t - t + 5.0).collect();
/// let [a, b, c] = nti_seg::fit_quadratic(&t, &v).unwrap();
/// assert!((a - 2.0).abs() < 1e-12 && (b + 1.0).abs() < 1e-12 && (c - 5.0).abs() < 1e-12);
/// ```
pub fn fit_quadratic(t: &[f64], v: &[f64]) -> Result<[f64; 3], SegError> {
    if t.len() != v.len() {
        return Err(SegError::Config(format!(
            "fit_quadratic: {} abscissae but {} ordinates",
            t.len(),
            v.len()
        )));
    }
    if t.iter().any(|x| !x.is_finite()) {
        return Err(SegError::NonFinite {
            what: "fit abscissae",
        });
    }
    if v.iter().any(|x| !x.is_finite()) {
        return Err(SegError::NonFinite {
            what: "fit ordinates",
        });
    }
    let mut sorted: Vec<f64> = t.to_vec();
    sorted.sort_by(f64::total_cmp);
    sorted.dedup();
    if sorted.len() < 3 {
        return Err(SegError::TooFewPoints {
            points: t.len(),
            distinct: sorted.len(),
        });
    }
    let n = t.len() as f64;
    let m = t.iter().sum::<f64>() / n;
    let s = t.iter().map(|x| (x - m).abs()).fold(0.0, f64::max);
    // Sums of u^k (k = 0..4) and v u^k (k = 0..2).
    let mut su = [0.0f64; 5];
    let mut sv = [0.0f64; 3];
    for (&ti, &vi) in t.iter().zip(v) {
        let u = (ti - m) / s;
        let mut p = 1.0;
        for (k, acc) in su.iter_mut().enumerate() {
            *acc += p;
            if k < 3 {
                sv[k] += vi * p;
            }
            p *= u;
        }
    }
    // Unknowns ordered (γ, β, α): row k is Σ u^(k+j) · coef_j = Σ v u^k.
    let mut mat = [
        [su[0], su[1], su[2], sv[0]],
        [su[1], su[2], su[3], sv[1]],
        [su[2], su[3], su[4], sv[2]],
    ];
    for col in 0..3 {
        let pivot = (col..3)
            .max_by(|&i, &j| mat[i][col].abs().total_cmp(&mat[j][col].abs()))
            .unwrap_or(col);
        mat.swap(col, pivot);
        let p = mat[col][col];
        if p.abs() < f64::MIN_POSITIVE {
            return Err(SegError::TooFewPoints {
                points: t.len(),
                distinct: sorted.len(),
            });
        }
        let pivot_row = mat[col];
        for row in mat.iter_mut().skip(col + 1) {
            let f = row[col] / p;
            for (x, &pv) in row.iter_mut().zip(&pivot_row).skip(col) {
                *x -= f * pv;
            }
        }
    }
    let mut coef = [0.0f64; 3];
    for row in (0..3).rev() {
        let mut acc = mat[row][3];
        for k in row + 1..3 {
            acc -= mat[row][k] * coef[k];
        }
        coef[row] = acc / mat[row][row];
    }
    let [gamma, beta, alpha] = coef;
    let a = alpha / (s * s);
    let b = beta / s - 2.0 * alpha * m / (s * s);
    let c = gamma - beta * m / s + alpha * m * m / (s * s);
    Ok([a, b, c])
}

/// Curvature of the graph of `a t² + b t + c` at `t`:
/// `κ = 2|a| / (1 + (2at + b)²)^(3/2)` (paper Sec. III-A; the printed
/// `2|a| / sqrt((1 + 2ax + b)^3)` is a typo of this standard form).
pub fn curvature_at(a: f64, b: f64, t: f64) -> f64 {
    let slope = 2.0 * a * t + b;
    2.0 * a.abs() / (1.0 + slope * slope).powf(1.5)
}

/// The curvature score `s_κ = 1 / (1 + mean κ)` (paper Sec. III-A): 1 for a
/// straight tube, falling towards 0 as it bends. `curvatures` are in 1/px
/// or 1/mm; the score depends on the unit. An empty slice scores 1.
pub fn curvature_score(curvatures: &[f64]) -> f64 {
    if curvatures.is_empty() {
        return 1.0;
    }
    let mean = curvatures.iter().sum::<f64>() / curvatures.len() as f64;
    1.0 / (1.0 + mean)
}
