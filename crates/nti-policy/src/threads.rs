//! Candle's element-wise thread pool, for binaries that train or run the policy.
//!
//! Candle runs its element-wise ops of 64 k values and more (`a + b`, `a * b`, `exp`,
//! ...) on a pool of its own, beside rayon's, sized by `CANDLE_NUM_THREADS` (default:
//! rayon's thread count), whose caller spins until every worker has finished its part.
//! The policy's heavy kernels (gemm, the convolutions, attention, layer norm, the
//! residual joins, dropout) run on rayon's threads; what still reaches Candle's pool in
//! a training step is mostly the backward's gradient accumulation (a fresh zero tensor
//! plus the gradient for every argument of every node, `GradStore::or_insert`). The
//! pool's worker is parked between most of those calls, and waking a parked vCPU costs
//! 50 to 350 µs on a KVM guest, during which the caller spins: in the small preset's
//! training step 20 to 27 % of the process's CPU samples were that caller spinning and
//! another 12 to 14 % the worker (docs/performance.md, ninth pass).
//!
//! [`candle_elementwise_inline`] makes those ops run on the calling thread. The library
//! never changes the environment itself: a binary calls it first in `main`, as this
//! crate's `policy_bench` and the umbrella crate's examples do:
//!
//! ```no_run
//! // First in `main`:
//! nti_policy::threads::candle_elementwise_inline();
//! ```
//!
//! Results are the same bits either way (every element of an element-wise op is
//! computed alone; `tests/threads.rs` trains with one and two threads in the pool).

/// The environment variable Candle sizes its element-wise pool by.
pub const CANDLE_THREADS_VAR: &str = "CANDLE_NUM_THREADS";

/// Sets `CANDLE_NUM_THREADS=1` unless the environment already sets it, so that
/// Candle's element-wise ops run on the thread that calls them (rayon's threads still
/// run every parallel kernel), and returns the value in effect.
///
/// Candle reads the variable once, when its pool is first used, so this must run
/// before any tensor op; and since it writes the process environment, before any other
/// thread starts (a write racing with another thread's read of the environment is
/// undefined behaviour in libc). Call it first in `main`.
pub fn candle_elementwise_inline() -> String {
    match std::env::var(CANDLE_THREADS_VAR) {
        Ok(v) => v,
        Err(_) => {
            std::env::set_var(CANDLE_THREADS_VAR, "1");
            "1".to_string()
        }
    }
}

/// The size of Candle's element-wise pool this process asks for (`CANDLE_NUM_THREADS`
/// when it is a positive integer), or `None` for Candle's default (rayon's thread
/// count).
pub fn candle_elementwise_threads() -> Option<usize> {
    std::env::var(CANDLE_THREADS_VAR)
        .ok()
        .and_then(|v| v.trim().parse::<usize>().ok())
        .filter(|&n| n > 0)
}
