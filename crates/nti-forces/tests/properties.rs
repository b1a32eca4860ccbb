//! Order-independence of the force metrics (proptest). The invariants that truly hold:
//!
//! - the metrics of a channel do not depend on the order of the columns of the trace
//!   (bit for bit: each channel is computed on its own);
//! - the peak does not depend on the order of the samples (bit for bit: a maximum);
//! - the impulse of a trace played backwards (t ↦ T − t, samples reversed) is the same
//!   (the integrand is the same piecewise-linear function mirrored; equal up to the
//!   rounding of the reversed sums);
//! - a Table-I row does not depend on the order of its trials (the success rate bit
//!   for bit, means and deviations up to rounding);
//! - the trace as an `ndarray` array holds the channels in the standard order whatever
//!   the order of the input columns, and its column-wise |max| is each channel's peak.

use nti_core::Channel;
use nti_forces::{EvaluationTable, ForceTrace, MetricsConfig, Trial};
use proptest::prelude::*;

/// Strictly increasing times and five channels of forces in ±20 N.
fn trace_parts() -> impl Strategy<Value = (Vec<f64>, Vec<Vec<f64>>)> {
    (2usize..200).prop_flat_map(|n| {
        (
            prop::collection::vec(1e-3f64..0.2, n),
            prop::collection::vec(prop::collection::vec(-20.0f64..20.0, n), 5),
        )
            .prop_map(|(steps, cols)| {
                let mut t = 0.0;
                let times = steps
                    .iter()
                    .map(|dt| {
                        t += dt;
                        t
                    })
                    .collect();
                (times, cols)
            })
    })
}

fn build(times: Vec<f64>, cols: &[Vec<f64>], order: &[usize]) -> ForceTrace {
    let columns = order
        .iter()
        .map(|&i| (Channel::ALL[i].name().to_string(), cols[i].clone()))
        .collect();
    ForceTrace::new(times, columns).unwrap()
}

fn rel_close(x: f64, y: f64) -> bool {
    (x - y).abs() <= 1e-9 * (1.0 + x.abs().max(y.abs()))
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(200))]

    #[test]
    fn the_array_holds_the_channels_in_standard_order_and_their_peaks(
        (times, cols) in trace_parts(),
        order in Just(vec![0usize, 1, 2, 3, 4]).prop_shuffle(),
    ) {
        let trace = build(times, &cols, &order);
        let forces = trace.to_array();
        prop_assert_eq!(forces.dim(), (cols[0].len(), 5));
        let metrics = trace.metrics(&MetricsConfig::default());
        for c in Channel::ALL {
            let column = forces.column(c.index());
            prop_assert_eq!(column.to_vec(), cols[c.index()].clone());
            let peak = column.fold(0.0_f64, |m, v| m.max(v.abs()));
            prop_assert_eq!(peak, metrics.channel(c).peak_n);
        }
    }

    #[test]
    fn channel_metrics_do_not_depend_on_column_order(
        (times, cols) in trace_parts(),
        order in Just(vec![0usize, 1, 2, 3, 4]).prop_shuffle(),
        threshold in 0.0f64..5.0,
    ) {
        let config = MetricsConfig { impulse_threshold_n: threshold, ..MetricsConfig::default() };
        let a = build(times.clone(), &cols, &[0, 1, 2, 3, 4]).metrics(&config);
        let b = build(times, &cols, &order).metrics(&config);
        for c in Channel::ALL {
            prop_assert_eq!(a.channel(c), b.channel(c));
        }
        prop_assert_eq!(a.duration_s, b.duration_s);
    }

    #[test]
    fn the_peak_does_not_depend_on_sample_order(
        (times, cols) in trace_parts(),
        seed in any::<u64>(),
    ) {
        let n = times.len();
        // A permutation of the samples' values (times stay increasing).
        let mut perm: Vec<usize> = (0..n).collect();
        let mut s = seed | 1;
        for i in (1..n).rev() {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            perm.swap(i, (s % (i as u64 + 1)) as usize);
        }
        let shuffled: Vec<Vec<f64>> =
            cols.iter().map(|c| perm.iter().map(|&i| c[i]).collect()).collect();
        let a = build(times.clone(), &cols, &[0, 1, 2, 3, 4]).metrics(&MetricsConfig::default());
        let b = build(times, &shuffled, &[0, 1, 2, 3, 4]).metrics(&MetricsConfig::default());
        for c in Channel::ALL {
            prop_assert_eq!(a.channel(c).peak_n.to_bits(), b.channel(c).peak_n.to_bits());
        }
    }

    #[test]
    fn the_impulse_of_a_trace_played_backwards_is_the_same(
        (times, cols) in trace_parts(),
        threshold in 0.0f64..5.0,
    ) {
        let end = times[times.len() - 1];
        let back_t: Vec<f64> = times.iter().rev().map(|t| end - t).collect();
        let back: Vec<Vec<f64>> = cols.iter().map(|c| c.iter().rev().copied().collect()).collect();
        let config = MetricsConfig { impulse_threshold_n: threshold, ..MetricsConfig::default() };
        let a = build(times, &cols, &[0, 1, 2, 3, 4]).metrics(&config);
        let b = build(back_t, &back, &[0, 1, 2, 3, 4]).metrics(&config);
        for c in Channel::ALL {
            let (x, y) = (a.channel(c).impulse_ns, b.channel(c).impulse_ns);
            prop_assert!(rel_close(x, y), "{c:?}: {x} vs {y}");
            prop_assert_eq!(a.channel(c).peak_n, b.channel(c).peak_n);
        }
    }

    #[test]
    fn a_table_row_does_not_depend_on_trial_order(
        trials in prop::collection::vec(((trace_parts()), any::<bool>()), 1..8),
        rotate in 0usize..8,
    ) {
        let trials: Vec<Trial> = trials
            .into_iter()
            .map(|((times, cols), success)| Trial {
                group: "g".into(),
                success,
                metrics: build(times, &cols, &[0, 1, 2, 3, 4]).metrics(&MetricsConfig::default()),
            })
            .collect();
        let mut other = trials.clone();
        other.rotate_left(rotate % trials.len());
        other.reverse();
        let a = &EvaluationTable::from_trials(&trials).rows[0];
        let b = &EvaluationTable::from_trials(&other).rows[0];
        prop_assert_eq!(a.success_rate.to_bits(), b.success_rate.to_bits());
        prop_assert_eq!(a.n_success, b.n_success);
        let pairs = std::iter::once((&a.time_s, &b.time_s))
            .chain(a.peak_n.iter().zip(&b.peak_n))
            .chain(a.log_impulse.iter().zip(&b.log_impulse));
        for (x, y) in pairs {
            prop_assert_eq!(x.n, y.n);
            prop_assert_eq!(x.mean.is_some(), y.mean.is_some());
            if let (Some(u), Some(v)) = (x.mean, y.mean) {
                prop_assert!(rel_close(u, v), "mean {u} vs {v}");
            }
            if let (Some(u), Some(v)) = (x.std, y.std) {
                prop_assert!((u - v).abs() <= 1e-9 * (1.0 + u.abs().max(v.abs())), "std {u} vs {v}");
            }
        }
    }
}
