//! Layers of the network, each a plain struct built from a [`VarBuilder`] whose
//! `vb.pp(..)` paths are the checkpoint's tensor names (LeRobot's ACT names).
//!
//! Everything here is written with ops that Candle can differentiate: a plain layer norm
//! (the fused one has no backward), [`candle_nn::ops::softmax`] in attention, and a
//! max-pool built from strided views (Candle's max-pool backward needs kernel == stride).
//! [`fast`] holds the CPU kernels (fused convolution, max-pool) with their backward.

pub(crate) mod fast;

use std::sync::Mutex;

use candle_core::{DType, Device, Module, Shape, Tensor, Var};
use candle_nn::var_builder::SimpleBackend;
use candle_nn::{Init, VarBuilder, VarMap};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Per-call forward state: training mode and the seeded generator for dropout and z.
pub(crate) struct Ctx {
    rng: Option<ChaCha8Rng>,
}

impl Ctx {
    /// Inference: no dropout, z = 0 (or the posterior mean when a target is given).
    pub(crate) fn eval() -> Self {
        Ctx { rng: None }
    }

    /// Training with a generator seeded from `seed`.
    pub(crate) fn train(seed: u64) -> Self {
        Ctx {
            rng: Some(ChaCha8Rng::seed_from_u64(seed)),
        }
    }

    pub(crate) fn is_train(&self) -> bool {
        self.rng.is_some()
    }

    /// Inverted dropout with a seeded mask (Candle's CPU generator cannot be seeded).
    pub(crate) fn dropout(&mut self, x: &Tensor, p: f32) -> candle_core::Result<Tensor> {
        let Some(rng) = self.rng.as_mut() else {
            return Ok(x.clone());
        };
        if p <= 0.0 {
            return Ok(x.clone());
        }
        let keep = 1.0 / (1.0 - p);
        let mask: Vec<f32> = (0..x.elem_count())
            .map(|_| if rng.random::<f32>() >= p { keep } else { 0.0 })
            .collect();
        let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
        x.mul(&mask)
    }

    /// Standard normal noise of the given shape (the CVAE reparameterisation).
    pub(crate) fn randn(&mut self, shape: &Shape, dev: &Device) -> candle_core::Result<Tensor> {
        let n = shape.elem_count();
        let values: Vec<f32> = match self.rng.as_mut() {
            Some(rng) => {
                let normal = Normal::new(0.0f32, 1.0).map_err(candle_core::Error::wrap)?;
                (0..n).map(|_| normal.sample(rng)).collect()
            }
            None => vec![0.0; n],
        };
        Tensor::from_vec(values, shape, dev)
    }
}

/// A [`VarMap`]-backed builder whose fresh variables are drawn from a seeded generator,
/// in construction order, so that a model built twice with one seed is identical.
pub(crate) struct SeededInit {
    map: VarMap,
    rng: Mutex<ChaCha8Rng>,
}

impl SeededInit {
    pub(crate) fn builder(map: &VarMap, seed: u64, dev: &Device) -> VarBuilder<'static> {
        let backend = SeededInit {
            map: map.clone(),
            rng: Mutex::new(ChaCha8Rng::seed_from_u64(seed)),
        };
        VarBuilder::from_backend(Box::new(backend), DType::F32, dev.clone())
    }
}

impl SimpleBackend for SeededInit {
    fn get(
        &self,
        s: Shape,
        name: &str,
        h: Init,
        dtype: DType,
        dev: &Device,
    ) -> candle_core::Result<Tensor> {
        let mut data = self
            .map
            .data()
            .lock()
            .map_err(|_| candle_core::Error::Msg("variable map lock poisoned".into()))?;
        if let Some(v) = data.get(name) {
            if v.shape() != &s {
                candle_core::bail!(
                    "variable {name} exists with shape {:?}, wanted {s:?}",
                    v.shape()
                );
            }
            return Ok(v.as_tensor().clone());
        }
        let n = s.elem_count();
        let mut rng = self
            .rng
            .lock()
            .map_err(|_| candle_core::Error::Msg("init generator lock poisoned".into()))?;
        let values: Vec<f32> = match h {
            Init::Const(c) => vec![c as f32; n],
            Init::Randn { mean, stdev } => {
                let normal =
                    Normal::new(mean as f32, stdev as f32).map_err(candle_core::Error::wrap)?;
                (0..n).map(|_| normal.sample(&mut *rng)).collect()
            }
            Init::Uniform { lo, up } => (0..n)
                .map(|_| rng.random_range(lo as f32..up as f32))
                .collect(),
            Init::Kaiming { .. } => {
                let fan_in: usize = s.dims().iter().skip(1).product::<usize>().max(1);
                let bound = (6.0 / fan_in as f32).sqrt();
                (0..n).map(|_| rng.random_range(-bound..bound)).collect()
            }
        };
        let t = Tensor::from_vec(values, s, dev)?.to_dtype(dtype)?;
        let var = Var::from_tensor(&t)?;
        data.insert(name.to_string(), var.clone());
        Ok(var.as_tensor().clone())
    }

