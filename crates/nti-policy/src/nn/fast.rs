//! CPU kernels for the backbone, as Candle custom ops with their backward passes:
//! a 2-D convolution fused with a per-channel bias and an optional ReLU, and the 3x3,
//! stride-2, padding-1 max-pool of ResNet's stem.
//!
//! Candle 0.11's CPU convolution builds its im2col tile by tile with scattered writes
//! and differentiates through `conv_transpose2d`, a direct loop; these ops instead
//! build one im2col matrix per image row by row (contiguous writes, both cores), run
//! one gemm per image, and give the input gradient by gemm + col2im and the weight
//! gradient by gemm, skipping the gradients nobody asked for (the input image's, the
//! frozen batch norm's shift). Results are deterministic run to run: every output
//! element is written by one thread in a fixed order, and gemm splits over output
//! blocks, not over the reduction.
//!
//! The module depends only on `candle-core`, `gemm` and `rayon`, and falls back to
//! Candle's stock ops on any device but the CPU or any dtype but f32.

use std::cell::Cell;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::LocalKey;

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, DType, Layout, Shape, Tensor};
use gemm::{gemm, Parallelism};
use rayon::prelude::*;

mod attention;
#[cfg(test)]
pub(crate) mod testing;
mod winograd;

pub(crate) use attention::multihead_attention;
pub(crate) use winograd::WinogradFilters;
#[cfg(test)]
pub(crate) use winograd::{with_mode as with_winograd_mode, Mode as WinogradMode};

/// Geometry of one convolution (square kernel, symmetric padding, no dilation).
#[derive(Clone, Copy, Debug)]
struct Geom {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    co: usize,
    k: usize,
    stride: usize,
    pad: usize,
    ho: usize,
    wo: usize,
}

impl Geom {
    fn new(x: &[usize], w: &[usize], stride: usize, pad: usize) -> candle_core::Result<Self> {
        let (&[b, c, h, wi], &[co, ci, kh, kw]) = (x, w) else {
            candle_core::bail!("conv2d wants 4-D input and kernel, got {x:?} and {w:?}");
        };
        if ci != c || kh != kw || stride == 0 || h + 2 * pad < kh || wi + 2 * pad < kw {
            candle_core::bail!("conv2d: input {x:?} does not fit kernel {w:?}");
        }
        Ok(Geom {
            b,
            c,
            h,
            w: wi,
            co,
            k: kh,
            stride,
            pad,
            ho: (h + 2 * pad - kh) / stride + 1,
            wo: (wi + 2 * pad - kw) / stride + 1,
        })
    }

    /// Rows of the im2col matrix (C·k·k).
    fn kdim(&self) -> usize {
        self.c * self.k * self.k
    }

    /// Output pixels per image.
    fn n(&self) -> usize {
        self.ho * self.wo
    }

    /// A 1x1, stride-1, unpadded convolution is a plain matrix product.
    fn is_pointwise(&self) -> bool {
        self.k == 1 && self.stride == 1 && self.pad == 0
    }

    fn in_len(&self) -> usize {
        self.c * self.h * self.w
    }
}

thread_local! {
    /// The stock-ops switch: route this thread's calls (and the steps it hands to the
    /// pool with [`in_pool`]) through Candle's stock ops, the path every non-CPU device
    /// takes (`crate::device::with_stock_kernels`; the tests compare the two).
    static STOCK: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with Candle's stock ops in place of these kernels.
pub(crate) fn with_stock_ops<R>(f: impl FnOnce() -> R) -> R {
    with_stock(true, f)
}

/// Runs `f` with the stock-ops switch at `on`, restoring it after (a panic included).
fn with_stock<R>(on: bool, f: impl FnOnce() -> R) -> R {
    with_flag(&STOCK, on, f)
}

/// Runs `f` with the thread-local `flag` at `value`, restoring its old value after (a
/// panic included).
fn with_flag<T: Copy + 'static, R>(
    flag: &'static LocalKey<Cell<T>>,
    value: T,
    f: impl FnOnce() -> R,
) -> R {
    struct Restore<T: Copy + 'static>(&'static LocalKey<Cell<T>>, T);
    impl<T: Copy + 'static> Drop for Restore<T> {
        fn drop(&mut self) {
            self.0.set(self.1);
        }
    }
    let _restore = Restore(flag, flag.replace(value));
    f()
}

/// Whether the fast kernels serve this tensor (f32 on the CPU).
pub(crate) fn applies(x: &Tensor) -> bool {
    if STOCK.get() {
        return false;
    }
    x.device().is_cpu() && x.dtype() == DType::F32
}

/// `f` of two equally long slices, element by element, on rayon's threads in blocks of
/// 16 k values.
fn zip_map(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32 + Sync) -> Vec<f32> {
    const BLOCK: usize = 1 << 14;
    let mut out = vec![0f32; a.len()];
    out.par_chunks_mut(BLOCK)
        .zip(a.par_chunks(BLOCK).zip(b.par_chunks(BLOCK)))
        .for_each(|(o, (a, b))| {
            for ((o, a), b) in o.iter_mut().zip(a).zip(b) {
                *o = f(*a, *b);
            }
        });
    out
}

/// How many rows of `n` values one rayon task takes: enough for about 16 k values, so
/// that small maps run on the calling thread instead of waking the pool per row.
fn rows_per_task(n: usize) -> usize {
    (SEQUENTIAL_BELOW / n.max(1)).max(1)
}

/// Below this many values a pass runs on one thread (a rayon hand-off costs more).
const SEQUENTIAL_BELOW: usize = 1 << 14;

/// Below this many multiply-adds a gemm runs on one thread (a few tens of µs of work;
/// waking the other thread costs about as much).
const SEQUENTIAL_GEMM_BELOW: usize = 1 << 21;

/// Runs `f` on one of rayon's worker threads, so that the parallel loops inside it
/// split their work with the other workers directly; called from outside the pool,
/// every parallel loop would otherwise hand its work to the pool and wait (one
/// cross-thread wake-up per op, which dominates a small model's step).
///
/// With `warm`, the other workers are kept awake while the step runs ([`keep_warm`]):
/// between two parallel loops a worker that finds no work sleeps within about 50 µs,
/// and waking a sleeping vCPU costs 50 to 350 µs on the development machine (a KVM
/// guest), several hundred times per paper-preset step, during which the step's thread
/// works alone. For a step of a few milliseconds of mostly single-threaded ops (the
/// small preset) a spinning helper only costs CPU time: callers pass `warm` for large
/// models only ([`WARM_POOL_PIXELS`]).
pub(crate) fn in_pool<R: Send>(warm: bool, f: impl FnOnce() -> R + Send) -> R {
    let threads = rayon::current_num_threads();
    if rayon::current_thread_index().is_some() || threads <= 1 {
        return f();
    }
    let f = carry_stock(f);
    rayon::scope(|_| {
        let step_thread = rayon::current_thread_index();
        let done = Arc::new(AtomicBool::new(false));
        if let (true, Some(step_thread)) = (warm, step_thread) {
            for _ in 1..threads {
                let warm = Warm {
                    done: Arc::clone(&done),
                    step_thread,
                };
                rayon::spawn(move || keep_warm(warm));
            }
        }
        // The helpers stop when the step ends, a panic included; the step does not wait
        // for them (one that yielded its core may take a while to see it).
        struct Done(Arc<AtomicBool>);
        impl Drop for Done {
            fn drop(&mut self) {
                self.0.store(true, Ordering::Release);
            }
        }
        let _done = Done(done);
        in_step(f)
    })
}

/// Input images of at least this many pixels make a model's steps run with warm
/// helpers ([`in_pool`]): the paper preset's 480x640 (a backbone of large parallel
/// loops, hundreds per step); the small preset's 48x64 steps are mostly single-threaded.
pub(crate) const WARM_POOL_PIXELS: usize = 1 << 16;

/// What a [`keep_warm`] helper needs: when its step is over, and which thread runs it.
struct Warm {
    done: Arc<AtomicBool>,
    step_thread: usize,
}

/// A helper leaves after this long without finding work (a bound on what it can cost
/// in a case where it was picked up by a thread that others wait for).
const WARM_IDLE_LIMIT: std::time::Duration = std::time::Duration::from_millis(20);

