//! A dry run of the whole FRI path on loopback: the robot emulator, the
//! client's real-time thread, the command guard, and a caller that drives a
//! planar circle, then a JSON report.
//!
//! With `--client-only` there is no emulator: nti's client listens on
//! `--bind`, answers whatever robot-side peer sends FRI monitoring messages
//! there (a controller, or someone else's emulator), commands nothing but
//! holding still, and prints what it received, decoded, rejected and sent.
//!
//! ```text
//! cargo run --release --example fri_dry_run -- [--period-ms 1] [--seconds 10] [--json]
//!     [--fri-version 1.15|2.5|2.7] [--rt-priority 1..99]
//! cargo run --release --example fri_dry_run -- --client-only --bind 0.0.0.0:30200
//!     [--fri-version auto|1.15|2.5|2.7] [--period-ms 5] [--seconds 10] [--json]
//! ```
//!
//! The runs are [`nti::dry_run::emulator_dry_run`] and [`nti::dry_run::client_only_dry_run`].

use clap::Parser;
use nti::dry_run::{client_only_dry_run, emulator_dry_run, DryRunConfig};
use nti_iiwa::fri::FriVersion;
use std::net::SocketAddr;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "fri_dry_run",
    about = "The FRI client against the robot emulator on loopback"
)]
struct Args {
    /// FRI send period, milliseconds, 1..=10 (default 1; 5 with --client-only).
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=10))]
    period_ms: Option<u32>,
    /// How long to run, seconds (positive).
    #[arg(long, default_value_t = 10.0, value_parser = positive_seconds)]
    seconds: f64,
    /// One JSON line instead of pretty-printed JSON.
    #[arg(long)]
    json: bool,
    /// FRI version: 1.15, 2.5 or 2.7 (emulator default 2.5); `auto` detects it (--client-only).
    #[arg(long, value_parser = fri_version)]
    fri_version: Option<VersionChoice>,
    /// Real-time priority of the client's thread (SCHED_FIFO 1..99).
    #[arg(long)]
    rt_priority: Option<i32>,
    /// No emulator: the client alone on --bind, holding still against any robot-side peer.
    #[arg(long, requires = "bind")]
    client_only: bool,
    /// Address the client listens on with --client-only, like 127.0.0.1:30200.
    #[arg(long, requires = "client_only")]
    bind: Option<SocketAddr>,
}

fn positive_seconds(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v.is_finite() && v > 0.0 => Ok(v),
        Ok(_) => Err("--seconds must be positive".into()),
        Err(_) => Err(format!("'{s}' is not a number")),
    }
}

/// A version, or `auto` (`None`).
#[derive(Clone, Copy)]
struct VersionChoice(Option<FriVersion>);

fn fri_version(s: &str) -> Result<VersionChoice, String> {
    if s == "auto" {
        return Ok(VersionChoice(None));
    }
    FriVersion::parse(s)
        .map(|v| VersionChoice(Some(v)))
        .map_err(|e| e.to_string())
}

fn main() -> ExitCode {
    let args = Args::parse();
    let config = DryRunConfig {
        period_ms: args
            .period_ms
            .unwrap_or(if args.client_only { 5 } else { 1 }),
        seconds: args.seconds,
        version: args.fri_version.and_then(|v| v.0),
        rt_priority: args.rt_priority,
    };
    let result = match args.bind.filter(|_| args.client_only) {
        Some(bind) => client_only_dry_run(&config, bind),
        None => emulator_dry_run(&config),
    };
    match result {
        Ok(report) if args.json => println!("{report}"),
        Ok(report) => println!(
            "{}",
            serde_json::to_string_pretty(&report).unwrap_or_else(|e| e.to_string())
        ),
        Err(e) => {
            eprintln!("fri_dry_run failed: {e}");
            return ExitCode::FAILURE;
        }
    }
    ExitCode::SUCCESS
}
