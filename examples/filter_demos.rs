//! The force filter over a dataset: which demonstrations are kept for training.
//!
//! `cargo run --release --example filter_demos -- DATASET [--json]`
//!
//! Recomputes each episode's metrics from its stored prosthesis forces and keeps it only
//! if it succeeded and every metric is below 70 % of the paper's safety thresholds
//! (t < 14 s, F_peak < 3.5 N, ln(1 + I) < 0.7 on every channel). Prints kept and
//! rejected episodes with the reasons.

use clap::Parser;
use nti_data::{filter_dataset, Dataset, ForceFilterConfig};
use std::process::ExitCode;

#[derive(Parser)]
#[command(about = "Force-filter an nti dataset (the paper's 70 % rule)")]
struct Args {
    /// Dataset directory.
    dataset: std::path::PathBuf,
    /// Fraction of the safety thresholds to stay under (the paper's 0.7).
    #[arg(long, default_value_t = 0.7)]
    fraction: f64,
    /// Print the report as JSON.
    #[arg(long)]
    json: bool,
}

fn run(args: Args) -> Result<(), String> {
    let dataset = Dataset::open(&args.dataset).map_err(|e| e.to_string())?;
    let mut filter = ForceFilterConfig::default();
    filter.thresholds.filter_fraction = args.fraction;
    let report = filter_dataset(&dataset, &filter);
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&report).map_err(|e| e.to_string())?
        );
    } else {
        println!("{report}");
        println!(
            "kept {} of {} episodes",
            report.kept_count(),
            report.verdicts.len()
        );
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("filter_demos: {e}");
            ExitCode::FAILURE
        }
    }
}
