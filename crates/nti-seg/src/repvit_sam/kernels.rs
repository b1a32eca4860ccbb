//! CPU kernels of the image encoder on one image's feature map (channels × height ×
//! width, row-major f32): dense convolution as im2col and one gemm (Candle's gemm
//! crate), depthwise convolution one channel per task, and the element-wise GELU,
//! layer norm and squeeze-excite. Inference only; batch norms are folded into the
//! convolutions at load time, as RepViT's own `fuse()` does.

use gemm::{gemm, Parallelism};
use rayon::prelude::*;

/// One image's activations, `channels × height × width`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FeatureMap {
    pub(crate) channels: usize,
    pub(crate) height: usize,
    pub(crate) width: usize,
    pub(crate) data: Vec<f32>,
}

impl FeatureMap {
    pub(crate) fn plane(&self) -> usize {
        self.height * self.width
    }
}

/// A convolution with its batch norm folded in: weight `out × (in / groups) × k × k`
/// and a bias per output channel.
#[derive(Debug, Clone)]
pub(crate) struct Conv {
    pub(crate) weight: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    pub(crate) out_channels: usize,
    pub(crate) in_channels: usize,
    pub(crate) kernel: usize,
    pub(crate) stride: usize,
    pub(crate) pad: usize,
    /// Depthwise (groups = channels) or dense (groups = 1).
    pub(crate) depthwise: bool,
}

impl Conv {
    /// Output side for an input side.
    fn out_side(&self, side: usize) -> usize {
        (side + 2 * self.pad).saturating_sub(self.kernel) / self.stride + 1
    }

    /// Folds `y = γ (x − μ) / √(σ² + ε) + β` into the weights and bias, after them.
    pub(crate) fn fold_batch_norm(&mut self, bn: &BatchNorm) {
        let per_out = self.weight.len() / self.out_channels;
        for o in 0..self.out_channels {
            let scale = bn.weight[o] / (bn.running_var[o] + bn.eps).sqrt();
            for w in &mut self.weight[o * per_out..(o + 1) * per_out] {
                *w *= scale;
            }
            self.bias[o] = bn.bias[o] + (self.bias[o] - bn.running_mean[o]) * scale;
        }
    }

    /// The convolution of `x`.
    pub(crate) fn forward(&self, x: &FeatureMap) -> FeatureMap {
        if self.depthwise {
            depthwise(self, x)
        } else {
            dense(self, x)
        }
    }
}

/// A batch norm's parameters and running statistics.
#[derive(Debug, Clone)]
pub(crate) struct BatchNorm {
    pub(crate) weight: Vec<f32>,
    pub(crate) bias: Vec<f32>,
    pub(crate) running_mean: Vec<f32>,
    pub(crate) running_var: Vec<f32>,
    pub(crate) eps: f32,
}

fn threads() -> Parallelism {
    match rayon::current_num_threads() {
        0 | 1 => Parallelism::None,
        n => Parallelism::Rayon(n),
    }
}

/// Row-major `dst (m × n) = lhs (m × k) · rhs (k × n)`, all contiguous.
pub(crate) fn matmul(m: usize, n: usize, k: usize, lhs: &[f32], rhs: &[f32], dst: &mut [f32]) {
    assert!(lhs.len() >= m * k && rhs.len() >= k * n && dst.len() >= m * n);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        dst[..m * n].fill(0.0);
        return;
    }
    // SAFETY: the assert keeps every index gemm touches inside the three slices, and
    // `dst` is borrowed mutably, so nothing aliases it.
    unsafe {
        gemm(
            m,
            n,
            k,
            dst.as_mut_ptr(),
            1,
            n as isize,
            false,
            lhs.as_ptr(),
            1,
            k as isize,
            rhs.as_ptr(),
            1,
            n as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            threads(),
        );
    }
}

