//! Calibration statistics of the phantom, without rendering.
//!
//! `cargo run --release -p nti-sim --example sim_stats -- [--operator all]
//! [--episodes 50] [--seed 1] [--verbose]`
//!
//! For each operator: success rate, failure modes, mean time, mean peak and
//! mean ln(1 + I) per channel over the successes, and the fraction of all
//! episodes kept by the paper's 70 % training filter (a success with t < 14 s,
//! every peak < 3.5 N and every ln(1 + I) < 0.7). `--verbose` prints one
//! line per episode, with the tip's offset from the pharynx centreline as it
//! passes 10 mm above the fork (positive: posterior). The work is
//! `nti_sim::calibration`.
//!
//! For calibration runs without rebuilding, `NTI_SIM_CONFIG` may hold a JSON
//! object merged over `PhantomConfig::default()` (e.g.
//! `{"contact":{"nostril_stiffness_n_per_m2":3e5}}`), and
//! `NTI_SIM_PROFILE_EXPERIENCED` (`_DOCTOR`, `_NOVICE`) one merged over that
//! operator's profile.

use nti_sim::calibration::{operator_stats, overridden_from_env, profile_var, TABLE_HEADER};
use nti_sim::{OperatorKind, PhantomConfig};
use std::time::Instant;

#[derive(clap::Parser)]
#[command(
    name = "sim_stats",
    about = "Calibration statistics of the phantom, without rendering"
)]
struct Args {
    /// Operators: all, experienced, doctor or novice.
    #[arg(long = "operator", default_value = "all", value_parser = operators)]
    operators: OperatorSet,
    /// Episodes per operator.
    #[arg(long, default_value_t = 50)]
    episodes: u64,
    /// Seed of the first episode.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// One line per episode.
    #[arg(long)]
    verbose: bool,
}

/// The operators of `--operator`.
#[derive(Clone)]
struct OperatorSet(Vec<OperatorKind>);

fn operators(v: &str) -> Result<OperatorSet, String> {
    if v == "all" {
        Ok(OperatorSet(OperatorKind::ALL.to_vec()))
    } else {
        Ok(OperatorSet(vec![v.parse()?]))
    }
}

fn main() {
    let args = <Args as clap::Parser>::parse();
    if let Err(e) = run(&args) {
        eprintln!("sim_stats: {e}");
        std::process::exit(1);
    }
}

fn run(args: &Args) -> Result<(), nti_sim::SimError> {
    let config = overridden_from_env(PhantomConfig::default(), "NTI_SIM_CONFIG")?;
    for line in TABLE_HEADER {
        println!("{line}");
    }
    for &kind in &args.operators.0 {
        let profile = overridden_from_env(kind.profile(), &profile_var(kind))?;
        let wall = Instant::now();
        let stats = operator_stats(
            &config,
            kind,
            profile,
            args.seed,
            args.episodes,
            args.verbose,
            |line| println!("{line}"),
        )?;
        println!("{}", stats.table_row());
        let wall_s = wall.elapsed().as_secs_f64();
        eprintln!("({} episodes in {wall_s:.1} s)", args.episodes);
    }
    Ok(())
}
