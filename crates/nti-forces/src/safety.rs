//! The paper's safety thresholds and the 70 % training-data filter
//! (Sec. II-B), applied to the metrics of a finished trace.

use crate::{ForceError, TraceMetrics};
use nti_core::Channel;
use serde::{Deserialize, Serialize};
use std::fmt;

/// The range a setting must lie in (finite, `min` excluded when
/// `min_open`, `max` included), written as in messages.
#[derive(Debug, Clone, Copy)]
pub(crate) struct SettingRange {
    pub(crate) min: f64,
    pub(crate) min_open: bool,
    pub(crate) max: f64,
    pub(crate) text: &'static str,
}

impl SettingRange {
    /// `value` when it lies in the range, otherwise
    /// [`ForceError::Setting`] naming `field`.
    pub(crate) fn check(&self, field: &str, value: f64) -> Result<f64, ForceError> {
        let above = if self.min_open {
            value > self.min
        } else {
            value >= self.min
        };
        if value.is_finite() && above && value <= self.max {
            Ok(value)
        } else {
            Err(ForceError::Setting {
                field: field.to_string(),
                value,
                range: self.text,
            })
        }
    }
}

/// Safety thresholds, each a strict upper bound (`value < limit` passes),
/// and the fraction of them a demonstration must stay under to be kept for
/// training. Each field states its range ([`SafetyThresholds::validate`],
/// also run on deserialisation); a NaN limit, should one be built in code,
/// fails every metric rather than passing them.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "SafetyThresholdsFile")]
pub struct SafetyThresholds {
    /// Intubation time must be below this, seconds (paper: 20 s), in
    /// (0, 3600] s.
    pub max_time_s: f64,
    /// Peak |F| on every channel must be below this, newtons (paper: 5 N),
    /// in (0, 1000] N.
    pub max_peak_n: f64,
    /// Log-impulse on every channel must be below this (paper: 1), in
    /// [-100, 100] (negative limits make sense for the `ln I` scale).
    pub max_log_impulse: f64,
    /// Fraction of each threshold that training data must stay under
    /// (paper: 0.7, i.e. t < 14 s, F_peak < 3.5 N, log-impulse < 0.7), in
    /// (0, 1].
    pub filter_fraction: f64,
}

impl Default for SafetyThresholds {
    fn default() -> Self {
        Self {
            max_time_s: 20.0,
            max_peak_n: 5.0,
            max_log_impulse: 1.0,
            filter_fraction: 0.7,
        }
    }
}

/// The fields of [`SafetyThresholds`] as a file holds them, before validation
/// (missing fields take the defaults).
#[derive(Deserialize)]
#[serde(default)]
struct SafetyThresholdsFile {
    max_time_s: f64,
    max_peak_n: f64,
    max_log_impulse: f64,
    filter_fraction: f64,
}

impl Default for SafetyThresholdsFile {
    fn default() -> Self {
        let d = SafetyThresholds::default();
        Self {
            max_time_s: d.max_time_s,
            max_peak_n: d.max_peak_n,
            max_log_impulse: d.max_log_impulse,
            filter_fraction: d.filter_fraction,
        }
    }
}

/// Validated on load: a file cannot make every trace pass.
impl TryFrom<SafetyThresholdsFile> for SafetyThresholds {
    type Error = ForceError;
    fn try_from(file: SafetyThresholdsFile) -> Result<Self, Self::Error> {
        let config = Self {
            max_time_s: file.max_time_s,
            max_peak_n: file.max_peak_n,
            max_log_impulse: file.max_log_impulse,
            filter_fraction: file.filter_fraction,
        };
        config.validate()?;
        Ok(config)
    }
}

