//! Reports timings (a reporting benchmark, not a test): inference per control step at
//! batch 1 and one training step, for the `paper` preset (one 480x640 RGB camera) and
//! the `small` preset. Run beside `scripts/policy_bench.py` (same models in PyTorch):
//!
//! ```text
//! cargo run --release --example policy_bench -- [--paper-batch 2] [--steps 3] [--no-train]
//!     [--only small|paper] [--device cpu|cuda|cuda:N] [--kernels fast|stock] [--json]
//! ```
//!
//! `--json` prints one object instead of text: `small_infer_ms`, `small_train_ms`,
//! `paper_infer_ms`, `paper_train_ms` (null where not run), the same with `_cpu_ms`
//! (CPU time of the process per step, both cores together) and `_faults` (minor page
//! faults per step), `threads`, `loadavg`, `device`, `kernels`, `allocator`,
//! `candle_threads` (Candle's element-wise pool: 1, its ops on the calling thread,
//! unless `CANDLE_NUM_THREADS` says otherwise; [`nti_policy::threads`]). The timing
//! itself is [`nti_policy::bench`].
//!
//! The binary runs on mimalloc (feature `mimalloc`, default on; `--no-default-features`
//! for the system allocator): it keeps freed pages for the next allocation, where glibc
//! hands large blocks back to the kernel and each training step faults them in again.
//!
//! `--device cuda` needs a build with `--features cuda` (scripts/cuda_env.sh sets up
//! the toolkit; scripts/gpu_check.sh builds and runs this on a GPU); without it, or
//! without a GPU, it is an error that says so. `--kernels stock` runs Candle's stock
//! ops on the CPU too (what a GPU runs), for comparison with the fast CPU kernels.

use nti_policy::bench::{load_average, time_preset, BenchReport};

/// mimalloc keeps the pages of freed blocks for the next allocation; the system
/// allocator hands large ones back to the kernel, and every training step then faults
/// its op outputs, gradients and gemm's packing buffers in again (feature `mimalloc`,
/// default on; [`nti_policy::allocator`]).
#[cfg(feature = "mimalloc")]
#[global_allocator]
static GLOBAL: nti_policy::allocator::MiMalloc = nti_policy::allocator::MiMalloc;
use nti_policy::device::{device_name, with_stock_kernels, DeviceChoice};
use nti_policy::{PolicyConfig, Variant};
use std::process::ExitCode;

#[derive(clap::Parser)]
#[command(
    name = "policy_bench",
    about = "Inference and training step timings of the small and paper presets"
)]
struct Args {
    /// Batch of the paper preset's training step.
    #[arg(long, default_value_t = 2)]
    paper_batch: usize,
    /// Timed steps (the small preset runs four times as many).
    #[arg(long, default_value_t = 3)]
    steps: usize,
    /// Time inference only.
    #[arg(long)]
    no_train: bool,
    /// Run one preset only.
    #[arg(long, value_parser = ["small", "paper"])]
    only: Option<String>,
    /// One JSON object instead of text.
    #[arg(long)]
    json: bool,
    /// cpu, cuda (GPU 0) or cuda:N; a GPU needs a build with `--features cuda`.
    #[arg(long, default_value = "cpu")]
    device: DeviceChoice,
    /// fast: the crate's CPU kernels where they apply; stock: Candle's ops throughout
    /// (what every non-CPU device runs).
    #[arg(long, default_value = "fast", value_parser = ["fast", "stock"])]
    kernels: String,
}

fn main() -> ExitCode {
    // Candle's element-wise ops on the calling thread (unless CANDLE_NUM_THREADS says
    // otherwise): its own pool's caller spins while the parked worker wakes.
    nti_policy::threads::candle_elementwise_inline();
    #[cfg(feature = "mimalloc")]
    nti_policy::allocator::keep_freed_pages();
    let a = <Args as clap::Parser>::parse();
    let stock = a.kernels == "stock";
    let result = if stock {
        with_stock_kernels(|| run(&a))
    } else {
        run(&a)
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("policy_bench: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(a: &Args) -> Result<(), nti_policy::PolicyError> {
    let device = a.device.open()?;
    let mut say = |line: String| {
        if !a.json {
            println!("{line}");
        }
    };
    let mut run = |name: &str, cfg: PolicyConfig, batch, steps| {
        let wanted = a.only.as_deref().is_none_or(|o| o == name);
        wanted
            .then(|| time_preset(name, &cfg, batch, steps, !a.no_train, &device, &mut say))
            .transpose()
    };
    let small = run("small", PolicyConfig::small(Variant::Racct), 8, a.steps * 4)?;
    let paper = run(
        "paper",
        PolicyConfig::paper(Variant::Racct),
        a.paper_batch,
        a.steps,
    )?;
    if a.json {
        let report = BenchReport {
            small,
            paper,
            paper_batch: a.paper_batch,
            threads: candle_core::utils::get_num_threads(),
            loadavg: load_average(),
            device: device_name(&device),
            kernels: if a.kernels == "stock" {
                "stock"
            } else {
                "fast"
            },
            allocator: if cfg!(feature = "mimalloc") {
                "mimalloc"
            } else {
                "system"
            },
            candle_threads: nti_policy::threads::candle_elementwise_threads(),
        };
        println!("{}", report.to_json());
    }
    Ok(())
}