thread_local! {
    /// Whether this thread is running a step ([`in_pool`]) or a [`keep_warm`] helper.
    static BUSY: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` with this thread marked busy (restored after, a panic included).
fn in_step<R>(f: impl FnOnce() -> R) -> R {
    with_flag(&BUSY, true, f)
}

/// Keeps a worker running the step's stolen work as soon as it is queued, instead of
/// sleeping between the step's parallel loops: it executes queued jobs
/// (`rayon::yield_now`) and, when there are none, yields its core to other processes
/// (`std::thread::yield_now`: on an idle core it returns at once), until the step is
/// done or no work has come for [`WARM_IDLE_LIMIT`].
///
/// Picked up by the step's own thread (while it waits inside a parallel loop), the
/// helper queues itself again for another worker to take and returns; picked up by a
/// thread that runs another step or helper, it returns at once. Which thread runs which
/// part of a loop never changes a result (every kernel splits its work in a fixed way).
fn keep_warm(warm: Warm) {
    if warm.done.load(Ordering::Acquire) {
        return;
    }
    if rayon::current_thread_index() == Some(warm.step_thread) {
        rayon::spawn(move || keep_warm(warm));
        return;
    }
    if BUSY.get() {
        return;
    }
    in_step(|| {
        let mut last_work = std::time::Instant::now();
        while !warm.done.load(Ordering::Acquire) {
            match rayon::yield_now() {
                Some(rayon::Yield::Executed) => last_work = std::time::Instant::now(),
                Some(rayon::Yield::Idle) if last_work.elapsed() < WARM_IDLE_LIMIT => {
                    std::thread::yield_now()
                }
                _ => break,
            }
        }
    })
}

/// `f`, run under the caller's switches (stock ops; in tests the Winograd switches
/// too) wherever it runs (and the worker's own restored after it: the worker may be in the
/// middle of another caller's step).
fn carry_stock<R>(f: impl FnOnce() -> R + Send) -> impl FnOnce() -> R + Send {
    let on = STOCK.get();
    let f = carry_winograd_mode(f);
    move || with_stock(on, f)
}

/// `f`, run under the caller's test Winograd switches (mode, weight gradient, blocks).
#[cfg(test)]
fn carry_winograd_mode<R>(f: impl FnOnce() -> R + Send) -> impl FnOnce() -> R + Send {
    let mode = winograd::TEST_MODE.get();
    let weight_grad = winograd::TEST_WEIGHT_GRAD.get();
    let block_rows = winograd::TEST_BLOCK_ROWS.get();
    move || {
        with_flag(&winograd::TEST_MODE, mode, || {
            with_flag(&winograd::TEST_WEIGHT_GRAD, weight_grad, || {
                with_flag(&winograd::TEST_BLOCK_ROWS, block_rows, f)
            })
        })
    }
}

/// Without tests there are no Winograd switches to carry.
#[cfg(not(test))]
fn carry_winograd_mode<R>(f: impl FnOnce() -> R + Send) -> impl FnOnce() -> R + Send {
    f
}

/// A contiguous f32 slice of a storage, or an error.
fn slice<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("fast kernels take f32 tensors");
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => candle_core::bail!("fast kernels take contiguous tensors"),
    }
}

/// Row-major `dst (m, n) [+]= lhs (m, k) · rhs (k, n)`, each operand given by its row
/// and column strides.
///
/// A product of at least [`BLOCKED_GEMM_FROM`] multiply-adds is cut into
/// [`GEMM_PARTS`] blocks of whole rows or whole columns of `dst`, one single-threaded
/// gemm per block on rayon's threads. gemm's own threading forks and joins once per
/// cache block of the product, and packs the first operand of a linear layer's product
/// (the weight) on the calling thread before each fork, while the other threads wait;
/// here each block packs only its own slice. The cut is along the dimension of the
/// larger operand (rows when `m ≥ n`), so that the slices of that operand are packed
/// once each and only the smaller one is read by every block. The blocks do not
/// depend on the number of threads, and each element of `dst` is summed by one gemm
/// call in a fixed order: results are the same run to run and, for the blocked
/// products, for any thread count.
#[allow(clippy::too_many_arguments)]
fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [f32],
    accumulate: bool,
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
) {
    assert!(dst.len() >= m * n, "gemm destination too short");
    assert!(m == 0 || k == 0 || lhs.len() > (m - 1) * lhs_rs + (k - 1) * lhs_cs);
    assert!(k == 0 || n == 0 || rhs.len() > (k - 1) * rhs_rs + (n - 1) * rhs_cs);
    let by_rows = m >= n;
    // Rows of `dst` are gemm's columns (it transposes a row-major product; its kernels
    // take 6 or 4 columns at a time) and columns of `dst` its rows (16 per vector):
    // blocks of whole kernel tiles, but small enough steps that the blocks come out
    // nearly equal (an odd count, or a short last block, leaves a core idle).
    let (len, align) = if by_rows { (m, 12) } else { (n, 16) };
    let block = len.div_ceil(GEMM_PARTS).next_multiple_of(align);
    let work = m * n * k;
    if work < BLOCKED_GEMM_FROM || block >= len {
        let threads = if work < SEQUENTIAL_GEMM_BELOW {
            Parallelism::None
        } else {
            Parallelism::Rayon(rayon::current_num_threads())
        };
        // SAFETY: the asserts above keep every index inside the slices; `dst` is
        // borrowed mutably, so nothing else aliases it.
        unsafe {
            gemm_block(
                (m, n, k),
                dst.as_mut_ptr(),
                n,
                accumulate,
                lhs.as_ptr(),
                (lhs_rs, lhs_cs),
                rhs.as_ptr(),
                (rhs_rs, rhs_cs),
                threads,
            )
        };
        return;
    }
    let (dst, lhs, rhs) = (
        Shared(dst.as_mut_ptr()),
        Shared(lhs.as_ptr()),
        Shared(rhs.as_ptr()),
    );
    (0..len.div_ceil(block)).into_par_iter().for_each(|b| {
        let (lo, hi) = (b * block, ((b + 1) * block).min(len));
        let (dst, lhs, rhs) = (dst.get(), lhs.get(), rhs.get());
        // SAFETY: block `b` reads rows `lo..hi` of `lhs` (or columns of `rhs`), which
        // the asserts keep inside the slices, and writes rows (columns) `lo..hi` of
        // `dst`, which no other block touches; the slices outlive the loop.
        unsafe {
            if by_rows {
                gemm_block(
                    (hi - lo, n, k),
                    dst.add(lo * n),
                    n,
                    accumulate,
                    lhs.add(lo * lhs_rs),
                    (lhs_rs, lhs_cs),
                    rhs,
                    (rhs_rs, rhs_cs),
                    Parallelism::None,
                )
            } else {
                gemm_block(
                    (m, hi - lo, k),
                    dst.add(lo),
                    n,
                    accumulate,
                    lhs,
                    (lhs_rs, lhs_cs),
                    rhs.add(lo * rhs_cs),
                    (rhs_rs, rhs_cs),
                    Parallelism::None,
                )
            }
        }
    });
}

/// From this many multiply-adds on (about 0.2 ms on one core) [`matmul`] cuts a
/// product into blocks; smaller ones use gemm's own threading, whose single packing
/// of the shared operand costs less there than four (a small-preset training step
/// was about 20 % slower with every product of 2 M multiply-adds or more cut).
const BLOCKED_GEMM_FROM: usize = 1 << 24;

/// Blocks a large product is cut into by [`matmul`] (a fixed number, so that the
/// results do not depend on the thread count; twice this machine's two cores, so that
/// a core that starts late or is preempted leaves its second block to the other).
const GEMM_PARTS: usize = 4;

/// A raw pointer shared by [`matmul`]'s blocks (they read the operands and each
/// writes its own rows or columns of the destination).
#[derive(Clone, Copy)]
struct Shared<P>(P);

// SAFETY: the blocks that share one only read through it, or write disjoint elements
// (see `matmul`).
unsafe impl<P> Send for Shared<P> {}
// SAFETY: as above.
unsafe impl<P> Sync for Shared<P> {}

impl<P: Copy> Shared<P> {
    /// The pointer (a method, so that closures capture the whole `Shared`).
    fn get(self) -> P {
        self.0
    }
}

/// One single-threaded gemm, `dst (m, n)` with row stride `dst_rs` and unit column
/// stride.
///
/// # Safety
/// Every element the product reads or writes must lie inside live allocations, and no
/// other thread may access the written elements meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_block(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    lhs: *const f32,
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: *const f32,
    (rhs_rs, rhs_cs): (usize, usize),
    threads: Parallelism,
) {
    gemm(
        m,
        n,
        k,
        dst,
        1,
        dst_rs as isize,
        accumulate,
        lhs,
        lhs_cs as isize,
        lhs_rs as isize,
        rhs,
        rhs_cs as isize,
        rhs_rs as isize,
        1.0,
        1.0,
        false,
        false,
        false,
        threads,
    )
}

/// [`ROW_BLOCKS_FROM`], or (tests) this thread's override; `NTI_ROW_BLOCKS=0` (read
/// once per process) turns the row blocks off, every im2col matrix whole as before.
fn row_blocks_from() -> usize {
    #[cfg(test)]
    if let Some(v) = TEST_ROW_BLOCKS_FROM.get() {
        return v;
    }
    static FROM: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *FROM.get_or_init(|| match std::env::var("NTI_ROW_BLOCKS").as_deref() {
        Ok("0") => usize::MAX,
        _ => ROW_BLOCKS_FROM,
    })
}

#[cfg(test)]
thread_local! {
    /// Test override of [`ROW_BLOCKS_FROM`] on this thread.
    static TEST_ROW_BLOCKS_FROM: Cell<Option<usize>> = const { Cell::new(None) };
}

/// A per-thread scratch buffer, kept across calls.
type Scratch = Cell<Vec<f32>>;

/// Runs `f` on `len` values of this thread's scratch `slot` (stale values from an
/// earlier call: `f` must write before it reads).
///
/// The buffer is moved out of the slot for the call, never borrowed across it. `f` may
/// run rayon loops or a parallel gemm, and a worker that waits for a stolen part of such
/// a loop runs other queued work meanwhile, on this same thread: another kernel call,
/// another model's whole step. Such a nested call finds the slot empty and works in a
/// buffer of its own; afterwards the slot keeps the larger of the two. (A `RefCell`
/// borrowed across `f` made the nested call panic, "already borrowed": issue 15's race
/// between two models in one process.)
fn with_buffer<R>(
    slot: &'static LocalKey<Scratch>,
    len: usize,
    f: impl FnOnce(&mut [f32]) -> R,
) -> R {
    let mut buf = slot.take();
    if buf.len() < len {
        buf.resize(len, 0.0);
    }
    let r = f(&mut buf[..len]);
    // What a nested call left in the slot meanwhile (nothing, unless one ran).
    let left = slot.take();
    slot.set(if left.len() > buf.len() { left } else { buf });
    r
}

thread_local! {
    /// im2col scratch kept across calls (the large matrices would otherwise be fresh
    /// pages, zeroed by the kernel, at every layer of every step).
    static SCRATCH: Scratch = const { Cell::new(Vec::new()) };
}

/// [`with_buffer`] on the im2col scratch.
fn with_scratch<R>(len: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    with_buffer(&SCRATCH, len, f)
}

/// The im2col matrix (C·k·k, Ho·Wo) of one image (C, H, W), zeros at the padding.
///
/// With a stride s > 1 each input row is first split by column phase (columns
/// `j·s + p` of phase p stored together, [`split_phases`]), so that every run of the
/// matrix is a contiguous copy instead of a gather with stride s (the stem's 7x7
/// stride-2 convolution and the stride-2 3x3 ones). The matrix holds the same values
/// either way.
fn im2col(g: &Geom, img: &[f32], col: &mut [f32]) {
    if g.stride == 1 {
        im2col_rows(g, img, g.w, col);
        return;
    }
    let pw = g.w.div_ceil(g.stride);
    with_buffer(&PHASES, g.in_len().div_ceil(g.w) * g.stride * pw, |ph| {
        split_phases(g, img, ph);
        im2col_rows(g, ph, g.stride * pw, col);
    });
}

thread_local! {
    /// The phase-split image of a strided im2col, kept across calls.
    static PHASES: Scratch = const { Cell::new(Vec::new()) };
}

/// `ph[(c·H + y)·s·pw + p·pw + j] = img[c][y][j·s + p]` for every column of the image
/// (pw = ⌈W / s⌉; the last phases' tails are left as they were and never read).
fn split_phases(g: &Geom, img: &[f32], ph: &mut [f32]) {
    let (s, pw) = (g.stride, g.w.div_ceil(g.stride));
    ph.par_chunks_mut(s * pw)
        .zip(img.par_chunks(g.w))
        .with_min_len(rows_per_task(g.w))
        .for_each(|(dst, src)| {
            for (p, phase) in dst.chunks_mut(pw).enumerate() {
                for (o, v) in phase.iter_mut().zip(src.iter().skip(p).step_by(s)) {
                    *o = *v;
                }
            }
        });
}

/// The im2col rows from `src`: the image itself (stride 1, `row_len` W) or its
/// phase-split copy (`row_len` s·⌈W / s⌉, [`split_phases`]).
fn im2col_rows(g: &Geom, src: &[f32], row_len: usize, col: &mut [f32]) {
    let n = g.n();
    col.par_chunks_mut(n)
        .enumerate()
        .with_min_len(rows_per_task(n))
        .for_each(|(r, row)| im2col_row(g, src, row_len, r, 0..g.ho, row));
}

/// Row `r` = (c, ky, kx) of the im2col matrix for the output rows `oys`, into `row`
/// ((oys.end − oys.start)·Wo values), from `src` as [`im2col_rows`] takes it.
fn im2col_row(
    g: &Geom,
    src: &[f32],
    row_len: usize,
    r: usize,
    oys: std::ops::Range<usize>,
    row: &mut [f32],
) {
    let pw = row_len / g.stride;
    let (c, ky, kx) = (r / (g.k * g.k), (r / g.k) % g.k, r % g.k);
    let plane = &src[c * g.h * row_len..(c + 1) * g.h * row_len];
    // Output columns whose input column ix = ox·s + kx − p lies in [0, W).
    let lo = (g.pad.saturating_sub(kx)).div_ceil(g.stride).min(g.wo);
    let hi = if g.w + g.pad > kx {
        ((g.w + g.pad - kx - 1) / g.stride + 1).min(g.wo)
    } else {
        0
    }
    .max(lo);
    let y0 = oys.start;
    for oy in oys {
        let out = &mut row[(oy - y0) * g.wo..(oy - y0 + 1) * g.wo];
        let iy = (oy * g.stride + ky) as isize - g.pad as isize;
        if iy < 0 || iy >= g.h as isize {
            out.fill(0.0);
            continue;
        }
        let line = &plane[iy as usize * row_len..(iy as usize + 1) * row_len];
        out[..lo].fill(0.0);
        out[hi..].fill(0.0);
        if lo == hi {
            continue;
        }
        // Input columns first, first + s, …: phase first % s from first / s on.
        let first = lo * g.stride + kx - g.pad;
        let start = (first % g.stride) * pw + first / g.stride;
        out[lo..hi].copy_from_slice(&line[start..start + hi - lo]);
    }
}

/// From this many values of one image's im2col matrix on (32 MB, the development
/// machine's L3 cache), [`conv_in_row_blocks`] computes the convolution block by block
/// of output rows instead of materialising the whole matrix: the paper preset's 7x7
/// stride-2 stem (147 x 76 800 values, 45 MB). Timed per shape (`row_block_timings`, 1
/// and 2 threads, load 4 to 10, so relative only), the stem took 0.64 to 0.75 of the
/// whole matrix's time in every round; the first stride-2 3x3 convolution (576 x 4 800
/// values, 11 MB, which L3 holds) between 0.67 and 1.3 (each block packs the 295 kB
/// kernel again, about the traffic the blocks save), the later ones (1 152 x 1 200,
/// 2 304 x 300) as fast or slower; the small preset's (at most 9 x 768) never come near.
const ROW_BLOCKS_FROM: usize = 1 << 23;

/// About this many values of the im2col matrix per block of [`conv_in_row_blocks`]
/// (512 kB: the block stays in a core's L2 cache, 1 MB on the development machine,
/// between its im2col and its gemm).
const ROW_BLOCK_VALUES: usize = 1 << 17;

thread_local! {
    /// The im2col block of [`conv_in_row_blocks`], kept across calls.
    static BLOCK_SCRATCH: Scratch = const { Cell::new(Vec::new()) };
}

/// One image's convolution `dst` (C_out, Ho·Wo) = `w` (C_out, C·k·k) · im2col(`img`),
/// each output row through `epi`, in blocks of whole output rows (about
/// [`ROW_BLOCK_VALUES`] values of the im2col matrix each): one rayon task per block
/// builds its columns of the matrix in a thread-local buffer, multiplies them with
/// a single-threaded gemm and applies the epilogue, while they are still in cache.
/// The whole matrix (45 MB for the paper's stem) is never written out and read back,
/// and the three passes need no joins between them. The blocks depend only on the
/// shape (not on the thread count), and each output element is summed by one gemm
/// call: the results are deterministic.
fn conv_in_row_blocks(g: &Geom, img: &[f32], w: &[f32], dst: &mut [f32], epi: &Epilogue) {
    let (n, kd) = (g.n(), g.kdim());
    let rows = (ROW_BLOCK_VALUES / (kd * g.wo).max(1)).clamp(1, g.ho.max(1));
    let blocks = g.ho.div_ceil(rows);
    assert!(dst.len() >= g.co * n && w.len() >= g.co * kd);
    let dp = Shared(dst.as_mut_ptr());
    let run = |src: &[f32], row_len: usize| {
        (0..blocks).into_par_iter().for_each(|bi| {
            let (y0, y1) = (bi * rows, ((bi + 1) * rows).min(g.ho));
            let cols = (y1 - y0) * g.wo;
            with_buffer(&BLOCK_SCRATCH, kd * cols, |col| {
                for (r, row) in col.chunks_mut(cols).enumerate() {
                    im2col_row(g, src, row_len, r, y0..y1, row);
                }
                let d = dp.get();
                // SAFETY: the block writes columns y0·Wo..y1·Wo of every row of `dst`
                // (C_out rows of n, asserted above), which no other block touches;
                // `w` (C_out, kd) and `col` (kd, cols) are read inside their lengths;
                // `dst` outlives the loop.
                unsafe {
                    gemm_block(
                        (g.co, cols, kd),
                        d.add(y0 * g.wo),
                        n,
                        false,
                        w.as_ptr(),
                        (kd, 1),
                        col.as_ptr(),
                        (cols, 1),
                        Parallelism::None,
                    );
                    for c in 0..g.co {
                        // SAFETY: as above, this block's columns of row c.
                        let row = std::slice::from_raw_parts_mut(d.add(c * n + y0 * g.wo), cols);
                        epi.apply(row, c);
                    }
                }
            });
        });
    };
    if g.stride == 1 {
        run(img, g.w);
    } else {
        let pw = g.w.div_ceil(g.stride);
        with_buffer(&PHASES, g.in_len().div_ceil(g.w) * g.stride * pw, |ph| {
            split_phases(g, img, ph);
            run(ph, g.stride * pw);
        });
    }
}

/// Adds the im2col-shaped gradient `col` (C·k·k, Ho·Wo) back onto the image gradient
/// (C, H, W), one channel per task (each channel's rows touch only its own plane).
fn col2im(g: &Geom, col: &[f32], img: &mut [f32]) {
    let n = g.n();
    let kk = g.k * g.k;
    img.par_chunks_mut(g.h * g.w)
        .enumerate()
        .with_min_len(rows_per_task(kk * n))
        .for_each(|(c, plane)| {
            plane.fill(0.0);
            for kr in 0..kk {
                let (ky, kx) = (kr / g.k, kr % g.k);
                let row = &col[(c * kk + kr) * n..(c * kk + kr + 1) * n];
                for oy in 0..g.ho {
                    let iy = (oy * g.stride + ky) as isize - g.pad as isize;
                    if iy < 0 || iy >= g.h as isize {
                        continue;
                    }
                    let dst = &mut plane[iy as usize * g.w..(iy as usize + 1) * g.w];
                    let src = &row[oy * g.wo..(oy + 1) * g.wo];
                    for (ox, v) in src.iter().enumerate() {
                        let ix = (ox * g.stride + kx) as isize - g.pad as isize;
                        if ix >= 0 && (ix as usize) < g.w {
                            dst[ix as usize] += v;
                        }
                    }
                }
            }
        });
}

/// `relu(conv2d(x, w) + b)` (or without the ReLU): the forward op. With `scaled`, the
/// third argument is `(2, C_out)`, a frozen batch norm's `[scale; shift]`, and the
/// op is `relu(conv2d(x, w) · scale + shift)` (per output channel; neither row
/// differentiated).
///
/// A 3x3, stride-1, padding-1 convolution large enough runs as a Winograd convolution
/// (`winograd::tile_for`), its kernel's transform taken from `filters` when given.
struct ConvBiasAct {
    stride: usize,
    pad: usize,
    relu: bool,
    scaled: bool,
    filters: Option<Arc<WinogradFilters>>,
}

/// What the forward pass does to each output row after the product: `+ shift` (times
/// `scale` first, with a folded batch norm), then the ReLU when `relu`.
struct Epilogue<'a> {
    scale: Option<&'a [f32]>,
    bias: &'a [f32],
    relu: bool,
}

impl Epilogue<'_> {
    /// Applies the epilogue of output channel `c` to `row`.
    fn apply(&self, row: &mut [f32], c: usize) {
        let b = self.bias[c];
        match (self.scale, self.relu) {
            (Some(s), true) => {
                let s = s[c];
                row.iter_mut().for_each(|v| *v = (*v * s + b).max(0.0));
            }
            (Some(s), false) => {
                let s = s[c];
                row.iter_mut().for_each(|v| *v = *v * s + b);
            }
            (None, true) => row.iter_mut().for_each(|v| *v = (*v + b).max(0.0)),
            (None, false) => row.iter_mut().for_each(|v| *v += b),
        }
    }
}

impl CustomOp3 for ConvBiasAct {
    fn name(&self) -> &'static str {
        "nti-conv2d-bias-act"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = Geom::new(xl.dims(), wl.dims(), self.stride, self.pad)?;
        let (x, w, bias) = (slice(xs, xl)?, slice(ws, wl)?, slice(bs, bl)?);
        let rows = if self.scaled { 2 } else { 1 };
        if bias.len() != rows * g.co {
            candle_core::bail!(
                "conv2d bias has {} values, wanted {}",
                bias.len(),
                rows * g.co
            );
        }
        let (n, kd) = (g.n(), g.kdim());
        // With a folded batch norm the scale multiplies each output channel's row in the
        // bias pass (the kernel itself is not copied): `relu(s · (w ⋆ x) + shift)`.
        let (scale, bias) = if self.scaled {
            let (scale, shift) = bias.split_at(g.co);
            (Some(scale), shift)
        } else {
            (None, bias)
        };
        let epi = Epilogue {
            scale,
            bias,
            relu: self.relu,
        };
        let mut out = vec![0f32; g.b * g.co * n];
        if let Some(m) = winograd::tile_for(&g) {
            let filter = winograd::filter(self.filters.as_deref(), w, &g, m);
            winograd::conv(&g, &filter, x, &mut out, &epi);
            return Ok((CpuStorage::F32(out), (g.b, g.co, g.ho, g.wo).into()));
        }
        for (img, dst) in x.chunks(g.in_len()).zip(out.chunks_mut(g.co * n)) {
            if g.is_pointwise() {
                matmul((g.co, n, kd), dst, false, w, (kd, 1), img, (n, 1));
            } else if kd * n >= row_blocks_from() {
                conv_in_row_blocks(&g, img, w, dst, &epi);
                continue;
            } else {
                with_scratch(kd * n, |col| {
                    im2col(&g, img, col);
                    matmul((g.co, n, kd), dst, false, w, (kd, 1), col, (n, 1));
                });
            }
            dst.par_chunks_mut(n)
                .enumerate()
                .with_min_len(rows_per_task(n))
                .for_each(|(c, row)| epi.apply(row, c));
        }
        Ok((CpuStorage::F32(out), (g.b, g.co, g.ho, g.wo).into()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        // With a folded batch norm: the gradient of `w ⋆ x` is the output gradient
        // times each channel's scale (after the ReLU's mask), in one pass.
        let scale = if self.scaled {
            if b.track_op() {
                candle_core::bail!("a frozen batch norm's scale and shift take no gradient");
            }
            let scale = b.narrow(0, 0, 1)?.flatten_all()?.to_vec1::<f32>()?;
            if scale.len() != w.dim(0)? {
                candle_core::bail!("batch-norm scale of {} values", scale.len());
            }
            Some(scale)
        } else {
            None
        };
        let grad = if self.relu || scale.is_some() {
            grad.contiguous()?.apply_op2_no_bwd(
                &res.contiguous()?,
                &ChannelGrad {
                    relu: self.relu,
                    scale,
                },
            )?
        } else {
            grad.contiguous()?
        };
        let gx = if x.track_op() {
            Some(grad.apply_op2_no_bwd(
                w,
                &ConvGradInput {
                    stride: self.stride,
                    pad: self.pad,
                    in_h: x.dim(2)?,
                    in_w: x.dim(3)?,
                    filters: self.filters.clone(),
                },
            )?)
        } else {
            None
        };
        let gw = if w.track_op() {
            let gw = x.apply_op2_no_bwd(
                &grad,
                &ConvGradWeight {
                    stride: self.stride,
                    pad: self.pad,
                    k: w.dim(2)?,
                },
            )?;
            Some(gw)
        } else {
            None
        };
        let gb = if b.track_op() && !self.scaled {
            Some(sum_channels(&grad)?)
        } else {
            None
        };
        Ok((gx, gw, gb))
    }
}

/// `grad · (res > 0)`: the gradient through a ReLU given its output.
struct ReluGrad;

impl CustomOp2 for ReluGrad {
    fn name(&self) -> &'static str {
        "nti-relu-grad"
    }

    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        rs: &CpuStorage,
        rl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (g, r) = (slice(gs, gl)?, slice(rs, rl)?);
        if g.len() != r.len() {
            candle_core::bail!("relu gradient of {} values for {}", g.len(), r.len());
        }
        let out = zip_map(g, r, |g, r| if r > 0.0 { g } else { 0.0 });
        Ok((CpuStorage::F32(out), gl.shape().clone()))
    }
}

/// The gradient of `w ⋆ x` from that of `relu(s · (w ⋆ x) + shift)` (or without the
/// ReLU or the scale): `grad · (res > 0) · s_c` on each (B, C, H, W) channel c; args
/// (grad, res).
struct ChannelGrad {
    relu: bool,
    scale: Option<Vec<f32>>,
}

impl CustomOp2 for ChannelGrad {
    fn name(&self) -> &'static str {
        "nti-channel-grad"
    }

    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        rs: &CpuStorage,
        rl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (g, r) = (slice(gs, gl)?, slice(rs, rl)?);
        let &[_, c, h, w] = gl.dims() else {
            candle_core::bail!("channel gradient wants a 4-D tensor, got {:?}", gl.dims());
        };
        if g.len() != r.len() || self.scale.as_ref().is_some_and(|s| s.len() != c) {
            candle_core::bail!("channel gradient of {:?} for {:?}", gl.dims(), rl.dims());
        }
        let n = h * w;
        let mut out = vec![0f32; g.len()];
        if n == 0 {
            return Ok((CpuStorage::F32(out), gl.shape().clone()));
        }
        let relu = self.relu;
        out.par_chunks_mut(n)
            .zip(g.par_chunks(n).zip(r.par_chunks(n)))
            .enumerate()
            .with_min_len(rows_per_task(n))
            .for_each(|(i, (o, (g, r)))| {
                let s = self.scale.as_ref().map_or(1.0, |s| s[i % c]);
                for ((o, &g), &r) in o.iter_mut().zip(g).zip(r) {
                    *o = if relu && r <= 0.0 { 0.0 } else { g * s };
                }
            });
        Ok((CpuStorage::F32(out), gl.shape().clone()))
    }
}

/// Gradient of the convolution's input: `col2im(Wᵀ · grad)` per image, or for a 3x3
/// stride-1 padding-1 convolution that runs as a Winograd one forward, the Winograd
/// convolution of the output gradient with the flipped, transposed kernel.
struct ConvGradInput {
    stride: usize,
    pad: usize,
    in_h: usize,
    in_w: usize,
    /// The forward op's cache, whose second slot keeps the flipped kernel's transform.
    filters: Option<Arc<WinogradFilters>>,
}

impl CustomOp2 for ConvGradInput {
    fn name(&self) -> &'static str {
        "nti-conv2d-grad-input"
    }

    fn cpu_fwd(
        &self,
        gs: &CpuStorage,
        gl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (&[b, _, _, _], &[_, c, _, _]) = (gl.dims(), wl.dims()) else {
            candle_core::bail!("conv2d gradient wants 4-D tensors");
        };
        let g = Geom::new(
            &[b, c, self.in_h, self.in_w],
            wl.dims(),
            self.stride,
            self.pad,
        )?;
        if gl.dims() != [g.b, g.co, g.ho, g.wo] {
            candle_core::bail!("conv2d output gradient {:?} does not fit", gl.dims());
        }
        let (grad, w) = (slice(gs, gl)?, slice(ws, wl)?);
        let (n, kd) = (g.n(), g.kdim());
        let mut out = vec![0f32; g.b * g.in_len()];
        if let Some(m) = winograd::tile_for(&g) {
            winograd::conv_input_grad(self.filters.as_deref(), &g, m, grad, w, &mut out);
            return Ok((
                CpuStorage::F32(out),
                (g.b, g.c, self.in_h, self.in_w).into(),
            ));
        }
        for (gr, dst) in grad.chunks(g.co * n).zip(out.chunks_mut(g.in_len())) {
            // Wᵀ (kd, co) reads W (co, kd) with swapped strides.
            if g.is_pointwise() {
                matmul((kd, n, g.co), dst, false, w, (1, kd), gr, (n, 1));
            } else {
                with_scratch(kd * n, |col| {
                    matmul((kd, n, g.co), col, false, w, (1, kd), gr, (n, 1));
                    col2im(&g, col, dst);
                });
            }
        }
        Ok((
            CpuStorage::F32(out),
            (g.b, g.c, self.in_h, self.in_w).into(),
        ))
    }
}

/// Gradient of the convolution's kernel: `Σ_b grad_b · im2col(x_b)ᵀ`, or for a 3x3
/// stride-1 padding-1 convolution that runs as a Winograd one forward, the same sum
/// in the Winograd domain (`winograd::conv_weight_grad`).
struct ConvGradWeight {
    stride: usize,
    pad: usize,
    k: usize,
}

impl CustomOp2 for ConvGradWeight {
    fn name(&self) -> &'static str {
        "nti-conv2d-grad-weight"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (&[_, c, _, _], &[_, co, _, _]) = (xl.dims(), gl.dims()) else {
            candle_core::bail!("conv2d gradient wants 4-D tensors");
        };
        let g = Geom::new(xl.dims(), &[co, c, self.k, self.k], self.stride, self.pad)?;
        if gl.dims() != [g.b, g.co, g.ho, g.wo] {
            candle_core::bail!("conv2d output gradient {:?} does not fit", gl.dims());
        }
        let (x, grad) = (slice(xs, xl)?, slice(gs, gl)?);
        let (n, kd) = (g.n(), g.kdim());
        let mut out = vec![0f32; g.co * kd];
        if let Some(m) = winograd::weight_grad_tile_for(&g) {
            winograd::conv_weight_grad(&g, m, x, grad, &mut out);
            return Ok((CpuStorage::F32(out), (g.co, g.c, g.k, g.k).into()));
        }
        for (i, (img, gr)) in x.chunks(g.in_len()).zip(grad.chunks(g.co * n)).enumerate() {
            // colᵀ (n, kd) reads col (kd, n) with swapped strides.
            if g.is_pointwise() {
                matmul((g.co, kd, n), &mut out, i > 0, gr, (n, 1), img, (1, n));
            } else {
                with_scratch(kd * n, |col| {
                    im2col(&g, img, col);
                    matmul((g.co, kd, n), &mut out, i > 0, gr, (n, 1), col, (1, n));
                });
            }
        }
        Ok((CpuStorage::F32(out), (g.co, g.c, g.k, g.k).into()))
    }
}

/// `relu(conv2d(x, w, stride, pad) + b)` (no ReLU when `relu` is false), `x` (B, C, H,
/// W), `w` (C_out, C, k, k), `b` (C_out); differentiable in all three.
pub(crate) fn conv2d_bias_act(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    stride: usize,
    pad: usize,
    relu: bool,
) -> candle_core::Result<Tensor> {
    if !applies(x) {
        let c = b.dim(0)?;
        let y = x
            .conv2d(w, pad, stride, 1, 1)?
            .broadcast_add(&b.reshape((1, c, 1, 1))?)?;
        return if relu { y.relu() } else { Ok(y) };
    }
    x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        ConvBiasAct {
            stride,
            pad,
            relu,
            scaled: false,
            filters: None,
        },
    )
}

/// `relu(conv2d(x, w) · scale + shift)`, a convolution followed by a frozen batch norm
/// folded into it (`scale`, `shift` (C_out), detached; the kernel's gradient flows
/// through the fold): the scale multiplies each output channel in the pass that adds
/// the shift, so no scaled kernel is made. CPU f32 only (callers check [`applies`]).
/// `filters` caches the kernel's Winograd transform across calls (a 3x3 stride-1
/// convolution that runs as one; see `winograd`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn conv2d_bn_act(
    x: &Tensor,
    w: &Tensor,
    scale: &Tensor,
    shift: &Tensor,
    stride: usize,
    pad: usize,
    relu: bool,
    filters: Option<&Arc<WinogradFilters>>,
) -> candle_core::Result<Tensor> {
    let packed = Tensor::stack(&[scale.detach(), shift.detach()], 0)?;
    x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &packed,
        ConvBiasAct {
            stride,
            pad,
            relu,
            scaled: true,
            filters: filters.cloned(),
        },
    )
}

/// `relu(a + b)` of two same-shape tensors: the residual join.
struct AddRelu;

impl CustomOp2 for AddRelu {
    fn name(&self) -> &'static str {
        "nti-add-relu"
    }

    fn cpu_fwd(
        &self,
        as_: &CpuStorage,
        al: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (a, b) = (slice(as_, al)?, slice(bs, bl)?);
        if al.dims() != bl.dims() {
            candle_core::bail!("add-relu of {:?} and {:?}", al.dims(), bl.dims());
        }
        let out = zip_map(a, b, |a, b| (a + b).max(0.0));
        Ok((CpuStorage::F32(out), al.shape().clone()))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let g = grad
            .contiguous()?
            .apply_op2_no_bwd(&res.contiguous()?, &ReluGrad)?;
        Ok((a.track_op().then(|| g.clone()), b.track_op().then_some(g)))
    }
}

/// `relu(a + b)`, one pass (and one node of the backward graph) instead of two.
pub(crate) fn add_relu(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    if !applies(a) {
        return (a + b)?.relu();
    }
    a.contiguous()?.apply_op2(&b.contiguous()?, AddRelu)
}

/// `a + b` with `b` the shape of `a` or of its trailing dimensions (repeated over the
/// leading ones): the residual joins and the position embeddings.
struct Add;

impl CustomOp2 for Add {
    fn name(&self) -> &'static str {
        "nti-add"
    }

    fn cpu_fwd(
        &self,
        as_: &CpuStorage,
        al: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (a, b) = (slice(as_, al)?, slice(bs, bl)?);
        if b.is_empty() || a.len() % b.len() != 0 || !al.dims().ends_with(bl.dims()) {
            candle_core::bail!("add of {:?} and {:?}", al.dims(), bl.dims());
        }
        let n = b.len();
        if n == a.len() {
            let out = zip_map(a, b, |a, b| a + b);
            return Ok((CpuStorage::F32(out), al.shape().clone()));
        }
        let mut out = vec![0f32; a.len()];
        out.par_chunks_mut(n)
            .zip(a.par_chunks(n))
            .with_min_len(rows_per_task(n))
            .for_each(|(o, a)| {
                for ((o, a), b) in o.iter_mut().zip(a).zip(b) {
                    *o = a + b;
                }
            });
        Ok((CpuStorage::F32(out), al.shape().clone()))
    }

    fn bwd(
        &self,
        a: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let gb = if !b.track_op() {
            None
        } else if b.dims() == a.dims() {
            Some(grad.clone())
        } else {
            let n = b.elem_count();
            Some(sum_rows(&grad.reshape((grad.elem_count() / n, n))?)?.reshape(b.shape())?)
        };
        Ok((a.track_op().then(|| grad.clone()), gb))
    }
}

/// `a + b`, `b` of `a`'s shape or of its trailing dimensions (broadcast over the
/// leading ones); on rayon's threads (Candle's element-wise pool spins), one node.
pub(crate) fn add(a: &Tensor, b: &Tensor) -> candle_core::Result<Tensor> {
    if !applies(a) || !a.dims().ends_with(b.dims()) || b.elem_count() == 0 {
        return a.broadcast_add(b);
    }
    a.contiguous()?.apply_op2(&b.contiguous()?, Add)
}

/// Sums of a contiguous `(rows, n)` matrix over its rows, `out[j] = Σ_r m[r, j]`: each
/// column added in row order from zero, the order of Candle's `sum(0)` (so the same
/// bits), as whole-row vector adds over blocks of columns instead of Candle's index
/// arithmetic per element. Used inside backward passes (no backward of its own).
struct ColumnSum;

impl CustomOp1 for ColumnSum {
    fn name(&self) -> &'static str {
        "nti-column-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let m = slice(s, l)?;
        let &[rows, n] = l.dims() else {
            candle_core::bail!("column sum wants a matrix, got {:?}", l.dims());
        };
        const COLS: usize = 512;
        let mut out = vec![0f32; n];
        if n > 0 {
            let per_task = (SEQUENTIAL_BELOW / (rows * COLS).max(1)).max(1);
            out.par_chunks_mut(COLS)
                .enumerate()
                .with_min_len(per_task)
                .for_each(|(i, o)| {
                    let j0 = i * COLS;
                    for r in 0..rows {
                        let row = &m[r * n + j0..r * n + j0 + o.len()];
                        for (o, v) in o.iter_mut().zip(row) {
                            *o += v;
                        }
                    }
                });
        }
        Ok((CpuStorage::F32(out), Shape::from(n)))
    }
}

/// Sums of a contiguous (B, C, H, W) tensor over all but its channels, `out[c] =
/// Σ_{b, y, x} t[b, c, y, x]`, added in Candle's `sum((0, 2, 3))` order (batch, then
/// pixels, from zero: the same bits), one task per block of channels. Used inside
/// backward passes (no backward of its own).
struct ChannelSum;

impl CustomOp1 for ChannelSum {
    fn name(&self) -> &'static str {
        "nti-channel-sum"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let t = slice(s, l)?;
        let &[b, c, h, w] = l.dims() else {
            candle_core::bail!("channel sum wants a 4-D tensor, got {:?}", l.dims());
        };
        let hw = h * w;
        let mut out = vec![0f32; c];
        out.par_iter_mut()
            .enumerate()
            .with_min_len((SEQUENTIAL_BELOW / (b * hw).max(1)).max(1))
            .for_each(|(ch, o)| {
                let mut acc = 0f32;
                for bi in 0..b {
                    let start = (bi * c + ch) * hw;
                    for v in &t[start..start + hw] {
                        acc += v;
                    }
                }
                *o = acc;
            });
        Ok((CpuStorage::F32(out), Shape::from(c)))
    }
}

