//! Token embeddings: learned tables and the fixed sinusoidal position encodings
//! (1-D for the CVAE encoder, DETR's 2-D for the backbone's feature map).

use candle_core::{Device, Tensor};
use candle_nn::{Init, VarBuilder};

/// A learned embedding table used as a block of tokens (`weight` (n, d), N(0, 1) init).
pub(crate) fn embedding(n: usize, d: usize, vb: VarBuilder) -> candle_core::Result<Tensor> {
    vb.get_with_hints(
        (n, d),
        "weight",
        Init::Randn {
            mean: 0.0,
            stdev: 1.0,
        },
    )
}

/// 1-D sinusoidal table (n, d) of the CVAE encoder (a fixed buffer in ACT):
/// `PE[p, j] = sin/cos(p / 10000^(2⌊j/2⌋/d))`, sine on even `j`.
pub(crate) fn sinusoidal_1d(n: usize, d: usize, dev: &Device) -> candle_core::Result<Tensor> {
    let mut v = Vec::with_capacity(n * d);
    for p in 0..n {
        for j in 0..d {
            let angle = p as f64 / 10000f64.powf(2.0 * (j / 2) as f64 / d as f64);
            v.push(if j % 2 == 0 { angle.sin() } else { angle.cos() } as f32);
        }
    }
    Tensor::from_vec(v, (n, d), dev)
}

/// DETR/ACT 2-D sinusoidal encoding of an `h x w` feature map, as (h·w, d) in row-major
/// token order: the first d/2 channels encode y, the last d/2 encode x; coordinates are
/// `(1..=n) / (n + 1e-6) · 2π`, frequencies `10000^(2⌊j/2⌋/(d/2))`, sin/cos interleaved.
pub(crate) fn sinusoidal_2d(
    h: usize,
    w: usize,
    d: usize,
    dev: &Device,
) -> candle_core::Result<Tensor> {
    let half = d / 2;
    let two_pi = 2.0 * std::f64::consts::PI;
    let encode = |coord: f64, out: &mut Vec<f32>| {
        for j in 0..half {
            let freq = 10000f64.powf(2.0 * (j / 2) as f64 / half as f64);
            let a = coord / freq;
            out.push(if j % 2 == 0 { a.sin() } else { a.cos() } as f32);
        }
    };
    let mut v = Vec::with_capacity(h * w * d);
    for y in 0..h {
        let cy = (y + 1) as f64 / (h as f64 + 1e-6) * two_pi;
        for x in 0..w {
            let cx = (x + 1) as f64 / (w as f64 + 1e-6) * two_pi;
            encode(cy, &mut v);
            encode(cx, &mut v);
        }
    }
    Tensor::from_vec(v, (h * w, d), dev)
}
