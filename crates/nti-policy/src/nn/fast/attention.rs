//! Multi-head scaled dot-product attention as one Candle custom op with its backward.
//!
//! The composed version (`q`, `k`, `v` reshaped to heads and transposed to (B, H, L,
//! d_h), two batched matmuls, the scale, the key bias, the softmax, the dropout and the
//! transpose back) makes about ten tensors and ten backward nodes per attention. Here
//! the heads are read in place as column blocks of the (B, L, d) projections, one task
//! per (batch, head) pair on rayon's threads, each with one single-threaded gemm for
//! the scores and one for the output, written straight into its columns of the (B, L_q,
//! d) result. The backward recomputes the probabilities (no (B, H, L_q, L_k) tensor is
//! kept) and gives the three input gradients with four gemms per task.
//!
//! Every output element is written by one task, in a fixed order: results do not
//! depend on the thread count or the scheduling.

use std::cell::Cell;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use gemm::{gemm, Parallelism};
use rayon::prelude::*;

use super::{applies, slice, with_buffer, Scratch};

/// Dimensions of one attention call.
#[derive(Clone, Copy, Debug)]
struct Dims {
    b: usize,
    lq: usize,
    lk: usize,
    d: usize,
    heads: usize,
}

impl Dims {
    fn dh(&self) -> usize {
        self.d / self.heads
    }
}

/// A raw pointer that tasks writing disjoint parts of one buffer share.
#[derive(Clone, Copy)]
struct SharedMut(*mut f32);
// SAFETY: every task writes a disjoint set of elements (its own head's columns of its
// own batch item), and the buffer outlives the parallel loop that uses the pointer.
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// The pointer `off` elements on (taking `self` whole, so that closures capture
    /// the wrapper and not its raw field).
    fn at(self, off: usize) -> *mut f32 {
        self.0.wrapping_add(off)
    }
}

/// `dst (m, n) = beta · lhs (m, k) · rhs (k, n)` (or `+=` with `accumulate`), every
/// operand given by a pointer and its (row, column) strides; one thread.
///
/// # Safety
/// Every index the strides reach must lie inside the operands' allocations, and `dst`
/// must not be written by anyone else meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn small_gemm(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    (dst_rs, dst_cs): (usize, usize),
    accumulate: bool,
    lhs: *const f32,
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: *const f32,
    (rhs_rs, rhs_cs): (usize, usize),
    beta: f32,
) {
    // SAFETY: forwarded to the caller.
    unsafe {
        gemm(
            m,
            n,
            k,
            dst,
            dst_cs as isize,
            dst_rs as isize,
            accumulate,
            lhs,
            lhs_cs as isize,
            lhs_rs as isize,
            rhs,
            rhs_cs as isize,
            rhs_rs as isize,
            1.0,
            beta,
            false,
            false,
            false,
            Parallelism::None,
        )
    }
}

thread_local! {
    /// Two (L_q, L_k) score matrices per thread, kept across calls.
    static SCORES: Scratch = const { Cell::new(Vec::new()) };
}

/// [`with_buffer`] on the score scratch (lent by value like the im2col's, although a
/// task's gemms here run on its own thread).
fn with_scores<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    with_buffer(&SCORES, len, f)
}

/// `softmax(q kᵀ · scale + key_bias)` (then times the dropout mask), per head, of
/// (B, L_q, d) queries and (B, L_k, d) keys and values; the result is (B, L_q, d).
struct Attention {
    heads: usize,
    scale: f32,
    /// (B, L_k) additive bias of the keys (−1e9 at padded keys).
    key_bias: Option<Vec<f32>>,
    /// (B, H, L_q, L_k) dropout multipliers of the probabilities (0 or 1 / (1 − p)).
    mask: Option<Vec<f32>>,
}

