//! Per-channel contact metrics of a trace (paper Sec. II-B): peak force,
//! impulse above a threshold, log-impulse, and the intubation time.

use crate::ForceTrace;
use nti_core::Channel;
use serde::{Deserialize, Serialize};

/// How the impulse is put on a log scale.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum LogImpulse {
    /// `ln(1 + I)`: zero for a channel that never exceeds the threshold, as
    /// the paper's Table I reports (the default; see PAPER-NOTES.md).
    #[default]
    Ln1p,
    /// `ln(I)` as printed in the paper; `-inf` when `I = 0`.
    Ln,
}

impl LogImpulse {
    /// Apply the log scale to an impulse in newton-seconds.
    pub fn apply(self, impulse_ns: f64) -> f64 {
        match self {
            LogImpulse::Ln1p => impulse_ns.ln_1p(),
            LogImpulse::Ln => impulse_ns.ln(),
        }
    }
}

/// Parameters of the metrics, with the paper's defaults.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct MetricsConfig {
    /// Force above which impulse accumulates, `F_th`, newtons (paper: 1.5 N).
    pub impulse_threshold_n: f64,
    /// The log scale of the impulse (default `ln(1 + I)`).
    pub log_impulse: LogImpulse,
}

impl Default for MetricsConfig {
    fn default() -> Self {
        Self {
            impulse_threshold_n: 1.5,
            log_impulse: LogImpulse::Ln1p,
        }
    }
}

/// Metrics of one channel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChannelMetrics {
    /// Largest |F| over the trace, newtons.
    pub peak_n: f64,
    /// `I = ∫ max(|F| − F_th, 0) dt`, newton-seconds.
    pub impulse_ns: f64,
    /// The configured log scale of `impulse_ns`.
    pub log_impulse: f64,
}

/// Metrics of one named channel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NamedChannelMetrics {
    /// The channel's column name.
    pub name: String,
    /// Its metrics.
    #[serde(flatten)]
    pub metrics: ChannelMetrics,
}

/// Metrics of a whole trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TraceMetrics {
    /// Intubation time: last minus first sample time, seconds.
    pub duration_s: f64,
    /// Per channel, the five prosthesis channels first in [`Channel::ALL`]
    /// order, then any extra channels of the trace.
    pub channels: Vec<NamedChannelMetrics>,
}

impl TraceMetrics {
    /// The metrics of a prosthesis channel.
    pub fn channel(&self, channel: Channel) -> &ChannelMetrics {
        &self.channels[channel.index()].metrics
    }

    /// The metrics of any channel by name (ASCII case ignored).
    pub fn get(&self, name: &str) -> Option<&ChannelMetrics> {
        self.channels
            .iter()
            .find(|c| c.name.eq_ignore_ascii_case(name))
            .map(|c| &c.metrics)
    }
}

impl ForceTrace {
    /// Compute the metrics of every channel.
    ///
    /// ```
    /// use nti_core::Channel;
    /// use nti_forces::{ForceTrace, MetricsConfig};
    /// // A triangle pulse on Fx: 0 -> 3.5 N -> 0 over 2 s.
    /// let t = vec![0.0, 1.0, 2.0];
    /// let cols = Channel::ALL
    ///     .iter()
    ///     .map(|c| (c.name().to_string(), if *c == Channel::Fx { vec![0.0, 3.5, 0.0] } else { vec![0.0; 3] }))
    ///     .collect();
    /// let m = ForceTrace::new(t, cols).unwrap().metrics(&MetricsConfig::default());
    /// let fx = m.channel(Channel::Fx);
    /// assert_eq!(fx.peak_n, 3.5);
    /// // Above 1.5 N the pulse is a triangle of height 2 N and base 8/7 s.
    /// assert!((fx.impulse_ns - 8.0 / 7.0).abs() < 1e-12);
    /// ```
    pub fn metrics(&self, config: &MetricsConfig) -> TraceMetrics {
        let t = self.times_s();
        let channels = self
            .columns()
            .map(|(name, f)| {
                let impulse_ns = impulse_above_threshold_ns(t, f, config.impulse_threshold_n);
                NamedChannelMetrics {
                    name: name.to_string(),
                    metrics: ChannelMetrics {
                        peak_n: peak_abs_n(f),
                        impulse_ns,
                        log_impulse: config.log_impulse.apply(impulse_ns),
                    },
                }
            })
            .collect();
        TraceMetrics {
            duration_s: self.duration_s(),
            channels,
        }
    }
}

/// The largest |F| of a series, newtons (0 for an empty series). With
/// linear interpolation between samples the maximum of |F| is always at a
/// sample, so this is exact.
pub fn peak_abs_n(forces_n: &[f64]) -> f64 {
    forces_n.iter().fold(0.0_f64, |m, f| m.max(f.abs()))
}

