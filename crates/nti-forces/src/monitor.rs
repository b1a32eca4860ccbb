//! A real-time safety monitor fed one prosthesis sample at a time.
//!
//! It keeps running peaks and exact running impulses (the same
//! piecewise-linear integral as [`crate::impulse_above_threshold_ns`]), so
//! that the rules of [`SafetyThresholds`] can be applied while the tube
//! moves, and it watches the sensor itself: non-finite values, stale data
//! and jumps no sensor can make. It allocates nothing per sample.

use crate::metrics::segment_excess_ns;
use crate::safety::SettingRange;
use crate::{ForceError, LogImpulse, SafetyThresholds};
use nti_core::{Channel, ProsthesisSample, Stamped};
use serde::{Deserialize, Serialize};
use std::fmt;

/// Configuration of the [`SafetyMonitor`]. Each field states its range
/// ([`MonitorConfig::validate`], also run on deserialisation).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "MonitorConfigFile")]
pub struct MonitorConfig {
    /// The safety thresholds (stop) and the filter fraction (warn).
    pub thresholds: SafetyThresholds,
    /// Force above which impulse accumulates, newtons (paper: 1.5 N), in
    /// [0, 1000] N.
    pub impulse_threshold_n: f64,
    /// The log scale of the impulse.
    pub log_impulse: LogImpulse,
    /// Longest acceptable gap between samples, seconds; a longer gap means
    /// the sensor went stale (default 0.1 s, ten periods at 100 Hz), in
    /// (0, 3600] s.
    pub max_sample_gap_s: f64,
    /// Largest change of one channel between consecutive samples that a
    /// real contact can produce, newtons (default 10 N), in (0, 1000] N.
    pub max_jump_n: f64,
}

impl MonitorConfig {
    /// Check every field against its range (the thresholds' fields named
    /// `thresholds.…`); the error names the first one that is not finite or
    /// out of range.
    pub fn validate(&self) -> Result<(), ForceError> {
        const IMPULSE_THRESHOLD_N: SettingRange = SettingRange {
            min: 0.0,
            min_open: false,
            max: 1000.0,
            text: "[0, 1000] N",
        };
        const GAP_S: SettingRange = SettingRange {
            min: 0.0,
            min_open: true,
            max: 3600.0,
            text: "(0, 3600] s",
        };
        const JUMP_N: SettingRange = SettingRange {
            min: 0.0,
            min_open: true,
            max: 1000.0,
            text: "(0, 1000] N",
        };
        self.thresholds.validate().map_err(|e| match e {
            ForceError::Setting {
                field,
                value,
                range,
            } => ForceError::Setting {
                field: format!("thresholds.{field}"),
                value,
                range,
            },
            other => other,
        })?;
        IMPULSE_THRESHOLD_N.check("impulse_threshold_n", self.impulse_threshold_n)?;
        GAP_S.check("max_sample_gap_s", self.max_sample_gap_s)?;
        JUMP_N.check("max_jump_n", self.max_jump_n)?;
        Ok(())
    }
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            thresholds: SafetyThresholds::default(),
            impulse_threshold_n: 1.5,
            log_impulse: LogImpulse::Ln1p,
            max_sample_gap_s: 0.1,
            max_jump_n: 10.0,
        }
    }
}

/// The fields of [`MonitorConfig`] as a file holds them, before validation
/// (missing fields take the defaults).
#[derive(Deserialize)]
#[serde(default)]
struct MonitorConfigFile {
    thresholds: SafetyThresholds,
    impulse_threshold_n: f64,
    log_impulse: LogImpulse,
    max_sample_gap_s: f64,
    max_jump_n: f64,
}

impl Default for MonitorConfigFile {
    fn default() -> Self {
        let d = MonitorConfig::default();
        Self {
            thresholds: d.thresholds,
            impulse_threshold_n: d.impulse_threshold_n,
            log_impulse: d.log_impulse,
            max_sample_gap_s: d.max_sample_gap_s,
            max_jump_n: d.max_jump_n,
        }
    }
}

/// Validated on load: a file cannot switch the monitor off.
impl TryFrom<MonitorConfigFile> for MonitorConfig {
    type Error = ForceError;
    fn try_from(file: MonitorConfigFile) -> Result<Self, Self::Error> {
        let config = Self {
            thresholds: file.thresholds,
            impulse_threshold_n: file.impulse_threshold_n,
            log_impulse: file.log_impulse,
            max_sample_gap_s: file.max_sample_gap_s,
            max_jump_n: file.max_jump_n,
        };
        config.validate()?;
        Ok(config)
    }
}