/// `Σ_r m[r, ·]` of a (rows, n) matrix (Candle's `sum(0)`, the same bits on the CPU).
pub(crate) fn sum_rows(m: &Tensor) -> candle_core::Result<Tensor> {
    if !applies(m) || m.rank() != 2 {
        return m.sum(0);
    }
    m.contiguous()?.apply_op1_no_bwd(&ColumnSum)
}

/// `Σ_{b, y, x} t[b, ·, y, x]` of a (B, C, H, W) tensor (Candle's `sum((0, 2, 3))`, the
/// same bits on the CPU).
pub(crate) fn sum_channels(t: &Tensor) -> candle_core::Result<Tensor> {
    if !applies(t) || t.rank() != 4 {
        return t.sum((0, 2, 3));
    }
    t.contiguous()?.apply_op1_no_bwd(&ChannelSum)
}

/// Inverted dropout as one node: `x · mask` forward, `grad · mask` backward, with the
/// mask of multipliers (0 or 1 / (1 − p)) drawn by the caller. Candle's `x * mask`
/// gives the same values but two backward nodes' worth of work: it also computes,
/// and accumulates into a fresh zero tensor, the gradient of the mask, which nothing
/// uses.
struct Dropout {
    mask: Arc<[f32]>,
}

impl CustomOp1 for Dropout {
    fn name(&self) -> &'static str {
        "nti-dropout"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        if x.len() != self.mask.len() {
            candle_core::bail!(
                "dropout mask of {} values for {:?}",
                self.mask.len(),
                l.dims()
            );
        }
        let out = zip_map(x, &self.mask, |x, m| x * m);
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let mask = Dropout {
            mask: self.mask.clone(),
        };
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&mask)?))
    }
}

