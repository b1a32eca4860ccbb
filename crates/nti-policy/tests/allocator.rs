//! The global allocator does not change a training: the same training run on mimalloc
//! with its purge off (what the examples use, feature `mimalloc`) and on the system
//! allocator ends with the same bytes of weights and optimiser state, and the same
//! losses.
//!
//! A process has one global allocator, so this test binary installs a switch that picks
//! one of the two at its first allocation from `NTI_TEST_ALLOCATOR` (`system`, or
//! mimalloc when unset) and keeps it for the life of the process. The test trains on
//! mimalloc, then runs itself again on the system allocator for the same training.

mod common;

use common::{episode, quick, tiny, tiny_resnet};
use nti_policy::allocator::{keep_freed_pages, purge_delay_ms, MiMalloc};
use nti_policy::{PolicyConfig, Trainer, Variant};
use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicU8, Ordering};

/// The allocator in use: 0 not chosen yet, 1 the system's, 2 mimalloc.
static CHOSEN: AtomicU8 = AtomicU8::new(0);

/// Dispatches every call to the allocator chosen at the process's first allocation.
struct Switch;

impl Switch {
    fn mimalloc(&self) -> bool {
        let mut chosen = CHOSEN.load(Ordering::Relaxed);
        if chosen == 0 {
            // getenv does not allocate (std::env::var would, recursively). Threads that
            // race here read the same environment and so choose alike.
            // SAFETY: a NUL-terminated name; nothing in this process writes the
            // environment.
            let var = unsafe { libc::getenv(c"NTI_TEST_ALLOCATOR".as_ptr()) };
            // SAFETY: getenv's result is null or a NUL-terminated string.
            let system = !var.is_null() && unsafe { std::ffi::CStr::from_ptr(var) } == c"system";
            chosen = if system { 1 } else { 2 };
            CHOSEN.store(chosen, Ordering::Relaxed);
        }
        chosen == 2
    }
}

// SAFETY: every call goes to one allocator, the same for the whole process, so each
// block is freed by the allocator that made it.
unsafe impl GlobalAlloc for Switch {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if self.mimalloc() {
            unsafe { MiMalloc.alloc(layout) }
        } else {
            unsafe { System.alloc(layout) }
        }
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if self.mimalloc() {
            unsafe { MiMalloc.alloc_zeroed(layout) }
        } else {
            unsafe { System.alloc_zeroed(layout) }
        }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if self.mimalloc() {
            unsafe { MiMalloc.dealloc(ptr, layout) }
        } else {
            unsafe { System.dealloc(ptr, layout) }
        }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if self.mimalloc() {
            unsafe { MiMalloc.realloc(ptr, layout, new_size) }
        } else {
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }
}

#[global_allocator]
static GLOBAL: Switch = Switch;

/// Where the child run writes its bytes (set only for the child).
const OUT_VAR: &str = "NTI_TEST_ALLOCATOR_OUT";

/// A small ResNet-18 RACCT and the tiny one: convolutions (Winograd, im2col, gemm), the
/// transformer and the optimiser all run.
fn configs() -> [PolicyConfig; 2] {
    [tiny(Variant::Racct), tiny_resnet()]
}

/// The saved weights and optimiser state of a 3-step training of each config, then the
/// bits of every step's loss.
fn trained_bytes() -> Vec<u8> {
    let mut bytes = Vec::new();
    for cfg in configs() {
        let eps = vec![episode(&cfg, 12, 0.0), episode(&cfg, 10, 0.4)];
        let mut trainer = Trainer::new(&cfg, &quick(3), eps).unwrap();
        let report = trainer.run(None).unwrap();
        let dir = tempfile::tempdir().unwrap();
        trainer.save(dir.path()).unwrap();
        let mut files: Vec<_> = std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
            .collect();
        files.sort();
        assert!(!files.is_empty());
        for path in files {
            bytes.extend(std::fs::read(&path).unwrap());
        }
        for r in &report.history {
            bytes.extend(r.loss.to_bits().to_le_bytes());
        }
    }
    bytes
}

#[test]
fn a_training_on_mimalloc_matches_one_on_the_system_allocator_bit_for_bit() {
    if std::env::var_os(OUT_VAR).is_some() {
        return; // the child runs only `child_run_on_the_system_allocator`
    }
    // As the examples run it: freed pages kept.
    keep_freed_pages();
    assert_eq!(purge_delay_ms(), -1);
    let on_mimalloc = trained_bytes();
    assert_eq!(CHOSEN.load(Ordering::Relaxed), 2, "this run is on mimalloc");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("system.bin");
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "child_run_on_the_system_allocator",
            "--test-threads=1",
        ])
        .env("NTI_TEST_ALLOCATOR", "system")
        .env(OUT_VAR, &out)
        .status()
        .unwrap();
    assert!(status.success(), "the system-allocator run failed");
    let on_system = std::fs::read(&out).unwrap();
    assert_eq!(on_mimalloc.len(), on_system.len());
    assert!(
        on_mimalloc == on_system,
        "the same training differs between mimalloc and the system allocator"
    );
}

/// The other half of the test above, run only in its child process.
#[test]
fn child_run_on_the_system_allocator() {
    let Some(out) = std::env::var_os(OUT_VAR) else {
        return;
    };
    assert_eq!(
        CHOSEN.load(Ordering::Relaxed),
        1,
        "the child is on the system allocator"
    );
    std::fs::write(out, trained_bytes()).unwrap();
}
