//! Winograd F(m×m, 3×3) convolution (m = 2 or 4) for the 3x3, stride-1, padding-1
//! convolutions of ResNet's basic blocks: the forward pass of [`super::ConvBiasAct`],
//! the input gradient of its backward ([`conv_input_grad`]) and its kernel gradient
//! ([`conv_weight_grad`]) where it pays ([`tile_for`]).
//!
//! Each output tile of m×m pixels is `Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A` of its (m+2)² input
//! patch `d` and the 3x3 kernel `g` (Lavin and Gray, "Fast algorithms for convolutional
//! neural networks", 2016). Over channels the element-wise products become α² = (m+2)²
//! independent matrix products, one per position ξ of the transformed tile:
//! `M_ξ (C_out, T) = U_ξ (C_out, C) · V_ξ (C, T)` for the T tiles of the batch. A direct
//! (im2col) convolution does 9·C·C_out multiply-adds per output pixel; this one does
//! α²/m² · C·C_out, 16/4 = 4 (2.25x fewer) for F(2x2) and 36/16 = 2.25 (4x fewer) for
//! F(4x4), plus the transforms (O(C + C_out) per pixel).
//!
//! Three passes: the input transform (one task per input channel, each writing its own
//! rows of every V_ξ), α² single-threaded gemms (one task per ξ), the output transform
//! with the bias, the folded batch norm's scale and the ReLU (one task per output plane).
//! Every element is written by one task in a fixed order, so results do not depend on
//! the thread count. The transforms are separable and run along whole rows: the input
//! rows are split into their m phases (columns `u·m + r`) so that the horizontal
//! transform reads and writes contiguous runs of tiles.
//!
//! The kernel's transform U (α² values per 3x3 kernel, 16/9 or 4x the kernel) is kept
//! in a [`WinogradFilters`] cache next to the kernel, with a copy of the kernel it was
//! made from: it is reused while the kernel's bits are unchanged (an inference) and
//! remade when they changed (a training step, a checkpoint load), in the buffers of
//! the last one when nothing else holds it. The input gradient's transform (of the
//! flipped kernel) is kept the same way in the cache's second slot.

use std::cell::Cell;
use std::sync::{Arc, Mutex, OnceLock};

use gemm::Parallelism;
use rayon::prelude::*;

use super::{gemm_block, rows_per_task, with_buffer, Epilogue, Geom, Scratch, Shared};

/// The three matrices of F(M, 3) with A = M + 2 (points 0, ±1, ±2 for M = 4, 0, ±1
/// for M = 2, and ∞).
struct Transforms<const M: usize, const A: usize> {
    /// Input transform Bᵀ (A, A).
    bt: [[f32; A]; A],
    /// Kernel transform G (A, 3).
    g: [[f32; 3]; A],
    /// Output transform Aᵀ (M, A).
    at: [[f32; A]; M],
}

/// A tile size's matrices as a type, so that the transforms see them as constants
/// (their zeros and ones then drop out of the compiled loops).
trait Tile<const M: usize, const A: usize> {
    const T: Transforms<M, A>;
}

/// F(2x2, 3x3).
struct TileF2;
impl Tile<2, 4> for TileF2 {
    const T: Transforms<2, 4> = F2;
}

/// F(4x4, 3x3).
struct TileF4;
impl Tile<4, 6> for TileF4 {
    const T: Transforms<4, 6> = F4;
}

/// F(2x2, 3x3).
const F2: Transforms<2, 4> = Transforms {
    bt: [
        [1.0, 0.0, -1.0, 0.0],
        [0.0, 1.0, 1.0, 0.0],
        [0.0, -1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0, -1.0],
    ],
    g: [
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.0, 0.0, 1.0],
    ],
    at: [[1.0, 1.0, 1.0, 0.0], [0.0, 1.0, -1.0, -1.0]],
};