/// `x · mask` (the multipliers of an inverted dropout, one per element of `x` in
/// row-major order); one node whose backward is `grad · mask`. Elsewhere than on the
/// CPU in f32, Candle's product with the mask as a tensor.
pub(crate) fn dropout(x: &Tensor, mask: Vec<f32>) -> candle_core::Result<Tensor> {
    if mask.len() != x.elem_count() {
        candle_core::bail!("dropout mask of {} values for {:?}", mask.len(), x.dims());
    }
    if !applies(x) {
        let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
        return x.mul(&mask);
    }
    x.contiguous()?.apply_op1(Dropout { mask: mask.into() })
}

/// `x Wᵀ + b` over rows, then a ReLU when `relu`: `x` (rows, in), `W` (out, in),
/// `b` (out).
struct LinearAct {
    relu: bool,
}

impl CustomOp3 for LinearAct {
    fn name(&self) -> &'static str {
        "nti-linear-act"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (&[rows, d_in], &[d_out, w_in]) = (xl.dims(), wl.dims()) else {
            candle_core::bail!("linear wants (rows, in) and (out, in)");
        };
        let (x, w, b) = (slice(xs, xl)?, slice(ws, wl)?, slice(bs, bl)?);
        if w_in != d_in || b.len() != d_out {
            candle_core::bail!("linear: {:?} x {:?} + {}", xl.dims(), wl.dims(), b.len());
        }
        let mut out = vec![0f32; rows * d_out];
        if linear_in_row_blocks_pays(rows, d_in, d_out) {
            linear_in_row_blocks((rows, d_in, d_out), x, w, b, self.relu, &mut out);
            return Ok((CpuStorage::F32(out), (rows, d_out).into()));
        }
        if d_out > 0 {
            out.par_chunks_mut(d_out)
                .with_min_len(rows_per_task(d_out))
                .for_each(|row| row.copy_from_slice(b));
        }
        // Wᵀ (in, out) reads W (out, in) with swapped strides.
        matmul(
            (rows, d_out, d_in),
            &mut out,
            true,
            x,
            (d_in, 1),
            w,
            (1, d_in),
        );
        if self.relu && d_out > 0 {
            out.par_chunks_mut(d_out)
                .with_min_len(rows_per_task(d_out))
                .for_each(|row| row.iter_mut().for_each(|v| *v = v.max(0.0)));
        }
        Ok((CpuStorage::F32(out), (rows, d_out).into()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let g = if self.relu {
            grad.contiguous()?
                .apply_op2_no_bwd(&res.contiguous()?, &ReluGrad)?
        } else {
            grad.contiguous()?
        };
        let gx = if x.track_op() {
            Some(g.apply_op2_no_bwd(
                w,
                &MatMul {
                    transpose_lhs: false,
                },
            )?)
        } else {
            None
        };
        let gw = if w.track_op() {
            Some(g.apply_op2_no_bwd(
                x,
                &MatMul {
                    transpose_lhs: true,
                },
            )?)
        } else {
            None
        };
        let gb = if b.track_op() {
            Some(sum_rows(&g)?)
        } else {
            None
        };
        Ok((gx, gw, gb))
    }
}

/// Rows of the input per block of [`linear_in_row_blocks`] are a multiple of this: one
/// AVX-512 vector of gemm's kernel tile, so that only a block's last vector is partial.
const LINEAR_ROW_ALIGN: usize = 16;

/// `NTI_LINEAR_ROW_BLOCKS=0` (read once per process) turns [`linear_in_row_blocks`]
/// off: every linear layer through [`matmul`] as before (the same bits either way).
fn linear_row_blocks_on() -> bool {
    #[cfg(test)]
    if let Some(on) = TEST_LINEAR_ROW_BLOCKS.get() {
        return on;
    }
    static ON: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ON.get_or_init(|| std::env::var("NTI_LINEAR_ROW_BLOCKS").as_deref() != Ok("0"))
}

#[cfg(test)]
thread_local! {
    /// Test override of [`linear_row_blocks_on`] on this thread.
    static TEST_LINEAR_ROW_BLOCKS: Cell<Option<bool>> = const { Cell::new(None) };
    /// Test override of the number of blocks of [`linear_in_row_blocks`].
    static TEST_LINEAR_PARTS: Cell<Option<usize>> = const { Cell::new(None) };
}

/// Runs `f` with [`linear_in_row_blocks`] on or off on this thread (tests).
#[cfg(test)]
fn with_linear_row_blocks<R>(on: bool, f: impl FnOnce() -> R) -> R {
    with_flag(&TEST_LINEAR_ROW_BLOCKS, Some(on), f)
}

/// Whether a linear layer of `rows` inputs runs as [`linear_in_row_blocks`]: a product
/// [`matmul`] would cut into blocks (at least [`BLOCKED_GEMM_FROM`] multiply-adds) with
/// no more input rows than outputs, so that the input (which that path packs) is not
/// larger than the weight (which [`matmul`] packs): the paper preset's attention
/// projections and feed-forward layers at batch 1 (302 tokens; 80 in the decoder), and
/// the first feed-forward layer of its training batch. The small preset's products are
/// all below the threshold.
fn linear_in_row_blocks_pays(rows: usize, d_in: usize, d_out: usize) -> bool {
    rows > 0 && rows <= d_out && rows * d_in * d_out >= BLOCKED_GEMM_FROM && linear_row_blocks_on()
}

thread_local! {
    /// The transposed output block of [`linear_in_row_blocks`], kept across calls.
    static LINEAR_SCRATCH: Scratch = const { Cell::new(Vec::new()) };
}

/// `out (rows, d_out) = x (rows, d_in) · Wᵀ + b`, then a ReLU when `relu`, in blocks
/// of whole input rows, one rayon task and one single-threaded gemm per block: one
/// block per thread (a multiple of [`LINEAR_ROW_ALIGN`] rows; 160 and 142 of the
/// encoder's 302 on two threads), so that the threads finish together and each reads
/// the weight once. The blocks may follow the thread count because they do not change
/// a bit of the result (below).
///
/// Each block computes its output transposed, `(W · x_blockᵀ)` as a (d_out, rows)
/// matrix in a thread-local buffer seeded with the bias, and writes it back row-major
/// with the ReLU while it is still in cache. In that orientation gemm packs the block
/// of inputs (302 x 512 values for the paper encoder) and reads the weight in place
/// along its rows, where the row-major product makes it pack the weight (1.6 M values
/// for a feed-forward layer) at every call, a strided gather that was about a tenth
/// of paper inference's CPU samples. Every output element is the same sum in the same
/// order as through [`matmul`] (gemm's kernels take the depth in the same chunks and
/// order whichever operand they pack; the bias is the initial value both ways), so the
/// bits are the same (tested).
fn linear_in_row_blocks(
    (rows, d_in, d_out): (usize, usize, usize),
    x: &[f32],
    w: &[f32],
    b: &[f32],
    relu: bool,
    out: &mut [f32],
) {
    assert!(x.len() >= rows * d_in && w.len() >= d_out * d_in && b.len() >= d_out);
    assert!(out.len() >= rows * d_out && rows > 0 && d_out > 0);
    let threads = rayon::current_num_threads().max(1);
    #[cfg(test)]
    let threads = TEST_LINEAR_PARTS.get().unwrap_or(threads);
    let block = rows.div_ceil(threads).next_multiple_of(LINEAR_ROW_ALIGN);
    out[..rows * d_out]
        .par_chunks_mut(block * d_out)
        .enumerate()
        .for_each(|(i, y)| {
            let (lo, rb) = (i * block, y.len() / d_out);
            with_buffer(&LINEAR_SCRATCH, rb * d_out, |yt| {
                for (row, &bias) in yt.chunks_exact_mut(rb).zip(b) {
                    row.fill(bias);
                }
                // SAFETY: rows lo..lo + rb of `x` (rb·d_in values from lo·d_in) and all
                // of `w` lie inside the slices (asserted above); `yt` (d_out, rb) is this
                // task's own buffer, written column-major from gemm's point of view
                // (row stride 1, column stride rb).
                unsafe {
                    gemm(
                        rb,
                        d_out,
                        d_in,
                        yt.as_mut_ptr(),
                        rb as isize,
                        1,
                        true,
                        x[lo * d_in..].as_ptr(),
                        1,
                        d_in as isize,
                        w.as_ptr(),
                        d_in as isize,
                        1,
                        1.0,
                        1.0,
                        false,
                        false,
                        false,
                        Parallelism::None,
                    )
                }
                transpose_block(yt, rb, y, relu);
            })
        });
}

/// `y (rb, d_out)` = the transpose of `yt (d_out, rb)`, through a ReLU when `relu`;
/// eight rows of `y` at a time, so that each read of `yt` is a run of eight values and
/// the writes fill eight rows' cache lines together.
fn transpose_block(yt: &[f32], rb: usize, y: &mut [f32], relu: bool) {
    const ROWS: usize = 8;
    let d_out = y.len() / rb.max(1);
    for (r8, ys) in y.chunks_mut(ROWS * d_out).enumerate() {
        let (r0, rn) = (r8 * ROWS, ys.len() / d_out);
        for (o, col) in yt.chunks_exact(rb).enumerate().take(d_out) {
            for (i, &v) in col[r0..r0 + rn].iter().enumerate() {
                ys[i * d_out + o] = if relu { v.max(0.0) } else { v };
            }
        }
    }
}

/// Row-major `a · b` (or `aᵀ · b`) of two contiguous matrices, no backward.
struct MatMul {
    transpose_lhs: bool,
}

impl CustomOp2 for MatMul {
    fn name(&self) -> &'static str {
        "nti-matmul"
    }

