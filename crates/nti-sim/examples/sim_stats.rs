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
//! passes 10 mm above the fork (positive: posterior).
//!
//! For calibration runs without rebuilding, `NTI_SIM_CONFIG` may hold a JSON
//! object merged over `PhantomConfig::default()` (e.g.
//! `{"contact":{"nostril_stiffness_n_per_m2":3e5}}`), and
//! `NTI_SIM_PROFILE_EXPERIENCED` (`_DOCTOR`, `_NOVICE`) one merged over that
//! operator's profile.

use nti_core::Channel;
use nti_sim::{
    run_episode, EpisodeOptions, FailureMode, OperatorKind, OperatorProfile, Phantom,
    PhantomConfig, ScriptedOperator,
};
use serde_json::Value;
use std::collections::BTreeMap;
use std::time::Instant;

fn merge(base: &mut Value, over: &Value) {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot) => merge(slot, v),
                    None => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, o) => *b = o.clone(),
    }
}

fn overridden<T: serde::Serialize + serde::de::DeserializeOwned>(
    value: T,
    var: &str,
) -> Result<T, String> {
    let Ok(text) = std::env::var(var) else {
        return Ok(value);
    };
    let over: Value = serde_json::from_str(&text).map_err(|e| format!("{var}: {e}"))?;
    let mut v = serde_json::to_value(value).map_err(|e| format!("{var}: {e}"))?;
    merge(&mut v, &over);
    serde_json::from_value(v).map_err(|e| format!("{var}: {e}"))
}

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

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

fn run(args: &Args) -> Result<(), Box<dyn std::error::Error>> {
    let config = overridden(PhantomConfig::default(), "NTI_SIM_CONFIG")?;
    let options = EpisodeOptions {
        render: false,
        keep_shapes: args.verbose,
        ..EpisodeOptions::default()
    };
    println!(
        "| operator | success | failures | time s | peak Fx | Fy | Fz | F1 | F2 | lnI Fx | Fy | Fz | F1 | F2 | kept |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for &kind in &args.operators.0 {
        let var = format!("NTI_SIM_PROFILE_{}", kind.name().to_ascii_uppercase());
        let profile: OperatorProfile = overridden(kind.profile(), &var)?;
        let wall = Instant::now();
        let (mut ok, mut kept) = (0usize, 0usize);
        let mut failures: BTreeMap<String, usize> = BTreeMap::new();
        let (mut times, mut peaks, mut lni) =
            (Vec::new(), vec![Vec::new(); 5], vec![Vec::new(); 5]);
        for k in 0..args.episodes {
            let seed = args.seed + k;
            let mut op = ScriptedOperator::with_profile(kind, profile, seed);
            let rec = run_episode(&config, seed, &mut op, &options)?;
            let o = &rec.outcome;
            if o.success {
                ok += 1;
                times.push(o.duration_s);
                for c in Channel::ALL {
                    peaks[c.index()].push(o.metrics.channel(c).peak_n);
                    lni[c.index()].push(o.metrics.channel(c).log_impulse);
                }
                if o.assessment.passes_filter {
                    kept += 1;
                }
            }
            if let Some(f) = o.failure {
                *failures.entry(format!("{f:?}")).or_default() += 1;
            }
            if args.verbose {
                let phantom = Phantom::new(config, seed)?;
                let air = phantom.airway().config;
                let probe_z = air.fork_z_m + 0.010;
                let offset = rec
                    .shapes
                    .iter()
                    .filter_map(|s| s.last().copied())
                    .find(|t| t[1] <= probe_z)
                    .map_or(f64::NAN, |t| (t[0] - air.pharynx_x_m()) * 1e3);
                let p: Vec<String> = Channel::ALL
                    .iter()
                    .map(|c| format!("{:.2}", o.metrics.channel(*c).peak_n))
                    .collect();
                let l: Vec<String> = Channel::ALL
                    .iter()
                    .map(|c| format!("{:.2}", o.metrics.channel(*c).log_impulse))
                    .collect();
                let why: Vec<String> = o
                    .assessment
                    .filter_failures
                    .iter()
                    .map(|f| f.to_string())
                    .collect();
                println!(
                    "  {} seed {seed}: {} {:.1} s tip@fork {offset:+.1} mm peaks [{}] lnI [{}] {}",
                    kind.name(),
                    match o.failure {
                        None => "ok".to_string(),
                        Some(FailureMode::SolverFailure) =>
                            format!("SolverFailure ({})", o.message.clone().unwrap_or_default()),
                        Some(f) => format!("{f:?}"),
                    },
                    o.duration_s,
                    p.join(" "),
                    l.join(" "),
                    why.join("; ")
                );
            }
        }
        let n = args.episodes.max(1) as f64;
        let f: Vec<String> = failures.iter().map(|(k, v)| format!("{k} {v}")).collect();
        let cells: Vec<String> = (0..5)
            .map(|i| format!("{:.2}", mean(&peaks[i])))
            .chain((0..5).map(|i| format!("{:.2}", mean(&lni[i]))))
            .collect();
        println!(
            "| sim {} | {:.2} | {} | {:.2} | {} | {:.2} |",
            kind.name(),
            ok as f64 / n,
            if f.is_empty() {
                "-".into()
            } else {
                f.join(", ")
            },
            mean(&times),
            cells.join(" | "),
            kept as f64 / n
        );
        eprintln!(
            "({} episodes in {:.1} s)",
            args.episodes,
            wall.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
