//! Per-channel contact metrics of a trace (paper Sec. II-B): peak force,
//! impulse above a threshold, log-impulse, and the intubation time.

use crate::{ForceError, ForceTrace};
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

    /// One value of each prosthesis channel, keyed by its name (`Fx` … `F2`),
    /// for reports and JSON.
    ///
    /// ```
    /// use nti_forces::{ChannelMetrics, NamedChannelMetrics, TraceMetrics};
    /// let channels = ["Fx", "Fy", "Fz", "F1", "F2"]
    ///     .iter()
    ///     .enumerate()
    ///     .map(|(i, n)| NamedChannelMetrics {
    ///         name: n.to_string(),
    ///         metrics: ChannelMetrics { peak_n: i as f64, impulse_ns: 0.0, log_impulse: 0.0 },
    ///     })
    ///     .collect();
    /// let m = TraceMetrics { duration_s: 1.0, channels };
    /// assert_eq!(m.per_channel(|c| c.peak_n)["F2"], 4.0);
    /// ```
    pub fn per_channel(
        &self,
        value: impl Fn(&ChannelMetrics) -> f64,
    ) -> std::collections::BTreeMap<&'static str, f64> {
        Channel::ALL
            .iter()
            .map(|&c| (c.name(), value(self.channel(c))))
            .collect()
    }
}

impl TraceMetrics {
    /// Checks that every metric is finite: the duration, every peak, every impulse,
    /// and every log-impulse (except `ln(0) = -inf` of [`LogImpulse::Ln`] for a zero
    /// impulse, which is its documented value). Forces or times near `f64::MAX` make
    /// the impulse or the duration overflow; that is an error naming the channel.
    pub fn check_finite(&self) -> Result<(), ForceError> {
        let overflow = |column: &str, metric| ForceError::Overflow {
            column: column.to_string(),
            metric,
        };
        if !self.duration_s.is_finite() {
            return Err(overflow("t", "duration"));
        }
        for c in &self.channels {
            let m = &c.metrics;
            if !m.peak_n.is_finite() {
                return Err(overflow(&c.name, "peak"));
            }
            if !m.impulse_ns.is_finite() {
                return Err(overflow(&c.name, "impulse"));
            }
            let ln_of_zero = m.impulse_ns == 0.0 && m.log_impulse == f64::NEG_INFINITY;
            if !(m.log_impulse.is_finite() || ln_of_zero) {
                return Err(overflow(&c.name, "log-impulse"));
            }
        }
        Ok(())
    }
}