impl SafetyThresholds {
    /// Check every field against its range; the error names the first one
    /// that is not finite or out of range.
    ///
    /// ```
    /// use nti_forces::SafetyThresholds;
    /// assert!(SafetyThresholds::default().validate().is_ok());
    /// let bad = SafetyThresholds { max_peak_n: f64::NAN, ..Default::default() };
    /// assert!(bad.validate().unwrap_err().to_string().contains("max_peak_n"));
    /// ```
    pub fn validate(&self) -> Result<(), ForceError> {
        const TIME_S: SettingRange = SettingRange {
            min: 0.0,
            min_open: true,
            max: 3600.0,
            text: "(0, 3600] s",
        };
        const PEAK_N: SettingRange = SettingRange {
            min: 0.0,
            min_open: true,
            max: 1000.0,
            text: "(0, 1000] N",
        };
        const LOG_IMPULSE: SettingRange = SettingRange {
            min: -100.0,
            min_open: false,
            max: 100.0,
            text: "[-100, 100]",
        };
        const FRACTION: SettingRange = SettingRange {
            min: 0.0,
            min_open: true,
            max: 1.0,
            text: "(0, 1]",
        };
        TIME_S.check("max_time_s", self.max_time_s)?;
        PEAK_N.check("max_peak_n", self.max_peak_n)?;
        LOG_IMPULSE.check("max_log_impulse", self.max_log_impulse)?;
        FRACTION.check("filter_fraction", self.filter_fraction)?;
        Ok(())
    }

    /// The thresholds of the training filter: every limit times
    /// [`SafetyThresholds::filter_fraction`].
    pub fn filter_limits(&self) -> SafetyThresholds {
        let k = self.filter_fraction;
        SafetyThresholds {
            max_time_s: self.max_time_s * k,
            max_peak_n: self.max_peak_n * k,
            max_log_impulse: self.max_log_impulse * k,
            filter_fraction: 1.0,
        }
    }
}

/// Which safety rule a metric broke.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Rule {
    /// Intubation time.
    Time,
    /// Peak force on a channel.
    Peak,
    /// Log-impulse on a channel.
    LogImpulse,
}

/// One broken rule: which, on which channel (none for time), the value and
/// the limit it had to stay strictly below.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RuleFailure {
    /// The rule.
    pub rule: Rule,
    /// The channel, for per-channel rules.
    pub channel: Option<Channel>,
    /// The measured value (seconds, newtons, or log-impulse).
    pub value: f64,
    /// The limit it had to stay strictly below.
    pub limit: f64,
}

impl fmt::Display for RuleFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match (self.rule, self.channel) {
            (Rule::Time, _) => write!(
                f,
                "time {:.3} s is not below {:.3} s",
                self.value, self.limit
            ),
            (Rule::Peak, Some(c)) => write!(
                f,
                "{c} peak {:.3} N is not below {:.3} N",
                self.value, self.limit
            ),
            (Rule::LogImpulse, Some(c)) => {
                write!(
                    f,
                    "{c} log-impulse {:.3} is not below {:.3}",
                    self.value, self.limit
                )
            }
            (rule, None) => write!(
                f,
                "{rule:?} {:.3} is not below {:.3}",
                self.value, self.limit
            ),
        }
    }
}

/// The verdict on one trace: the safety thresholds, and the training filter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Assessment {
    /// Every metric below its safety threshold.
    pub passes_safety: bool,
    /// Every metric below the filter's fraction of its threshold: the
    /// demonstration may be used for training.
    pub passes_filter: bool,
    /// The safety rules broken (empty when `passes_safety`).
    pub safety_failures: Vec<RuleFailure>,
    /// The filter rules broken (empty when `passes_filter`).
    pub filter_failures: Vec<RuleFailure>,
}

