//! Traces with values near the ends of f64: plots finish, metrics that overflow are
//! errors (never infinities that JSON writes as `null`).

use nti_core::Channel;
use nti_forces::{
    plot_force_trace, plot_lines, ChannelMetrics, EvaluationTable, ForceError, ForceTrace,
    MetricsConfig, NamedChannelMetrics, NamedSeries, SafetyThresholds, Stat, TraceMetrics, Trial,
};
use std::sync::mpsc;
use std::time::Duration;

fn trace(times_s: Vec<f64>, force_n: impl Fn(usize) -> f64) -> ForceTrace {
    let cols = Channel::ALL
        .iter()
        .map(|c| {
            (
                c.name().to_string(),
                (0..times_s.len()).map(&force_n).collect(),
            )
        })
        .collect();
    ForceTrace::new(times_s, cols).unwrap()
}

/// Runs `f` on a thread and fails the test if it takes longer than 60 s (the plots of
/// such traces used to spin forever in the tick generator).
fn within_a_minute<T: Send + 'static>(f: impl FnOnce() -> T + Send + 'static) -> T {
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(f());
    });
    rx.recv_timeout(Duration::from_secs(60))
        .expect("did not finish within 60 s (hang)")
}

#[test]
fn force_plots_finish_for_any_finite_values() {
    let dir = tempfile::tempdir().unwrap();
    let cases: Vec<(&str, ForceTrace)> = vec![
        (
            "max",
            trace(vec![0.0, 1.0, 2.0], |i| [0.0, 1.7e308, f64::MAX][i]),
        ),
        (
            "min",
            trace(vec![0.0, 1.0, 2.0], |i| [0.0, -f64::MAX, 1.0][i]),
        ),
        ("both", trace(vec![0.0, 1.0], |i| [-f64::MAX, f64::MAX][i])),
        ("tiny", trace(vec![0.0, 1.0], |_| 5e-324)),
        ("late", trace(vec![1e300, 1e300 * (1.0 + 1e-15)], |_| 1.0)),
        ("one", trace(vec![-1e308], |_| 3.0)),
        ("far", trace(vec![-8e307, 8e307], |i| i as f64)),
    ];
    for (name, t) in cases {
        for ext in ["png", "svg"] {
            let path = dir.path().join(format!("{name}.{ext}"));
            let p = path.clone();
            let t = t.clone();
            within_a_minute(move || {
                plot_force_trace(&t, 1.5, &SafetyThresholds::default(), "extreme", &p)
            })
            .unwrap_or_else(|e| panic!("{name}.{ext}: {e}"));
            assert!(
                std::fs::metadata(&path).unwrap().len() > 500,
                "{name}.{ext}"
            );
        }
    }
}

#[test]
fn line_plots_finish_for_any_finite_values() {
    let dir = tempfile::tempdir().unwrap();
    for (k, points) in [
        vec![(0.0, f64::MAX), (1.0, -f64::MAX)],
        vec![(0.0, 1.7e308), (1.0, 1.7e308)],
        vec![(-f64::MAX, 1.0), (f64::MAX, 2.0)],
        vec![(1e300, 1.0), (1e300, 1.0)],
        vec![(0.0, 5e-324), (1.0, f64::MAX)],
    ]
    .into_iter()
    .enumerate()
    {
        for log_y in [false, true] {
            let path = dir.path().join(format!("lines{k}{log_y}.png"));
            let series = vec![NamedSeries {
                name: "s".into(),
                points: points.clone(),
            }];
            within_a_minute(move || plot_lines(&series, "t", "x", "y", log_y, &path))
                .unwrap_or_else(|e| panic!("case {k} log {log_y}: {e}"));
        }
    }
}

#[test]
fn an_overflowing_impulse_is_an_error_not_null() {
    let t = trace(vec![0.0, 1.0, 2.0], |_| 1e308);
    // The plain metrics hold an infinite impulse ...
    let m = t.metrics(&MetricsConfig::default());
    assert!(m.channel(Channel::Fx).impulse_ns.is_infinite());
    // ... which the checked path refuses, naming the channel.
    let err = t.try_metrics(&MetricsConfig::default()).unwrap_err();
    assert!(
        matches!(&err, ForceError::Overflow { column, metric: "impulse" } if column == "Fx"),
        "{err}"
    );
    // Ordinary traces pass unchanged.
    let ok = trace(vec![0.0, 1.0, 2.0], |i| i as f64 * 2.0);
    assert_eq!(
        ok.try_metrics(&MetricsConfig::default()).unwrap(),
        ok.metrics(&MetricsConfig::default())
    );
}

#[test]
fn a_duration_that_overflows_is_refused_when_the_trace_is_built() {
    let cols = Channel::ALL
        .iter()
        .map(|c| (c.name().to_string(), vec![0.0, 0.0]))
        .collect();
    let err = ForceTrace::new(vec![-1e308, 1e308], cols).unwrap_err();
    assert!(
        matches!(&err, ForceError::Overflow { column, metric: "duration" } if column == "t"),
        "{err}"
    );
    let csv = "t,Fx,Fy,Fz,F1,F2\n-1e308,0,0,0,0,0\n1e308,0,0,0,0,0\n";
    assert!(ForceTrace::from_csv_reader(csv.as_bytes()).is_err());
}

fn trial(peak_n: f64) -> Trial {
    Trial {
        group: "g".into(),
        success: true,
        metrics: TraceMetrics {
            duration_s: 10.0,
            channels: Channel::ALL
                .iter()
                .map(|c| NamedChannelMetrics {
                    name: c.name().into(),
                    metrics: ChannelMetrics {
                        peak_n,
                        impulse_ns: 0.0,
                        log_impulse: 0.0,
                    },
                })
                .collect(),
        },
    }
}

#[test]
fn table_statistics_of_huge_values_are_finite_or_an_error() {
    // Sums of two peaks of 1.5e308 overflow; the mean and deviation do not.
    let s = Stat::of(&[1.5e308, 1.5e308, 1.0e308]);
    let mean = s.mean.unwrap();
    assert!(mean.is_finite() && (mean / 1.3333333333333333e308 - 1.0).abs() < 1e-12);
    assert!(s.std.unwrap().is_finite());
    let table = EvaluationTable::try_from_trials(&[trial(1.5e308), trial(1.5e308)]).unwrap();
    assert_eq!(table.rows[0].peak_n[0].mean, Some(1.5e308));
    // Values of both signs near f64::MAX have a deviation beyond it: an error.
    let err = EvaluationTable::try_from_trials(&[trial(f64::MAX), trial(-f64::MAX)]).unwrap_err();
    assert!(
        matches!(&err, ForceError::Overflow { column, .. } if column == "g"),
        "{err}"
    );
    // An infinite metric in a trial is refused too.
    let err = EvaluationTable::try_from_trials(&[trial(f64::INFINITY)]).unwrap_err();
    assert!(matches!(err, ForceError::Overflow { .. }), "{err}");
    // Plain values are computed exactly as before.
    let s = Stat::of(&[1.0, 2.0, 4.0]);
    assert_eq!(s.mean, Some(7.0 / 3.0));
}