impl Attention {
    fn dims(&self, q: &[usize], k: &[usize], v: &[usize]) -> candle_core::Result<Dims> {
        let (&[b, lq, d], &[bk, lk, dk], &[bv, lv, dv]) = (q, k, v) else {
            candle_core::bail!("attention wants (B, L, d) inputs, got {q:?}, {k:?}, {v:?}");
        };
        if bk != b || bv != b || dk != d || dv != d || lv != lk {
            candle_core::bail!("attention: queries {q:?}, keys {k:?}, values {v:?} do not fit");
        }
        if self.heads == 0 || d % self.heads != 0 || lk == 0 {
            candle_core::bail!("attention: {} heads for width {d}, {lk} keys", self.heads);
        }
        if self.key_bias.as_ref().is_some_and(|kb| kb.len() != b * lk) {
            candle_core::bail!(
                "attention: the key bias does not have B·L_k = {} values",
                b * lk
            );
        }
        if self
            .mask
            .as_ref()
            .is_some_and(|m| m.len() != b * self.heads * lq * lk)
        {
            candle_core::bail!("attention: the dropout mask does not fit");
        }
        Ok(Dims {
            b,
            lq,
            lk,
            d,
            heads: self.heads,
        })
    }

    /// The probabilities of task (batch `bi`, head `h`) into `p` (L_q, L_k): the
    /// scores, the key bias and the softmax, row by row (no dropout).
    fn probabilities(&self, g: &Dims, q: &[f32], k: &[f32], bi: usize, h: usize, p: &mut [f32]) {
        let (lq, lk, d, dh) = (g.lq, g.lk, g.d, g.dh());
        let qo = bi * lq * d + h * dh;
        let ko = bi * lk * d + h * dh;
        // SAFETY: the head's columns of q (L_q rows of stride d) and k (L_k rows), and p
        // (L_q, L_k) lie inside their slices (dims checked against the lengths).
        unsafe {
            small_gemm(
                (lq, lk, dh),
                p.as_mut_ptr(),
                (lk, 1),
                false,
                q[qo..].as_ptr(),
                (d, 1),
                k[ko..].as_ptr(),
                (1, d),
                self.scale,
            );
        }
        let bias = self.key_bias.as_ref().map(|kb| &kb[bi * lk..(bi + 1) * lk]);
        for row in p.chunks_mut(lk) {
            if let Some(bias) = bias {
                row.iter_mut().zip(bias).for_each(|(v, b)| *v += b);
            }
            let m = row.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
            let mut sum = 0f32;
            for v in row.iter_mut() {
                *v = (*v - m).exp();
                sum += *v;
            }
            row.iter_mut().for_each(|v| *v /= sum);
        }
    }

    fn mask_of(&self, g: &Dims, bi: usize, h: usize) -> Option<&[f32]> {
        let n = g.lq * g.lk;
        let t = bi * g.heads + h;
        self.mask.as_ref().map(|m| &m[t * n..(t + 1) * n])
    }
}