    fn cpu_fwd(
        &self,
        as_: &CpuStorage,
        al: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (&[ar, ac], &[br, bc]) = (al.dims(), bl.dims()) else {
            candle_core::bail!("matmul wants matrices");
        };
        let (a, b) = (slice(as_, al)?, slice(bs, bl)?);
        let (m, k, lhs_strides) = if self.transpose_lhs {
            (ac, ar, (1, ac))
        } else {
            (ar, ac, (ac, 1))
        };
        if k != br {
            candle_core::bail!("matmul: {:?} by {:?}", al.dims(), bl.dims());
        }
        let mut out = vec![0f32; m * bc];
        matmul((m, bc, k), &mut out, false, a, lhs_strides, b, (bc, 1));
        Ok((CpuStorage::F32(out), (m, bc).into()))
    }
}

/// `x Wᵀ + b` over the last dimension of an input of any rank, then a ReLU when
/// `relu`; one gemm with the bias as its initial value (one backward node).
pub(crate) fn linear(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    relu: bool,
) -> candle_core::Result<Tensor> {
    let dims = x.dims().to_vec();
    let Some(&last) = dims.last() else {
        candle_core::bail!("linear of a scalar");
    };
    let rows = x.elem_count() / last.max(1);
    let mut out = dims;
    let n = out.len();
    out[n - 1] = w.dim(0)?;
    let y = if applies(x) {
        x.contiguous()?.reshape((rows, last))?.apply_op3(
            &w.contiguous()?,
            &b.contiguous()?,
            LinearAct { relu },
        )?
    } else {
        let y = x.reshape((rows, last))?.matmul(&w.t()?)?.broadcast_add(b)?;
        if relu {
            y.relu()?
        } else {
            y
        }
    };
    y.reshape(out)
}

/// Layer norm over the last dimension, `(x − mean) / sqrt(var + eps) · w + b`.
struct LayerNormOp {
    eps: f32,
}

/// Per-row mean and 1 / sqrt(var + eps), two passes as PyTorch (centred variance).
fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let n = row.len() as f32;
    let mean = row.iter().sum::<f32>() / n;
    let var = row.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    (mean, 1.0 / (var + eps).sqrt())
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "nti-layer-norm"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        bs: &CpuStorage,
        bl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (x, w, b) = (slice(xs, xl)?, slice(ws, wl)?, slice(bs, bl)?);
        let d = w.len();
        if d == 0 || b.len() != d || xl.dims().last() != Some(&d) {
            candle_core::bail!("layer norm of {:?} with {} weights", xl.dims(), d);
        }
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(d)
            .zip(x.par_chunks(d))
            .with_min_len(rows_per_task(d).max(64))
            .for_each(|(o, r)| {
                let (mean, inv) = row_stats(r, self.eps);
                for (((o, v), w), b) in o.iter_mut().zip(r).zip(w).zip(b) {
                    *o = (v - mean) * inv * w + b;
                }
            });
        Ok((CpuStorage::F32(out), xl.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = w.dim(0)?;
        let rows = x.elem_count() / d;
        // (rows + 2, d): dx, then dw, then db.
        let packed =
            x.apply_op3_no_bwd(w, &grad.contiguous()?, &LayerNormGrad { eps: self.eps })?;
        let gx = packed.narrow(0, 0, rows)?.reshape(x.shape())?;
        let gw = packed.narrow(0, rows, 1)?.reshape(d)?;
        let gb = packed.narrow(0, rows + 1, 1)?.reshape(d)?;
        Ok((
            x.track_op().then_some(gx),
            w.track_op().then_some(gw),
            b.track_op().then_some(gb),
        ))
    }
}

/// Backward of [`LayerNormOp`]: args (x, w, grad), result (rows + 2, d) packing dx,
/// dw and db. The sums over rows run in fixed blocks added in order (deterministic).
struct LayerNormGrad {
    eps: f32,
}

impl CustomOp3 for LayerNormGrad {
    fn name(&self) -> &'static str {
        "nti-layer-norm-grad"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        ws: &CpuStorage,
        wl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (x, w, g) = (slice(xs, xl)?, slice(ws, wl)?, slice(gs, gl)?);
        let d = w.len();
        if d == 0 || g.len() != x.len() || x.len() % d != 0 {
            candle_core::bail!("layer norm gradient of {:?}", xl.dims());
        }
        let rows = x.len() / d;
        let mut out = vec![0f32; (rows + 2) * d];
        let (dx, sums) = out.split_at_mut(rows * d);
        const BLOCK: usize = 64;
        let partial: Vec<Vec<f32>> = dx
            .par_chunks_mut(BLOCK * d)
            .zip(x.par_chunks(BLOCK * d).zip(g.par_chunks(BLOCK * d)))
            .map(|(dxb, (xb, gb))| {
                let mut acc = vec![0f32; 2 * d];
                for ((dxr, xr), gr) in dxb.chunks_mut(d).zip(xb.chunks(d)).zip(gb.chunks(d)) {
                    let (mean, inv) = row_stats(xr, self.eps);
                    let (mut s1, mut s2) = (0f32, 0f32);
                    for (i, (v, gv)) in xr.iter().zip(gr).enumerate() {
                        let xhat = (v - mean) * inv;
                        let gy = gv * w[i];
                        s1 += gy;
                        s2 += gy * xhat;
                        acc[i] += gv * xhat;
                        acc[d + i] += gv;
                    }
                    let (m1, m2) = (s1 / d as f32, s2 / d as f32);
                    for (i, (o, v)) in dxr.iter_mut().zip(xr).enumerate() {
                        let xhat = (v - mean) * inv;
                        *o = inv * (gr[i] * w[i] - m1 - xhat * m2);
                    }
                }
                acc
            })
            .collect();
        for acc in partial {
            for (s, a) in sums.iter_mut().zip(acc) {
                *s += a;
            }
        }
        Ok((CpuStorage::F32(out), (rows + 2, d).into()))
    }
}

/// Layer norm over the last dimension (one node, one pass; PyTorch's formula).
pub(crate) fn layer_norm(
    x: &Tensor,
    w: &Tensor,
    b: &Tensor,
    eps: f64,
) -> candle_core::Result<Tensor> {
    if !applies(x) {
        let mean = x.mean_keepdim(candle_core::D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(candle_core::D::Minus1)?;
        let normed = centred.broadcast_div(&(var + eps)?.sqrt()?)?;
        return normed.broadcast_mul(w)?.broadcast_add(b);
    }
    x.contiguous()?.apply_op3(
        &w.contiguous()?,
        &b.contiguous()?,
        LayerNormOp { eps: eps as f32 },
    )
}

/// Softmax over the last dimension.
struct Softmax;

impl CustomOp1 for Softmax {
    fn name(&self) -> &'static str {
        "nti-softmax"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = slice(s, l)?;
        let d = *l.dims().last().unwrap_or(&0);
        if d == 0 {
            candle_core::bail!("softmax over an empty dimension");
        }
        let mut out = vec![0f32; x.len()];
        out.par_chunks_mut(d)
            .zip(x.par_chunks(d))
            .with_min_len(rows_per_task(d).max(64))
            .for_each(|(o, r)| {
                let m = r.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b));
                let mut sum = 0f32;
                for (o, v) in o.iter_mut().zip(r) {
                    *o = (v - m).exp();
                    sum += *o;
                }
                o.iter_mut().for_each(|v| *v /= sum);
            });
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(
            res.contiguous()?
                .apply_op2_no_bwd(&grad.contiguous()?, &SoftmaxGrad)?,
        ))
    }
}

/// Backward of [`Softmax`]: args (y, grad), `y · (grad − Σ grad · y)` per row.
struct SoftmaxGrad;

impl CustomOp2 for SoftmaxGrad {
    fn name(&self) -> &'static str {
        "nti-softmax-grad"
    }

    fn cpu_fwd(
        &self,
        ys: &CpuStorage,
        yl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (y, g) = (slice(ys, yl)?, slice(gs, gl)?);
        let d = *yl.dims().last().unwrap_or(&0);
        if d == 0 || y.len() != g.len() {
            candle_core::bail!("softmax gradient of {:?}", yl.dims());
        }
        let mut out = vec![0f32; y.len()];
        out.par_chunks_mut(d)
            .zip(y.par_chunks(d).zip(g.par_chunks(d)))
            .with_min_len(rows_per_task(d).max(64))
            .for_each(|(o, (y, g))| {
                let dot: f32 = y.iter().zip(g).map(|(a, b)| a * b).sum();
                for ((o, y), g) in o.iter_mut().zip(y).zip(g) {
                    *o = y * (g - dot);
                }
            });
        Ok((CpuStorage::F32(out), yl.shape().clone()))
    }
}

/// Softmax over the last dimension (one node; its backward is one pass).
pub(crate) fn softmax_last_dim(x: &Tensor) -> candle_core::Result<Tensor> {
    if !applies(x) {
        return candle_nn::ops::softmax(x, candle_core::D::Minus1);
    }
    x.contiguous()?.apply_op1(Softmax)
}

/// ResNet's 3x3, stride-2, padding-1 max-pool of a non-negative map (it follows a
/// ReLU, so the zero padding is exact); the gradient goes to the first maximum of each
/// window in row-major order.
struct MaxPool3s2;

impl MaxPool3s2 {
    fn out_size(n: usize) -> usize {
        (n - 1) / 2 + 1
    }
}

impl CustomOp1 for MaxPool3s2 {
    fn name(&self) -> &'static str {
        "nti-max-pool-3x3-s2"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let &[b, c, h, w] = l.dims() else {
            candle_core::bail!("max-pool wants a 4-D input, got {:?}", l.dims());
        };
        if h == 0 || w == 0 {
            candle_core::bail!("max-pool of an empty {h}x{w} map");
        }
        let x = slice(s, l)?;
        let (ho, wo) = (Self::out_size(h), Self::out_size(w));
        let mut out = vec![0f32; b * c * ho * wo];
        out.par_chunks_mut(ho * wo)
            .zip(x.par_chunks(h * w))
            .with_min_len(rows_per_task(h * w))
            .for_each(|(dst, src)| {
                // Separable: the maximum over the window's rows (whole rows at a time),
                // then over its columns. The input is ≥ 0, so 0 stands in for the
                // padding.
                // The row maximum is split into its even and odd columns, so that the
                // window over columns 2·ox − 1, 2·ox, 2·ox + 1 is odd[ox − 1], even[ox],
                // odd[ox]: three contiguous runs.
                let mut rows_max = vec![0f32; 2 * wo];
                let (mut even, mut odd) = (vec![0f32; wo], vec![0f32; wo]);
                for (oy, out) in dst.chunks_mut(wo).enumerate() {
                    rows_max.fill(0.0);
                    for y in (2 * oy).saturating_sub(1)..(2 * oy + 2).min(h) {
                        for (m, v) in rows_max.iter_mut().zip(&src[y * w..(y + 1) * w]) {
                            *m = m.max(*v);
                        }
                    }
                    for ((e, o), pair) in
                        even.iter_mut().zip(odd.iter_mut()).zip(rows_max.chunks(2))
                    {
                        (*e, *o) = (pair[0], pair[1]);
                    }
                    out[0] = even[0].max(odd[0]);
                    for ((o, (&e, &od)), &prev) in out[1..]
                        .iter_mut()
                        .zip(even[1..].iter().zip(&odd[1..]))
                        .zip(&odd[..wo - 1])
                    {
                        *o = prev.max(e).max(od);
                    }
                }
            });
        Ok((CpuStorage::F32(out), (b, c, ho, wo).into()))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some(
            arg.apply_op2_no_bwd(&grad.contiguous()?, &MaxPoolGrad)?,
        ))
    }
}

/// Gradient of [`MaxPool3s2`]: args (input, output gradient).
struct MaxPoolGrad;

impl CustomOp2 for MaxPoolGrad {
    fn name(&self) -> &'static str {
        "nti-max-pool-3x3-s2-grad"
    }

    fn cpu_fwd(
        &self,
        xs: &CpuStorage,
        xl: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let &[b, c, h, w] = xl.dims() else {
            candle_core::bail!("max-pool gradient wants a 4-D input");
        };
        if h == 0 || w == 0 {
            candle_core::bail!("max-pool gradient of an empty {h}x{w} map");
        }
        let (ho, wo) = (MaxPool3s2::out_size(h), MaxPool3s2::out_size(w));
        if gl.dims() != [b, c, ho, wo] {
            candle_core::bail!("max-pool output gradient {:?} does not fit", gl.dims());
        }
        let (x, grad) = (slice(xs, xl)?, slice(gs, gl)?);
        let mut out = vec![0f32; b * c * h * w];
        out.par_chunks_mut(h * w)
            .zip(x.par_chunks(h * w).zip(grad.par_chunks(ho * wo)))
            .with_min_len(rows_per_task(h * w))
            .for_each(|(dst, (src, gr))| {
                for oy in 0..ho {
                    let rows = (2 * oy).saturating_sub(1)..(2 * oy + 2).min(h);
                    for ox in 0..wo {
                        let cols = (2 * ox).saturating_sub(1)..(2 * ox + 2).min(w);
                        // First maximum in row-major order; with the implicit zero
                        // padding the maximum is ≥ 0.
                        let (mut m, mut at) = (0f32, None);
                        for y in rows.clone() {
                            for x in cols.clone() {
                                let v = src[y * w + x];
                                if v > m || at.is_none() && v >= m {
                                    m = v;
                                    at = Some(y * w + x);
                                }
                            }
                        }
                        if let Some(i) = at {
                            dst[i] += gr[oy * wo + ox];
                        }
                    }
                }
            });
        Ok((CpuStorage::F32(out), xl.shape().clone()))
    }
}

/// 3x3, stride-2, padding-1 max-pool of a non-negative (B, C, H, W) map.
pub(crate) fn max_pool_3x3_s2(x: &Tensor) -> candle_core::Result<Tensor> {
    if !applies(x) {
        candle_core::bail!("the fast max-pool runs on the CPU in f32");
    }
    x.contiguous()?.apply_op1(MaxPool3s2)
}

/// The scalars of one AdamW update of one tensor.
#[derive(Clone, Copy, Debug)]
pub(crate) struct AdamW {
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// Bias corrections `1 − β₁ᵗ`, `1 − β₂ᵗ`.
    pub bias_correction: (f64, f64),
    /// Added to `sqrt(v̂)`.
    pub eps: f64,
    /// Learning rate of this step.
    pub lr: f64,
    /// Decoupled weight decay.
    pub weight_decay: f64,
    /// Factor of the gradient (gradient-norm clipping), `None` for 1; applied as
    /// Candle's `g * s` would be.
    pub grad_scale: Option<f64>,
}

/// The update's scalars as Candle's scalar ops convert them (`x * s` is `x · f32(s) +
/// 0`, `x / s` is `x · f32(1 / s) + 0`, `x + s` is `x · 1 + f32(s)`), so that the fused
/// update gives the same bits as the composed one.
#[derive(Clone, Copy)]
struct AdamWF32 {
    b1: f32,
    c1: f32,
    b2: f32,
    c2: f32,
    inv_bc1: f32,
    inv_bc2: f32,
    eps: f32,
    decay: f32,
    lr: f32,
    grad_scale: Option<f32>,
}

