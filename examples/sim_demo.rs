//! Scripted operators on the physics phantom.
//!
//! `cargo run --release --example sim_demo -- [--operator experienced]
//! [--episodes 1] [--seed 1] [--out DIR] [--json]`
//!
//! Prints one line (or, with `--json`, one JSON object) per episode and a
//! summary. `--out DIR` writes, per episode, Camera-1 frames and truth masks
//! (every 10th control step; frames as JPEG, masks as PNG), the force-trace plot, and a schematic picture
//! of the airway with the tube at a few instants. `--rerun FILE.rrd` (or `--rerun-spawn`)
//! records every control step for the Rerun viewer (`--features rerun`). The run is
//! [`nti::demos::show_scripted_episodes`].

use clap::Parser;
use nti::demos::{show_scripted_episodes_observed, ShowConfig};
use nti::observe::RerunArgs;
use nti_sim::OperatorKind;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(name = "sim_demo", about = "Scripted operators on the physics phantom")]
struct Args {
    /// Scripted operator: experienced, doctor or novice.
    #[arg(long, default_value = "experienced", value_parser = |s: &str| s.parse::<OperatorKind>())]
    operator: OperatorKind,
    /// Number of episodes.
    #[arg(long, default_value_t = 1)]
    episodes: u64,
    /// Seed of the first episode (episode k uses seed + k).
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Directory for frames, masks, force plots and schematic pictures.
    #[arg(long)]
    out: Option<PathBuf>,
    /// One JSON object per episode instead of a line.
    #[arg(long)]
    json: bool,
    #[command(flatten)]
    rerun: RerunArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let config = ShowConfig {
        operator: args.operator,
        episodes: args.episodes,
        seed: args.seed,
        out: args.out,
        json: args.json,
    };
    let run = args.rerun.observer("sim_demo").and_then(|mut observer| {
        show_scripted_episodes_observed(&config, &mut std::io::stdout(), observer.as_mut())
    });
    match run {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("sim_demo: {e}");
            ExitCode::FAILURE
        }
    }
}