impl CustomOp3 for Attention {
    fn name(&self) -> &'static str {
        "nti-attention"
    }

    fn cpu_fwd(
        &self,
        qs: &CpuStorage,
        ql: &Layout,
        ks: &CpuStorage,
        kl: &Layout,
        vs: &CpuStorage,
        vl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = self.dims(ql.dims(), kl.dims(), vl.dims())?;
        let (q, k, v) = (slice(qs, ql)?, slice(ks, kl)?, slice(vs, vl)?);
        let (lq, lk, d, dh) = (g.lq, g.lk, g.d, g.dh());
        let mut out = vec![0f32; g.b * lq * d];
        let dst = SharedMut(out.as_mut_ptr());
        (0..g.b * g.heads).into_par_iter().for_each(|t| {
            let (bi, h) = (t / g.heads, t % g.heads);
            with_scores(lq * lk, |p| {
                self.probabilities(&g, q, k, bi, h, p);
                if let Some(m) = self.mask_of(&g, bi, h) {
                    p.iter_mut().zip(m).for_each(|(p, m)| *p *= m);
                }
                // SAFETY: this task alone writes head h's columns of batch item bi of
                // `out` (L_q rows of stride d); v's head columns lie inside v.
                unsafe {
                    small_gemm(
                        (lq, dh, lk),
                        dst.at(bi * lq * d + h * dh),
                        (d, 1),
                        false,
                        p.as_ptr(),
                        (lk, 1),
                        v[bi * lk * d + h * dh..].as_ptr(),
                        (d, 1),
                        1.0,
                    );
                }
            });
        });
        Ok((CpuStorage::F32(out), (g.b, lq, d).into()))
    }

    fn bwd(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let g = self.dims(q.dims(), k.dims(), v.dims())?;
        let (lq, lk, d, dh) = (g.lq, g.lk, g.d, g.dh());
        let mut dq = vec![0f32; g.b * lq * d];
        let mut dk = vec![0f32; g.b * lk * d];
        let mut dv = vec![0f32; g.b * lk * d];
        {
            let (qs, ql) = q.storage_and_layout();
            let (ks, kl) = k.storage_and_layout();
            let (vs, vl) = v.storage_and_layout();
            let (gs, gl) = grad.storage_and_layout();
            let (
                candle_core::Storage::Cpu(qs),
                candle_core::Storage::Cpu(ks),
                candle_core::Storage::Cpu(vs),
                candle_core::Storage::Cpu(gs),
            ) = (&*qs, &*ks, &*vs, &*gs)
            else {
                candle_core::bail!("the fused attention's backward runs on the CPU");
            };
            let (qv, kv, vv, go) = (
                slice(qs, ql)?,
                slice(ks, kl)?,
                slice(vs, vl)?,
                slice(gs, gl)?,
            );
            if go.len() != g.b * lq * d {
                candle_core::bail!("attention gradient of {:?}", gl.dims());
            }
            let (pdq, pdk, pdv) = (
                SharedMut(dq.as_mut_ptr()),
                SharedMut(dk.as_mut_ptr()),
                SharedMut(dv.as_mut_ptr()),
            );
            (0..g.b * g.heads).into_par_iter().for_each(|t| {
                let (bi, h) = (t / g.heads, t % g.heads);
                let (qo, ko) = (bi * lq * d + h * dh, bi * lk * d + h * dh);
                let n = lq * lk;
                with_scores(2 * n, |buf| {
                    let (p, tmp) = buf.split_at_mut(n);
                    self.probabilities(&g, qv, kv, bi, h, p);
                    let mask = self.mask_of(&g, bi, h);
                    // A = P ⊙ M, the probabilities the output used.
                    match mask {
                        Some(m) => tmp
                            .iter_mut()
                            .zip(p.iter().zip(m))
                            .for_each(|(a, (p, m))| *a = p * m),
                        None => tmp.copy_from_slice(p),
                    }
                    // SAFETY (all gemms below): the head's columns of batch item bi of
                    // q, k, v, the output gradient and the three input gradients lie
                    // inside their buffers, and only this task writes those columns of
                    // dq, dk and dv; p and tmp are this thread's scratch.
                    unsafe {
                        // dV = Aᵀ · dO.
                        small_gemm(
                            (lk, dh, lq),
                            pdv.at(ko),
                            (d, 1),
                            false,
                            tmp.as_ptr(),
                            (1, lk),
                            go[qo..].as_ptr(),
                            (d, 1),
                            1.0,
                        );
                        // dA = dO · Vᵀ.
                        small_gemm(
                            (lq, lk, dh),
                            tmp.as_mut_ptr(),
                            (lk, 1),
                            false,
                            go[qo..].as_ptr(),
                            (d, 1),
                            vv[ko..].as_ptr(),
                            (1, d),
                            1.0,
                        );
                    }
                    // dP = dA ⊙ M, then dS = P ⊙ (dP − Σ dP ⊙ P) per row (into tmp).
                    for (r, (tr, pr)) in tmp.chunks_mut(lk).zip(p.chunks(lk)).enumerate() {
                        if let Some(m) = mask {
                            tr.iter_mut()
                                .zip(&m[r * lk..(r + 1) * lk])
                                .for_each(|(a, m)| *a *= m);
                        }
                        let dot: f32 = pr.iter().zip(tr.iter()).map(|(a, b)| a * b).sum();
                        tr.iter_mut().zip(pr).for_each(|(t, p)| *t = p * (*t - dot));
                    }
                    unsafe {
                        // dQ = scale · dS · K.
                        small_gemm(
                            (lq, dh, lk),
                            pdq.at(qo),
                            (d, 1),
                            false,
                            tmp.as_ptr(),
                            (lk, 1),
                            kv[ko..].as_ptr(),
                            (d, 1),
                            self.scale,
                        );
                        // dK = scale · dSᵀ · Q.
                        small_gemm(
                            (lk, dh, lq),
                            pdk.at(ko),
                            (d, 1),
                            false,
                            tmp.as_ptr(),
                            (1, lk),
                            qv[qo..].as_ptr(),
                            (d, 1),
                            self.scale,
                        );
                    }
                });
            });
        }
        let dev = q.device();
        let wrap = |t: &Tensor, v: Vec<f32>| -> candle_core::Result<Option<Tensor>> {
            if t.track_op() {
                Ok(Some(Tensor::from_vec(v, t.shape(), dev)?))
            } else {
                Ok(None)
            }
        };
        Ok((wrap(q, dq)?, wrap(k, dk)?, wrap(v, dv)?))
    }
}