/// Why the monitor warned or stopped.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Reason {
    /// Elapsed time at or above the limit, seconds.
    Time {
        /// Elapsed time since the first sample, seconds.
        elapsed_s: f64,
        /// The limit, seconds.
        limit_s: f64,
    },
    /// |F| on a channel at or above the limit.
    Peak {
        /// The channel.
        channel: Channel,
        /// The force, newtons.
        force_n: f64,
        /// The limit, newtons.
        limit_n: f64,
    },
    /// Running log-impulse on a channel at or above the limit.
    LogImpulse {
        /// The channel.
        channel: Channel,
        /// The running log-impulse.
        value: f64,
        /// The limit.
        limit: f64,
    },
    /// A channel read NaN or infinity: the sensor is faulty.
    NonFinite {
        /// The channel.
        channel: Channel,
    },
    /// No sample arrived for longer than the allowed gap.
    Stale {
        /// Time since the last sample, seconds.
        gap_s: f64,
        /// The allowed gap, seconds.
        limit_s: f64,
    },
    /// The sample's time did not increase (or was not finite).
    TimeNotIncreasing {
        /// Time of the previous sample, seconds.
        previous_s: f64,
        /// Time of this sample, seconds.
        time_s: f64,
    },
    /// A channel changed by more than any contact can between two samples.
    Jump {
        /// The channel.
        channel: Channel,
        /// The change, newtons.
        delta_n: f64,
        /// The largest plausible change, newtons.
        limit_n: f64,
    },
}

impl fmt::Display for Reason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Reason::Time { elapsed_s, limit_s } => {
                write!(f, "time {elapsed_s:.2} s reached {limit_s:.2} s")
            }
            Reason::Peak {
                channel,
                force_n,
                limit_n,
            } => {
                write!(f, "{channel} force {force_n:.2} N reached {limit_n:.2} N")
            }
            Reason::LogImpulse {
                channel,
                value,
                limit,
            } => {
                write!(f, "{channel} log-impulse {value:.3} reached {limit:.3}")
            }
            Reason::NonFinite { channel } => write!(f, "sensor fault: {channel} is not finite"),
            Reason::Stale { gap_s, limit_s } => {
                write!(
                    f,
                    "sensor stale: no sample for {gap_s:.3} s (limit {limit_s:.3} s)"
                )
            }
            Reason::TimeNotIncreasing { previous_s, time_s } => {
                write!(
                    f,
                    "sensor fault: time {time_s} s does not follow {previous_s} s"
                )
            }
            Reason::Jump {
                channel,
                delta_n,
                limit_n,
            } => {
                write!(f, "sensor fault: {channel} jumped {delta_n:.2} N in one sample (limit {limit_n:.2} N)")
            }
        }
    }
}

/// The monitor's answer for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Verdict {
    /// Everything below the filter's fraction of the thresholds.
    Ok,
    /// Above the filter line (70 % by default) but below the thresholds.
    Warn(Reason),
    /// A threshold reached or a sensor fault: stop. Latched until
    /// [`SafetyMonitor::reset`].
    Stop(Reason),
}

impl Verdict {
    /// Whether the verdict is [`Verdict::Stop`].
    pub fn is_stop(&self) -> bool {
        matches!(self, Verdict::Stop(_))
    }
}

/// Feeds on samples, answers ok / warn / stop with the reason.
///
/// ```
/// use nti_core::{Channel, ProsthesisSample, Stamped};
/// use nti_forces::{MonitorConfig, SafetyMonitor, Verdict};
/// let mut m = SafetyMonitor::new(MonitorConfig::default())?;
/// let mut s = ProsthesisSample::zero();
/// assert_eq!(m.update(&Stamped::new(0.00, s)), Verdict::Ok);
/// s[Channel::Fx] = 4.0; // above 3.5 N = 70 % of 5 N
/// assert!(matches!(m.update(&Stamped::new(0.01, s)), Verdict::Warn(_)));
/// s[Channel::Fx] = 5.2;
/// assert!(m.update(&Stamped::new(0.02, s)).is_stop());
/// # Ok::<(), nti_forces::ForceError>(())
/// ```
#[derive(Debug, Clone)]
pub struct SafetyMonitor {
    config: MonitorConfig,
    start_s: Option<f64>,
    last: Option<Stamped<ProsthesisSample>>,
    impulse_ns: [f64; 5],
    peak_n: [f64; 5],
    latched: Option<Reason>,
}