impl AdamW {
    fn f32s(&self) -> AdamWF32 {
        AdamWF32 {
            b1: self.beta1 as f32,
            c1: (1.0 - self.beta1) as f32,
            b2: self.beta2 as f32,
            c2: (1.0 - self.beta2) as f32,
            inv_bc1: (1.0 / self.bias_correction.0) as f32,
            inv_bc2: (1.0 / self.bias_correction.1) as f32,
            eps: self.eps as f32,
            decay: (1.0 - self.lr * self.weight_decay) as f32,
            lr: self.lr as f32,
            grad_scale: self.grad_scale.map(|s| s as f32),
        }
    }
}

/// In place: `m ← β₁ m + (1 − β₁) g` (moment 1) or `v ← β₂ v + (1 − β₂) g²` (moment 2).
struct AdamWMoment {
    s: AdamWF32,
    second: bool,
}

fn slice_mut<'a>(s: &'a mut CpuStorage, l: &Layout) -> candle_core::Result<&'a mut [f32]> {
    let CpuStorage::F32(v) = s else {
        candle_core::bail!("fast kernels take f32 tensors");
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&mut v[a..b]),
        None => candle_core::bail!("fast kernels take contiguous tensors"),
    }
}

const UPDATE_CHUNK: usize = 1 << 15;

impl candle_core::InplaceOp2 for AdamWMoment {
    fn name(&self) -> &'static str {
        "nti-adamw-moment"
    }

    fn cpu_fwd(
        &self,
        ms: &mut CpuStorage,
        ml: &Layout,
        gs: &CpuStorage,
        gl: &Layout,
    ) -> candle_core::Result<()> {
        let (m, g) = (slice_mut(ms, ml)?, slice(gs, gl)?);
        if m.len() != g.len() {
            candle_core::bail!("moment of {} values, gradient of {}", m.len(), g.len());
        }
        let s = self.s;
        let second = self.second;
        m.par_chunks_mut(UPDATE_CHUNK)
            .zip(g.par_chunks(UPDATE_CHUNK))
            .for_each(|(m, g)| {
                for (m, &g) in m.iter_mut().zip(g) {
                    // The clipped gradient as Candle's `g * s` gives it: g · s + 0.
                    let g = match s.grad_scale {
                        Some(f) => g * f + 0.0,
                        None => g,
                    };
                    // Candle's order: (m · b + 0) + (g · c + 0), g² as g · g.
                    *m = if second {
                        (*m * s.b2 + 0.0) + ((g * g) * s.c2 + 0.0)
                    } else {
                        (*m * s.b1 + 0.0) + (g * s.c1 + 0.0)
                    };
                }
            });
        Ok(())
    }
}

/// In place: `w ← w (1 − lr·wd) − lr · m̂ / (sqrt(v̂) + eps)` from the new moments.
struct AdamWWeights {
    s: AdamWF32,
}

impl candle_core::InplaceOp3 for AdamWWeights {
    fn name(&self) -> &'static str {
        "nti-adamw-weights"
    }

    fn cpu_fwd(
        &self,
        ws: &mut CpuStorage,
        wl: &Layout,
        ms: &CpuStorage,
        ml: &Layout,
        vs: &CpuStorage,
        vl: &Layout,
    ) -> candle_core::Result<()> {
        let (w, m, v) = (slice_mut(ws, wl)?, slice(ms, ml)?, slice(vs, vl)?);
        if w.len() != m.len() || w.len() != v.len() {
            candle_core::bail!(
                "AdamW of {} weights with {} / {} moments",
                w.len(),
                m.len(),
                v.len()
            );
        }
        let s = self.s;
        w.par_chunks_mut(UPDATE_CHUNK)
            .zip(m.par_chunks(UPDATE_CHUNK).zip(v.par_chunks(UPDATE_CHUNK)))
            .for_each(|(w, (m, v))| {
                for ((w, &m), &v) in w.iter_mut().zip(m).zip(v) {
                    let m_hat = m * s.inv_bc1 + 0.0;
                    let v_hat = v * s.inv_bc2 + 0.0;
                    let step = m_hat / (v_hat.sqrt() * 1.0 + s.eps);
                    *w = (*w * s.decay + 0.0) - (step * s.lr + 0.0);
                }
            });
        Ok(())
    }
}

/// `Σ x²` over every element of `x`, accumulated in f64: on contiguous f32 CPU tensors
/// in blocks of 32 k values summed in order (deterministic, no temporary tensor);
/// elsewhere Candle's `sqr` and `sum_all`.
pub(crate) fn sum_of_squares(x: &Tensor) -> candle_core::Result<f64> {
    if applies(x) && x.is_contiguous() {
        let (st, l) = x.storage_and_layout();
        if let candle_core::Storage::Cpu(cpu) = &*st {
            let v = slice(cpu, l)?;
            let parts: Vec<f64> = v
                .par_chunks(UPDATE_CHUNK)
                .map(|c| c.iter().map(|&a| f64::from(a) * f64::from(a)).sum::<f64>())
                .collect();
            return Ok(parts.iter().sum());
        }
    }
    Ok(f64::from(x.sqr()?.sum_all()?.to_scalar::<f32>()?))
}

