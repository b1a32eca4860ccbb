//! Benchmark: metrics of a 20 s, 1 kHz, five-channel trace (target < 100 µs),
//! and the per-sample cost of the safety monitor.

use criterion::{criterion_group, criterion_main, Criterion};
use nti_core::{Channel, ProsthesisSample, Stamped};
use nti_forces::{ForceTrace, MetricsConfig, MonitorConfig, SafetyMonitor};
use std::hint::black_box;

fn trace_20s_1khz() -> ForceTrace {
    let t: Vec<f64> = (0..20_000).map(|i| i as f64 * 1e-3).collect();
    let cols = Channel::ALL
        .iter()
        .map(|c| {
            let k = c.index() as f64;
            (
                c.name().to_string(),
                t.iter()
                    .map(|x| 2.0 * (0.7 * x + k).sin() + 0.3 * (13.0 * x).cos())
                    .collect(),
            )
        })
        .collect();
    ForceTrace::new(t, cols).expect("valid trace")
}

fn bench(c: &mut Criterion) {
    let trace = trace_20s_1khz();
    let cfg = MetricsConfig::default();
    c.bench_function("metrics_20s_1khz_5ch", |b| {
        b.iter(|| black_box(trace.metrics(black_box(&cfg))))
    });
    let samples: Vec<Stamped<ProsthesisSample>> =
        (0..trace.len()).filter_map(|i| trace.sample(i)).collect();
    let mon_cfg = MonitorConfig {
        max_sample_gap_s: 1.0,
        ..Default::default()
    };
    c.bench_function("safety_monitor_20k_samples", |b| {
        b.iter(|| {
            let mut m = SafetyMonitor::new(mon_cfg).expect("a valid monitor config");
            for s in &samples {
                black_box(m.update(s));
            }
        })
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