/// Assess the metrics of a trace against the thresholds. Only the five
/// prosthesis channels are assessed; extra channels are reported in the
/// metrics but never fail a rule.
///
/// ```
/// use nti_forces::{assess, ChannelMetrics, NamedChannelMetrics, SafetyThresholds, TraceMetrics};
/// use nti_core::Channel;
/// let quiet = ChannelMetrics { peak_n: 1.0, impulse_ns: 0.0, log_impulse: 0.0 };
/// let mut channels: Vec<_> = Channel::ALL
///     .iter()
///     .map(|c| NamedChannelMetrics { name: c.name().into(), metrics: quiet })
///     .collect();
/// channels[4].metrics.peak_n = 4.0; // F2: safe, but above 70 % of 5 N
/// let a = assess(&TraceMetrics { duration_s: 9.0, channels }, &SafetyThresholds::default());
/// assert!(a.passes_safety && !a.passes_filter);
/// assert_eq!(a.filter_failures[0].to_string(), "F2 peak 4.000 N is not below 3.500 N");
/// ```
pub fn assess(metrics: &TraceMetrics, thresholds: &SafetyThresholds) -> Assessment {
    let safety_failures = failures(metrics, thresholds);
    let filter_failures = failures(metrics, &thresholds.filter_limits());
    Assessment {
        passes_safety: safety_failures.is_empty(),
        passes_filter: filter_failures.is_empty() && safety_failures.is_empty(),
        safety_failures,
        filter_failures,
    }
}