/// `∫ max(|F(t)| − F_th, 0) dt` for a series sampled at `times_s`, with F
/// linearly interpolated between samples, newton-seconds.
///
/// Exact for the piecewise-linear signal: a segment where F changes sign is
/// split at its zero, and each piece where |F| is linear is integrated
/// exactly, including the crossing points of the threshold (not a
/// sample-and-hold sum). `times_s` and `forces_n` must have equal length.
pub fn impulse_above_threshold_ns(times_s: &[f64], forces_n: &[f64], threshold_n: f64) -> f64 {
    let n = times_s.len().min(forces_n.len());
    let (t, f) = (&times_s[..n], &forces_n[..n]);
    let mut total = 0.0;
    for (tw, fw) in t.windows(2).zip(f.windows(2)) {
        let (a0, a1) = (fw[0].abs(), fw[1].abs());
        // |F| on a linear segment never exceeds the larger end: nothing to add.
        if a0 <= threshold_n && a1 <= threshold_n {
            continue;
        }
        total += if a0 >= threshold_n && a1 >= threshold_n && (fw[0] < 0.0) == (fw[1] < 0.0) {
            // Wholly above on one side of zero: a trapezoid.
            0.5 * (a0 + a1 - 2.0 * threshold_n) * (tw[1] - tw[0])
        } else {
            segment_excess_ns(tw[0], fw[0], tw[1], fw[1], threshold_n)
        };
    }
    total
}

/// The exact impulse above `threshold_n` of one linear segment of F from
/// `(t0, f0)` to `(t1, f1)`, newton-seconds.
#[inline]
pub(crate) fn segment_excess_ns(t0: f64, f0: f64, t1: f64, f1: f64, threshold_n: f64) -> f64 {
    let dt = t1 - t0;
    if (f0 < 0.0) != (f1 < 0.0) && f0 != 0.0 && f1 != 0.0 {
        // F crosses zero inside the segment: |F| has a kink there.
        let s = f0 / (f0 - f1);
        linear_excess(f0.abs(), 0.0, s * dt, threshold_n)
            + linear_excess(0.0, f1.abs(), (1.0 - s) * dt, threshold_n)
    } else {
        linear_excess(f0.abs(), f1.abs(), dt, threshold_n)
    }
}