    fn get_unchecked(&self, name: &str, _: DType, _: &Device) -> candle_core::Result<Tensor> {
        candle_core::bail!("variable {name} must be created with a shape")
    }

    fn contains_tensor(&self, name: &str) -> bool {
        self.map
            .data()
            .lock()
            .map(|d| d.contains_key(name))
            .unwrap_or(false)
    }
}

/// `x W^T + b` over the last dimension of an input of any rank.
pub(crate) fn affine(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> candle_core::Result<Tensor> {
    match b {
        Some(b) => fast::linear(x, w, b, false),
        None => {
            let dims = x.dims().to_vec();
            let last = dims[dims.len() - 1];
            let rows = x.elem_count() / last.max(1);
            let y = x.reshape((rows, last))?.matmul(&w.t()?)?;
            let mut out = dims;
            let n = out.len();
            out[n - 1] = w.dim(0)?;
            y.reshape(out)
        }
    }
}

/// A fully connected layer (`weight` (out, in), `bias` (out)), PyTorch's default init.
pub(crate) struct Linear {
    weight: Tensor,
    bias: Tensor,
}

impl Linear {
    pub(crate) fn new(input: usize, output: usize, vb: VarBuilder) -> candle_core::Result<Self> {
        let bound = 1.0 / (input as f64).sqrt();
        let init = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        Ok(Linear {
            weight: vb.get_with_hints((output, input), "weight", init)?,
            bias: vb.get_with_hints(output, "bias", init)?,
        })
    }
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        affine(x, &self.weight, Some(&self.bias))
    }
}

impl Linear {
    /// `relu(x W^T + b)` in one fused op.
    pub(crate) fn forward_relu(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        fast::linear(x, &self.weight, &self.bias, true)
    }
}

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

/// Layer norm over the last dimension written from differentiable primitives:
/// `y = (x − mean) / sqrt(var + eps) · weight + bias`.
pub(crate) struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub(crate) fn new(d: usize, eps: f64, vb: VarBuilder) -> candle_core::Result<Self> {
        Ok(LayerNorm {
            weight: vb.get_with_hints(d, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(d, "bias", Init::Const(0.0))?,
            eps,
        })
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        fast::layer_norm(x, &self.weight, &self.bias, self.eps)
    }
}

/// PyTorch's `nn.MultiheadAttention` (packed `in_proj_weight`, `out_proj`), batch first.
pub(crate) struct MultiheadAttention {
    in_proj_weight: Tensor,
    in_proj_bias: Tensor,
    out_proj: Linear,
    n_heads: usize,
    dim: usize,
    dropout: f32,
}

impl MultiheadAttention {
    pub(crate) fn new(
        dim: usize,
        n_heads: usize,
        dropout: f32,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        // Xavier-uniform over the packed (3d, d) matrix, zero biases (PyTorch).
        let bound = (6.0 / (4 * dim) as f64).sqrt();
        let in_proj_weight = vb.get_with_hints(
            (3 * dim, dim),
            "in_proj_weight",
            Init::Uniform {
                lo: -bound,
                up: bound,
            },
        )?;
        let in_proj_bias = vb.get_with_hints(3 * dim, "in_proj_bias", Init::Const(0.0))?;
        let out_proj = Linear::new(dim, dim, vb.pp("out_proj"))?;
        Ok(MultiheadAttention {
            in_proj_weight,
            in_proj_bias,
            out_proj,
            n_heads,
            dim,
            dropout,
        })
    }

    /// `softmax(q k^T / sqrt(d_h) + key_bias) v` per head; inputs (B, L, d), `key_bias`
    /// (B, 1, 1, L_k) additive (−1e9 at padded keys).
    pub(crate) fn forward(
        &self,
        query: &Tensor,
        key: &Tensor,
        value: &Tensor,
        key_bias: Option<&Tensor>,
        ctx: &mut Ctx,
    ) -> candle_core::Result<Tensor> {
        let d = self.dim;
        let h = self.n_heads;
        let dh = d / h;
        let project = |x: &Tensor, i: usize| -> candle_core::Result<Tensor> {
            let w = self.in_proj_weight.narrow(0, i * d, d)?;
            let b = self.in_proj_bias.narrow(0, i * d, d)?;
            let (bsz, len, _) = x.dims3()?;
            affine(x, &w, Some(&b))?
                .reshape((bsz, len, h, dh))?
                .transpose(1, 2)?
                .contiguous()
        };
        let q = project(query, 0)?;
        let k = project(key, 1)?;
        let v = project(value, 2)?;
        let scores = (q.matmul(&k.t()?)? * (1.0 / (dh as f64).sqrt()))?;
        let scores = match key_bias {
            Some(bias) => scores.broadcast_add(bias)?,
            None => scores,
        };
        let attn = fast::softmax_last_dim(&scores)?;
        let attn = ctx.dropout(&attn, self.dropout)?;
        let (bsz, _, lq, _) = attn.dims4()?;
        let out = attn.matmul(&v)?.transpose(1, 2)?.reshape((bsz, lq, d))?;
        self.out_proj.forward(&out)
    }
}