fn failures(m: &TraceMetrics, limits: &SafetyThresholds) -> Vec<RuleFailure> {
    // NaN fails too: a metric that cannot be computed is not safe, and a
    // NaN limit (never loaded: see `validate`) passes nothing.
    let broken = |v: f64, limit: f64| v.is_nan() || limit.is_nan() || v >= limit;
    let mut out = Vec::new();
    if broken(m.duration_s, limits.max_time_s) {
        out.push(RuleFailure {
            rule: Rule::Time,
            channel: None,
            value: m.duration_s,
            limit: limits.max_time_s,
        });
    }
    for c in Channel::ALL {
        let cm = m.channel(c);
        if broken(cm.peak_n, limits.max_peak_n) {
            out.push(RuleFailure {
                rule: Rule::Peak,
                channel: Some(c),
                value: cm.peak_n,
                limit: limits.max_peak_n,
            });
        }
        if broken(cm.log_impulse, limits.max_log_impulse) {
            out.push(RuleFailure {
                rule: Rule::LogImpulse,
                channel: Some(c),
                value: cm.log_impulse,
                limit: limits.max_log_impulse,
            });
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{ChannelMetrics, NamedChannelMetrics};

    fn metrics(duration_s: f64, peak_n: f64, log_impulse: f64, on: Channel) -> TraceMetrics {
        let quiet = ChannelMetrics {
            peak_n: 0.5,
            impulse_ns: 0.0,
            log_impulse: 0.0,
        };
        let channels = Channel::ALL
            .iter()
            .map(|c| NamedChannelMetrics {
                name: c.name().into(),
                metrics: if *c == on {
                    ChannelMetrics {
                        peak_n,
                        impulse_ns: log_impulse.exp_m1(),
                        log_impulse,
                    }
                } else {
                    quiet
                },
            })
            .collect();
        TraceMetrics {
            duration_s,
            channels,
        }
    }

    #[test]
    fn exactly_at_a_threshold_fails_because_the_rule_is_strict() {
        let th = SafetyThresholds::default();
        let at_time = assess(&metrics(20.0, 1.0, 0.0, Channel::Fx), &th);
        assert!(!at_time.passes_safety);
        assert_eq!(at_time.safety_failures[0].rule, Rule::Time);
        let at_peak = assess(&metrics(5.0, 5.0, 0.0, Channel::Fy), &th);
        assert_eq!(at_peak.safety_failures.len(), 1);
        assert_eq!(at_peak.safety_failures[0].channel, Some(Channel::Fy));
        let at_log = assess(&metrics(5.0, 1.0, 1.0, Channel::F1), &th);
        assert_eq!(at_log.safety_failures[0].rule, Rule::LogImpulse);
    }

    #[test]
    fn just_below_a_threshold_passes_safety() {
        let th = SafetyThresholds::default();
        let a = assess(&metrics(19.999_999, 4.999_999, 0.999_999, Channel::F2), &th);
        assert!(a.passes_safety);
        assert!(!a.passes_filter);
        assert_eq!(a.filter_failures.len(), 3);
    }

    #[test]
    fn filter_boundaries_are_seventy_percent_and_strict() {
        let th = SafetyThresholds::default();
        let f = th.filter_limits();
        assert!((f.max_time_s - 14.0).abs() < 1e-12);
        assert!((f.max_peak_n - 3.5).abs() < 1e-12);
        assert!((f.max_log_impulse - 0.7).abs() < 1e-12);
        let at = assess(
            &metrics(f.max_time_s, f.max_peak_n, f.max_log_impulse, Channel::Fz),
            &th,
        );
        assert!(at.passes_safety && !at.passes_filter);
        assert_eq!(at.filter_failures.len(), 3);
        let below = assess(
            &metrics(
                f.max_time_s - 1e-9,
                f.max_peak_n - 1e-9,
                f.max_log_impulse - 1e-9,
                Channel::Fz,
            ),
            &th,
        );
        assert!(below.passes_filter);
    }

    #[test]
    fn failures_say_which_rule_on_which_channel() {
        let a = assess(
            &metrics(25.0, 6.0, 2.0, Channel::F2),
            &SafetyThresholds::default(),
        );
        let rules: Vec<_> = a
            .safety_failures
            .iter()
            .map(|f| (f.rule, f.channel))
            .collect();
        assert_eq!(
            rules,
            vec![
                (Rule::Time, None),
                (Rule::Peak, Some(Channel::F2)),
                (Rule::LogImpulse, Some(Channel::F2))
            ]
        );
        assert_eq!(
            a.safety_failures[1].to_string(),
            "F2 peak 6.000 N is not below 5.000 N"
        );
    }

    #[test]
    fn a_nan_threshold_fails_every_trace_instead_of_passing_it() {
        let th = SafetyThresholds {
            max_peak_n: f64::NAN,
            ..Default::default()
        };
        let a = assess(&metrics(5.0, 0.1, 0.0, Channel::Fx), &th);
        assert!(!a.passes_safety && !a.passes_filter);
        assert!(a.safety_failures.iter().all(|f| f.rule == Rule::Peak));
    }

    #[test]
    fn thresholds_out_of_range_are_refused_naming_the_field() {
        for (th, field) in [
            (
                SafetyThresholds {
                    max_time_s: 0.0,
                    ..Default::default()
                },
                "max_time_s",
            ),
            (
                SafetyThresholds {
                    max_peak_n: f64::INFINITY,
                    ..Default::default()
                },
                "max_peak_n",
            ),
            (
                SafetyThresholds {
                    max_log_impulse: f64::NAN,
                    ..Default::default()
                },
                "max_log_impulse",
            ),
            (
                SafetyThresholds {
                    filter_fraction: 1.5,
                    ..Default::default()
                },
                "filter_fraction",
            ),
        ] {
            let e = th.validate().unwrap_err();
            assert!(
                matches!(&e, ForceError::Setting { field: f, .. } if f == field),
                "{e}"
            );
        }
        let e = serde_json::from_str::<SafetyThresholds>(r#"{"max_peak_n": 1e300}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_peak_n") && e.contains("(0, 1000] N"), "{e}");
        let ok: SafetyThresholds = serde_json::from_str(r#"{"max_peak_n": 4}"#).unwrap();
        assert_eq!(ok.max_peak_n, 4.0);
        assert_eq!(ok.max_time_s, 20.0);
    }

    #[test]
    fn nan_metric_fails() {
        let a = assess(
            &metrics(f64::NAN, 1.0, 0.0, Channel::Fx),
            &SafetyThresholds::default(),
        );
        assert!(!a.passes_safety);
    }
}
