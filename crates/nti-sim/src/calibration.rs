//! Calibration statistics of the phantom per scripted operator, without
//! rendering (what the `sim_stats` example prints).
//!
//! [`operator_stats`] runs `episodes` episodes of one operator from a first
//! seed (episode `k` uses seed `first_seed + k` for both the phantom and the
//! operator) and returns an [`OperatorStats`]: success rate, failure modes,
//! mean time, mean peak and mean ln(1 + I) per channel over the successes,
//! and the fraction of all episodes kept by the paper's 70 % training filter
//! (a success with t < 14 s, every peak < 3.5 N and every ln(1 + I) < 0.7).
//!
//! For calibration without rebuilding, [`overridden_from_env`] merges a JSON
//! object from an environment variable over a default value (e.g.
//! `NTI_SIM_CONFIG='{"contact":{"nostril_stiffness_n_per_m2":3e5}}'` over
//! [`PhantomConfig::default()`]).
//!
//! ```
//! use nti_sim::calibration::{operator_stats, overridden, TABLE_HEADER};
//! use nti_sim::{OperatorKind, PhantomConfig};
//!
//! let config = overridden(PhantomConfig::default(), r#"{"contact":{}}"#, "example")?;
//! let kind = OperatorKind::Doctor;
//! let stats = operator_stats(&config, kind, kind.profile(), 4, 1, false, |_| {})?;
//! assert_eq!(stats.episodes, 1);
//! assert_eq!(stats.successes, 1);
//! assert!(stats.mean_peak_n[nti_core::Channel::Fx.index()] > 0.1);
//! assert!(stats.table_row().starts_with("| sim doctor | 1.00 |"));
//! assert_eq!(TABLE_HEADER.len(), 2);
//! # Ok::<(), nti_sim::SimError>(())
//! ```

use crate::{
    run_episode, EpisodeOptions, EpisodeRecord, FailureMode, OperatorKind, OperatorProfile,
    Phantom, PhantomConfig, ScriptedOperator, SimError,
};
use nti_core::Channel;
use serde_json::Value;
use std::collections::BTreeMap;

/// The two header lines (Markdown) of the table whose rows are
/// [`OperatorStats::table_row`].
pub const TABLE_HEADER: [&str; 2] = [
    "| operator | success | failures | time s | peak Fx | Fy | Fz | F1 | F2 | lnI Fx | Fy | Fz | F1 | F2 | kept |",
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
];

/// Statistics of `episodes` episodes of one scripted operator.
#[derive(Debug, Clone, PartialEq)]
pub struct OperatorStats {
    /// The operator.
    pub operator: OperatorKind,
    /// Episodes run.
    pub episodes: u64,
    /// Successful episodes.
    pub successes: usize,
    /// Successful episodes that pass the 70 % training filter.
    pub kept: usize,
    /// Failed episodes per failure mode (its `Debug` name).
    pub failures: BTreeMap<String, usize>,
    /// Mean duration over the successes, s (NaN without a success).
    pub mean_time_s: f64,
    /// Mean peak force per channel (in [`Channel::ALL`] order) over the
    /// successes, N (NaN without a success).
    pub mean_peak_n: [f64; 5],
    /// Mean ln(1 + I) per channel (I the impulse in N·s, [`Channel::ALL`]
    /// order) over the successes (NaN without a success).
    pub mean_log_impulse: [f64; 5],
}

impl OperatorStats {
    /// Successes over episodes (over 1 when no episode was run).
    pub fn success_rate(&self) -> f64 {
        self.successes as f64 / self.episodes.max(1) as f64
    }

    /// Episodes kept by the training filter over all episodes (over 1 when
    /// no episode was run).
    pub fn kept_fraction(&self) -> f64 {
        self.kept as f64 / self.episodes.max(1) as f64
    }