/// F(4x4, 3x3).
const F4: Transforms<4, 6> = Transforms {
    bt: [
        [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
        [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
        [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
        [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
        [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
        [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
    ],
    g: [
        [1.0 / 4.0, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ],
    at: [
        [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
        [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
        [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
        [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
    ],
};

/// Which Winograd convolutions run: none, or F(m×m) for the convolutions large enough
/// ([`pays`]), or (tests) F(m×m) for every 3x3 stride-1 padding-1 one.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Mode {
    /// im2col + gemm everywhere.
    Off,
    /// F(m×m, 3×3) where [`pays`] says so.
    Auto(usize),
    /// F(m×m, 3×3) for every eligible shape (tests).
    #[cfg(test)]
    Always(usize),
}

/// The tile size used unless `NTI_WINOGRAD` says otherwise.
const DEFAULT_TILE: usize = 4;

/// The process's mode from the environment, read once: `NTI_WINOGRAD=0` turns the
/// Winograd convolutions off (im2col + gemm everywhere, the results of the code before
/// them), `2` or `4` picks F(2x2) or F(4x4); unset or anything else, the default
/// (F(4x4) where it pays).
fn env_mode() -> Mode {
    static MODE: OnceLock<Mode> = OnceLock::new();
    *MODE.get_or_init(|| match std::env::var("NTI_WINOGRAD").as_deref() {
        Ok("0") => Mode::Off,
        Ok("2") => Mode::Auto(2),
        Ok("4") => Mode::Auto(4),
        _ => Mode::Auto(DEFAULT_TILE),
    })
}

#[cfg(test)]
thread_local! {
    /// Test override of [`env_mode`] for this thread (and the steps it hands to the
    /// pool: `super::carry_winograd_mode`).
    pub(super) static TEST_MODE: Cell<Option<Mode>> = const { Cell::new(None) };
}

/// Runs `f` with the Winograd mode at `mode` on this thread (tests).
#[cfg(test)]
pub(crate) fn with_mode<R>(mode: Mode, f: impl FnOnce() -> R) -> R {
    super::with_flag(&TEST_MODE, Some(mode), f)
}

fn mode() -> Mode {
    #[cfg(test)]
    if let Some(m) = TEST_MODE.get() {
        return m;
    }
    env_mode()
}

/// Whether F(m×m) beats im2col + gemm for this convolution on the development machine
/// (timed per layer shape, `winograd_timings` below; docs/performance.md): enough work
/// per image for the transforms' passes and the α² gemms to pay. Measured, F(4x4)
/// against im2col: 64 channels at 120x160, 20 ms against 37; 512 at 15x20, 15 against
/// 23; at C·C_out·H·W = 4.9 M (32 at 60x80, 16 at 120x160, 64 at 30x40) 5 to 20 %
/// faster; at 0.3 M (32 at 15x20, 16 at 30x40, 8 at 60x80) up to 1.8x slower.
fn pays(g: &Geom) -> bool {
    g.c >= MIN_CHANNELS && g.co >= MIN_CHANNELS && g.c * g.co * g.h * g.w >= MIN_WORK
}

/// Fewest input and output channels for a Winograd convolution ([`pays`]).
const MIN_CHANNELS: usize = 16;

/// Least C·C_out·H·W (a ninth of the direct convolution's multiply-adds per image) for
/// a Winograd convolution ([`pays`]).
const MIN_WORK: usize = 1 << 22;

/// The tile size m of the Winograd convolution that computes `g`'s forward pass, or
/// `None` for im2col + gemm: 3x3, stride 1, padding 1 only, per [`mode`].
pub(super) fn tile_for(g: &Geom) -> Option<usize> {
    if g.k != 3 || g.stride != 1 || g.pad != 1 || g.h == 0 || g.w == 0 {
        return None;
    }
    match mode() {
        Mode::Off => None,
        Mode::Auto(m) => pays(g).then_some(m),
        #[cfg(test)]
        Mode::Always(m) => Some(m),
    }
}

/// A kernel's Winograd transform U, laid out (C_out, α², C): row `o` of U_ξ starts at
/// `(o·α² + ξ)·C`.
pub(crate) struct Filter {
    m: usize,
    co: usize,
    ci: usize,
    /// The kernel it was made from (cached filters only; empty otherwise): for the
    /// input gradient's flipped kernel, the kernel before flipping.
    source: Vec<f32>,
    u: Vec<f32>,
    /// How many times a cache refilled this transform in place (for the tests).
    refills: usize,
}

/// A cache of one kernel's transforms: see the module's documentation. Two slots: the
/// forward pass's (the kernel's) and the input gradient's (the kernel flipped, its
/// channels swapped: [`conv_input_grad`]).
#[derive(Default)]
pub(crate) struct WinogradFilters {
    forward: Mutex<Option<Arc<Filter>>>,
    input_grad: Mutex<Option<Arc<Filter>>>,
}

impl WinogradFilters {
    /// An empty cache.
    pub(crate) fn new() -> Self {
        Self::default()
    }
}

/// The bytes of an f32 slice (compared with `memcmp`; `==` on f32 would miss a NaN
/// that stayed a NaN and equate 0.0 with −0.0).
fn bytes(v: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding and every byte pattern is a valid u8; the length is
    // the slice's size in bytes.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), std::mem::size_of_val(v)) }
}

/// Which kernel a [`Filter`] transforms: the kernel itself (the forward pass) or the
/// kernel flipped in both axes with its channels swapped (the input gradient).
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Orientation {
    Forward,
    Flipped,
}

/// The transform of kernel `w` (C_out, C, 3, 3) for F(m×m): from `cache` if it holds
/// one made from the same bits, else made now (and stored in `cache`).
pub(super) fn filter(
    cache: Option<&WinogradFilters>,
    w: &[f32],
    g: &Geom,
    m: usize,
) -> Arc<Filter> {
    cached_filter(cache.map(|c| &c.forward), w, g, m, Orientation::Forward)
}

/// The transform of `w` (C_out, C, 3, 3) in `orientation` from the cache `slot` when
/// it was made from the same bits of `w`; else made now and stored there. A held
/// transform that nothing else uses (between training steps, after the optimiser
/// changed the kernel) is refilled in place: its buffers are reused, so a training
/// step does not allocate (and fault in) the backbone's transforms afresh.
fn cached_filter(
    slot: Option<&Mutex<Option<Arc<Filter>>>>,
    w: &[f32],
    g: &Geom,
    m: usize,
    orientation: Orientation,
) -> Arc<Filter> {
    let m = if m == 2 { 2 } else { 4 };
    let (co, ci) = match orientation {
        Orientation::Forward => (g.co, g.c),
        Orientation::Flipped => (g.c, g.co),
    };
    let fresh = |keep_source| {
        let mut f = Filter {
            m,
            co,
            ci,
            source: Vec::new(),
            u: Vec::new(),
            refills: 0,
        };
        fill_filter(&mut f, w, orientation, keep_source);
        f
    };
    let Some(slot) = slot else {
        return Arc::new(fresh(false));
    };
    // Taken out of the slot for the check, so that the `Arc` is unique (refillable)
    // unless a call on another thread is still using it.
    let held = slot.lock().unwrap_or_else(|e| e.into_inner()).take();
    let f = match held {
        Some(f) if f.m == m && f.co == co && f.ci == ci && bytes(&f.source) == bytes(w) => f,
        Some(mut f) => {
            if let Some(inner) = Arc::get_mut(&mut f) {
                inner.refills += 1;
                inner.m = m;
                inner.co = co;
                inner.ci = ci;
                fill_filter(inner, w, orientation, true);
                f
            } else {
                Arc::new(fresh(true))
            }
        }
        None => Arc::new(fresh(true)),
    };
    put_back(slot, &f);
    f
}

/// `f.u` ← the transform of `w` in `orientation` and, when `keep_source`,
/// `f.source` ← `w` (both resized to fit, in their buffers), for the tile size and
/// channel counts `f` says.
fn fill_filter(f: &mut Filter, w: &[f32], orientation: Orientation, keep_source: bool) {
    if keep_source {
        f.source.clear();
        f.source.extend_from_slice(w);
    }
    let flipped = orientation == Orientation::Flipped;
    match f.m {
        2 => transform_filter::<2, 4, TileF2>(w, f.co, f.ci, flipped, &mut f.u),
        _ => transform_filter::<4, 6, TileF4>(w, f.co, f.ci, flipped, &mut f.u),
    }
}

/// Stores `f` in `slot` unless a call on another thread stored one meanwhile (either
/// is correct; the first one stays).
fn put_back(slot: &Mutex<Option<Arc<Filter>>>, f: &Arc<Filter>) {
    let mut held = slot.lock().unwrap_or_else(|e| e.into_inner());
    if held.is_none() {
        *held = Some(Arc::clone(f));
    }
}

/// U = G g Gᵀ of every (output, input) channel pair, laid out as [`Filter`] says, into
/// `u` (resized to fit; every value written); one task per output channel, along
/// whole runs of input channels (the kernel's 9 taps first gathered into 9 rows of
/// C values). With `flipped`, of the kernel `g'[o][c] = flip(w[c][o])` (C_out here is
/// `w`'s C).
fn transform_filter<const M: usize, const A: usize, T: Tile<M, A>>(
    w: &[f32],
    co: usize,
    ci: usize,
    flipped: bool,
    u: &mut Vec<f32>,
) {
    u.resize(co * A * A * ci, 0.0);
    if ci == 0 {
        return;
    }
    u.par_chunks_mut(A * A * ci)
        .enumerate()
        .with_min_len(rows_per_task(A * A * ci))
        .for_each(|(o, uo)| {
            // k[e][c] = tap e = ky·3 + kx of kernel (o, c).
            let mut k = vec![0f32; 9 * ci];
            for c in 0..ci {
                if flipped {
                    let src = &w[(c * co + o) * 9..][..9];
                    for e in 0..9 {
                        k[e * ci + c] = src[8 - e];
                    }
                } else {
                    let src = &w[(o * ci + c) * 9..][..9];
                    for e in 0..9 {
                        k[e * ci + c] = src[e];
                    }
                }
            }
            // gg[i][kx] = Σ_ky G[i][ky] k[ky][kx] (α·3 rows), then
            // U[i][j] = Σ_kx G[j][kx] gg[i][kx].
            let mut gg = vec![0f32; A * 3 * ci];
            for kx in 0..3 {
                let src: [&[f32]; 3] = std::array::from_fn(|ky| &k[(ky * 3 + kx) * ci..][..ci]);
                let mut dst = gg.chunks_mut(ci).skip(kx).step_by(3);
                let dst: [&mut [f32]; A] = std::array::from_fn(|_| dst.next().unwrap());
                transform_rows(&T::T.g, src, dst);
            }
            for i in 0..A {
                let src: [&[f32]; 3] = std::array::from_fn(|kx| &gg[(i * 3 + kx) * ci..][..ci]);
                let mut dst = uo[i * A * ci..][..A * ci].chunks_mut(ci);
                let dst: [&mut [f32]; A] = std::array::from_fn(|_| dst.next().unwrap());
                transform_rows(&T::T.g, src, dst);
            }
        });
}

thread_local! {
    /// The transformed input V (C, α², T), kept across calls.
    static V_SCRATCH: Scratch = const { Cell::new(Vec::new()) };
    /// The products M (C_out, α², T), kept across calls.
    static M_SCRATCH: Scratch = const { Cell::new(Vec::new()) };
}

/// `out` (B, C_out, H, W) of the 3x3 stride-1 padding-1 convolution of `x` (B, C, H,
/// W) with the kernel `f` was made from, each output plane passed through `epi`.
pub(super) fn conv(g: &Geom, f: &Filter, x: &[f32], out: &mut [f32], epi: &Epilogue) {
    debug_assert!(f.co == g.co && f.ci == g.c);
    match f.m {
        2 => conv_with::<2, 4, TileF2>(g, f, x, out, epi),
        _ => conv_with::<4, 6, TileF4>(g, f, x, out, epi),
    }
}

/// The input gradient (B, C, H, W) of the 3x3 stride-1 padding-1 convolution `g` of
/// kernel `w` (C_out, C, 3, 3) from its output gradient `grad` (B, C_out, H, W), into
/// `out`: itself such a convolution, of `grad` with the kernel flipped in both axes
/// and its channels swapped, `w'[c][o][2 − ky][2 − kx] = w[o][c][ky][kx]`, whose
/// transform is kept in `cache`'s second slot when given (made from `w`'s bits at the
/// first backward pass after each change of the kernel, in the buffers of the last).
pub(super) fn conv_input_grad(
    cache: Option<&WinogradFilters>,
    g: &Geom,
    m: usize,
    grad: &[f32],
    w: &[f32],
    out: &mut [f32],
) {
    let gt = Geom {
        c: g.co,
        co: g.c,
        ..*g
    };
    let filter = cached_filter(cache.map(|c| &c.input_grad), w, g, m, Orientation::Flipped);
    let zeros = vec![0f32; g.c];
    let epi = Epilogue {
        scale: None,
        bias: &zeros,
        relu: false,
    };
    conv(&gt, &filter, grad, out, &epi);
}

/// Whether the kernel gradient of a Winograd convolution is itself computed in the
/// Winograd domain ([`conv_weight_grad`]); `NTI_WINOGRAD_WEIGHT_GRAD=0` keeps it on
/// im2col + gemm (the fourth pass's results), read once per process.
fn weight_grad_on() -> bool {
    #[cfg(test)]
    if let Some(on) = TEST_WEIGHT_GRAD.get() {
        return on;
    }
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var("NTI_WINOGRAD_WEIGHT_GRAD").as_deref() != Ok("0"))
}

#[cfg(test)]
thread_local! {
    /// Test override of [`weight_grad_on`] for this thread (and the steps it hands to
    /// the pool: `super::carry_stock`).
    pub(super) static TEST_WEIGHT_GRAD: Cell<Option<bool>> = const { Cell::new(None) };
}

/// Runs `f` with the Winograd kernel gradient on or off on this thread (tests).
#[cfg(test)]
pub(crate) fn with_weight_grad<R>(on: bool, f: impl FnOnce() -> R) -> R {
    super::with_flag(&TEST_WEIGHT_GRAD, Some(on), f)
}

/// The tile size of the Winograd kernel gradient of convolution `g`, or `None` for
/// im2col + gemm: where its forward pass is a Winograd one ([`tile_for`]), the switch
/// ([`weight_grad_on`]) is on and, in the default mode, the convolution is at least
/// [`MIN_WEIGHT_GRAD_WORK`] large.
pub(super) fn weight_grad_tile_for(g: &Geom) -> Option<usize> {
    let large = g.c * g.co * g.h * g.w >= MIN_WEIGHT_GRAD_WORK;
    match mode() {
        Mode::Auto(_) if !large => None,
        _ => tile_for(g).filter(|_| weight_grad_on()),
    }
}

/// Least C·C_out·H·W for a Winograd kernel gradient (in the default mode). Timed per
/// shape at batch 2 (`winograd_timings`, load 3, relative only), F(4x4) against im2col:
/// 64 channels at 120x160 34 ms against 58, 128 at 60x80 21 against 41, 256 at 30x40
/// 20 against 36, 512 at 15x20 31 against 39 (the paper backbone's shapes, all 79 M);
/// at 4.9 M (32 channels at 60x80, 64 at 30x40) 10 to 20 % slower, at 16 channels at
/// 120x160 (also 4.9 M) 8 % faster. So four times the forward's [`MIN_WORK`].
const MIN_WEIGHT_GRAD_WORK: usize = 1 << 24;

thread_local! {
    /// The kernel gradient's transform dU (C_out, α², C), kept across calls.
    static DU_SCRATCH: Scratch = const { Cell::new(Vec::new()) };
}

/// The kernel gradient (C_out, C, 3, 3) of the 3x3 stride-1 padding-1 convolution `g`
/// of input `x` (B, C, H, W), from its output gradient `grad` (B, C_out, H, W), into
/// `out`, in the Winograd domain of F(m×m): with V = Bᵀ d B of the input tiles (as
/// forward) and dM = A dY Aᵀ of the output gradient's m×m tiles (zeros beyond the
/// image), the transform's gradient is dU_ξ (C_out, C) = dM_ξ (C_out, T) · V_ξᵀ (T, C)
/// for each of the α² positions ξ, summed over all tiles of the batch, and the
/// kernel's gradient Gᵀ dU G (the adjoint of U = G g Gᵀ). The products do α²/m² · C ·
/// C_out multiply-adds per pixel instead of im2col's 9 · C · C_out.
pub(super) fn conv_weight_grad(g: &Geom, m: usize, x: &[f32], grad: &[f32], out: &mut [f32]) {
    match m {
        2 => weight_grad_with::<2, 4, TileF2>(g, x, grad, out),
        _ => weight_grad_with::<4, 6, TileF4>(g, x, grad, out),
    }
}

fn weight_grad_with<const M: usize, const A: usize, T: Tile<M, A>>(
    g: &Geom,
    x: &[f32],
    grad: &[f32],
    out: &mut [f32],
) {
    let (_, _, tt) = tiles::<M>(g);
    let nt = g.b * tt;
    with_buffer(&V_SCRATCH, g.c * A * A * nt, |v| {
        transform_input::<M, A, T>(g, x, v);
        with_buffer(&M_SCRATCH, g.co * A * A * nt, |dm| {
            transform_output_grad::<M, A, T>(g, grad, dm);
            with_buffer(&DU_SCRATCH, g.co * A * A * g.c, |du| {
                let (dp, mp, vp) = (
                    Shared(du.as_mut_ptr()),
                    Shared(dm.as_ptr()),
                    Shared(v.as_ptr()),
                );
                (0..A * A).into_par_iter().for_each(|xi| {
                    let (dp, mp, vp) = (dp.get(), mp.get(), vp.get());
                    // dU_ξᵀ (C, C_out) = V_ξ (C, T) · dM_ξ (T, C_out): both operands
                    // are read along their contiguous runs (V_ξ's rows of T, dM_ξ's
                    // rows of C_out), which gemm packs fast (dM laid out (C_out, α², T)
                    // would give two operands contiguous along T, which it must gather).
                    // SAFETY: V_ξ is the (C, T) matrix at offset ξ·T of rows of α²·T
                    // values inside `v`, dM_ξ and dU_ξᵀ the (T, C_out) and (C, C_out)
                    // blocks at offsets ξ·T·C_out and ξ·C·C_out of `dm` and `du`; task
                    // ξ writes only its block of `du`, which no other task touches; the
                    // buffers outlive the loop.
                    unsafe {
                        gemm_block(
                            (g.c, g.co, nt),
                            dp.add(xi * g.c * g.co),
                            g.co,
                            false,
                            vp.add(xi * nt),
                            (A * A * nt, 1),
                            mp.add(xi * nt * g.co),
                            (g.co, 1),
                            Parallelism::None,
                        )
                    }
                });
                filter_adjoint::<M, A, T>(du, g.c, g.co, out);
            });
        });
    });
}

/// dM = A dY Aᵀ (α×α) of every m×m tile dY of the output gradient (zeros beyond the
/// image's right and bottom edges), into `dm` (α², T, C_out) with tile index
/// `t = b·TT + ty·TW + tx`: the adjoint of [`transform_output`]'s Y = Aᵀ M A. One
/// task per row of tiles of an image (its rows t of every dM_ξ, all channels).
fn transform_output_grad<const M: usize, const A: usize, T: Tile<M, A>>(
    g: &Geom,
    grad: &[f32],
    dm: &mut [f32],
) {
    let (th, tw, tt) = tiles::<M>(g);
    let nt = g.b * tt;
    let a = transpose(&T::T.at);
    let co = g.co;
    let dmp = Shared(dm.as_mut_ptr());
    (0..g.b * th)
        .into_par_iter()
        .with_min_len(rows_per_task(co * M * g.w * A * A / (M * M)))
        .for_each(|row_index| {
            let (b, ty) = (row_index / th, row_index % th);
            let t0 = b * tt + ty * tw;
            // d[r][s·TW + tx] = dY[ty·M + r][tx·M + s] (the tile row split by column
            // phase), q[i][s·TW + tx] = Σ_r A[i][r] d[r] (the vertical transform),
            // z[i·α + j][tx] = Σ_s A[j][s] q[i][s·TW + tx] (the horizontal one).
            let mut d = vec![0f32; M * M * tw];
            let mut q = vec![0f32; A * M * tw];
            let mut z = vec![0f32; A * A * tw];
            for o in 0..co {
                let plane = &grad[(b * co + o) * g.h * g.w..][..g.h * g.w];
                for (r, dr) in d.chunks_mut(M * tw).enumerate() {
                    let y = ty * M + r;
                    if y >= g.h {
                        dr.fill(0.0);
                        continue;
                    }
                    let row = &plane[y * g.w..][..g.w];
                    for (s, phase) in dr.chunks_mut(tw).enumerate() {
                        for (tx, v) in phase.iter_mut().enumerate() {
                            *v = row.get(tx * M + s).copied().unwrap_or(0.0);
                        }
                    }
                }
                let src: [&[f32]; M] = std::array::from_fn(|r| &d[r * M * tw..][..M * tw]);
                let mut dst = q.chunks_mut(M * tw);
                let dst: [&mut [f32]; A] = std::array::from_fn(|_| dst.next().unwrap());
                transform_rows(&a, src, dst);
                for i in 0..A {
                    let qi = &q[i * M * tw..][..M * tw];
                    let src: [&[f32]; M] = std::array::from_fn(|s| &qi[s * tw..][..tw]);
                    let mut dst = z[i * A * tw..][..A * tw].chunks_mut(tw);
                    let dst: [&mut [f32]; A] = std::array::from_fn(|_| dst.next().unwrap());
                    transform_rows(&a, src, dst);
                }
                let dmp = dmp.get();
                for (xi, zx) in z.chunks(tw).enumerate() {
                    for (tx, &v) in zx.iter().enumerate() {
                        // SAFETY: element (ξ, t0 + tx, o) of the (α², T, C_out) buffer
                        // `dm`, inside it (ξ < α², t0 + tx < T, o < C_out); the tiles
                        // t0..t0 + TW are this task's alone; `dm` outlives the loop.
                        unsafe { *dmp.add((xi * nt + t0 + tx) * co + o) = v };
                    }
                }
            }
        });
}

/// The kernel gradient `out` (C_out, C, 3, 3) = Gᵀ dU G of each (output, input)
/// channel pair of `du` (α², C, C_out): the adjoint of U = G g Gᵀ. One task per run of
/// input channels, along whole rows of output channels.
fn filter_adjoint<const M: usize, const A: usize, T: Tile<M, A>>(
    du: &[f32],
    ci: usize,
    co: usize,
    out: &mut [f32],
) {
    let gt = transpose(&T::T.g);
    let outp = Shared(out.as_mut_ptr());
    (0..ci)
        .into_par_iter()
        .with_min_len(rows_per_task(A * A * co))
        .for_each(|c| {
            // t[l][j] = Σ_i G[i][l] dU[i][j] (3·α rows of C_out), then
            // z[l][k] = Σ_j t[l][j] G[j][k] (9 rows of C_out), scattered to (C_out, C, 3, 3).
            let mut t = vec![0f32; 3 * A * co];
            let mut z = vec![0f32; 9 * co];
            for j in 0..A {
                let src: [&[f32]; A] =
                    std::array::from_fn(|i| &du[((i * A + j) * ci + c) * co..][..co]);
                let mut dst = t.chunks_mut(co).skip(j).step_by(A);
                let dst: [&mut [f32]; 3] = std::array::from_fn(|_| dst.next().unwrap());
                transform_rows(&gt, src, dst);
            }
            for l in 0..3 {
                let src: [&[f32]; A] = std::array::from_fn(|j| &t[(l * A + j) * co..][..co]);
                let mut dst = z[l * 3 * co..][..3 * co].chunks_mut(co);
                let dst: [&mut [f32]; 3] = std::array::from_fn(|_| dst.next().unwrap());
                transform_rows(&gt, src, dst);
            }
            let outp = outp.get();
            for o in 0..co {
                for e in 0..9 {
                    // SAFETY: element (o, c, e) of the (C_out, C, 9) buffer `out`,
                    // inside it; input channel c is this task's alone; `out` outlives
                    // the loop.
                    unsafe { *outp.add((o * ci + c) * 9 + e) = z[e * co + o] };
                }
            }
        });
}

/// The transpose of an (R, C) matrix.
#[inline(always)]
fn transpose<const R: usize, const C: usize>(m: &[[f32; C]; R]) -> [[f32; R]; C] {
    std::array::from_fn(|j| std::array::from_fn(|i| m[i][j]))
}

/// Tiles per image row and column, and per image.
fn tiles<const M: usize>(g: &Geom) -> (usize, usize, usize) {
    let (th, tw) = (g.h.div_ceil(M), g.w.div_ceil(M));
    (th, tw, th * tw)
}

fn conv_with<const M: usize, const A: usize, T: Tile<M, A>>(
    g: &Geom,
    f: &Filter,
    x: &[f32],
    out: &mut [f32],
    epi: &Epilogue,
) {
    if let Some(rows) = block_rows::<M, A>(g) {
        return conv_in_blocks::<M, A, T>(g, f, x, out, epi, rows);
    }
    let (_, _, tt) = tiles::<M>(g);
    let nt = g.b * tt;
    with_buffer(&V_SCRATCH, g.c * A * A * nt, |v| {
        transform_input::<M, A, T>(g, x, v);
        with_buffer(&M_SCRATCH, g.co * A * A * nt, |prod| {
            let (pp, up, vp) = (
                Shared(prod.as_mut_ptr()),
                Shared(f.u.as_ptr()),
                Shared(v.as_ptr()),
            );
            (0..A * A).into_par_iter().for_each(|xi| {
                let (pp, up, vp) = (pp.get(), up.get(), vp.get());
                // SAFETY: U_ξ, V_ξ and M_ξ are the (C_out, C), (C, T) and (C_out, T)
                // matrices at offset ξ of rows of α²·C and α²·T values, inside `f.u`,
                // `v` and `prod`; task ξ writes only M_ξ's elements, which no other
                // task touches; the buffers outlive the loop.
                unsafe {
                    gemm_block(
                        (g.co, nt, g.c),
                        pp.add(xi * nt),
                        A * A * nt,
                        false,
                        up.add(xi * g.c),
                        (A * A * g.c, 1),
                        vp.add(xi * nt),
                        (A * A * nt, 1),
                        Parallelism::None,
                    )
                }
            });
            transform_output::<M, A, T>(g, prod, out, epi);
        });
    });
}

/// From this many values of the transformed input V (C·α²·T over the batch, 4 bytes
/// each) on, [`conv_in_blocks`] runs the convolution block by block of tile rows: the
/// paper preset's 64-channel layers at 120x160 (2.8 M values, 11 MB, and as many for M;
/// together with the activations more than the 32 MB L3 cache). The small preset's
/// convolutions never come near.
const BLOCKS_FROM: usize = 1 << 21;

/// The largest kernel transform U (C_out·α²·C values) for [`conv_in_blocks`]: every
/// block multiplies (and gemm packs) the whole of U again, which pays only while U
/// stays in cache (64 x 64 channels: 147 k values, 590 kB).
const BLOCK_FILTER_MAX: usize = 1 << 18;

/// At most this many values of V and M together per block of [`conv_in_blocks`] (2 MB,
/// a small part of the L3 cache): two tile rows of the 64-channel layers at 120x160
/// (1.5 MB). Timed (`winograd_block_timings`, 2 threads, load 7), blocks of one, two
/// and four tile rows took 0.6–0.7, 0.6–0.65 and 0.7–0.8 of the whole-batch passes'
/// time there; the 128-channel layers at 60x80 (whose V and M, 5.5 MB each, L3 holds)
/// gained nothing and stay whole ([`BLOCK_FILTER_MAX`]).
const BLOCK_VALUES: usize = 1 << 19;

/// `NTI_WINOGRAD_BLOCKS=0` (read once per process) turns the blocks of tile rows off:
/// whole-batch V and M as in the sixth pass.
fn blocks_on() -> bool {
    static ON: OnceLock<bool> = OnceLock::new();
    *ON.get_or_init(|| std::env::var("NTI_WINOGRAD_BLOCKS").as_deref() != Ok("0"))
}

#[cfg(test)]
thread_local! {
    /// Test override of the blocks of tile rows on this thread: `Some(0)` off, `Some(r)`
    /// blocks of r tile rows for every convolution (and the steps it hands to the pool:
    /// `super::carry_winograd_mode`).
    pub(super) static TEST_BLOCK_ROWS: Cell<Option<usize>> = const { Cell::new(None) };
}

/// Runs `f` with the blocks of tile rows at `rows` on this thread (tests): 0 off, else
/// blocks of `rows` tile rows for every Winograd convolution.
#[cfg(test)]
pub(crate) fn with_block_rows<R>(rows: usize, f: impl FnOnce() -> R) -> R {
    super::with_flag(&TEST_BLOCK_ROWS, Some(rows), f)
}

/// Tile rows per block of [`conv_in_blocks`] for `g`, or `None` for the whole-batch
/// passes (V below [`BLOCKS_FROM`], U above [`BLOCK_FILTER_MAX`], or switched off).
fn block_rows<const M: usize, const A: usize>(g: &Geom) -> Option<usize> {
    let (th, tw, tt) = tiles::<M>(g);
    #[cfg(test)]
    if let Some(r) = TEST_BLOCK_ROWS.get() {
        return (r > 0).then(|| r.min(th));
    }
    if !blocks_on() || g.c * A * A * g.b * tt < BLOCKS_FROM || g.co * A * A * g.c > BLOCK_FILTER_MAX
    {
        return None;
    }
    Some((BLOCK_VALUES / ((g.c + g.co) * A * A * tw).max(1)).clamp(1, th))
}

/// [`conv_with`] block by block of `rows` tile rows of one image: one rayon task per
/// block transforms its tiles of every input channel into a thread-local V (C, α², T_b),
/// runs the α² gemms single-threaded into a thread-local M (C_out, α², T_b) and
/// transforms them into its rows of every output plane, while V and M are still in
/// cache; no whole-batch V or M, no joins between the passes. Each tile's transforms
/// are the same arithmetic as in the whole-batch passes, and each gemm element sums
/// over the C channels in the same order whatever the number of columns (gemm 0.19
/// splits the depth by C alone, and not at all up to 512), so the results are the same
/// bits (tested).
fn conv_in_blocks<const M: usize, const A: usize, T: Tile<M, A>>(
    g: &Geom,
    f: &Filter,
    x: &[f32],
    out: &mut [f32],
    epi: &Epilogue,
    rows: usize,
) {
    let (th, tw, _) = tiles::<M>(g);
    let per_image = th.div_ceil(rows);
    let plane = g.h * g.w;
    assert!(out.len() >= g.b * g.co * plane && x.len() >= g.b * g.in_len());
    let op = Shared(out.as_mut_ptr());
    (0..g.b * per_image).into_par_iter().for_each(|bi| {
        let (b, k) = (bi / per_image, bi % per_image);
        let tys = k * rows..((k + 1) * rows).min(th);
        let nb = tys.len() * tw;
        with_buffer(&V_SCRATCH, g.c * A * A * nb, |v| {
            let mut bufs = InputBuffers::default();
            for (c, vc) in v.chunks_mut(A * A * nb).enumerate() {
                let src = &x[b * g.in_len() + c * plane..][..plane];
                input_tiles::<M, A, T>(g, src, tys.clone(), &mut bufs, vc, nb, 0);
            }
            with_buffer(&M_SCRATCH, g.co * A * A * nb, |prod| {
                for xi in 0..A * A {
                    // SAFETY: U_ξ, V_ξ and M_ξ are the (C_out, C), (C, T_b) and
                    // (C_out, T_b) matrices at offset ξ of rows of α²·C and α²·T_b
                    // values, inside `f.u`, `v` and `prod`, all owned by this task or
                    // only read.
                    unsafe {
                        gemm_block(
                            (g.co, nb, g.c),
                            prod.as_mut_ptr().add(xi * nb),
                            A * A * nb,
                            false,
                            f.u.as_ptr().add(xi * g.c),
                            (A * A * g.c, 1),
                            v.as_ptr().add(xi * nb),
                            (A * A * nb, 1),
                            Parallelism::None,
                        )
                    }
                }
                let (y0, y1) = (tys.start * M, (tys.end * M).min(g.h));
                let mut bufs = OutputBuffers::default();
                for o in 0..g.co {
                    // SAFETY: rows y0..y1 of output plane (b, o), inside `out`
                    // (asserted above); no other block writes them, and `out` outlives
                    // the loop.
                    let dst = unsafe {
                        std::slice::from_raw_parts_mut(
                            op.get().add((b * g.co + o) * plane + y0 * g.w),
                            (y1 - y0) * g.w,
                        )
                    };
                    let mo = &prod[o * A * A * nb..][..A * A * nb];
                    output_tiles::<M, A, T>(g, mo, nb, 0, tys.clone(), &mut bufs, dst, o, epi);
                }
            });
        });
    });
}

/// V = Bᵀ d B of every tile `d` of every channel, into `v` (C, α², T) with tile index
/// `b·TT + ty·TW + tx`; one task per channel (its rows of every V_ξ).
fn transform_input<const M: usize, const A: usize, T: Tile<M, A>>(
    g: &Geom,
    x: &[f32],
    v: &mut [f32],
) {
    let (th, _, tt) = tiles::<M>(g);
    let nt = g.b * tt;
    v.par_chunks_mut(A * A * nt)
        .enumerate()
        .with_min_len(rows_per_task(g.b * g.h * g.w * A * A / (M * M)))
        .for_each(|(c, vc)| {
            let mut bufs = InputBuffers::default();
            for b in 0..g.b {
                let plane = &x[b * g.in_len() + c * g.h * g.w..][..g.h * g.w];
                input_tiles::<M, A, T>(g, plane, 0..th, &mut bufs, vc, nt, b * tt);
            }
        });
}

/// The work buffers of [`input_tiles`], kept across its calls.
#[derive(Default)]
struct InputBuffers {
    d: Vec<f32>,
    padded: Vec<f32>,
    p: Vec<f32>,
}

/// V = Bᵀ d B of the tiles of tile rows `tys` of one input plane, into the α² rows
/// of `vc` (row ξ starts at ξ·`nt`), tile (ty, tx) at column `t0 + (ty − tys.start)·TW
/// + tx`. Each tile's values do not depend on which rows are transformed together.
fn input_tiles<const M: usize, const A: usize, T: Tile<M, A>>(
    g: &Geom,
    plane: &[f32],
    tys: std::ops::Range<usize>,
    bufs: &mut InputBuffers,
    vc: &mut [f32],
    nt: usize,
    t0: usize,
) {
    let (_, tw, _) = tiles::<M>(g);
    // The plane split by column phase: padded column x' = u·M + r (input column x' − 1)
    // is `d[(py·M + r)·ul + u]` for padded row py (input row py − 1, counted here from
    // the block's first, tys.start·M), u in 0..=TW. Tile tx reads x' = tx·M + k, k < A:
    // phase k % M at u = tx + k / M.
    let ul = tw + 1;
    let rows = tys.len() * M + 2;
    let y0 = tys.start * M;
    bufs.d.resize(rows * M * ul, 0.0);
    // The padding columns stay zero: only 1..=W is ever written.
    bufs.padded.resize(ul * M, 0.0);
    // p[i][r·ul + u] = Σ_k Bᵀ[i][k] d[ty·M + k] (the vertical transform).
    bufs.p.resize(A * M * ul, 0.0);
    let InputBuffers { d, padded, p } = bufs;
    for (ly, dr) in d[..rows * M * ul].chunks_mut(M * ul).enumerate() {
        let py = y0 + ly;
        if py == 0 || py > g.h {
            dr.fill(0.0);
            continue;
        }
        padded[1..=g.w].copy_from_slice(&plane[(py - 1) * g.w..][..g.w]);
        for (r, phase) in dr.chunks_mut(ul).enumerate() {
            for (u, o) in phase.iter_mut().enumerate() {
                *o = padded[u * M + r];
            }
        }
    }
    for (lt, _) in tys.enumerate() {
        let src = &d[lt * M * M * ul..][..A * M * ul];
        let src: [&[f32]; A] = std::array::from_fn(|k| &src[k * M * ul..][..M * ul]);
        let mut dst = p.chunks_mut(M * ul);
        let dst: [&mut [f32]; A] = std::array::from_fn(|_| dst.next().unwrap());
        transform_rows(&T::T.bt, src, dst);
        let t = t0 + lt * tw;
        for i in 0..A {
            let pi = &p[i * M * ul..][..M * ul];
            let src: [&[f32]; A] = std::array::from_fn(|k| &pi[(k % M) * ul + k / M..][..tw]);
            let mut dst = vc[i * A * nt..][..A * nt].chunks_mut(nt);
            let dst: [&mut [f32]; A] = std::array::from_fn(|_| &mut dst.next().unwrap()[t..t + tw]);
            transform_rows(&T::T.bt, src, dst);
        }
    }
}

/// `dst[o][e] = Σ_k coef[o][k] · src[k][e]` for every e of `dst[0]` (all as long or
/// longer), in blocks of 8 values held in registers; zero coefficients (constants once
/// inlined) drop out. Each output is summed in the order of k.
#[inline(always)]
fn transform_rows<const K: usize, const O: usize>(
    coef: &[[f32; K]; O],
    src: [&[f32]; K],
    mut dst: [&mut [f32]; O],
) {
    const L: usize = 8;
    let n = dst[0].len();
    assert!(src.iter().all(|s| s.len() >= n) && dst.iter().all(|d| d.len() >= n));
    #[inline(always)]
    fn block<const K: usize, const O: usize>(
        coef: &[[f32; K]; O],
        b: &[[f32; L]; K],
    ) -> [[f32; L]; O] {
        let mut out = [[0f32; L]; O];
        for (row, acc) in coef.iter().zip(out.iter_mut()) {
            for (&a, b) in row.iter().zip(b) {
                if a != 0.0 {
                    for (o, &v) in acc.iter_mut().zip(b) {
                        *o += a * v;
                    }
                }
            }
        }
        out
    }
    let full = n / L * L;
    for e in (0..full).step_by(L) {
        let b: [[f32; L]; K] =
            std::array::from_fn(|k| src[k][e..e + L].try_into().expect("8 values"));
        let out = block(coef, &b);
        for (d, o) in dst.iter_mut().zip(&out) {
            d[e..e + L].copy_from_slice(o);
        }
    }
    if full < n {
        let lanes = n - full;
        let b: [[f32; L]; K] = std::array::from_fn(|k| {
            let mut v = [0f32; L];
            v[..lanes].copy_from_slice(&src[k][full..n]);
            v
        });
        let out = block(coef, &b);
        for (d, o) in dst.iter_mut().zip(&out) {
            d[full..n].copy_from_slice(&o[..lanes]);
        }
    }
}

/// Y = Aᵀ M A of every tile, written into its output plane (cropped at the right and
/// bottom edges) and passed through the epilogue row by row; one task per (image,
/// output channel) plane.
fn transform_output<const M: usize, const A: usize, T: Tile<M, A>>(
    g: &Geom,
    prod: &[f32],
    out: &mut [f32],
    epi: &Epilogue,
) {
    let (th, _, tt) = tiles::<M>(g);
    let nt = g.b * tt;
    out.par_chunks_mut(g.h * g.w)
        .enumerate()
        .with_min_len(rows_per_task(g.h * g.w * A * A / (M * M)))
        .for_each(|(idx, plane)| {
            let (b, o) = (idx / g.co, idx % g.co);
            let mo = &prod[o * A * A * nt..][..A * A * nt];
            let mut bufs = OutputBuffers::default();
            output_tiles::<M, A, T>(g, mo, nt, b * tt, 0..th, &mut bufs, plane, o, epi);
        });
}

/// The work buffers of [`output_tiles`], kept across its calls.
#[derive(Default)]
struct OutputBuffers {
    q: Vec<f32>,
    z: Vec<f32>,
}

/// Y = Aᵀ M A of the tiles of tile rows `tys` of output channel `o` from the α² rows
/// of `mo` (row ξ starts at ξ·`nt`, tile (ty, tx) at column `t0 + (ty − tys.start)·TW +
/// tx`), written into `rows` (the plane's rows from tys.start·M on, cropped at the
/// right and bottom edges) and passed through the epilogue row by row.
#[allow(clippy::too_many_arguments)]
fn output_tiles<const M: usize, const A: usize, T: Tile<M, A>>(
    g: &Geom,
    mo: &[f32],
    nt: usize,
    t0: usize,
    tys: std::ops::Range<usize>,
    bufs: &mut OutputBuffers,
    rows: &mut [f32],
    o: usize,
    epi: &Epilogue,
) {
    let (_, tw, _) = tiles::<M>(g);
    // q[i][r·TW + tx] = Σ_j Aᵀ[r][j] M[(i, j)] (the horizontal transform), then
    // z[s][r·TW + tx] = Σ_i Aᵀ[s][i] q[i] (the vertical one).
    bufs.q.resize(A * M * tw, 0.0);
    bufs.z.resize(M * M * tw, 0.0);
    let OutputBuffers { q, z } = bufs;
    let y0 = tys.start * M;
    for (lt, ty) in tys.enumerate() {
        let t = t0 + lt * tw;
        for (i, qi) in q.chunks_mut(M * tw).enumerate() {
            let src: [&[f32]; A] = std::array::from_fn(|j| &mo[(i * A + j) * nt + t..][..tw]);
            let mut dst = qi.chunks_mut(tw);
            let dst: [&mut [f32]; M] = std::array::from_fn(|_| dst.next().unwrap());
            transform_rows(&T::T.at, src, dst);
        }
        let src: [&[f32]; A] = std::array::from_fn(|i| &q[i * M * tw..][..M * tw]);
        let mut dst = z.chunks_mut(M * tw);
        let dst: [&mut [f32]; M] = std::array::from_fn(|_| dst.next().unwrap());
        transform_rows(&T::T.at, src, dst);
        for (s, zs) in z.chunks(M * tw).enumerate() {
            let y = ty * M + s;
            if y >= g.h {
                break;
            }
            let row = &mut rows[(y - y0) * g.w..][..g.w];
            for (xo, v) in row.iter_mut().enumerate() {
                *v = zs[(xo % M) * tw + xo / M];
            }
            epi.apply(row, o);
        }
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Tensor, Var};

    use super::super::testing::{max_diff, max_value, seeded, weighted_sum_grads};
    use super::super::{conv2d_bias_act, conv2d_bn_act};
    use super::*;

    /// The largest |w| ⋆ |x| of the convolution: the scale of its rounding errors
    /// (every output is a sum of 9·C products bounded by it).
    fn abs_scale(x: &Tensor, w: &Tensor) -> f32 {
        let y = x
            .abs()
            .unwrap()
            .conv2d(&w.abs().unwrap(), 1, 1, 1, 1)
            .unwrap();
        y.flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
    }

    /// Relative tolerance (of [`abs_scale`]) of each tile size: F(2x2)'s transforms
    /// hold only 0, ±1/2 and ±1 and add at most 4 terms, a few roundings of f32 (6e-8)
    /// each; F(4x4)'s hold up to 8 and 1/24 and cancel (the points ±2), an error about
    /// ten times larger. Measured here (the test prints them): at most 1.2e-7 and 1.3e-6
    /// of the scale; the bounds leave 4x room.
    fn tolerance(m: usize) -> f32 {
        if m == 2 {
            5e-7
        } else {
            5e-6
        }
    }

    /// Odd and even sizes, one-pixel images, batches, channel counts not multiples of
    /// the gemm tiles; with and without bias, scale, ReLU.
    const CASES: [(usize, usize, usize, usize, usize); 7] = [
        (1, 3, 5, 7, 4),
        (2, 5, 9, 10, 6),
        (3, 8, 1, 1, 2),
        (1, 4, 2, 3, 5),
        (2, 16, 13, 17, 9),
        (1, 33, 8, 8, 35),
        (2, 7, 4, 12, 3),
    ];

    /// Against the im2col convolution and Candle's stock conv2d, F(2x2) and F(4x4),
    /// biased and batch-norm-folded, with and without ReLU.
    #[test]
    fn winograd_matches_im2col_and_candle_conv2d() {
        for (i, &(b, c, h, w, co)) in CASES.iter().enumerate() {
            let x = seeded(&[b, c, h, w], i as u64);
            let wt = (seeded(&[co, c, 3, 3], 50 + i as u64) * 0.3).unwrap();
            let bias = (seeded(&[co], 60 + i as u64) * 0.2).unwrap();
            let scale = (seeded(&[co], 70 + i as u64).abs().unwrap() + 0.5).unwrap();
            let s = abs_scale(&x, &wt);
            for relu in [false, true] {
                let stock = x.conv2d(&wt, 1, 1, 1, 1).unwrap();
                let stock_b = stock
                    .broadcast_add(&bias.reshape((1, co, 1, 1)).unwrap())
                    .unwrap();
                let stock_bn = stock
                    .broadcast_mul(&scale.reshape((1, co, 1, 1)).unwrap())
                    .unwrap()
                    .broadcast_add(&bias.reshape((1, co, 1, 1)).unwrap())
                    .unwrap();
                let (stock_b, stock_bn) = if relu {
                    (stock_b.relu().unwrap(), stock_bn.relu().unwrap())
                } else {
                    (stock_b, stock_bn)
                };
                let run = |mode| {
                    with_mode(mode, || {
                        (
                            conv2d_bias_act(&x, &wt, &bias, 1, 1, relu).unwrap(),
                            conv2d_bn_act(&x, &wt, &scale, &bias, 1, 1, relu, None).unwrap(),
                        )
                    })
                };
                let (im_b, im_bn) = run(Mode::Off);
                for m in [2, 4] {
                    let (wi_b, wi_bn) = run(Mode::Always(m));
                    let tol = tolerance(m) * s;
                    for (name, a, e) in [
                        ("im2col", &wi_b, &im_b),
                        ("im2col, folded", &wi_bn, &im_bn),
                        ("Candle", &wi_b, &stock_b),
                        ("Candle, folded", &wi_bn, &stock_bn),
                    ] {
                        let d = max_diff(a, e);
                        assert!(
                            d <= tol,
                            "case {i} F({m}) relu {relu} against {name}: {d} > {tol}"
                        );
                    }
                    println!(
                        "case {i} F({m}x{m}) relu {relu}: error / scale {:.1e}",
                        max_diff(&wi_bn, &stock_bn) / s
                    );
                }
            }
        }
    }

    /// The gradients with the Winograd convolutions (forward, input and kernel
    /// gradients) equal the im2col ones and Candle's (up to the ReLU mask at outputs
    /// that rounding moved across zero, none in these cases); |input gradient| ≤ about
    /// 3 here, so 1e-5 is a few times F(4x4)'s relative error; the kernel gradient sums
    /// 126 pixels, so its bound is [`tolerance`] of its scale (the largest Σ |up| |x|).
    #[test]
    fn gradients_through_a_winograd_forward_match_the_im2col_ones() {
        let x = Var::from_tensor(&seeded(&[2, 6, 7, 9], 1)).unwrap();
        let w = Var::from_tensor(&(seeded(&[5, 6, 3, 3], 2) * 0.3).unwrap()).unwrap();
        let b = Var::from_tensor(&(seeded(&[5], 3) * 0.2).unwrap()).unwrap();
        let up = seeded(&[2, 5, 7, 9], 4);
        let grads = |mode| {
            with_mode(mode, || {
                let y = conv2d_bias_act(&x, &w, &b, 1, 1, true).unwrap();
                weighted_sum_grads(&y, &up)
            })
        };
        let off = grads(Mode::Off);
        let op = super::super::ConvGradWeight {
            stride: 1,
            pad: 1,
            k: 3,
        };
        let kernel_scale = with_mode(Mode::Off, || {
            max_value(
                &x.abs()
                    .unwrap()
                    .apply_op2_no_bwd(&up.abs().unwrap(), &op)
                    .unwrap(),
            )
        });
        for m in [2, 4] {
            let on = grads(Mode::Always(m));
            for (name, v, tol) in [
                ("input", &x, 1e-5),
                ("kernel", &w, tolerance(m) * kernel_scale),
                ("bias", &b, 1e-5),
            ] {
                let d = max_diff(on.get(v).unwrap(), off.get(v).unwrap());
                assert!(
                    d < tol,
                    "F({m}) {name} gradient differs by {d} (bound {tol})"
                );
            }
            // The input gradient against Candle's own conv2d backward.
            let stock = with_mode(Mode::Off, || {
                let y = x.conv2d(&w, 1, 1, 1, 1).unwrap();
                let y = y
                    .broadcast_add(&b.reshape((1, 5, 1, 1)).unwrap())
                    .unwrap()
                    .relu()
                    .unwrap();
                weighted_sum_grads(&y, &up)
            });
            let d = max_diff(on.get(&x).unwrap(), stock.get(&x).unwrap());
            assert!(d < 1e-5, "F({m}) input gradient against Candle's: {d}");
        }
    }

    /// The kernel gradient in the Winograd domain against the im2col one and Candle's
    /// conv2d backward, F(2x2) and F(4x4), on the odd shapes of [`CASES`], relative to
    /// the scale of its rounding errors (the largest Σ |dy| |x| of a kernel element);
    /// with the switch off the im2col bits exactly.
    #[test]
    fn winograd_kernel_gradient_matches_im2col_and_candle() {
        let op = super::super::ConvGradWeight {
            stride: 1,
            pad: 1,
            k: 3,
        };
        let bits = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (i, &(b, c, h, w, co)) in CASES.iter().enumerate() {
            let x = seeded(&[b, c, h, w], i as u64);
            let dy = seeded(&[b, co, h, w], 80 + i as u64);
            let grad = |m: Mode, on: bool| {
                with_mode(m, || {
                    with_weight_grad(on, || x.apply_op2_no_bwd(&dy, &op).unwrap())
                })
            };
            let im = grad(Mode::Off, true);
            let s = with_mode(Mode::Off, || {
                max_value(
                    &x.abs()
                        .unwrap()
                        .apply_op2_no_bwd(&dy.abs().unwrap(), &op)
                        .unwrap(),
                )
            });
            let wv = Var::from_tensor(&seeded(&[co, c, 3, 3], 90 + i as u64)).unwrap();
            let stock = with_mode(Mode::Off, || {
                let y = x.conv2d(&wv, 1, 1, 1, 1).unwrap();
                weighted_sum_grads(&y, &dy).get(&wv).unwrap().clone()
            });
            assert!(
                max_diff(&im, &stock) <= 1e-6 * s,
                "case {i}: im2col against Candle"
            );
            for m in [2, 4] {
                let wi = grad(Mode::Always(m), true);
                let tol = tolerance(m) * s;
                for (name, e) in [("im2col", &im), ("Candle", &stock)] {
                    let d = max_diff(&wi, e);
                    assert!(d <= tol, "case {i} F({m}) against {name}: {d} > {tol}");
                }
                println!(
                    "case {i} F({m}x{m}) kernel gradient: error / scale {:.1e}",
                    max_diff(&wi, &stock) / s
                );
                assert_eq!(bits(&grad(Mode::Always(m), false)), bits(&im), "switch off");
            }
        }
    }

    /// The cache keeps a kernel's transform while its bits stay, and remakes it when
    /// they change (in place, as an optimiser step or a checkpoint load does): the
    /// results are always those of an uncached call, bit for bit.
    #[test]
    fn the_filter_cache_follows_changes_of_the_kernel() {
        let x = seeded(&[1, 4, 6, 5], 1);
        let w = Var::from_tensor(&seeded(&[3, 4, 3, 3], 2)).unwrap();
        let scale = (seeded(&[3], 3).abs().unwrap() + 0.5).unwrap();
        let shift = seeded(&[3], 4);
        let cache = Arc::new(WinogradFilters::new());
        let bits = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        with_mode(Mode::Always(4), || {
            let run = |c: Option<&Arc<WinogradFilters>>| {
                bits(&conv2d_bn_act(&x, &w, &scale, &shift, 1, 1, false, c).unwrap())
            };
            let held = |c: &WinogradFilters| c.forward.lock().unwrap().clone().unwrap();
            assert_eq!(run(Some(&cache)), run(None));
            let first = held(&cache);
            assert_eq!(run(Some(&cache)), run(None));
            assert!(
                Arc::ptr_eq(&first, &held(&cache)),
                "an unchanged kernel was transformed again"
            );
            w.set(&(w.as_tensor() * 0.5).unwrap()).unwrap();
            assert_eq!(run(Some(&cache)), run(None));
            assert!(
                !Arc::ptr_eq(&first, &held(&cache)),
                "a changed kernel kept its old transform"
            );
            // Another tile size is another transform.
            with_mode(Mode::Always(2), || assert_eq!(run(Some(&cache)), run(None)));
            assert_eq!(held(&cache).m, 2);
        });
    }

    /// A transform that nothing else holds is refilled in place when the kernel changes
    /// (as between training steps), and the input gradient's transform of the flipped
    /// kernel is kept in the second slot: forward and both gradients equal those of
    /// uncached calls, bit for bit, after every change.
    #[test]
    fn the_cache_refills_in_place_and_keeps_the_input_gradients_transform() {
        let x = Var::from_tensor(&seeded(&[2, 5, 7, 6], 1)).unwrap();
        let w = Var::from_tensor(&seeded(&[4, 5, 3, 3], 2)).unwrap();
        let scale = (seeded(&[4], 3).abs().unwrap() + 0.5).unwrap();
        let shift = seeded(&[4], 4);
        let up = seeded(&[2, 4, 7, 6], 5);
        let cache = Arc::new(WinogradFilters::new());
        let bits = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let held = |s: &Mutex<Option<Arc<Filter>>>| s.lock().unwrap().clone().unwrap();
        with_mode(Mode::Always(4), || {
            let run = |c: Option<&Arc<WinogradFilters>>| {
                let y = conv2d_bn_act(&x, &w, &scale, &shift, 1, 1, true, c).unwrap();
                let g = weighted_sum_grads(&y, &up);
                [bits(&y), bits(g.get(&x).unwrap()), bits(g.get(&w).unwrap())]
            };
            assert_eq!(run(Some(&cache)), run(None));
            for step in 0..3 {
                w.set(&((w.as_tensor() * 0.7).unwrap() + 0.01).unwrap())
                    .unwrap();
                assert_eq!(run(Some(&cache)), run(None), "after change {step}");
                for (name, slot) in [("forward", &cache.forward), ("flipped", &cache.input_grad)] {
                    let f = held(slot);
                    assert_eq!(
                        f.refills,
                        step + 1,
                        "{name} transform not refilled in place"
                    );
                    assert_eq!(
                        bytes(&f.source),
                        bytes(&bits(w.as_tensor())),
                        "{name} source"
                    );
                }
            }
            // An unchanged kernel reuses both (no refill).
            assert_eq!(run(Some(&cache)), run(None));
            assert_eq!(held(&cache.forward).refills, 3);
            assert_eq!(held(&cache.input_grad).refills, 3);
            let f = held(&cache.input_grad);
            assert_eq!(
                (f.co, f.ci),
                (5, 4),
                "the flipped kernel swaps the channels"
            );
        });
    }

    /// Threads sharing one cache, each with its own kernel (so that the cached
    /// transform keeps changing under them), each get the uncached result every time.
    #[test]
    fn threads_sharing_a_cache_with_different_kernels_get_their_own_results() {
        let x = seeded(&[1, 6, 9, 7], 1);
        let (scale, shift) = (
            Tensor::ones(4, candle_core::DType::F32, x.device()).unwrap(),
            seeded(&[4], 2),
        );
        let kernels: Vec<Tensor> = (0..3).map(|i| seeded(&[4, 6, 3, 3], 10 + i)).collect();
        let bits = |t: Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let cache = Arc::new(WinogradFilters::new());
        let run = |w: &Tensor, c: Option<&Arc<WinogradFilters>>| {
            with_mode(Mode::Always(4), || {
                bits(conv2d_bn_act(&x, w, &scale, &shift, 1, 1, true, c).unwrap())
            })
        };
        let alone: Vec<_> = kernels.iter().map(|w| run(w, None)).collect();
        std::thread::scope(|s| {
            let handles: Vec<_> = kernels
                .iter()
                .map(|w| s.spawn(|| (0..20).map(|_| run(w, Some(&cache))).collect::<Vec<_>>()))
                .collect();
            for (h, expected) in handles.into_iter().zip(&alone) {
                assert!(h.join().unwrap().iter().all(|r| r == expected));
            }
        });
    }

    /// The same bits on a one-thread pool as on the global pool.
    #[test]
    fn results_do_not_depend_on_the_thread_count() {
        let x = seeded(&[2, 40, 12, 18], 1);
        let w = (seeded(&[36, 40, 3, 3], 2) * 0.1).unwrap();
        let b = seeded(&[36], 3);
        let bits = |t: Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for m in [2, 4] {
            let run = || {
                with_mode(Mode::Always(m), || {
                    bits(conv2d_bias_act(&x, &w, &b, 1, 1, true).unwrap())
                })
            };
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(1)
                .build()
                .unwrap();
            assert_eq!(run(), pool.install(run), "F({m})");
        }
    }

    /// Blocks of tile rows ([`conv_in_blocks`]) give the whole-batch passes' bits: odd
    /// sizes, batches of 1 to 3, blocks of one tile row, of rows that do not divide the
    /// image's and of whole images, F(2x2) and F(4x4), the folded batch norm and ReLU,
    /// the input gradient (itself such a convolution) too; on a one-thread pool as well.
    #[test]
    fn blocks_of_tile_rows_give_the_whole_batch_bits() {
        let bits = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        for (bn, c, h, w, co) in [(2, 5, 13, 11, 7), (3, 17, 9, 23, 16), (1, 8, 30, 6, 3)] {
            let x = Var::from_tensor(&seeded(&[bn, c, h, w], 1)).unwrap();
            let wt = Var::from_tensor(&(seeded(&[co, c, 3, 3], 2) * 0.3).unwrap()).unwrap();
            let (scale, shift) = (seeded(&[co], 3), seeded(&[co], 4));
            let up = seeded(&[bn, co, h, w], 5);
            for m in [2, 4] {
                let run = |rows| {
                    with_mode(Mode::Always(m), || {
                        with_block_rows(rows, || {
                            let y =
                                conv2d_bn_act(&x, &wt, &scale, &shift, 1, 1, true, None).unwrap();
                            let g = weighted_sum_grads(&y, &up);
                            (bits(&y), bits(g.get(&x).unwrap()))
                        })
                    })
                };
                let whole = run(0);
                for rows in [1, 2, 3, 100] {
                    assert_eq!(
                        whole,
                        run(rows),
                        "F({m}) {bn}x{c}x{h}x{w} -> {co}, {rows} rows"
                    );
                }
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(1)
                    .build()
                    .unwrap();
                assert_eq!(whole, pool.install(|| run(2)), "F({m}), one thread");
            }
        }
    }

    /// By default only the paper's 64-channel layers at 120x160 run in blocks (two tile
    /// rows each); the deeper layers' transforms are too large, the small preset's
    /// convolutions too small.
    #[test]
    fn only_wide_images_with_small_kernels_run_in_blocks() {
        let g = |b, c, h, w| Geom::new(&[b, c, h, w], &[c, c, 3, 3], 1, 1).unwrap();
        assert_eq!(block_rows::<4, 6>(&g(1, 64, 120, 160)), Some(2));
        assert_eq!(block_rows::<4, 6>(&g(2, 64, 120, 160)), Some(2));
        assert_eq!(block_rows::<4, 6>(&g(1, 128, 60, 80)), None);
        assert_eq!(block_rows::<4, 6>(&g(1, 512, 15, 20)), None);
        assert_eq!(block_rows::<4, 6>(&g(1, 32, 60, 80)), None);
        assert_eq!(block_rows::<4, 6>(&g(4, 16, 48, 64)), None);
    }

    /// Only 3x3 stride-1 padding-1 convolutions, and in the default mode only large
    /// ones: the small preset's stride-2 convolutions and the parity model's 8-channel
    /// ones never take this path.
    #[test]
    fn only_large_stride_one_three_by_three_convolutions_take_the_winograd_path() {
        let g = |c, h, w, co, k, s, p| Geom::new(&[1, c, h, w], &[co, c, k, k], s, p).unwrap();
        with_mode(Mode::Auto(4), || {
            assert_eq!(tile_for(&g(64, 120, 160, 64, 3, 1, 1)), Some(4));
            assert_eq!(tile_for(&g(512, 15, 20, 512, 3, 1, 1)), Some(4));
            assert_eq!(tile_for(&g(64, 120, 160, 64, 3, 2, 1)), None);
            assert_eq!(tile_for(&g(64, 120, 160, 64, 1, 1, 0)), None);
            assert_eq!(tile_for(&g(32, 60, 80, 32, 3, 1, 1)), Some(4));
            assert_eq!(tile_for(&g(32, 15, 20, 32, 3, 1, 1)), None);
            assert_eq!(tile_for(&g(8, 512, 512, 8, 3, 1, 1)), None);
            assert_eq!(tile_for(&g(8, 16, 24, 8, 3, 1, 1)), None);
            assert_eq!(tile_for(&g(16, 48, 64, 16, 3, 2, 1)), None);
        });
        with_mode(Mode::Off, || {
            assert_eq!(tile_for(&g(64, 120, 160, 64, 3, 1, 1)), None)
        });
        with_mode(Mode::Always(2), || {
            assert_eq!(tile_for(&g(1, 1, 1, 1, 3, 1, 1)), Some(2))
        });
    }

    /// Timings of the paper's 64- and 128-channel Winograd layers (F(4x4)), whole-batch
    /// passes against blocks of one, two and four tile rows, interleaved, best of 7 (`cargo
    /// test --release -p nti-policy --lib winograd_block_timings -- --ignored
    /// --nocapture`).
    #[test]
    #[ignore = "timing, not a check"]
    fn winograd_block_timings() {
        use std::time::Instant;
        for (c, h, w) in [(64, 120, 160), (128, 60, 80)] {
            let x = seeded(&[1, c, h, w], 1);
            let wt = (seeded(&[c, c, 3, 3], 2) * 0.1).unwrap();
            let (scale, shift) = (seeded(&[c], 3), seeded(&[c], 4));
            let cache = Arc::new(WinogradFilters::new());
            let mut best = [f64::MAX; 4];
            for _ in 0..7 {
                for (k, rows) in [0, 1, 2, 4].into_iter().enumerate() {
                    let t = super::super::in_pool(true, || {
                        with_mode(Mode::Always(4), || {
                            with_block_rows(rows, || {
                                let run = || {
                                    conv2d_bn_act(&x, &wt, &scale, &shift, 1, 1, true, Some(&cache))
                                        .unwrap()
                                };
                                let _ = run();
                                let start = Instant::now();
                                let _ = run();
                                start.elapsed().as_secs_f64() * 1e3
                            })
                        })
                    });
                    best[k] = best[k].min(t);
                }
            }
            println!(
                "C {c:3} {h:3}x{w:3}: whole {:6.2} ms, blocks of 1, 2, 4 tile rows {:6.2}, {:6.2}, {:6.2} ms",
                best[0], best[1], best[2], best[3]
            );
        }
    }

    /// Timings of the paper preset's convolution shapes and smaller ones, im2col against
    /// F(2x2) and F(4x4), interleaved (for choosing [`pays`]'s thresholds; `cargo test
    /// --release -p nti-policy --lib winograd_timings -- --ignored --nocapture`).
    #[test]
    #[ignore = "timing, not a check"]
    fn winograd_timings() {
        use std::time::Instant;
        let shapes = [
            (64, 120, 160),
            (128, 60, 80),
            (256, 30, 40),
            (512, 15, 20),
            (32, 60, 80),
            (16, 120, 160),
            (64, 30, 40),
            (32, 15, 20),
            (16, 30, 40),
            (8, 60, 80),
        ];
        for (c, h, w) in shapes {
            let x = seeded(&[1, c, h, w], 1);
            let wt = (seeded(&[c, c, 3, 3], 2) * 0.1).unwrap();
            let (scale, shift) = (seeded(&[c], 3), seeded(&[c], 4));
            let cache = Arc::new(WinogradFilters::new());
            let mut best = [f64::MAX; 3];
            for _ in 0..7 {
                for (k, mode) in [Mode::Off, Mode::Auto(2), Mode::Auto(4)]
                    .into_iter()
                    .enumerate()
                {
                    let mode = if mode == Mode::Off {
                        mode
                    } else if let Mode::Auto(m) = mode {
                        Mode::Always(m)
                    } else {
                        mode
                    };
                    let t = super::super::in_pool(true, || {
                        with_mode(mode, || {
                            let _ =
                                conv2d_bn_act(&x, &wt, &scale, &shift, 1, 1, true, Some(&cache))
                                    .unwrap();
                            let start = Instant::now();
                            let _ =
                                conv2d_bn_act(&x, &wt, &scale, &shift, 1, 1, true, Some(&cache))
                                    .unwrap();
                            start.elapsed().as_secs_f64() * 1e3
                        })
                    });
                    best[k] = best[k].min(t);
                }
            }
            println!(
                "C {c:3} {h:3}x{w:3}: im2col {:7.2} ms, F(2x2) {:7.2} ms, F(4x4) {:7.2} ms",
                best[0], best[1], best[2]
            );
            // The kernel gradient at the paper's training batch of 2.
            let x2 = seeded(&[2, c, h, w], 5);
            let dy = seeded(&[2, c, h, w], 6);
            let op = super::super::ConvGradWeight {
                stride: 1,
                pad: 1,
                k: 3,
            };
            let mut best = [f64::MAX; 3];
            for _ in 0..5 {
                for (k, mode) in [Mode::Off, Mode::Always(2), Mode::Always(4)]
                    .into_iter()
                    .enumerate()
                {
                    let t = super::super::in_pool(true, || {
                        with_mode(mode, || {
                            let _ = x2.apply_op2_no_bwd(&dy, &op).unwrap();
                            let start = Instant::now();
                            let _ = x2.apply_op2_no_bwd(&dy, &op).unwrap();
                            start.elapsed().as_secs_f64() * 1e3
                        })
                    });
                    best[k] = best[k].min(t);
                }
            }
            println!(
                "  kernel gradient, batch 2: im2col {:7.2} ms, F(2x2) {:7.2} ms, F(4x4) {:7.2} ms",
                best[0], best[1], best[2]
            );
        }
        // The stem (7x7 stride 2, im2col only).
        let x = seeded(&[1, 3, 480, 640], 1);
        let wt = (seeded(&[64, 3, 7, 7], 2) * 0.1).unwrap();
        let (scale, shift) = (seeded(&[64], 3), seeded(&[64], 4));
        let mut best = f64::MAX;
        for _ in 0..7 {
            best = best.min(super::super::in_pool(true, || {
                let _ = conv2d_bn_act(&x, &wt, &scale, &shift, 2, 3, true, None).unwrap();
                let start = Instant::now();
                let _ = conv2d_bn_act(&x, &wt, &scale, &shift, 2, 3, true, None).unwrap();
                start.elapsed().as_secs_f64() * 1e3
            }));
        }
        println!("stem 7x7/2 3->64 at 480x640: {best:7.2} ms");
    }
}