/// Dense convolution: one im2col matrix and one gemm, bias added after.
fn dense(conv: &Conv, x: &FeatureMap) -> FeatureMap {
    let (ho, wo) = (conv.out_side(x.height), conv.out_side(x.width));
    let n = ho * wo;
    let k = conv.in_channels * conv.kernel * conv.kernel;
    let mut out = vec![0f32; conv.out_channels * n];
    if conv.kernel == 1 && conv.stride == 1 && conv.pad == 0 {
        matmul(conv.out_channels, n, k, &conv.weight, &x.data, &mut out);
    } else {
        let mut col = vec![0f32; k * n];
        im2col(conv, x, ho, wo, &mut col);
        matmul(conv.out_channels, n, k, &conv.weight, &col, &mut out);
    }
    out.par_chunks_mut(n)
        .zip(conv.bias.par_iter())
        .for_each(|(plane, &b)| plane.iter_mut().for_each(|v| *v += b));
    FeatureMap {
        channels: conv.out_channels,
        height: ho,
        width: wo,
        data: out,
    }
}

/// The im2col matrix `(C·k·k) × (Ho·Wo)` of `x`, zeros in the padding.
fn im2col(conv: &Conv, x: &FeatureMap, ho: usize, wo: usize, col: &mut [f32]) {
    let (h, w, k, s, p) = (x.height, x.width, conv.kernel, conv.stride, conv.pad);
    col.par_chunks_mut(ho * wo)
        .enumerate()
        .for_each(|(r, row)| {
            let (c, ky, kx) = (r / (k * k), (r / k) % k, r % k);
            let plane = &x.data[c * h * w..(c + 1) * h * w];
            for oy in 0..ho {
                let out = &mut row[oy * wo..(oy + 1) * wo];
                let iy = (oy * s + ky) as isize - p as isize;
                if iy < 0 || iy >= h as isize {
                    out.fill(0.0);
                    continue;
                }
                let src = &plane[iy as usize * w..(iy as usize + 1) * w];
                for (ox, o) in out.iter_mut().enumerate() {
                    let ix = (ox * s + kx) as isize - p as isize;
                    *o = if ix < 0 || ix >= w as isize {
                        0.0
                    } else {
                        src[ix as usize]
                    };
                }
            }
        });
}

/// Depthwise convolution, one channel per task.
fn depthwise(conv: &Conv, x: &FeatureMap) -> FeatureMap {
    let (ho, wo) = (conv.out_side(x.height), conv.out_side(x.width));
    let (h, w, k, s, p) = (x.height, x.width, conv.kernel, conv.stride, conv.pad);
    let mut out = vec![0f32; x.channels * ho * wo];
    out.par_chunks_mut(ho * wo)
        .enumerate()
        .for_each(|(c, dst)| {
            let src = &x.data[c * h * w..(c + 1) * h * w];
            let taps = &conv.weight[c * k * k..(c + 1) * k * k];
            dst.fill(conv.bias[c]);
            for oy in 0..ho {
                let row = &mut dst[oy * wo..(oy + 1) * wo];
                for ky in 0..k {
                    let iy = (oy * s + ky) as isize - p as isize;
                    if iy < 0 || iy >= h as isize {
                        continue;
                    }
                    let line = &src[iy as usize * w..(iy as usize + 1) * w];
                    for kx in 0..k {
                        let tap = taps[ky * k + kx];
                        // Output columns whose input ix = ox·s + kx − p lies in [0, w).
                        let lo = p.saturating_sub(kx).div_ceil(s).min(wo);
                        let hi = if w + p > kx {
                            ((w + p - kx - 1) / s + 1).min(wo)
                        } else {
                            0
                        }
                        .max(lo);
                        if lo == hi {
                            continue;
                        }
                        let first = lo * s + kx - p;
                        if s == 1 {
                            for (o, v) in row[lo..hi].iter_mut().zip(&line[first..]) {
                                *o += tap * v;
                            }
                        } else {
                            for (o, v) in
                                row[lo..hi].iter_mut().zip(line[first..].iter().step_by(s))
                            {
                                *o += tap * v;
                            }
                        }
                    }
                }
            }
        });
    FeatureMap {
        channels: x.channels,
        height: ho,
        width: wo,
        data: out,
    }
}