    /// The row of this operator in the table headed by [`TABLE_HEADER`].
    pub fn table_row(&self) -> String {
        let f: Vec<String> = self
            .failures
            .iter()
            .map(|(k, v)| format!("{k} {v}"))
            .collect();
        let cells: Vec<String> = self
            .mean_peak_n
            .iter()
            .chain(&self.mean_log_impulse)
            .map(|m| format!("{m:.2}"))
            .collect();
        format!(
            "| sim {} | {:.2} | {} | {:.2} | {} | {:.2} |",
            self.operator.name(),
            self.success_rate(),
            if f.is_empty() {
                "-".into()
            } else {
                f.join(", ")
            },
            self.mean_time_s,
            cells.join(" | "),
            self.kept_fraction()
        )
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// Runs episodes `first_seed .. first_seed + episodes` of operator `kind`
/// with `profile` on `config`, without rendering, and returns their
/// statistics.
///
/// With `verbose`, `on_episode` gets one line per episode as it ends
/// (outcome, duration, the tip's offset from the pharynx centreline as it
/// passes 10 mm above the fork in mm, positive posterior, peaks, ln(1 + I)
/// and why the filter rejected it); without, it is never called.
///
/// # Errors
///
/// What [`run_episode`] or [`Phantom::new`] returns (an invalid
/// configuration, a halted phantom).
pub fn operator_stats(
    config: &PhantomConfig,
    kind: OperatorKind,
    profile: OperatorProfile,
    first_seed: u64,
    episodes: u64,
    verbose: bool,
    mut on_episode: impl FnMut(&str),
) -> Result<OperatorStats, SimError> {
    let options = EpisodeOptions {
        render: false,
        keep_shapes: verbose,
        ..EpisodeOptions::default()
    };
    let (mut successes, mut kept) = (0usize, 0usize);
    let mut failures: BTreeMap<String, usize> = BTreeMap::new();
    let (mut times, mut peaks, mut lni) = (Vec::new(), vec![Vec::new(); 5], vec![Vec::new(); 5]);
    for k in 0..episodes {
        let seed = first_seed + k;
        let mut op = ScriptedOperator::with_profile(kind, profile, seed);
        let rec = run_episode(config, seed, &mut op, &options)?;
        let o = &rec.outcome;
        if o.success {
            successes += 1;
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
        if verbose {
            on_episode(&episode_line(config, kind, seed, &rec)?);
        }
    }
    Ok(OperatorStats {
        operator: kind,
        episodes,
        successes,
        kept,
        failures,
        mean_time_s: mean(&times),
        mean_peak_n: std::array::from_fn(|i| mean(&peaks[i])),
        mean_log_impulse: std::array::from_fn(|i| mean(&lni[i])),
    })
}

/// The verbose line of one episode (see [`operator_stats`]); `rec` must
/// have been recorded with `keep_shapes` for the tip's offset (NaN without).
fn episode_line(
    config: &PhantomConfig,
    kind: OperatorKind,
    seed: u64,
    rec: &EpisodeRecord,
) -> Result<String, SimError> {
    let o = &rec.outcome;
    let phantom = Phantom::new(*config, seed)?;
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
    Ok(format!(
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
    ))
}

/// Merges `over` into `base`: objects key by key, recursively; any other
/// value of `over` (a number, an array, an object over a non-object)
/// replaces the one in `base`.
///
/// ```
/// let mut base = serde_json::json!({"a": {"x": 1, "y": 2}, "b": 3});
/// nti_sim::calibration::merge_json(&mut base, &serde_json::json!({"a": {"y": 5}, "c": 6}));
/// assert_eq!(base, serde_json::json!({"a": {"x": 1, "y": 5}, "b": 3, "c": 6}));
/// ```
pub fn merge_json(base: &mut Value, over: &Value) {
    match (base, over) {
        (Value::Object(b), Value::Object(o)) => {
            for (k, v) in o {
                match b.get_mut(k) {
                    Some(slot) => merge_json(slot, v),
                    None => {
                        b.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        (b, o) => *b = o.clone(),
    }
}

/// `value` with the JSON text `json` merged over it by [`merge_json`];
/// `source` (e.g. the environment variable's name) starts every error.
///
/// ```
/// use nti_sim::calibration::overridden;
/// use nti_sim::PhantomConfig;
///
/// let base = PhantomConfig::default();
/// let c = overridden(base, r#"{"contact":{"nostril_stiffness_n_per_m2":3e5}}"#, "X")?;
/// assert_eq!(c.contact.nostril_stiffness_n_per_m2, 3e5);
/// assert_eq!(c.contact.rigid_stiffness_n_per_m2, base.contact.rigid_stiffness_n_per_m2);
/// assert!(overridden(base, "{", "X").unwrap_err().to_string().contains("X: "));
/// # Ok::<(), nti_sim::SimError>(())
/// ```
///
/// # Errors
///
/// [`SimError::Config`] naming `source` when `json` is not JSON or the
/// merged value is not a `T` (a misspelt field stays, a wrong type fails).
pub fn overridden<T: serde::Serialize + serde::de::DeserializeOwned>(
    value: T,
    json: &str,
    source: &str,
) -> Result<T, SimError> {
    let err = |e: serde_json::Error| SimError::Config(format!("{source}: {e}"));
    let over: Value = serde_json::from_str(json).map_err(err)?;
    let mut v = serde_json::to_value(value).map_err(err)?;
    merge_json(&mut v, &over);
    serde_json::from_value(v).map_err(err)
}

/// [`overridden`] with the text of environment variable `var`, or `value`
/// unchanged when `var` is not set (or not Unicode).
///
/// # Errors
///
/// [`SimError::Config`] naming `var` (see [`overridden`]).
pub fn overridden_from_env<T: serde::Serialize + serde::de::DeserializeOwned>(
    value: T,
    var: &str,
) -> Result<T, SimError> {
    match std::env::var(var) {
        Ok(text) => overridden(value, &text, var),
        Err(_) => Ok(value),
    }
}

/// The environment variable whose JSON [`operator_stats`]'s callers merge
/// over `kind`'s profile: `NTI_SIM_PROFILE_EXPERIENCED`, `_DOCTOR` or
/// `_NOVICE`.
pub fn profile_var(kind: OperatorKind) -> String {
    format!("NTI_SIM_PROFILE_{}", kind.name().to_ascii_uppercase())
}