impl SafetyMonitor {
    /// A monitor with no history, once every field of `config` passed
    /// [`MonitorConfig::validate`] (a NaN limit would never stop).
    pub fn new(config: MonitorConfig) -> Result<Self, ForceError> {
        config.validate()?;
        Ok(Self {
            config,
            start_s: None,
            last: None,
            impulse_ns: [0.0; 5],
            peak_n: [0.0; 5],
            latched: None,
        })
    }

    /// Forget all history and clear a latched stop (a new trial).
    pub fn reset(&mut self) {
        self.start_s = None;
        self.last = None;
        self.impulse_ns = [0.0; 5];
        self.peak_n = [0.0; 5];
        self.latched = None;
    }

    /// The configuration.
    pub fn config(&self) -> &MonitorConfig {
        &self.config
    }

    /// Running peak |F| per channel, newtons, in [`Channel::ALL`] order.
    pub fn peaks_n(&self) -> [f64; 5] {
        self.peak_n
    }

    /// Running impulse per channel, newton-seconds.
    pub fn impulses_ns(&self) -> [f64; 5] {
        self.impulse_ns
    }

    /// The latched stop reason, if the monitor has stopped.
    pub fn stopped(&self) -> Option<Reason> {
        self.latched
    }

    /// Feed one sample.
    pub fn update(&mut self, sample: &Stamped<ProsthesisSample>) -> Verdict {
        if let Some(r) = self.latched {
            return Verdict::Stop(r);
        }
        let verdict = self.evaluate(sample);
        if let Verdict::Stop(r) = verdict {
            self.latched = Some(r);
        }
        verdict
    }

    /// Check for staleness at time `now_s` when no sample has arrived (call
    /// it from the control loop). Stops if the last sample is older than the
    /// allowed gap, or if no sample ever arrived and `now_s` is more than
    /// the gap after `started_s`.
    pub fn check_stale(&mut self, now_s: f64, started_s: f64) -> Verdict {
        if let Some(r) = self.latched {
            return Verdict::Stop(r);
        }
        let since = self.last.map_or(started_s, |l| l.time_s);
        let gap_s = now_s - since;
        if gap_s.is_nan() || gap_s > self.config.max_sample_gap_s {
            let r = Reason::Stale {
                gap_s,
                limit_s: self.config.max_sample_gap_s,
            };
            self.latched = Some(r);
            return Verdict::Stop(r);
        }
        Verdict::Ok
    }