/// `erf` by Abramowitz and Stegun 7.1.26 (absolute error below 1.5e-7), the polynomial
/// PyTorch's vectorised CPU `erf` uses, with the standard library's `exp` (the
/// reference for [`erf_fast`]).
#[cfg(test)]
fn erf(x: f32) -> f32 {
    const P: f32 = 0.327_591_1;
    const A: [f32; 5] = [
        0.254_829_6,
        -0.284_496_74,
        1.421_413_8,
        -1.453_152_1,
        1.061_405_4,
    ];
    let ax = x.abs();
    let t = 1.0 / (1.0 + P * ax);
    let poly = t * (A[0] + t * (A[1] + t * (A[2] + t * (A[3] + t * A[4]))));
    let y = 1.0 - poly * (-ax * ax).exp();
    y.copysign(x)
}

/// `e^x` in f32 without a libm call, so that loops over it vectorise: `2^n · p(r)` with
/// `x = n ln 2 + r`, `|r| ≤ ln 2 / 2`, and a degree-6 Taylor polynomial (relative error
/// below 2e-7 on the range GELU uses; inputs below −87 give 0).
#[inline(always)]
fn exp_approx(x: f32) -> f32 {
    let x = x.clamp(-87.0, 88.0);
    let n = (x * std::f32::consts::LOG2_E).round();
    // ln 2 split in two so that `x − n ln 2` stays exact.
    let r = (x - n * 0.693_145_75) - n * 1.428_606_8e-6;
    let p = 1.0
        + r * (1.0
            + r * (0.5
                + r * (1.0 / 6.0 + r * (1.0 / 24.0 + r * (1.0 / 120.0 + r * (1.0 / 720.0))))));
    p * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// `erf` by Abramowitz and Stegun 7.1.26 (absolute error below 1.5e-7), the polynomial
/// PyTorch's vectorised CPU `erf` uses, with [`exp_approx`].
#[inline(always)]
fn erf_fast(x: f32) -> f32 {
    const P: f32 = 0.327_591_1;
    const A: [f32; 5] = [
        0.254_829_6,
        -0.284_496_74,
        1.421_413_8,
        -1.453_152_1,
        1.061_405_4,
    ];
    let ax = x.abs();
    let t = 1.0 / (1.0 + P * ax);
    let poly = t * (A[0] + t * (A[1] + t * (A[2] + t * (A[3] + t * A[4]))));
    let y = 1.0 - poly * exp_approx(-ax * ax);
    y.copysign(x)
}

#[inline(always)]
fn gelu_slice(chunk: &mut [f32]) {
    for v in chunk {
        *v = 0.5 * *v * (1.0 + erf_fast(*v * std::f32::consts::FRAC_1_SQRT_2));
    }
}

/// [`gelu_slice`] compiled for AVX2 and FMA (8 lanes).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gelu_slice_avx2(chunk: &mut [f32]) {
    gelu_slice(chunk);
}

/// The exact GELU, `x · Φ(x) = x (1 + erf(x / √2)) / 2` (PyTorch's `nn.GELU()`), in place.
pub(crate) fn gelu_in_place(data: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    let wide =
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma");
    #[cfg(not(target_arch = "x86_64"))]
    let wide = false;
    data.par_chunks_mut(1 << 14).for_each(|chunk| {
        #[cfg(target_arch = "x86_64")]
        if wide {
            // SAFETY: the CPU has AVX2 and FMA (detected above).
            unsafe { gelu_slice_avx2(chunk) };
            return;
        }
        let _ = wide;
        gelu_slice(chunk);
    });
}

/// `a += b`, element by element.
pub(crate) fn add_in_place(a: &mut [f32], b: &[f32]) {
    a.par_chunks_mut(1 << 14)
        .zip(b.par_chunks(1 << 14))
        .for_each(|(a, b)| a.iter_mut().zip(b).for_each(|(a, b)| *a += b));
}