/// One AdamW update of `w` with moments `m`, `v` and gradient `g`: in place, three
/// passes, on contiguous f32 CPU tensors (moments it owns alone); elsewhere Candle's
/// composed ops, which give the same bits.
pub(crate) fn adamw_update(
    w: &candle_core::Var,
    m: &mut Tensor,
    v: &mut Tensor,
    g: &Tensor,
    opt: &AdamW,
) -> candle_core::Result<()> {
    let fused = applies(m)
        && [w.as_tensor(), &*m, &*v, g]
            .iter()
            .all(|t| t.is_contiguous() && t.dtype() == DType::F32 && t.device().is_cpu())
        && w.shape() == m.shape()
        && m.shape() == v.shape()
        && v.shape() == g.shape();
    if fused {
        let s = opt.f32s();
        m.inplace_op2(g, &AdamWMoment { s, second: false })?;
        v.inplace_op2(g, &AdamWMoment { s, second: true })?;
        return w.as_tensor().inplace_op3(m, v, &AdamWWeights { s });
    }
    let (bc1, bc2) = opt.bias_correction;
    let scaled;
    let g = match opt.grad_scale {
        Some(f) => {
            scaled = (g * f)?;
            &scaled
        }
        None => g,
    };
    *m = ((&*m * opt.beta1)? + (g * (1.0 - opt.beta1))?)?;
    *v = ((&*v * opt.beta2)? + (g.sqr()? * (1.0 - opt.beta2))?)?;
    let m_hat = (&*m / bc1)?;
    let v_hat = (&*v / bc2)?;
    let step = (m_hat / (v_hat.sqrt()? + opt.eps)?)?;
    let cur = w.as_tensor().detach();
    let new = ((cur * (1.0 - opt.lr * opt.weight_decay))? - (step * opt.lr)?)?;
    w.set(&new)
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor, Var};

    use super::testing::{max_diff, max_value, seeded, weighted_sum_grads};
    use super::*;

    /// The stock-ops switch of a test travels with a step handed to the pool (else the
    /// comparisons of stock and fast steps would compare the fast kernels with
    /// themselves), and leaves the worker as it was.
    #[test]
    fn the_stock_switch_follows_a_step_into_the_pool() {
        let t = seeded(&[4], 1);
        assert!(in_pool(true, || applies(&t)));
        assert!(!with_stock_ops(|| in_pool(true, || applies(&t))));
        assert!(in_pool(true, || applies(&t)));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let restored = pool.install(|| {
            let inner = with_stock_ops(|| applies(&t));
            (inner, applies(&t))
        });
        assert_eq!(restored, (false, true));
    }

    /// A step handed to the pool with its warm helpers: parallel work inside it gives
    /// the sequential result, a panic inside it reaches the caller and leaves the pool
    /// usable (the helpers stop with the step), and steps handed over from several
    /// threads at once (each one's helper may land on a thread busy with another's
    /// step, or on the step's own thread while it waits) all finish with their own
    /// results.
    #[test]
    fn steps_in_the_pool_with_warm_helpers_finish_with_their_results() {
        use std::time::{Duration, Instant};
        let sum = |seed: u64| -> u64 {
            in_pool(true, || {
                let mut total = 0;
                for round in 0..20u64 {
                    // A serial stretch (the helper waits for work) ...
                    let start = Instant::now();
                    while start.elapsed() < Duration::from_micros(200) {
                        std::hint::spin_loop();
                    }
                    // ... then a parallel loop and a join it can take parts of.
                    let v: u64 = (0..4096usize)
                        .into_par_iter()
                        .with_min_len(64)
                        .map(|i| (i as u64 * 31 + seed + round) % 1009)
                        .sum();
                    let (a, b) = rayon::join(|| v + 1, || v + 2);
                    total += a + b;
                }
                total
            })
        };
        let expected = |seed: u64| -> u64 {
            (0..20u64)
                .map(|round| {
                    let v: u64 = (0..4096u64).map(|i| (i * 31 + seed + round) % 1009).sum();
                    2 * v + 3
                })
                .sum()
        };
        assert_eq!(sum(7), expected(7));

        let start = Instant::now();
        let caught =
            std::panic::catch_unwind(|| in_pool(true, || -> u64 { panic!("inside a step") }));
        assert!(caught.is_err());
        assert_eq!(sum(8), expected(8));
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "the pool stalled"
        );

        let results: Vec<u64> = std::thread::scope(|s| {
            let handles: Vec<_> = (0..4u64)
                .map(|t| s.spawn(move || (0..5u64).map(|k| sum(10 * t + k)).sum::<u64>()))
                .collect();
            handles.into_iter().map(|h| h.join().unwrap()).collect()
        });
        for (t, r) in results.into_iter().enumerate() {
            let t = t as u64;
            assert_eq!(r, (0..5u64).map(|k| expected(10 * t + k)).sum::<u64>());
        }
    }

    /// The blocked product (large enough to be cut, cut by rows and by columns, with a
    /// ragged last block, transposed and strided operands, accumulating or not)
    /// against a direct f64 sum, and bit for bit the same on a one-thread pool as on
    /// the global pool (the cut does not depend on the thread count).
    #[test]
    fn blocked_matmul_matches_a_direct_product_for_any_thread_count() {
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let value = |i: usize, s: f32| (i as f32 * 0.731 + s).sin() * 1.3;
        // (m, n, k, lhs stored transposed, accumulate)
        for (m, n, k, lhs_t, acc) in [
            (500, 300, 120, false, false),
            (500, 300, 120, true, true),
            (120, 900, 160, false, true),
            (120, 900, 160, true, false),
        ] {
            assert!(m * n * k >= BLOCKED_GEMM_FROM);
            let lhs: Vec<f32> = (0..m * k).map(|i| value(i, 0.3)).collect();
            // rhs (k, n) stored with a row stride of n + 3 (padding between rows).
            let rhs: Vec<f32> = (0..k * (n + 3)).map(|i| value(i, 1.7)).collect();
            let init: Vec<f32> = (0..m * n).map(|i| value(i, 2.9)).collect();
            let lhs_strides = if lhs_t { (1, m) } else { (k, 1) };
            let run = || {
                let mut dst = init.clone();
                matmul(
                    (m, n, k),
                    &mut dst,
                    acc,
                    &lhs,
                    lhs_strides,
                    &rhs,
                    (n + 3, 1),
                );
                dst
            };
            let here = run();
            assert_eq!(here, run(), "not deterministic");
            let alone = one.install(run);
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&here), bits(&alone), "depends on the thread count");
            for i in 0..m {
                for j in 0..n {
                    let mut want = if acc { init[i * n + j] as f64 } else { 0.0 };
                    for p in 0..k {
                        let a = lhs[i * lhs_strides.0 + p * lhs_strides.1] as f64;
                        want += a * rhs[p * (n + 3) + j] as f64;
                    }
                    let got = here[i * n + j] as f64;
                    assert!(
                        (got - want).abs() <= 1e-4 * (1.0 + want.abs()),
                        "({m}, {n}, {k}) at ({i}, {j}): {got} vs {want}"
                    );
                }
            }
        }
    }

    /// Linear layers in blocks of transposed rows: the paper preset's shapes (302
    /// encoder tokens, 80 decoder queries; the attention projections and both
    /// feed-forward layers) and ragged ones give bit for bit the output of the
    /// row-major product (the switch off), with and without the ReLU, on the global
    /// pool and on pools of one and three threads (one to three blocks of different
    /// sizes), and match a direct f64 sum.
    #[test]
    fn linear_in_row_blocks_gives_the_row_major_products_bits() {
        let pools: Vec<_> = [1, 3]
            .into_iter()
            .map(|n| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(n)
                    .build()
                    .unwrap()
            })
            .collect();
        let bits = |t: &Tensor| {
            t.flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        for (seed, (rows, d_in, d_out, relu)) in [
            (302, 512, 512, false),
            (302, 512, 3200, true),
            (302, 3200, 512, false),
            (80, 512, 512, false),
            (80, 512, 3200, true),
            (130, 160, 900, true),
            (66, 301, 1000, false),
        ]
        .into_iter()
        .enumerate()
        {
            let seed = seed as u64 * 10;
            assert!(linear_in_row_blocks_pays(rows, d_in, d_out));
            let x = seeded(&[rows, d_in], seed + 1);
            let w = (seeded(&[d_out, d_in], seed + 2) * 0.05).unwrap();
            let b = seeded(&[d_out], seed + 3);
            let run = |on: bool| with_linear_row_blocks(on, || linear(&x, &w, &b, relu).unwrap());
            let blocks = run(true);
            assert_eq!(blocks.dims(), &[rows, d_out]);
            let whole = run(false);
            let tag = format!("({rows}, {d_in}) -> {d_out}, relu {relu}");
            assert_eq!(bits(&blocks), bits(&whole), "{tag}: not the row-major bits");
            for pool in &pools {
                let other = pool.install(|| run(true));
                assert_eq!(bits(&blocks), bits(&other), "{tag}: thread count");
            }
            let (xv, wv, bv, yv) = (
                x.to_vec2::<f32>().unwrap(),
                w.to_vec2::<f32>().unwrap(),
                b.to_vec1::<f32>().unwrap(),
                blocks.to_vec2::<f32>().unwrap(),
            );
            for r in (0..rows).step_by(7) {
                for o in (0..d_out).step_by(11) {
                    let mut want = bv[o] as f64;
                    for k in 0..d_in {
                        want += xv[r][k] as f64 * wv[o][k] as f64;
                    }
                    if relu {
                        want = want.max(0.0);
                    }
                    let got = yv[r][o] as f64;
                    assert!(
                        (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
                        "{tag} at ({r}, {o}): {got} vs {want}"
                    );
                }
            }
        }
        // Below the blocked products' size, or with more rows than outputs, the
        // row-major product serves the layer.
        assert!(!linear_in_row_blocks_pays(8, 64, 64));
        assert!(!linear_in_row_blocks_pays(604, 512, 512));
        assert!(!linear_in_row_blocks_pays(0, 512, 512));
    }

    /// A kernel's scratch survives another kernel call nested on its own thread (issue
    /// 15's race): a rayon worker waiting inside a parallel loop runs queued work
    /// meanwhile. Forced here: the other worker steals the loop's second half, which
    /// waits for a call queued on this worker; this worker then runs that call inside
    /// the loop, while its own scratch is lent out.
    #[test]
    fn scratch_survives_a_call_nested_on_its_thread_by_work_stealing() {
        use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
        use std::time::{Duration, Instant};

        fn wait_for(flag: &AtomicBool) {
            let start = Instant::now();
            while !flag.load(Ordering::Acquire) {
                assert!(
                    start.elapsed() < Duration::from_secs(60),
                    "rayon never ran it"
                );
                std::thread::yield_now();
            }
        }
        /// Sets its flag when dropped (a panic included).
        struct Raise<'a>(&'a AtomicBool);
        impl Drop for Raise<'_> {
            fn drop(&mut self) {
                self.0.store(true, Ordering::Release);
            }
        }

        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let (stolen, nested_done) = (AtomicBool::new(false), AtomicBool::new(false));
        let (outer_on, nested_on) = (AtomicUsize::new(usize::MAX), AtomicUsize::new(0));
        let (outer_intact, kept) = pool.install(|| {
            rayon::scope(|s| {
                outer_on.store(rayon::current_thread_index().unwrap(), Ordering::Release);
                let intact = with_scratch(4096, |outer| {
                    outer.fill(1.0);
                    rayon::join(
                        || {
                            wait_for(&stolen);
                            s.spawn(|_| {
                                let _done = Raise(&nested_done);
                                let on = rayon::current_thread_index().unwrap();
                                nested_on.store(on, Ordering::Release);
                                with_scratch(8192, |inner| inner.fill(2.0));
                            });
                        },
                        || {
                            stolen.store(true, Ordering::Release);
                            wait_for(&nested_done);
                        },
                    );
                    outer.iter().all(|&v| v == 1.0)
                });
                let kept = SCRATCH.take();
                let len = kept.len();
                SCRATCH.set(kept);
                (intact, len)
            })
        });
        assert_eq!(
            outer_on.load(Ordering::Acquire),
            nested_on.load(Ordering::Acquire),
            "the nested call ran on another thread: the test did not nest"
        );
        assert!(
            outer_intact,
            "the nested call wrote into the outer call's scratch"
        );
        // The thread keeps the larger of the two buffers for later calls.
        assert_eq!(kept, 8192);
    }

    fn stock_relu(y: &Tensor, b: &Tensor, relu: bool) -> Tensor {
        let c = b.dim(0).unwrap();
        let y = y.broadcast_add(&b.reshape((1, c, 1, 1)).unwrap()).unwrap();
        if relu {
            y.relu().unwrap()
        } else {
            y
        }
    }

    /// The convolution from Candle's differentiable primitives (padding, index_select,
    /// matmul), a reference for shapes where Candle's own conv2d backward fails.
    fn reference_conv(x: &Tensor, w: &Tensor, s: usize, p: usize) -> Tensor {
        let (b, c, h, wi) = x.dims4().unwrap();
        let (co, _, k, _) = w.dims4().unwrap();
        let (ho, wo) = ((h + 2 * p - k) / s + 1, (wi + 2 * p - k) / s + 1);
        let xp = x
            .pad_with_zeros(2, p, p)
            .unwrap()
            .pad_with_zeros(3, p, p)
            .unwrap();
        let idx = |off: usize, n: usize| {
            let v: Vec<u32> = (0..n).map(|o| (off + s * o) as u32).collect();
            Tensor::from_vec(v, n, &Device::Cpu).unwrap()
        };
        let mut out: Option<Tensor> = None;
        for ky in 0..k {
            for kx in 0..k {
                let v = xp
                    .index_select(&idx(ky, ho), 2)
                    .unwrap()
                    .index_select(&idx(kx, wo), 3)
                    .unwrap()
                    .reshape((b, c, ho * wo))
                    .unwrap();
                let wk = w
                    .narrow(2, ky, 1)
                    .unwrap()
                    .narrow(3, kx, 1)
                    .unwrap()
                    .reshape((1, co, c))
                    .unwrap()
                    .broadcast_as((b, co, c))
                    .unwrap();
                let y = wk.matmul(&v).unwrap();
                out = Some(match out {
                    Some(o) => (o + y).unwrap(),
                    None => y,
                });
            }
        }
        out.unwrap().reshape((b, co, ho, wo)).unwrap()
    }

    /// The im2col matrix (strided ones through the phase-split image) holds exactly
    /// the values of a direct gather, zeros at the padding.
    #[test]
    fn im2col_equals_a_direct_gather_bit_for_bit() {
        // (c, h, w, k, stride, pad)
        for &(c, h, w, k, s, p) in &[
            (3, 13, 11, 7, 2, 3),
            (2, 9, 10, 3, 2, 1),
            (2, 8, 7, 3, 3, 1),
            (1, 3, 2, 3, 2, 1),
            (2, 6, 9, 3, 1, 1),
            (1, 5, 5, 1, 2, 0),
        ] {
            let g = Geom::new(&[1, c, h, w], &[1, c, k, k], s, p).unwrap();
            let img: Vec<f32> = (0..c * h * w).map(|i| i as f32 + 1.0).collect();
            let mut col = vec![f32::NAN; g.kdim() * g.n()];
            im2col(&g, &img, &mut col);
            for (r, row) in col.chunks(g.n()).enumerate() {
                let (ci, ky, kx) = (r / (k * k), (r / k) % k, r % k);
                for oy in 0..g.ho {
                    for ox in 0..g.wo {
                        let (iy, ix) = (
                            (oy * s + ky) as isize - p as isize,
                            (ox * s + kx) as isize - p as isize,
                        );
                        let want = if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                            img[(ci * h + iy as usize) * w + ix as usize]
                        } else {
                            0.0
                        };
                        assert_eq!(
                            row[oy * g.wo + ox].to_bits(),
                            want.to_bits(),
                            "{c} {h} {w} {k} {s} {p}"
                        );
                    }
                }
            }
        }
    }

    /// Forward and all three gradients against the convolution built from Candle's
    /// stock differentiable ops, + bias + ReLU.
    #[test]
    fn fused_convolution_and_its_gradients_match_candle() {
        // (batch, c_in, h, w, c_out, k, stride, pad, relu): the backbone's kinds.
        let cases = [
            (2, 3, 13, 11, 4, 7, 2, 3, true),
            (2, 4, 9, 10, 5, 3, 1, 1, true),
            (1, 4, 9, 10, 6, 3, 2, 1, false),
            (2, 4, 9, 10, 6, 1, 2, 0, false),
            (2, 5, 6, 7, 3, 1, 1, 0, false),
            (1, 2, 3, 2, 3, 3, 2, 1, true),
        ];
        for (i, &(b, c, h, w, co, k, s, p, relu)) in cases.iter().enumerate() {
            let x = Var::from_tensor(&seeded(&[b, c, h, w], i as u64)).unwrap();
            let wt =
                Var::from_tensor(&(seeded(&[co, c, k, k], 100 + i as u64) * 0.3).unwrap()).unwrap();
            let bias = Var::from_tensor(&(seeded(&[co], 200 + i as u64) * 0.2).unwrap()).unwrap();
            let up = seeded(
                &[b, co, (h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1],
                7,
            );

            let fast = conv2d_bias_act(&x, &wt, &bias, s, p, relu).unwrap();
            assert!(
                max_diff(
                    &fast,
                    &stock_relu(&x.conv2d(&wt, p, s, 1, 1).unwrap(), &bias, relu)
                ) < 1e-5,
                "case {i} forward against Candle's conv2d"
            );
            let stock = reference_conv(&x, &wt, s, p)
                .broadcast_add(&bias.reshape((1, co, 1, 1)).unwrap())
                .unwrap();
            let stock = if relu { stock.relu().unwrap() } else { stock };
            assert!(max_diff(&fast, &stock) < 1e-5, "case {i} forward");

            let gf = weighted_sum_grads(&fast, &up);
            let gs = weighted_sum_grads(&stock, &up);
            for (name, v) in [("input", &x), ("kernel", &wt), ("bias", &bias)] {
                let (a, e) = (gf.get(v).unwrap(), gs.get(v).unwrap());
                assert!(max_diff(a, e) < 1e-4, "case {i} {name} gradient");
            }
        }
    }

    /// The convolution in blocks of output rows (the paper stem's path) against the
    /// whole-matrix im2col path and Candle's conv2d, on odd sizes, batches, strides 1 to
    /// 3, blocks of one row up to the whole image, with bias, folded batch norm and
    /// ReLU; its gradients (the backward is the same op's) against Candle's; and the
    /// same bits on a one-thread pool.
    #[test]
    fn convolution_in_row_blocks_matches_the_whole_matrix_and_candle() {
        let blocked =
            |f: &(dyn Fn() -> Tensor + Sync)| with_flag(&TEST_ROW_BLOCKS_FROM, Some(0), f);
        let whole =
            |f: &(dyn Fn() -> Tensor + Sync)| with_flag(&TEST_ROW_BLOCKS_FROM, Some(usize::MAX), f);
        let bits = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        // (batch, c_in, h, w, c_out, k, stride, pad)
        let cases = [
            (2, 3, 37, 29, 5, 7, 2, 3),
            (1, 3, 13, 11, 4, 7, 2, 3),
            (3, 6, 17, 9, 7, 3, 2, 1),
            (2, 5, 11, 14, 3, 3, 1, 1),
            (1, 4, 8, 7, 6, 3, 3, 1),
            (2, 2, 1, 1, 3, 3, 2, 1),
            (1, 40, 9, 10, 33, 3, 2, 1),
        ];
        for (i, &(b, c, h, w, co, k, s, p)) in cases.iter().enumerate() {
            let x = Var::from_tensor(&seeded(&[b, c, h, w], 300 + i as u64)).unwrap();
            let wt =
                Var::from_tensor(&(seeded(&[co, c, k, k], 400 + i as u64) * 0.3).unwrap()).unwrap();
            let bias = Var::from_tensor(&(seeded(&[co], 500 + i as u64) * 0.2).unwrap()).unwrap();
            let scale = (seeded(&[co], 600 + i as u64).abs().unwrap() + 0.5).unwrap();
            let g = Geom::new(x.dims(), wt.dims(), s, p).unwrap();
            let rows = (ROW_BLOCK_VALUES / (g.kdim() * g.wo)).clamp(1, g.ho);
            for relu in [false, true] {
                let stock = x.conv2d(&wt, p, s, 1, 1).unwrap();
                let stock_b = stock_relu(&stock, &bias, relu);
                let stock_bn = stock
                    .broadcast_mul(&scale.reshape((1, co, 1, 1)).unwrap())
                    .unwrap()
                    .broadcast_add(&bias.reshape((1, co, 1, 1)).unwrap())
                    .unwrap();
                let stock_bn = if relu {
                    stock_bn.relu().unwrap()
                } else {
                    stock_bn
                };
                let biased = || conv2d_bias_act(&x, &wt, &bias, s, p, relu).unwrap();
                let folded = || conv2d_bn_act(&x, &wt, &scale, &bias, s, p, relu, None).unwrap();
                for (name, f, stock) in [
                    ("biased", &biased as &(dyn Fn() -> Tensor + Sync), &stock_b),
                    ("folded", &folded, &stock_bn),
                ] {
                    let (bl, wh) = (blocked(f), whole(f));
                    let scale_of = max_value(&wh.abs().unwrap()).max(1.0);
                    for (against, e) in [("whole matrix", &wh), ("Candle", stock)] {
                        let d = max_diff(&bl, e);
                        assert!(
                            d <= 1e-6 * scale_of,
                            "case {i} ({rows} rows a block) {name} relu {relu} against {against}: {d}"
                        );
                    }
                    let pool = rayon::ThreadPoolBuilder::new()
                        .num_threads(1)
                        .build()
                        .unwrap();
                    let one = pool.install(|| blocked(f));
                    assert_eq!(bits(&one), bits(&bl), "case {i} {name}: thread count");
                    assert_eq!(bits(&blocked(f)), bits(&bl), "case {i} {name}: rerun");
                }
            }
            // Gradients through a blocked forward (every argument gets one).
            let up = seeded(&[b, co, g.ho, g.wo], 700 + i as u64);
            let fast = with_flag(&TEST_ROW_BLOCKS_FROM, Some(0), || {
                conv2d_bias_act(&x, &wt, &bias, s, p, true).unwrap()
            });
            let stock = stock_relu(&reference_conv(&x, &wt, s, p), &bias, true);
            let (gf, gs) = (
                weighted_sum_grads(&fast, &up),
                weighted_sum_grads(&stock, &up),
            );
            for (name, v) in [("input", &x), ("kernel", &wt), ("bias", &bias)] {
                let (a, e) = (gf.get(v).unwrap(), gs.get(v).unwrap());
                assert!(max_diff(a, e) < 1e-4, "case {i} {name} gradient");
            }
        }
        // By default the paper's stem takes the path; its stride-2 3x3 convolutions and
        // the small preset's convolutions do not.
        let g = |dims: [usize; 4], k, co, s, p| Geom::new(&dims, &[co, dims[1], k, k], s, p);
        let blocked_by_default = |g: Geom| g.kdim() * g.n() >= ROW_BLOCKS_FROM;
        assert!(blocked_by_default(
            g([1, 3, 480, 640], 7, 64, 2, 3).unwrap()
        ));
        assert!(!blocked_by_default(
            g([1, 64, 120, 160], 3, 128, 2, 1).unwrap()
        ));
        assert!(!blocked_by_default(
            g([1, 128, 60, 80], 3, 256, 2, 1).unwrap()
        ));
        assert!(!blocked_by_default(g([1, 1, 48, 64], 3, 16, 2, 1).unwrap()));
    }

    /// Timings of the paper's im2col convolutions (the stem and the stride-2 3x3 ones),
    /// whole matrix against row blocks, interleaved, best of 7 (`cargo test --release
    /// -p nti-policy --lib row_block_timings -- --ignored --nocapture`).
    #[test]
    #[ignore = "timing, not a check"]
    fn row_block_timings() {
        use std::time::Instant;
        for (c, h, w, co, k, s, p) in [
            (3, 480, 640, 64, 7, 2, 3),
            (64, 120, 160, 128, 3, 2, 1),
            (128, 60, 80, 256, 3, 2, 1),
            (256, 30, 40, 512, 3, 2, 1),
        ] {
            let x = seeded(&[1, c, h, w], 1);
            let wt = (seeded(&[co, c, k, k], 2) * 0.1).unwrap();
            let (scale, shift) = (seeded(&[co], 3), seeded(&[co], 4));
            let mut best = [f64::MAX; 2];
            for _ in 0..7 {
                for (i, from) in [usize::MAX, 0].into_iter().enumerate() {
                    let t = in_pool(true, || {
                        with_flag(&TEST_ROW_BLOCKS_FROM, Some(from), || {
                            let run = || conv2d_bn_act(&x, &wt, &scale, &shift, s, p, true, None);
                            let _ = run().unwrap();
                            let start = Instant::now();
                            let _ = run().unwrap();
                            start.elapsed().as_secs_f64() * 1e3
                        })
                    });
                    best[i] = best[i].min(t);
                }
            }
            println!(
                "{c:3} -> {co:3}, {k}x{k}/{s} at {h}x{w}: whole matrix {:7.2} ms, row blocks {:7.2} ms",
                best[0], best[1]
            );
        }
    }

    /// Timings of the paper preset's linear layers (encoder: 302 tokens; decoder: 80
    /// queries), the row-major product against blocks of transposed rows, interleaved,
    /// best of 15, on the pool with its warm helpers (`cargo test --release -p
    /// nti-policy --lib linear_row_block_timings -- --ignored --nocapture`).
    #[test]
    #[ignore = "timing, not a check"]
    fn linear_row_block_timings() {
        use std::time::Instant;
        for (rows, d_in, d_out, relu) in [
            (302, 512, 512, false),
            (302, 512, 3200, true),
            (302, 3200, 512, false),
            (80, 512, 512, false),
            (80, 512, 3200, true),
            (80, 3200, 512, false),
        ] {
            let x = seeded(&[rows, d_in], 1);
            let w = (seeded(&[d_out, d_in], 2) * 0.05).unwrap();
            let b = seeded(&[d_out], 3);
            let mut best = [f64::MAX; 3];
            for _ in 0..15 {
                for (i, (on, parts)) in [(false, None), (true, None), (true, Some(4))]
                    .into_iter()
                    .enumerate()
                {
                    let t = in_pool(true, || {
                        with_flag(&TEST_LINEAR_PARTS, parts, || {
                            with_linear_row_blocks(on, || {
                                let _ = linear(&x, &w, &b, relu).unwrap();
                                let start = Instant::now();
                                let _ = linear(&x, &w, &b, relu).unwrap();
                                start.elapsed().as_secs_f64() * 1e3
                            })
                        })
                    });
                    best[i] = best[i].min(t);
                }
            }
            println!(
                "linear {rows:3} x {d_in:4} -> {d_out:4}: row-major {:6.3} ms, transposed row blocks: one per thread {:6.3} ms ({:.2}x), four {:6.3} ms ({:.2}x)",
                best[0],
                best[1],
                best[1] / best[0],
                best[2],
                best[2] / best[0]
            );
        }
    }

    #[test]
    fn untracked_input_gets_no_gradient_and_results_are_deterministic() {
        let x = seeded(&[2, 3, 10, 12], 1);
        let w = Var::from_tensor(&seeded(&[4, 3, 3, 3], 2)).unwrap();
        let b = Tensor::zeros(4, DType::F32, &Device::Cpu).unwrap();
        let run = || {
            let y = conv2d_bias_act(&x, &w, &b, 1, 1, true).unwrap();
            let g = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
            assert!(g.get(&x).is_none() && g.get(&b).is_none());
            (
                y.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
                g.get(&w)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap(),
            )
        };
        assert_eq!(run(), run());
    }

    /// Max-pool against the maximum of nine shifted views, and its gradient against a
    /// finite difference.
    #[test]
    fn max_pool_matches_views_and_routes_the_gradient_to_the_maximum() {
        for (h, w) in [(7, 9), (8, 6), (1, 1), (2, 3)] {
            let x = seeded(&[2, 3, h, w], (h * w) as u64).relu().unwrap();
            let y = max_pool_3x3_s2(&x).unwrap();
            let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
            assert_eq!(y.dims(), [2, 3, ho, wo]);
            let xv = x.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            let yv = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for plane in 0..6 {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut m = 0f32;
                        for iy in (2 * oy).saturating_sub(1)..(2 * oy + 2).min(h) {
                            for ix in (2 * ox).saturating_sub(1)..(2 * ox + 2).min(w) {
                                m = m.max(xv[plane * h * w + iy * w + ix]);
                            }
                        }
                        assert_eq!(yv[plane * ho * wo + oy * wo + ox], m);
                    }
                }
            }
            // The gradient of Σ up · pool(x) is `up` scattered to each window's maximum.
            let xv_var = Var::from_tensor(&x).unwrap();
            let up = seeded(&[2, 3, ho, wo], 9);
            let g = weighted_sum_grads(&max_pool_3x3_s2(&xv_var).unwrap(), &up);
            let gx = g.get(&xv_var).unwrap();
            let total = gx.sum_all().unwrap().to_scalar::<f32>().unwrap();
            let want = up.sum_all().unwrap().to_scalar::<f32>().unwrap();
            assert!((total - want).abs() < 1e-4);
            let eps = 1e-2f32;
            let gv = gx.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            for i in (0..xv.len()).step_by(5) {
                if xv[i] <= 0.0 {
                    continue;
                }
                let mut bumped = xv.clone();
                bumped[i] += eps;
                let xb = Tensor::from_vec(bumped, x.shape(), &Device::Cpu).unwrap();
                let f = |t: &Tensor| {
                    (max_pool_3x3_s2(t).unwrap() * &up)
                        .unwrap()
                        .sum_all()
                        .unwrap()
                        .to_scalar::<f32>()
                        .unwrap()
                };
                let fd = (f(&xb) - f(&x)) / eps;
                assert!(
                    (fd - gv[i]).abs() < 1e-2,
                    "({h}, {w}) element {i}: {fd} vs {}",
                    gv[i]
                );
            }
        }
    }

    /// The fused AdamW update gives the same bits as Candle's composed ops.
    #[test]
    fn fused_adamw_update_is_bit_identical_to_the_composed_one() {
        let n = 70_001;
        let opt = AdamW {
            beta1: 0.9,
            beta2: 0.999,
            bias_correction: (1.0 - 0.9f64.powi(3), 1.0 - 0.999f64.powi(3)),
            eps: 1e-8,
            lr: 1e-4,
            weight_decay: 1e-4,
            grad_scale: Some(0.37),
        };
        let bits = |t: &Tensor| -> Vec<u32> {
            t.flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap()
                .iter()
                .map(|v| v.to_bits())
                .collect()
        };
        let run = || {
            let w = Var::from_tensor(&seeded(&[n], 1)).unwrap();
            let mut m = (seeded(&[n], 2) * 0.01).unwrap();
            let mut v = (seeded(&[n], 3).sqr().unwrap() * 1e-4).unwrap();
            for step in 0..3 {
                let g = (seeded(&[n], 10 + step) * 0.1).unwrap();
                adamw_update(&w, &mut m, &mut v, &g, &opt).unwrap();
            }
            (bits(w.as_tensor()), bits(&m), bits(&v))
        };
        let fused = run();
        let composed = with_stock_ops(run);
        assert!(fused.0 == composed.0, "weights differ");
        assert!(
            fused.1 == composed.1 && fused.2 == composed.2,
            "moments differ"
        );
    }

    /// The batch-norm-folded convolution (scale applied to each output channel in the
    /// bias pass) equals the convolution followed by the batch norm and the ReLU, built
    /// from Candle's stock ops, in the output and in the input and kernel gradients.
    #[test]
    fn folded_batch_norm_convolution_matches_convolution_then_batch_norm() {
        for (s, p, k, relu) in [(2, 1, 3, true), (1, 1, 3, false), (2, 0, 1, false)] {
            let x = Var::from_tensor(&seeded(&[2, 3, 9, 8], 1)).unwrap();
            let w = Var::from_tensor(&seeded(&[5, 3, k, k], 2)).unwrap();
            let scale = (seeded(&[5], 3).abs().unwrap() + 0.5).unwrap();
            let shift = seeded(&[5], 4);
            let folded = conv2d_bn_act(&x, &w, &scale, &shift, s, p, relu, None).unwrap();
            let stock = reference_conv(&x, &w, s, p)
                .broadcast_mul(&scale.reshape((1, 5, 1, 1)).unwrap())
                .unwrap()
                .broadcast_add(&shift.reshape((1, 5, 1, 1)).unwrap())
                .unwrap();
            let stock = if relu { stock.relu().unwrap() } else { stock };
            assert!(max_diff(&folded, &stock) < 1e-5, "forward ({s}, {p}, {k})");
            let up = seeded(folded.dims(), 5);
            let ga = weighted_sum_grads(&folded, &up);
            let gb = weighted_sum_grads(&stock, &up);
            for (name, v) in [("input", &x), ("kernel", &w)] {
                let (fa, fb) = (ga.get(v).unwrap(), gb.get(v).unwrap());
                assert!(max_diff(fa, fb) < 1e-4, "{name} gradient ({s}, {p}, {k})");
            }
        }
    }

    /// The add (same shape and broadcast over leading dimensions) gives Candle's
    /// `broadcast_add` bits, and its gradients (the broadcast one summed) match.
    #[test]
    fn add_matches_candle_broadcast_add_and_its_gradients() {
        for (a_shape, b_shape) in [
            (vec![2, 5, 7], vec![2, 5, 7]),
            (vec![3, 5, 7], vec![5, 7]),
            (vec![1, 300, 70], vec![300, 70]),
        ] {
            let a = Var::from_tensor(&seeded(&a_shape, 1)).unwrap();
            let b = Var::from_tensor(&seeded(&b_shape, 2)).unwrap();
            let fast = add(&a, &b).unwrap();
            let stock = a.broadcast_add(&b).unwrap();
            assert_eq!(max_diff(&fast, &stock), 0.0, "{a_shape:?} + {b_shape:?}");
            let up = seeded(&a_shape, 3);
            let gf = weighted_sum_grads(&fast, &up);
            let gs = weighted_sum_grads(&stock, &up);
            for v in [&a, &b] {
                assert!(max_diff(gf.get(v).unwrap(), gs.get(v).unwrap()) < 1e-5);
            }
        }
        // A shape that is not a trailing part falls back to Candle's broadcasting.
        let a = seeded(&[2, 3], 4);
        let col = seeded(&[2, 1], 5);
        assert_eq!(
            max_diff(&add(&a, &col).unwrap(), &a.broadcast_add(&col).unwrap()),
            0.0
        );
    }

    /// The sum of squares equals Candle's `sqr().sum_all()` (to f32 rounding).
    #[test]
    fn sum_of_squares_matches_candle() {
        let x = seeded(&[100_003], 6);
        let want = x
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        let got = sum_of_squares(&x).unwrap();
        assert!(
            (got - f64::from(want)).abs() < 1e-5 * got,
            "{got} vs {want}"
        );
        let strided = seeded(&[40, 30], 7).t().unwrap();
        let want = strided
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!((sum_of_squares(&strided).unwrap() - f64::from(want)).abs() < 1e-3);
    }

    fn bits(t: &Tensor) -> Vec<u32> {
        t.flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
            .iter()
            .map(|v| v.to_bits())
            .collect()
    }

    /// The row and channel sums of the backward passes (bias gradients) give Candle's
    /// `sum(0)` and `sum((0, 2, 3))` bit for bit (the same order of additions), on
    /// ragged column blocks, one row, tiny and large maps, and the same bits on a
    /// one-thread pool; a wrong rank falls back to Candle's op instead of failing.
    #[test]
    fn row_and_channel_sums_give_candles_bits() {
        let one = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        for (i, &(rows, n)) in [(1, 1), (1, 700), (3, 5), (64, 513), (2000, 64), (37, 1100)]
            .iter()
            .enumerate()
        {
            let m = (seeded(&[rows, n], i as u64) * 1e3).unwrap();
            let want = bits(&m.sum(0).unwrap());
            let got = sum_rows(&m).unwrap();
            assert_eq!(got.dims(), &[n]);
            assert_eq!(bits(&got), want, "({rows}, {n})");
            assert_eq!(bits(&one.install(|| sum_rows(&m).unwrap())), want);
            // A transposed (strided) input is made contiguous first.
            let t = m.t().unwrap();
            assert_eq!(bits(&sum_rows(&t).unwrap()), bits(&t.sum(0).unwrap()));
        }
        for (i, shape) in [
            [1, 1, 1, 1],
            [2, 3, 4, 5],
            [8, 16, 24, 32],
            [3, 64, 1, 7],
            [1, 5, 60, 80],
        ]
        .iter()
        .enumerate()
        {
            let t = seeded(shape, 10 + i as u64);
            let want = bits(&t.sum((0, 2, 3)).unwrap());
            let got = sum_channels(&t).unwrap();
            assert_eq!(got.dims(), &[shape[1]]);
            assert_eq!(bits(&got), want, "{shape:?}");
            assert_eq!(bits(&one.install(|| sum_channels(&t).unwrap())), want);
        }
        let v = seeded(&[6], 3);
        assert_eq!(bits(&sum_rows(&v).unwrap()), bits(&v.sum(0).unwrap()));
    }

    /// The dropout op gives the product with the mask as a tensor bit for bit, forward
    /// and backward (the input's gradient), on large and small maps, strided inputs
    /// and under the stock switch; the mask gets no gradient node, and a mask of the
    /// wrong length is an error.
    #[test]
    fn dropout_gives_the_product_with_its_mask() {
        for (i, shape) in [vec![3usize, 7], vec![8, 50, 256], vec![2, 3, 4, 5]]
            .into_iter()
            .enumerate()
        {
            let n: usize = shape.iter().product();
            let mask: Vec<f32> = (0..n)
                .map(|j| if (j * 7 + i) % 10 < 1 { 0.0 } else { 1.0 / 0.9 })
                .collect();
            let x = Var::from_tensor(&seeded(&shape, 20 + i as u64)).unwrap();
            let up = seeded(&shape, 30 + i as u64);
            let m = Tensor::from_vec(mask.clone(), shape.as_slice(), &Device::Cpu).unwrap();
            let want = x.as_tensor().mul(&m).unwrap();
            let want_g = weighted_sum_grads(&want, &up);
            let got = dropout(x.as_tensor(), mask.clone()).unwrap();
            let got_g = weighted_sum_grads(&got, &up);
            assert_eq!(bits(&got), bits(&want));
            assert_eq!(
                bits(got_g.get(x.as_tensor()).unwrap()),
                bits(want_g.get(x.as_tensor()).unwrap())
            );
            let stock = with_stock_ops(|| dropout(x.as_tensor(), mask.clone()).unwrap());
            assert_eq!(bits(&stock), bits(&want));
            if shape.len() == 2 {
                let t = x.as_tensor().t().unwrap();
                let mt = Tensor::from_vec(mask.clone(), t.dims(), &Device::Cpu).unwrap();
                assert_eq!(
                    bits(&dropout(&t, mask.clone()).unwrap()),
                    bits(&t.mul(&mt).unwrap())
                );
            }
            assert!(dropout(x.as_tensor(), mask[1..].to_vec()).is_err());
        }
    }
}