/// Multi-head attention of (B, L_q, d) queries over (B, L_k, d) keys and values, heads
/// the d / `heads` column blocks: per head `A = softmax(q kᵀ / sqrt(d_h) + key_bias)`,
/// times the dropout `mask` ((B, H, L_q, L_k) values, 0 or 1 / (1 − p)), then `A v`,
/// the heads side by side in the result's columns. `key_bias`: (B, L_k) values added to
/// every query's scores. CPU f32 only (callers check [`applies`]); differentiable in
/// `q`, `k` and `v`.
pub(crate) fn multihead_attention(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    heads: usize,
    key_bias: Option<Vec<f32>>,
    mask: Option<Vec<f32>>,
) -> candle_core::Result<Tensor> {
    if !applies(q) {
        candle_core::bail!("the fused attention runs on the CPU in f32");
    }
    let d = q.dim(2)?;
    if heads == 0 || d % heads != 0 {
        candle_core::bail!("attention: {heads} heads for width {d}");
    }
    let op = Attention {
        heads,
        scale: (1.0 / ((d / heads) as f64).sqrt()) as f32,
        key_bias,
        mask,
    };
    q.contiguous()?
        .apply_op3(&k.contiguous()?, &v.contiguous()?, op)
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Tensor, Var, D};

    use super::super::testing::{max_diff, seeded, weighted_sum_grads};
    use super::*;

    /// The attention from Candle's stock ops: heads split by reshape + transpose,
    /// batched matmuls, Candle's softmax, the mask as a product.
    fn stock(
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        heads: usize,
        key_bias: Option<&Tensor>,
        mask: Option<&Tensor>,
    ) -> Tensor {
        let (b, lq, d) = q.dims3().unwrap();
        let lk = k.dim(1).unwrap();
        let dh = d / heads;
        let split = |x: &Tensor, l: usize| {
            x.reshape((b, l, heads, dh))
                .unwrap()
                .transpose(1, 2)
                .unwrap()
                .contiguous()
                .unwrap()
        };
        let (qh, kh, vh) = (split(q, lq), split(k, lk), split(v, lk));
        let scores = (qh.matmul(&kh.t().unwrap()).unwrap() * (1.0 / (dh as f64).sqrt())).unwrap();
        let scores = match key_bias {
            Some(kb) => scores
                .broadcast_add(&kb.reshape((b, 1, 1, lk)).unwrap())
                .unwrap(),
            None => scores,
        };
        let attn = candle_nn::ops::softmax(&scores, D::Minus1).unwrap();
        let attn = match mask {
            Some(m) => (attn * m).unwrap(),
            None => attn,
        };
        attn.matmul(&vh)
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .reshape((b, lq, d))
            .unwrap()
    }

    /// Forward and the three gradients against the stock composition: self- and
    /// cross-attention shapes, with and without key bias and dropout mask.
    #[test]
    fn fused_attention_and_its_gradients_match_candle() {
        // (batch, L_q, L_k, d, heads, key bias, mask)
        let cases = [
            (2, 7, 7, 12, 3, false, false),
            (2, 5, 9, 8, 2, true, true),
            (1, 11, 4, 16, 4, false, true),
            (3, 6, 6, 6, 1, true, false),
        ];
        for (i, &(b, lq, lk, d, heads, with_bias, with_mask)) in cases.iter().enumerate() {
            let s = i as u64 * 10;
            let q = Var::from_tensor(&(seeded(&[b, lq, d], s + 1) * 2.0).unwrap()).unwrap();
            let k = Var::from_tensor(&(seeded(&[b, lk, d], s + 2) * 2.0).unwrap()).unwrap();
            let v = Var::from_tensor(&seeded(&[b, lk, d], s + 3)).unwrap();
            // Padded keys (−1e9) at the end of every other batch item, as the CVAE has.
            let bias: Vec<f32> = (0..b * lk)
                .map(|j| {
                    if (j / lk) % 2 == 1 && j % lk >= lk - 2 {
                        -1e9
                    } else {
                        0.0
                    }
                })
                .collect();
            let bias_t = Tensor::from_vec(bias.clone(), (b, lk), &Device::Cpu).unwrap();
            let n = b * heads * lq * lk;
            let mask: Vec<f32> = (0..n)
                .map(|j| if (j * 7919) % 10 < 2 { 0.0 } else { 1.25 })
                .collect();
            let mask_t = Tensor::from_vec(mask.clone(), (b, heads, lq, lk), &Device::Cpu).unwrap();
            let fast = multihead_attention(
                &q,
                &k,
                &v,
                heads,
                with_bias.then(|| bias.clone()),
                with_mask.then(|| mask.clone()),
            )
            .unwrap();
            let reference = stock(
                &q,
                &k,
                &v,
                heads,
                with_bias.then_some(&bias_t),
                with_mask.then_some(&mask_t),
            );
            assert!(max_diff(&fast, &reference) < 1e-5, "case {i} forward");
            let up = seeded(&[b, lq, d], s + 4);
            let gf = weighted_sum_grads(&fast, &up);
            let gs = weighted_sum_grads(&reference, &up);
            for (name, t) in [("q", &q), ("k", &k), ("v", &v)] {
                let (a, e) = (gf.get(t).unwrap(), gs.get(t).unwrap());
                assert!(max_diff(a, e) < 1e-4, "case {i} {name} gradient");
            }
        }
    }

    /// Untracked inputs get no gradient; two runs give the same bits; bad shapes are
    /// errors.
    #[test]
    fn fused_attention_is_deterministic_and_checks_its_inputs() {
        let q = Var::from_tensor(&seeded(&[2, 40, 32], 1)).unwrap();
        let kv = seeded(&[2, 50, 32], 2);
        let run = || {
            let y = multihead_attention(&q, &kv, &kv, 4, None, None).unwrap();
            let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
            assert!(g.get(&kv).is_none());
            let bits = |t: &Tensor| -> Vec<u32> {
                t.flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap()
                    .iter()
                    .map(|v| v.to_bits())
                    .collect()
            };
            (bits(&y), bits(g.get(&q).unwrap()))
        };
        assert_eq!(run(), run());
        assert!(multihead_attention(&q, &kv, &kv, 5, None, None).is_err());
        let short = seeded(&[2, 50, 16], 3);
        assert!(multihead_attention(&q, &short, &short, 4, None, None).is_err());
        assert!(multihead_attention(&q, &kv, &kv, 4, Some(vec![0.0; 3]), None).is_err());
        let half = q.to_dtype(DType::F16).unwrap();
        assert!(multihead_attention(&half, &kv, &kv, 4, None, None).is_err());
    }
}