impl ForceTrace {
    /// [`ForceTrace::metrics`], with an error instead of an infinite metric (see
    /// [`TraceMetrics::check_finite`]).
    pub fn try_metrics(&self, config: &MetricsConfig) -> Result<TraceMetrics, ForceError> {
        let metrics = self.metrics(config);
        metrics.check_finite()?;
        Ok(metrics)
    }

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
                let (impulse_ns, peak_n) = impulse_and_peak(t, f, config.impulse_threshold_n);
                NamedChannelMetrics {
                    name: name.to_string(),
                    metrics: ChannelMetrics {
                        peak_n,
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

/// Independent accumulators (SIMD lanes) of the vectorised loops below.
const LANES: usize = 4;

/// Segments per block of [`impulse_and_peak`]; a multiple of [`LANES`].
const BLOCK: usize = 64;

/// The largest |F| of a series, newtons (0 for an empty series). With
/// linear interpolation between samples the maximum of |F| is always at a
/// sample, so this is exact. NaN values are ignored, as by [`f64::max`].
pub fn peak_abs_n(forces_n: &[f64]) -> f64 {
    // One running maximum per lane; `if a > m` (false for NaN) compiles to a
    // vector max, where a fold over `f64::max` stays one serial chain. The
    // maximum is exact, so the lane order does not change the result.
    let mut lanes = [0.0_f64; LANES];
    let chunks = forces_n.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (m, f) in lanes.iter_mut().zip(chunk) {
            let a = f.abs();
            if a > *m {
                *m = a;
            }
        }
    }
    lanes
        .into_iter()
        .chain(rest.iter().map(|f| f.abs()))
        .fold(0.0_f64, f64::max)
}

/// `∫ max(|F(t)| − F_th, 0) dt` for a series sampled at `times_s`, with F
/// linearly interpolated between samples, newton-seconds.
///
/// Exact for the piecewise-linear signal: a segment where F changes sign is
/// split at its zero, and each piece where |F| is linear is integrated
/// exactly, including the crossing points of the threshold (not a
/// sample-and-hold sum). `times_s` and `forces_n` must have equal length;
/// extra values of the longer one are ignored.
pub fn impulse_above_threshold_ns(times_s: &[f64], forces_n: &[f64], threshold_n: f64) -> f64 {
    impulse_and_peak(times_s, forces_n, threshold_n).0
}

/// [`impulse_above_threshold_ns`] and [`peak_abs_n`] of a series in one
/// pass: `(impulse_ns, peak_n)`.
///
/// The segments are taken in blocks of [`BLOCK`]. A block whose forces all
/// lie within `±threshold_n` adds nothing; one whose forces are all at or
/// above `threshold_n`, or all at or below `−threshold_n`, is a sum of
/// trapezoids with no threshold or zero crossing. Both cases, and the range
/// that tells them apart, are computed without branches, so they vectorise.
/// Only the other blocks (those where F crosses the threshold or zero, a
/// few per cent of a contact trace) and the last, partial block are
/// integrated segment by segment with the exact case split. Each segment's
/// term is computed as there; only the order of the additions differs (a
/// relative difference of the order of 1e-16).
fn impulse_and_peak(times_s: &[f64], forces_n: &[f64], threshold_n: f64) -> (f64, f64) {
    let n = times_s.len().min(forces_n.len());
    let (t, f) = (&times_s[..n], &forces_n[..n]);
    let full = n.saturating_sub(1) / BLOCK * BLOCK;
    let (mut impulse_ns, mut peak_n) = (0.0, 0.0_f64);
    for start in (0..full).step_by(BLOCK) {
        // Block `start` spans the samples start..=start + BLOCK.
        let tb = t[start..=start + BLOCK]
            .try_into()
            .expect("BLOCK + 1 times");
        let fb = f[start..=start + BLOCK]
            .try_into()
            .expect("BLOCK + 1 forces");
        let range = ForceRange::of(fb);
        impulse_ns += block_excess_ns(tb, fb, &range, threshold_n);
        // A strict comparison keeps +0 for a block of zeros (and ignores
        // the infinite range of an all-NaN block), as `peak_abs_n` does.
        let block_peak = range.hi.max(-range.lo);
        if block_peak > peak_n {
            peak_n = block_peak;
        }
    }
    impulse_ns += exact_excess_ns(&t[full..], &f[full..], threshold_n);
    (impulse_ns, peak_n.max(peak_abs_n(&f[full..])))
}

/// The range of the forces of one block.
struct ForceRange {
    /// The smallest force (NaN ignored; `+inf` if all are NaN).
    lo: f64,
    /// The largest force (NaN ignored; `-inf` if all are NaN).
    hi: f64,
    /// Whether their sum is finite, that is no force is NaN (nor so large
    /// that the sum overflows).
    finite: bool,
}

impl ForceRange {
    /// The range of `f`, one running minimum, maximum and sum per lane.
    #[inline]
    fn of(f: &[f64; BLOCK + 1]) -> Self {
        let (mut lo, mut hi, mut sum) = (
            [f64::INFINITY; LANES],
            [f64::NEG_INFINITY; LANES],
            [0.0; LANES],
        );
        for k in (0..BLOCK).step_by(LANES) {
            for l in 0..LANES {
                let x = f[k + l];
                // Select forms (false for NaN) that compile to vector min/max.
                if x < lo[l] {
                    lo[l] = x;
                }
                if x > hi[l] {
                    hi[l] = x;
                }
                sum[l] += x;
            }
        }
        let last = f[BLOCK];
        Self {
            lo: lo.into_iter().fold(last, f64::min),
            hi: hi.into_iter().fold(last, f64::max),
            finite: (sum.iter().sum::<f64>() + last).is_finite(),
        }
    }
}

/// The impulse above `th` of the segments of one block with forces in
/// `range`, newton-seconds.
#[inline]
fn block_excess_ns(t: &[f64; BLOCK + 1], f: &[f64; BLOCK + 1], range: &ForceRange, th: f64) -> f64 {
    // With th > 0, a block wholly above th (or below -th) keeps one sign.
    if range.finite && th > 0.0 {
        if range.lo >= -th && range.hi <= th {
            // |F| <= th at every sample, so on every segment: nothing to add.
            return 0.0;
        }
        if range.lo >= th || range.hi <= -th {
            let sum = block_trapezoids_ns(t, f, th);
            // A non-finite time step is left to the exact path below.
            if sum.is_finite() {
                return sum;
            }
        }
    }
    exact_excess_ns(t, f, th)
}

/// `Σ ½ (|f₀| + |f₁| − 2 th) Δt` over the segments of a block, the exact
/// impulse when every |F| is at or above `th` on one side of zero.
#[inline]
fn block_trapezoids_ns(t: &[f64; BLOCK + 1], f: &[f64; BLOCK + 1], th: f64) -> f64 {
    let mut sums = [0.0_f64; LANES];
    for k in (0..BLOCK).step_by(LANES) {
        for (l, sum) in sums.iter_mut().enumerate() {
            let i = k + l;
            *sum += 0.5 * (f[i].abs() + f[i + 1].abs() - 2.0 * th) * (t[i + 1] - t[i]);
        }
    }
    sums.iter().sum()
}

/// The impulse above `threshold_n` of the segments between consecutive
/// samples of `t` and `f` (equal lengths), each integrated exactly with the
/// full case split; newton-seconds.
fn exact_excess_ns(t: &[f64], f: &[f64], threshold_n: f64) -> f64 {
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

    /// The impulse by a plain method: each segment is cut where F crosses
    /// 0, `th` or `-th`; on each piece the integrand is linear, so its value
    /// at the piece's midpoint times the piece's length is exact.
    fn reference_impulse(t: &[f64], f: &[f64], th: f64) -> f64 {
        let mut total = 0.0;
        for i in 1..t.len().min(f.len()) {
            let (f0, f1, dt) = (f[i - 1], f[i], t[i] - t[i - 1]);
            let mut cuts = vec![0.0, 1.0];
            for level in [0.0, th, -th] {
                if (f0 - level) * (f1 - level) < 0.0 {
                    cuts.push((level - f0) / (f1 - f0));
                }
            }
            cuts.sort_by(f64::total_cmp);
            for w in cuts.windows(2) {
                let fm = f0 + (f1 - f0) * (0.5 * (w[0] + w[1]));
                total += (fm.abs() - th).max(0.0) * (w[1] - w[0]) * dt;
            }
        }
        total
    }

    /// A small deterministic generator (xorshift64*), uniform in [0, 1).
    struct Rng(u64);

    impl Rng {
        fn next(&mut self) -> f64 {
            self.0 ^= self.0 >> 12;
            self.0 ^= self.0 << 25;
            self.0 ^= self.0 >> 27;
            (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) >> 11) as f64 / (1u64 << 53) as f64
        }
    }

    /// Check the impulse and peak of `(t, f)` against the reference, the
    /// segment-by-segment loop and a plain fold.
    fn check(t: &[f64], f: &[f64], th: f64, what: &str) {
        let expected = reference_impulse(t, f, th);
        let (impulse, peak) = impulse_and_peak(t, f, th);
        assert_eq!(impulse, impulse_above_threshold_ns(t, f, th), "{what}");
        let n = t.len().min(f.len());
        let serial = exact_excess_ns(&t[..n], &f[..n], th);
        for (name, other) in [("reference", expected), ("serial", serial)] {
            assert!(
                (impulse - other).abs() <= 1e-12 * other.abs(),
                "{what}: {impulse} vs {name} {other}"
            );
        }
        let plain = f[..n].iter().fold(0.0_f64, |m, x| m.max(x.abs()));
        assert_eq!(peak.to_bits(), plain.to_bits(), "{what}: {peak} vs {plain}");
        assert_eq!(peak_abs_n(&f[..n]).to_bits(), plain.to_bits(), "{what}");
    }

    #[test]
    fn blockwise_impulse_matches_reference_on_random_traces() {
        let th = 1.5_f64;
        let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
        for case in 0..300 {
            let n = 1 + (rng.next() * 700.0) as usize;
            let mut t = vec![0.0; n];
            for i in 1..n {
                // Uneven steps, some of them zero.
                let dt = if rng.next() < 0.02 {
                    0.0
                } else {
                    1e-4 + 2e-3 * rng.next()
                };
                t[i] = t[i - 1] + dt;
            }
            let (amp, w, bias) = (4.0 * rng.next(), 20.0 * rng.next(), 2.0 * rng.next() - 1.0);
            let mut f: Vec<f64> = t
                .iter()
                .map(|&x| bias + amp * (w * x).sin() + 0.2 * (rng.next() - 0.5))
                .collect();
            // Some samples exactly at the threshold, some sign flips.
            for v in f.iter_mut() {
                let r = rng.next();
                if r < 0.03 {
                    *v = th.copysign(*v);
                } else if r < 0.04 {
                    *v = -*v;
                }
            }
            check(&t, &f, th, &format!("case {case} (n = {n})"));
        }
    }

    #[test]
    fn blockwise_impulse_edge_cases() {
        let th = 1.5;
        let t: Vec<f64> = (0..300).map(|i| i as f64 * 1e-3).collect();
        let wave = |a: f64, b: f64| -> Vec<f64> {
            (0..300).map(|i| a + b * (i as f64 * 0.05).sin()).collect()
        };
        check(&t, &wave(0.0, 1.4), th, "all below");
        check(&t, &wave(3.0, 1.4), th, "all above");
        check(&t, &wave(-3.0, 1.4), th, "all above, negative");
        check(&t, &vec![th; 300], th, "all at the threshold");
        check(&t, &vec![-th; 300], th, "all at minus the threshold");
        check(&t, &vec![-0.0; 300], th, "all negative zero");
        let alternating: Vec<f64> = (0..300)
            .map(|i| if i % 2 == 0 { th } else { -th })
            .collect();
        check(&t, &alternating, th, "alternating between +-th");
        let touching: Vec<f64> = (0..300)
            .map(|i| if i % 3 == 0 { th } else { 2.0 })
            .collect();
        check(&t, &touching, th, "above, touching the threshold");
        let flips: Vec<f64> = (0..300)
            .map(|i| if i % 100 == 0 { -2.0 } else { 2.0 })
            .collect();
        check(&t, &flips, th, "above with single sign flips");
        check(&t[..1], &[4.0], th, "single sample");
        check(&[], &[], th, "empty");
        check(&t, &wave(3.0, 1.0)[..150], th, "unequal lengths");
        let mut flat = vec![1.0; 300];
        flat[200..].fill(5.0);
        let steps = vec![2.0; 300];
        check(&flat, &steps, th, "zero time steps");
        let mut stalled = t.clone();
        stalled[70..140].fill(0.07);
        check(&stalled, &wave(3.0, 1.0), th, "a block of zero time steps");
        for th in [0.0, -1.0, 1e-300] {
            check(&t, &wave(0.5, 2.0), th, &format!("threshold {th}"));
        }
    }

    #[test]
    fn single_sample_trace_has_zero_time_and_impulse() {
        let m = trace_with(Channel::Fx, vec![5.0], vec![4.0]).metrics(&MetricsConfig::default());
        assert_eq!(m.duration_s, 0.0);
        assert_eq!(m.channel(Channel::Fx).impulse_ns, 0.0);
        assert_eq!(m.channel(Channel::Fx).peak_n, 4.0);
    }
}