/// SAM's `LayerNorm2d`: each pixel normalised over the channels, then scaled and
/// shifted per channel (`eps` 1e-6 in RepViT-SAM).
pub(crate) fn layer_norm_2d(x: &mut FeatureMap, weight: &[f32], bias: &[f32], eps: f32) {
    let (c, n) = (x.channels, x.plane());
    let mut mean = vec![0f32; n];
    for plane in x.data.chunks_exact(n) {
        mean.iter_mut().zip(plane).for_each(|(m, v)| *m += v);
    }
    mean.iter_mut().for_each(|m| *m /= c as f32);
    let mut var = vec![0f32; n];
    for plane in x.data.chunks_exact(n) {
        var.iter_mut()
            .zip(plane)
            .zip(&mean)
            .for_each(|((s, v), m)| *s += (v - m) * (v - m));
    }
    let inv: Vec<f32> = var
        .iter()
        .map(|s| 1.0 / (s / c as f32 + eps).sqrt())
        .collect();
    x.data
        .par_chunks_mut(n)
        .enumerate()
        .for_each(|(ch, plane)| {
            let (g, b) = (weight[ch], bias[ch]);
            for ((v, m), i) in plane.iter_mut().zip(&mean).zip(&inv) {
                *v = g * ((*v - m) * i) + b;
            }
        });
}

/// timm's `SqueezeExcite` (`SEModule`): global mean, 1×1 conv, ReLU, 1×1 conv,
/// sigmoid gate per channel.
#[derive(Debug, Clone)]
pub(crate) struct SqueezeExcite {
    pub(crate) fc1_weight: Vec<f32>,
    pub(crate) fc1_bias: Vec<f32>,
    pub(crate) fc2_weight: Vec<f32>,
    pub(crate) fc2_bias: Vec<f32>,
    pub(crate) reduced: usize,
}

