//! Force filtering of a dataset (paper Sec. II-B): a demonstration is kept
//! for training only if every force metric of the prosthesis channels —
//! time, per-channel peak and log-impulse — is below 70 % of its safety
//! threshold (t < 14 s, F_peak < 3.5 N, ln(1 + I) < 0.7 with the defaults).
//!
//! The metrics are recomputed from the stored `prosthesis.forces` with the
//! filter's configuration; the assessment stored in `meta.json` at
//! recording time is not trusted.

use crate::episode::Outcome;
use crate::reader::Dataset;
use nti_core::Stamped;
use nti_forces::{MetricsConfig, RuleFailure, SafetyThresholds, TraceMetrics};
use serde::{Deserialize, Serialize};
use std::fmt;

/// What the filter checks.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ForceFilterConfig {
    /// How the metrics are computed (paper: F_th = 1.5 N, ln(1 + I)).
    pub metrics: MetricsConfig,
    /// The safety thresholds and the filter's fraction of them (paper: 20 s,
    /// 5 N, 1; 70 %).
    pub thresholds: SafetyThresholds,
    /// Reject episodes whose outcome is not [`Outcome::Success`] (default
    /// true: a failed attempt is no demonstration).
    pub require_success: bool,
    /// Keep episodes that were interrupted by a device error
    /// ([`Outcome::Aborted`]) if they pass the other rules (default false:
    /// they are never used for training unless asked for).
    pub include_aborted: bool,
}

impl Default for ForceFilterConfig {
    fn default() -> Self {
        Self {
            metrics: MetricsConfig::default(),
            thresholds: SafetyThresholds::default(),
            require_success: true,
            include_aborted: false,
        }
    }
}

/// The filter's verdict on one episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeVerdict {
    /// Position of the episode in the [`Dataset`].
    pub position: usize,
    /// The episode's index (its directory number).
    pub episode_index: usize,
    /// The episode's operator.
    pub operator: String,
    /// How the episode ended.
    pub outcome: Outcome,
    /// Whether the episode is kept for training.
    pub kept: bool,
    /// The recomputed metrics, where the trace could be built.
    pub metrics: Option<TraceMetrics>,
    /// The filter rules broken (empty when kept or when the trace could not
    /// be assessed).
    pub failures: Vec<RuleFailure>,
    /// Every reason for rejection, in words (empty when kept).
    pub reasons: Vec<String>,
}

/// Kept and rejected episodes with their reasons.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FilterReport {
    /// The configuration used.
    pub config: ForceFilterConfig,
    /// One verdict per episode, in dataset order.
    pub verdicts: Vec<EpisodeVerdict>,
}

impl FilterReport {
    /// Positions (in the [`Dataset`]) of the kept episodes.
    pub fn kept_positions(&self) -> Vec<usize> {
        self.verdicts
            .iter()
            .filter(|v| v.kept)
            .map(|v| v.position)
            .collect()
    }

    /// The rejected episodes' verdicts.
    pub fn rejected(&self) -> impl Iterator<Item = &EpisodeVerdict> {
        self.verdicts.iter().filter(|v| !v.kept)
    }

    /// Number of kept episodes.
    pub fn kept_count(&self) -> usize {
        self.verdicts.iter().filter(|v| v.kept).count()
    }
}

impl fmt::Display for FilterReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "kept {} of {} episodes",
            self.kept_count(),
            self.verdicts.len()
        )?;
        for v in &self.verdicts {
            if v.kept {
                writeln!(f, "  episode {:6} ({}): kept", v.episode_index, v.operator)?;
            } else {
                writeln!(
                    f,
                    "  episode {:6} ({}): rejected: {}",
                    v.episode_index,
                    v.operator,
                    v.reasons.join("; ")
                )?;
            }
        }
        Ok(())
    }
}

/// Filter every episode of `dataset` with `config`.
pub fn filter_dataset(dataset: &Dataset, config: &ForceFilterConfig) -> FilterReport {
    let verdicts = dataset
        .episodes()
        .iter()
        .enumerate()
        .map(|(position, e)| {
            let mut reasons = Vec::new();
            if !config.include_aborted && e.meta.outcome == Outcome::Aborted {
                reasons.push(format!(
                    "recording aborted{}",
                    e.meta
                        .abort_reason
                        .as_ref()
                        .map_or(String::new(), |r| format!(": {r}"))
                ));
            } else if config.require_success && e.meta.outcome != Outcome::Success {
                reasons.push(format!("outcome {:?} is not Success", e.meta.outcome));
            }
            let samples: Vec<_> = e
                .values
                .iter()
                .map(|v| Stamped::new(v.time_s, v.prosthesis))
                .collect();
            let (metrics, failures) =
                match nti_forces::assess_samples(&samples, &config.metrics, &config.thresholds) {
                    Ok((m, a)) => {
                        if !a.passes_filter && a.filter_failures.is_empty() {
                            reasons.push("fails the safety thresholds".into());
                        }
                        (Some(m), a.filter_failures)
                    }
                    Err(err) => {
                        reasons.push(format!("force trace cannot be assessed: {err}"));
                        (None, Vec::new())
                    }
                };
            reasons.extend(failures.iter().map(ToString::to_string));
            EpisodeVerdict {
                position,
                episode_index: e.meta.episode_index,
                operator: e.meta.source.operator.clone(),
                outcome: e.meta.outcome,
                kept: reasons.is_empty(),
                metrics,
                failures,
                reasons,
            }
        })
        .collect();
    FilterReport {
        config: *config,
        verdicts,
    }
}