    fn evaluate(&mut self, sample: &Stamped<ProsthesisSample>) -> Verdict {
        let cfg = self.config;
        let th = cfg.thresholds;
        if let Some(channel) = sample.value.first_non_finite() {
            return Verdict::Stop(Reason::NonFinite { channel });
        }
        let t = sample.time_s;
        if let Some(prev) = self.last {
            if !t.is_finite() || t <= prev.time_s {
                return Verdict::Stop(Reason::TimeNotIncreasing {
                    previous_s: prev.time_s,
                    time_s: t,
                });
            }
            let gap_s = t - prev.time_s;
            if gap_s > cfg.max_sample_gap_s {
                return Verdict::Stop(Reason::Stale {
                    gap_s,
                    limit_s: cfg.max_sample_gap_s,
                });
            }
            for c in Channel::ALL {
                let delta_n = (sample.value[c] - prev.value[c]).abs();
                if delta_n > cfg.max_jump_n {
                    return Verdict::Stop(Reason::Jump {
                        channel: c,
                        delta_n,
                        limit_n: cfg.max_jump_n,
                    });
                }
            }
            for c in Channel::ALL {
                let i = c.index();
                self.impulse_ns[i] += segment_excess_ns(
                    prev.time_s,
                    prev.value[c],
                    t,
                    sample.value[c],
                    cfg.impulse_threshold_n,
                );
            }
        } else if !t.is_finite() {
            return Verdict::Stop(Reason::TimeNotIncreasing {
                previous_s: f64::NAN,
                time_s: t,
            });
        }
        let start = *self.start_s.get_or_insert(t);
        self.last = Some(*sample);
        for c in Channel::ALL {
            self.peak_n[c.index()] = self.peak_n[c.index()].max(sample.value[c].abs());
        }

        let elapsed_s = t - start;
        let filter = th.filter_limits();
        let mut warn = None;
        if elapsed_s >= th.max_time_s {
            return Verdict::Stop(Reason::Time {
                elapsed_s,
                limit_s: th.max_time_s,
            });
        } else if elapsed_s >= filter.max_time_s {
            warn = Some(Reason::Time {
                elapsed_s,
                limit_s: filter.max_time_s,
            });
        }
        for c in Channel::ALL {
            let force_n = sample.value[c].abs();
            if force_n >= th.max_peak_n {
                return Verdict::Stop(Reason::Peak {
                    channel: c,
                    force_n,
                    limit_n: th.max_peak_n,
                });
            }
            let value = cfg.log_impulse.apply(self.impulse_ns[c.index()]);
            if value >= th.max_log_impulse {
                return Verdict::Stop(Reason::LogImpulse {
                    channel: c,
                    value,
                    limit: th.max_log_impulse,
                });
            }
            if warn.is_none() {
                if force_n >= filter.max_peak_n {
                    warn = Some(Reason::Peak {
                        channel: c,
                        force_n,
                        limit_n: filter.max_peak_n,
                    });
                } else if value >= filter.max_log_impulse {
                    warn = Some(Reason::LogImpulse {
                        channel: c,
                        value,
                        limit: filter.max_log_impulse,
                    });
                }
            }
        }
        warn.map_or(Verdict::Ok, Verdict::Warn)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(t: f64, ch: Channel, f: f64) -> Stamped<ProsthesisSample> {
        let mut s = ProsthesisSample::zero();
        s[ch] = f;
        Stamped::new(t, s)
    }

    #[test]
    fn a_config_that_could_never_stop_is_refused_naming_the_field() {
        let nan_peak = MonitorConfig {
            thresholds: SafetyThresholds {
                max_peak_n: f64::NAN,
                ..Default::default()
            },
            ..Default::default()
        };
        let e = SafetyMonitor::new(nan_peak).unwrap_err();
        assert!(
            matches!(&e, ForceError::Setting { field, .. } if field == "thresholds.max_peak_n"),
            "{e}"
        );
        for (config, field) in [
            (
                MonitorConfig {
                    max_sample_gap_s: f64::INFINITY,
                    ..Default::default()
                },
                "max_sample_gap_s",
            ),
            (
                MonitorConfig {
                    max_sample_gap_s: 0.0,
                    ..Default::default()
                },
                "max_sample_gap_s",
            ),
            (
                MonitorConfig {
                    max_jump_n: f64::NAN,
                    ..Default::default()
                },
                "max_jump_n",
            ),
            (
                MonitorConfig {
                    impulse_threshold_n: -1.0,
                    ..Default::default()
                },
                "impulse_threshold_n",
            ),
        ] {
            let e = SafetyMonitor::new(config).unwrap_err();
            assert!(
                matches!(&e, ForceError::Setting { field: f, .. } if f == field),
                "{e}"
            );
        }
        let e = serde_json::from_str::<MonitorConfig>(r#"{"max_jump_n": 1e300}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_jump_n"), "{e}");
        let e = serde_json::from_str::<MonitorConfig>(r#"{"thresholds": {"max_time_s": -1}}"#)
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_time_s"), "{e}");
        let ok: MonitorConfig = serde_json::from_str(r#"{"max_jump_n": 4}"#).unwrap();
        assert_eq!(ok.max_jump_n, 4.0);
    }

    #[test]
    fn quiet_trace_stays_ok() {
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        for i in 0..1000 {
            assert_eq!(
                m.update(&at(i as f64 * 0.01, Channel::Fx, 1.0)),
                Verdict::Ok
            );
        }
    }

    #[test]
    fn force_spike_stops_and_latches() {
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        m.update(&at(0.0, Channel::F2, 1.0));
        let v = m.update(&at(0.01, Channel::F2, 5.0));
        assert!(
            matches!(
                v,
                Verdict::Stop(Reason::Peak {
                    channel: Channel::F2,
                    ..
                })
            ),
            "{v:?}"
        );
        // Latched: a quiet sample does not clear it.
        assert!(m.update(&at(0.02, Channel::F2, 0.0)).is_stop());
        m.reset();
        assert_eq!(m.update(&at(0.03, Channel::F2, 0.0)), Verdict::Ok);
    }

    #[test]
    fn warns_above_the_filter_line() {
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        m.update(&at(0.0, Channel::Fz, 3.0));
        let v = m.update(&at(0.01, Channel::Fz, 3.5));
        assert!(
            matches!(
                v,
                Verdict::Warn(Reason::Peak {
                    channel: Channel::Fz,
                    ..
                })
            ),
            "{v:?}"
        );
    }

    #[test]
    fn nan_is_a_sensor_fault() {
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        let v = m.update(&at(0.0, Channel::F1, f64::NAN));
        assert_eq!(
            v,
            Verdict::Stop(Reason::NonFinite {
                channel: Channel::F1
            })
        );
    }

    #[test]
    fn jump_no_sensor_can_make_is_a_fault() {
        let mut m = SafetyMonitor::new(MonitorConfig {
            max_jump_n: 2.0,
            ..Default::default()
        })
        .unwrap();
        m.update(&at(0.0, Channel::Fx, -1.0));
        let v = m.update(&at(0.01, Channel::Fx, 1.5));
        assert!(
            matches!(
                v,
                Verdict::Stop(Reason::Jump {
                    channel: Channel::Fx,
                    ..
                })
            ),
            "{v:?}"
        );
    }

    #[test]
    fn gap_between_samples_is_stale() {
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        m.update(&at(0.0, Channel::Fx, 0.0));
        assert!(matches!(
            m.update(&at(0.5, Channel::Fx, 0.0)),
            Verdict::Stop(Reason::Stale { .. })
        ));
    }

    #[test]
    fn no_sample_for_too_long_is_stale() {
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        assert_eq!(m.check_stale(0.05, 0.0), Verdict::Ok);
        assert!(matches!(
            m.check_stale(0.2, 0.0),
            Verdict::Stop(Reason::Stale { .. })
        ));
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        m.update(&at(1.0, Channel::Fx, 0.0));
        assert_eq!(m.check_stale(1.05, 0.0), Verdict::Ok);
        assert!(m.check_stale(1.2, 0.0).is_stop());
    }

    #[test]
    fn repeated_time_is_a_fault() {
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        m.update(&at(0.0, Channel::Fx, 0.0));
        assert!(matches!(
            m.update(&at(0.0, Channel::Fx, 0.0)),
            Verdict::Stop(Reason::TimeNotIncreasing { .. })
        ));
    }

    #[test]
    fn running_impulse_equals_offline_metric_and_stops_at_the_limit() {
        // 3 N on Fx: 1.5 N s of excess per second; ln(1 + I) reaches 1 at
        // I = e - 1 = 1.718 N s, i.e. after 1.1455 s.
        let mut m = SafetyMonitor::new(MonitorConfig::default()).unwrap();
        let mut stop_t = None;
        for i in 0..200 {
            let t = i as f64 * 0.01;
            if let Verdict::Stop(Reason::LogImpulse {
                channel: Channel::Fx,
                ..
            }) = m.update(&at(t, Channel::Fx, 3.0))
            {
                stop_t = Some(t);
                break;
            }
        }
        let t = stop_t.expect("log-impulse stop");
        let t_exact = (std::f64::consts::E - 1.0) / 1.5;
        assert!(
            t >= t_exact && t < t_exact + 0.01,
            "stopped at {t}, exact {t_exact}"
        );
        let t_before = t - 0.01;
        assert!(
            (m.impulses_ns()[0] - 1.5 * t).abs() < 1e-9,
            "{} at {t_before}",
            m.impulses_ns()[0]
        );
    }

    #[test]
    fn elapsed_time_limit_stops() {
        let cfg = MonitorConfig {
            max_sample_gap_s: 100.0,
            ..Default::default()
        };
        let mut m = SafetyMonitor::new(cfg).unwrap();
        m.update(&at(0.0, Channel::Fx, 0.0));
        assert!(matches!(
            m.update(&at(15.0, Channel::Fx, 0.0)),
            Verdict::Warn(Reason::Time { .. })
        ));
        assert!(matches!(
            m.update(&at(20.0, Channel::Fx, 0.0)),
            Verdict::Stop(Reason::Time { .. })
        ));
    }
}