impl SqueezeExcite {
    pub(crate) fn forward_in_place(&self, x: &mut FeatureMap) {
        let (c, n) = (x.channels, x.plane());
        // Summed in f64: a plain f32 sum over a 256×256 plane drifts by ~1e-5.
        let mean: Vec<f32> = x
            .data
            .par_chunks(n)
            .map(|p| (p.iter().map(|&v| f64::from(v)).sum::<f64>() / n as f64) as f32)
            .collect();
        let hidden: Vec<f32> = (0..self.reduced)
            .map(|r| {
                let w = &self.fc1_weight[r * c..(r + 1) * c];
                let s: f32 = w.iter().zip(&mean).map(|(a, b)| a * b).sum();
                (s + self.fc1_bias[r]).max(0.0)
            })
            .collect();
        let gate: Vec<f32> = (0..c)
            .map(|o| {
                let w = &self.fc2_weight[o * self.reduced..(o + 1) * self.reduced];
                let s: f32 = w.iter().zip(&hidden).map(|(a, b)| a * b).sum();
                1.0 / (1.0 + (-(s + self.fc2_bias[o])).exp())
            })
            .collect();
        x.data
            .par_chunks_mut(n)
            .zip(gate.par_iter())
            .for_each(|(p, &g)| p.iter_mut().for_each(|v| *v *= g));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(c: usize, h: usize, w: usize, f: impl Fn(usize) -> f32) -> FeatureMap {
        FeatureMap {
            channels: c,
            height: h,
            width: w,
            data: (0..c * h * w).map(f).collect(),
        }
    }

    /// The convolution by its definition, for comparison.
    fn naive(conv: &Conv, x: &FeatureMap) -> FeatureMap {
        let (ho, wo) = (conv.out_side(x.height), conv.out_side(x.width));
        let k = conv.kernel;
        let cin = if conv.depthwise { 1 } else { conv.in_channels };
        let mut data = vec![0f32; conv.out_channels * ho * wo];
        for o in 0..conv.out_channels {
            for oy in 0..ho {
                for ox in 0..wo {
                    let mut s = conv.bias[o];
                    for ci in 0..cin {
                        let c = if conv.depthwise { o } else { ci };
                        for ky in 0..k {
                            for kx in 0..k {
                                let iy = (oy * conv.stride + ky) as isize - conv.pad as isize;
                                let ix = (ox * conv.stride + kx) as isize - conv.pad as isize;
                                if iy < 0
                                    || ix < 0
                                    || iy >= x.height as isize
                                    || ix >= x.width as isize
                                {
                                    continue;
                                }
                                let v =
                                    x.data[(c * x.height + iy as usize) * x.width + ix as usize];
                                s += conv.weight[((o * cin + ci) * k + ky) * k + kx] * v;
                            }
                        }
                    }
                    data[(o * ho + oy) * wo + ox] = s;
                }
            }
        }
        FeatureMap {
            channels: conv.out_channels,
            height: ho,
            width: wo,
            data,
        }
    }

    fn pseudo(i: usize) -> f32 {
        ((i * 7919 + 13) % 101) as f32 / 50.0 - 1.0
    }

    #[test]
    fn dense_and_depthwise_convolutions_match_their_definition() {
        for (depthwise, k, stride, pad) in [
            (false, 3, 2, 1),
            (false, 3, 1, 1),
            (false, 1, 1, 0),
            (false, 2, 2, 0),
            (true, 3, 1, 1),
            (true, 3, 2, 1),
        ] {
            let (cin, cout) = if depthwise { (5, 5) } else { (3, 4) };
            let per = if depthwise { 1 } else { cin };
            let conv = Conv {
                weight: (0..cout * per * k * k).map(|i| pseudo(i + 3)).collect(),
                bias: (0..cout).map(|i| pseudo(i + 50)).collect(),
                out_channels: cout,
                in_channels: cin,
                kernel: k,
                stride,
                pad,
                depthwise,
            };
            for (h, w) in [(7, 9), (8, 8), (2, 5)] {
                let x = map(cin, h, w, pseudo);
                let got = conv.forward(&x);
                let want = naive(&conv, &x);
                assert_eq!((got.height, got.width), (want.height, want.width));
                for (a, b) in got.data.iter().zip(&want.data) {
                    assert!(
                        (a - b).abs() < 1e-5,
                        "{depthwise} k{k} s{stride}: {a} vs {b}"
                    );
                }
            }
        }
    }

    #[test]
    fn erf_is_within_3e7_of_the_series() {
        // erf by its Taylor series in f64 on [-3, 3].
        let series = |x: f64| {
            let (mut term, mut sum) = (x, x);
            for n in 1..200 {
                term *= -x * x / n as f64;
                sum += term / (2 * n + 1) as f64;
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        };
        for i in -300..=300 {
            let x = i as f64 / 100.0;
            assert!((erf(x as f32) as f64 - series(x)).abs() < 3e-7, "{x}");
        }
        assert_eq!(erf(10.0), 1.0);
        assert_eq!(erf(-10.0), -1.0);
        for i in -300..=300 {
            let x = i as f32 / 100.0;
            assert!((erf_fast(x) - erf(x)).abs() < 1e-7, "{x}");
        }
    }

    #[test]
    fn exp_approx_is_within_3e7_relative_of_exp() {
        for i in -8700..=1000 {
            let x = i as f32 / 100.0;
            let (a, b) = (exp_approx(x), x.exp());
            assert!((a - b).abs() <= 3e-7 * b, "{x}: {a} vs {b}");
        }
    }

    #[test]
    fn gelu_matches_its_definition_on_every_path() {
        let xs: Vec<f32> = (-4000..4000).map(|i| i as f32 / 500.0).collect();
        let mut got = xs.clone();
        gelu_in_place(&mut got);
        let mut portable = xs.clone();
        gelu_slice(&mut portable);
        for ((x, g), p) in xs.iter().zip(&got).zip(&portable) {
            let want = 0.5 * *x as f64 * (1.0 + erf(*x / std::f32::consts::SQRT_2) as f64);
            assert!((*g as f64 - want).abs() < 1e-6, "{x}");
            assert!((g - p).abs() < 1e-6, "{x}");
        }
    }
}
