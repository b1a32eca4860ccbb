//! Reports timings (a reporting benchmark, not a test): inference per control step at
//! batch 1 and one training step, for the `paper` preset (one 480x640 RGB camera) and
//! the `small` preset. Run beside `scripts/policy_bench.py` (same models in PyTorch):
//!
//! ```text
//! cargo run --release --example policy_bench -- [--paper-batch 2] [--steps 3] [--no-train]
//!     [--only small|paper] [--json]
//! ```
//!
//! `--json` prints one object instead of text: `small_infer_ms`, `small_train_ms`,
//! `paper_infer_ms`, `paper_train_ms` (null where not run), the same with `_cpu_ms`
//! (CPU time of the process per step, both cores together), `threads`, `loadavg`.
//! The timing itself is [`nti_policy::bench`].

use nti_policy::bench::{load_average, time_preset, BenchReport};
use nti_policy::{PolicyConfig, Variant};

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
}

fn main() -> Result<(), nti_policy::PolicyError> {
    let a = <Args as clap::Parser>::parse();
    let mut say = |line: String| {
        if !a.json {
            println!("{line}");
        }
    };
    let mut run = |name: &str, cfg: PolicyConfig, batch, steps| {
        let wanted = a.only.as_deref().is_none_or(|o| o == name);
        wanted
            .then(|| time_preset(name, &cfg, batch, steps, !a.no_train, &mut say))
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
        };
        println!("{}", report.to_json());
    }
    Ok(())
}