/// ∫ max(g(t), 0) dt over a segment of length `dt` where g = a − th goes
/// linearly from `a0 − th` to `a1 − th`.
#[inline]
fn linear_excess(a0: f64, a1: f64, dt: f64, th: f64) -> f64 {
    let g0 = a0 - th;
    let g1 = a1 - th;
    if g0 >= 0.0 && g1 >= 0.0 {
        0.5 * (g0 + g1) * dt
    } else if g0 <= 0.0 && g1 <= 0.0 {
        0.0
    } else {
        // One end above: a triangle from the exact crossing point.
        let g_pos = g0.max(g1);
        let frac = g_pos / (g0 - g1).abs();
        0.5 * g_pos * frac * dt
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn trace_with(channel: Channel, t: Vec<f64>, f: Vec<f64>) -> ForceTrace {
        let n = t.len();
        let cols = Channel::ALL
            .iter()
            .map(|c| {
                (
                    c.name().to_string(),
                    if *c == channel {
                        f.clone()
                    } else {
                        vec![0.0; n]
                    },
                )
            })
            .collect();
        ForceTrace::new(t, cols).unwrap()
    }

    fn linspace(a: f64, b: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
            .collect()
    }

    #[test]
    fn triangle_pulse_matches_analytic_impulse() {
        // F rises linearly 0 -> P over T/2 and falls back over T/2, sampled
        // finely; above F_th the area is a triangle of height P - F_th and
        // base T (P - F_th) / P.
        let (p, big_t, th) = (4.0, 2.0, 1.5);
        let t = linspace(0.0, big_t, 2001);
        let f: Vec<f64> = t
            .iter()
            .map(|&x| p * (1.0 - (2.0 * x / big_t - 1.0).abs()))
            .collect();
        let m = trace_with(Channel::F2, t, f).metrics(&MetricsConfig::default());
        let expected = 0.5 * (p - th) * big_t * (p - th) / p;
        let c = m.channel(Channel::F2);
        assert!(
            (c.impulse_ns - expected).abs() < 1e-12,
            "{} vs {expected}",
            c.impulse_ns
        );
        assert!((c.peak_n - p).abs() < 1e-12);
        assert!((c.log_impulse - expected.ln_1p()).abs() < 1e-12);
    }

    #[test]
    fn constant_above_threshold_is_excess_times_duration() {
        let t = linspace(0.0, 3.0, 7);
        let m = trace_with(Channel::Fx, t, vec![2.5; 7]).metrics(&MetricsConfig::default());
        assert!((m.channel(Channel::Fx).impulse_ns - 3.0).abs() < 1e-12);
        assert_eq!(m.duration_s, 3.0);
    }

    #[test]
    fn negative_forces_count_by_magnitude() {
        let t = linspace(0.0, 3.0, 7);
        let m = trace_with(Channel::Fz, t, vec![-2.5; 7]).metrics(&MetricsConfig::default());
        assert!((m.channel(Channel::Fz).impulse_ns - 3.0).abs() < 1e-12);
        assert_eq!(m.channel(Channel::Fz).peak_n, 2.5);
    }

    #[test]
    fn sine_matches_analytic_impulse() {
        // |A sin(ωt)| over whole periods: per half period the excess area is
        // (2/ω)(A cos φ − th (π/2 − φ)) with φ = asin(th/A).
        let (a, th) = (3.0, 1.5);
        let w = 2.0 * std::f64::consts::PI;
        let t = linspace(0.0, 2.0, 200_001);
        let f: Vec<f64> = t.iter().map(|&x| a * (w * x).sin()).collect();
        let m = trace_with(Channel::F1, t, f).metrics(&MetricsConfig::default());
        let phi = (th / a).asin();
        let half = 2.0 / w * (a * phi.cos() - th * (std::f64::consts::FRAC_PI_2 - phi));
        let expected = 4.0 * half; // two periods, four half-periods
        let got = m.channel(Channel::F1).impulse_ns;
        // Piecewise-linear sampling error is O(dt^2).
        assert!((got - expected).abs() < 1e-8, "{got} vs {expected}");
    }

    #[test]
    fn crossing_between_samples_uses_the_exact_crossing_point() {
        // 1 N at t=0 to 3 N at t=1: above 1.5 N from t=0.25; area 0.5*1.5*0.75.
        let m = trace_with(Channel::Fy, vec![0.0, 1.0], vec![1.0, 3.0])
            .metrics(&MetricsConfig::default());
        assert!((m.channel(Channel::Fy).impulse_ns - 0.5625).abs() < 1e-15);
        // A sample-and-hold sum would give 0 or 1.5: neither is right.
    }

    #[test]
    fn sign_change_inside_a_segment_is_split_at_zero() {
        // +3 N to -3 N over 1 s: |F| = 3|1 - 2t|, above 1.5 N for t < 0.25
        // and t > 0.75; two triangles of height 1.5 and base 0.25.
        let m = trace_with(Channel::Fx, vec![0.0, 1.0], vec![3.0, -3.0])
            .metrics(&MetricsConfig::default());
        assert!((m.channel(Channel::Fx).impulse_ns - 2.0 * 0.5 * 1.5 * 0.25).abs() < 1e-15);
    }

    #[test]
    fn below_threshold_gives_zero_impulse_and_zero_log_impulse() {
        let m = trace_with(Channel::Fx, vec![0.0, 1.0, 2.0], vec![0.0, 1.5, 1.0])
            .metrics(&MetricsConfig::default());
        assert_eq!(m.channel(Channel::Fx).impulse_ns, 0.0);
        assert_eq!(m.channel(Channel::Fx).log_impulse, 0.0);
        let cfg = MetricsConfig {
            log_impulse: LogImpulse::Ln,
            ..Default::default()
        };
        let ln = trace_with(Channel::Fx, vec![0.0, 1.0], vec![0.0, 1.0]).metrics(&cfg);
        assert_eq!(ln.channel(Channel::Fx).log_impulse, f64::NEG_INFINITY);
    }

    #[test]
    fn paper_log_option_is_plain_ln() {
        let cfg = MetricsConfig {
            log_impulse: LogImpulse::Ln,
            ..Default::default()
        };
        let m = trace_with(Channel::Fx, vec![0.0, 2.0], vec![2.5, 2.5]).metrics(&cfg);
        assert!((m.channel(Channel::Fx).log_impulse - 2.0_f64.ln()).abs() < 1e-15);
    }

    #[test]
    fn single_sample_trace_has_zero_time_and_impulse() {
        let m = trace_with(Channel::Fx, vec![5.0], vec![4.0]).metrics(&MetricsConfig::default());
        assert_eq!(m.duration_s, 0.0);
        assert_eq!(m.channel(Channel::Fx).impulse_ns, 0.0);
        assert_eq!(m.channel(Channel::Fx).peak_n, 4.0);
    }
}
