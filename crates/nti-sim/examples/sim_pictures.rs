//! The phantom's pictures for people (the ones under `docs/images/sim_*`).
//!
//! `cargo run --release -p nti-sim --example sim_pictures -- [--seed 7] [--operator experienced] [--out docs/images]`
//!
//! Runs one episode with Camera 1 rendered and writes `sim_schematic.png`
//! (the airway with the tube at six instants), `sim_frame.jpg` and
//! `sim_mask.png` (the frame a third of the way through and its truth mask)
//! and `sim_forces.png` (the five prosthesis channels).

use nti_forces::{plot_force_trace, ForceTrace, MetricsConfig, SafetyThresholds};
use nti_sim::render::schematic;
use nti_sim::{
    run_episode, EpisodeOptions, OperatorKind, Phantom, PhantomConfig, ScriptedOperator,
};
use std::path::PathBuf;

#[derive(clap::Parser)]
#[command(name = "sim_pictures", about = "The phantom's pictures for people")]
struct Args {
    /// Seed of the episode.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Scripted operator: experienced, doctor or novice.
    #[arg(long, default_value = "experienced", value_parser = |s: &str| s.parse::<OperatorKind>())]
    operator: OperatorKind,
    /// Directory of the pictures.
    #[arg(long, default_value = ".")]
    out: PathBuf,
}

fn main() {
    if let Err(e) = run(<Args as clap::Parser>::parse()) {
        eprintln!("sim_pictures: {e}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<(), Box<dyn std::error::Error>> {
    let Args {
        seed,
        operator: kind,
        out,
    } = args;
    let config = PhantomConfig::default();
    let mut op = ScriptedOperator::new(kind, seed);
    let options = EpisodeOptions {
        render: true,
        keep_shapes: true,
        ..EpisodeOptions::default()
    };
    let rec = run_episode(&config, seed, &mut op, &options)?;
    std::fs::create_dir_all(&out)?;
    let n = rec.shapes.len();
    let picks: Vec<Vec<[f64; 2]>> = (0..6)
        .map(|j| rec.shapes[(j * (n - 1)) / 5].clone())
        .collect();
    let phantom = Phantom::new(config, seed)?;
    schematic(phantom.airway(), &picks, 700).save(out.join("sim_schematic.png"))?;
    let step = &rec.steps[rec.steps.len() / 3];
    if let (Some(f), Some(m)) = (&step.frame, &step.mask) {
        f.save(out.join("sim_frame.jpg"))?;
        m.save(out.join("sim_mask.png"))?;
    }
    let trace = ForceTrace::from_samples(&rec.samples)?;
    plot_force_trace(
        &trace,
        MetricsConfig::default().impulse_threshold_n,
        &SafetyThresholds::default(),
        &format!("{} seed {seed}", kind.name()),
        out.join("sim_forces.png"),
    )?;
    println!(
        "{} seed {seed}: success {} in {:.1} s",
        kind.name(),
        rec.outcome.success,
        rec.outcome.duration_s
    );
    Ok(())
}