/// ACT's post-norm transformer encoder layer (`self_attn`, `linear1`, `linear2`,
/// `norm1`, `norm2`): positions are added to queries and keys, not values.
pub(crate) struct EncoderLayer {
    self_attn: MultiheadAttention,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    dropout: f32,
}

impl EncoderLayer {
    pub(crate) fn new(
        dim: usize,
        n_heads: usize,
        ff: usize,
        dropout: f32,
        eps: f64,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        Ok(EncoderLayer {
            self_attn: MultiheadAttention::new(dim, n_heads, dropout, vb.pp("self_attn"))?,
            linear1: Linear::new(dim, ff, vb.pp("linear1"))?,
            linear2: Linear::new(ff, dim, vb.pp("linear2"))?,
            norm1: LayerNorm::new(dim, eps, vb.pp("norm1"))?,
            norm2: LayerNorm::new(dim, eps, vb.pp("norm2"))?,
            dropout,
        })
    }

    pub(crate) fn forward(
        &self,
        x: &Tensor,
        pos: &Tensor,
        key_bias: Option<&Tensor>,
        ctx: &mut Ctx,
    ) -> candle_core::Result<Tensor> {
        let qk = x.broadcast_add(pos)?;
        let attn = self.self_attn.forward(&qk, &qk, x, key_bias, ctx)?;
        let x = self
            .norm1
            .forward(&(x + ctx.dropout(&attn, self.dropout)?)?)?;
        let ff = self.linear1.forward_relu(&x)?;
        let ff = self.linear2.forward(&ctx.dropout(&ff, self.dropout)?)?;
        self.norm2.forward(&(x + ctx.dropout(&ff, self.dropout)?)?)
    }
}

/// ACT's post-norm decoder layer (`self_attn`, `multihead_attn`, `linear1`, `linear2`,
/// `norm1`-`norm3`).
pub(crate) struct DecoderLayer {
    self_attn: MultiheadAttention,
    multihead_attn: MultiheadAttention,
    linear1: Linear,
    linear2: Linear,
    norm1: LayerNorm,
    norm2: LayerNorm,
    norm3: LayerNorm,
    dropout: f32,
}

impl DecoderLayer {
    pub(crate) fn new(
        dim: usize,
        n_heads: usize,
        ff: usize,
        dropout: f32,
        eps: f64,
        vb: VarBuilder,
    ) -> candle_core::Result<Self> {
        Ok(DecoderLayer {
            self_attn: MultiheadAttention::new(dim, n_heads, dropout, vb.pp("self_attn"))?,
            multihead_attn: MultiheadAttention::new(
                dim,
                n_heads,
                dropout,
                vb.pp("multihead_attn"),
            )?,
            linear1: Linear::new(dim, ff, vb.pp("linear1"))?,
            linear2: Linear::new(ff, dim, vb.pp("linear2"))?,
            norm1: LayerNorm::new(dim, eps, vb.pp("norm1"))?,
            norm2: LayerNorm::new(dim, eps, vb.pp("norm2"))?,
            norm3: LayerNorm::new(dim, eps, vb.pp("norm3"))?,
            dropout,
        })
    }

    /// `x` (B, k, d) queries, `memory` (B, L, d) encoder output, `query_pos` (k, d),
    /// `memory_pos` (L, d).
    pub(crate) fn forward(
        &self,
        x: &Tensor,
        memory: &Tensor,
        query_pos: &Tensor,
        memory_pos: &Tensor,
        ctx: &mut Ctx,
    ) -> candle_core::Result<Tensor> {
        let qk = x.broadcast_add(query_pos)?;
        let attn = self.self_attn.forward(&qk, &qk, x, None, ctx)?;
        let x = self
            .norm1
            .forward(&(x + ctx.dropout(&attn, self.dropout)?)?)?;
        let q = x.broadcast_add(query_pos)?;
        let k = memory.broadcast_add(memory_pos)?;
        let attn = self.multihead_attn.forward(&q, &k, memory, None, ctx)?;
        let x = self
            .norm2
            .forward(&(x + ctx.dropout(&attn, self.dropout)?)?)?;
        let ff = self.linear1.forward_relu(&x)?;
        let ff = self.linear2.forward(&ctx.dropout(&ff, self.dropout)?)?;
        self.norm3.forward(&(x + ctx.dropout(&ff, self.dropout)?)?)
    }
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
