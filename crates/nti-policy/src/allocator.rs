//! The global allocator for binaries that train or run the policy (feature `mimalloc`,
//! default on). The library never sets one: a binary picks it, as this crate's
//! `policy_bench` and the umbrella crate's examples do:
//!
//! ```no_run
//! #[global_allocator]
//! static GLOBAL: nti_policy::allocator::MiMalloc = nti_policy::allocator::MiMalloc;
//!
//! fn main() {
//!     nti_policy::allocator::keep_freed_pages();
//!     // ...
//! }
//! ```
//!
//! Why: every Candle op allocates its output, the backward its gradients (a zero
//! tensor per argument plus the sum), and gemm its packing buffer at every call. glibc
//! hands blocks of 128 KiB and more back to the kernel when they are freed, so each
//! training step faults all of them in again (a page fault zeroes and maps every 4 KiB
//! page: about a quarter of a paper training step's CPU time). mimalloc with its purge
//! turned off ([`keep_freed_pages`]) reuses those pages and transparent huge pages
//! where the kernel allows them on request; docs/performance.md has the figures. Results
//! are the same bits on either allocator (`tests/allocator.rs`).

pub use mimalloc::MiMalloc;

/// `mi_option_purge_delay` in mimalloc's option enum (the same number in mimalloc 2 and
/// 3; the Rust binding has no name for it). The test below pins it by its default.
const MI_OPTION_PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;

/// Tells mimalloc never to purge freed memory (return its pages to the kernel), so a
/// loop that allocates the same sizes again (a training step, a control step) reuses
/// mapped pages instead of faulting fresh ones in. The process's footprint then stays at
/// its peak until it exits. Call it first in `main`; it only sets an option and does
/// nothing unless [`MiMalloc`] is the global allocator.
pub fn keep_freed_pages() {
    // SAFETY: sets one integer option; mimalloc reads it when it next decides to purge.
    // Called at the start of `main`, before threads that could race on the option.
    unsafe { libmimalloc_sys::mi_option_set(MI_OPTION_PURGE_DELAY, -1) }
}

/// mimalloc's purge delay in milliseconds (-1: never purge).
pub fn purge_delay_ms() -> std::ffi::c_long {
    // SAFETY: reads one integer option.
    unsafe { libmimalloc_sys::mi_option_get(MI_OPTION_PURGE_DELAY) }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_option_number_is_the_purge_delay_and_turns_purging_off() {
        // mimalloc 3's default delay is 1000 ms (2's is 10 ms); another option under
        // this number would read otherwise (its neighbours default to 1 and 0), unless
        // MIMALLOC_PURGE_DELAY set it from the environment.
        if std::env::var_os("MIMALLOC_PURGE_DELAY").is_none() {
            assert!(
                [10, 1000].contains(&purge_delay_ms()),
                "{}",
                purge_delay_ms()
            );
        }
        keep_freed_pages();
        assert_eq!(purge_delay_ms(), -1);
    }
}
