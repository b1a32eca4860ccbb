//! Force report of one recorded trace.
//!
//! `cargo run --example force_report -- TRACE.csv [--plot OUT.png|OUT.svg]`
//!
//! TRACE.csv has the header `t,Fx,Fy,Fz,F1,F2` (seconds, newtons). Prints
//! one JSON object: per channel `peak_n`, `impulse_ns`, `log_impulse`;
//! `duration_s`; `passes_safety`; `passes_filter`; and the reasons for any
//! failure. Bad files give a one-line error and a non-zero exit.

use clap::Parser;
use nti_forces::{assess, plot_force_trace, ForceTrace, MetricsConfig, SafetyThresholds};
use serde_json::{json, Map, Value};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "force_report",
    about = "Metrics and safety verdict of one force trace"
)]
struct Args {
    /// The trace: CSV with the header `t,Fx,Fy,Fz,F1,F2` (seconds, newtons).
    #[arg(value_name = "TRACE.csv")]
    input: String,
    /// Also plot the trace to this file (.png or .svg).
    #[arg(long, value_name = "OUT.png|OUT.svg")]
    plot: Option<String>,
}

fn run(args: Args) -> Result<(), String> {
    let Args { input, plot } = args;
    let trace = ForceTrace::from_csv_path(&input).map_err(|e| match e {
        nti_forces::ForceError::Io { .. } => e.to_string(),
        other => format!("{input}: {other}"),
    })?;
    let config = MetricsConfig::default();
    let thresholds = SafetyThresholds::default();
    let metrics = trace
        .try_metrics(&config)
        .map_err(|e| format!("{input}: {e}"))?;
    let verdict = assess(&metrics, &thresholds);
    let mut channels = Map::new();
    for c in &metrics.channels {
        channels.insert(
            c.name.clone(),
            json!({ "peak_n": c.metrics.peak_n, "impulse_ns": c.metrics.impulse_ns, "log_impulse": c.metrics.log_impulse }),
        );
    }
    let report = json!({
        "file": input,
        "samples": trace.len(),
        "duration_s": metrics.duration_s,
        "channels": Value::Object(channels),
        "passes_safety": verdict.passes_safety,
        "passes_filter": verdict.passes_filter,
        "safety_failures": verdict.safety_failures.iter().map(|f| f.to_string()).collect::<Vec<_>>(),
        "filter_failures": verdict.filter_failures.iter().map(|f| f.to_string()).collect::<Vec<_>>(),
    });
    if let Some(p) = plot {
        plot_force_trace(&trace, config.impulse_threshold_n, &thresholds, &input, &p)
            .map_err(|e| e.to_string())?;
    }
    println!("{report}");
    Ok(())
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("force_report: {e}");
            ExitCode::FAILURE
        }
    }
}
