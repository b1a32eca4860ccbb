//! `nti_sim::calibration`: the statistics are those of the episodes run
//! one by one, and the JSON overrides merge nested objects and name their
//! source on bad input.

use nti_core::Channel;
use nti_sim::calibration::{merge_json, operator_stats, overridden, profile_var, TABLE_HEADER};
use nti_sim::{
    run_episode, EpisodeOptions, OperatorKind, OperatorProfile, PhantomConfig, ScriptedOperator,
    SimError,
};
use serde_json::json;

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn stats_equal_the_episodes_run_directly() {
    let config = PhantomConfig::default();
    let kind = OperatorKind::Novice;
    let (first_seed, n) = (1u64, 4u64);
    let mut lines = Vec::new();
    let stats = operator_stats(&config, kind, kind.profile(), first_seed, n, true, |l| {
        lines.push(l.to_string())
    })
    .unwrap();

    let options = EpisodeOptions {
        render: false,
        ..EpisodeOptions::default()
    };
    let (mut ok, mut kept, mut failed) = (0, 0, 0);
    let (mut times, mut peaks, mut lni) = (vec![], vec![vec![]; 5], vec![vec![]; 5]);
    for seed in first_seed..first_seed + n {
        let mut op = ScriptedOperator::new(kind, seed);
        let o = run_episode(&config, seed, &mut op, &options)
            .unwrap()
            .outcome;
        if o.success {
            ok += 1;
            kept += usize::from(o.assessment.passes_filter);
            times.push(o.duration_s);
            for c in Channel::ALL {
                peaks[c.index()].push(o.metrics.channel(c).peak_n);
                lni[c.index()].push(o.metrics.channel(c).log_impulse);
            }
        }
        failed += usize::from(o.failure.is_some());
    }
    // The novice both succeeds and fails on these seeds: both paths count.
    assert!(ok > 0 && failed > 0, "ok {ok}, failed {failed}");
    assert_eq!(stats.operator, kind);
    assert_eq!(stats.episodes, n);
    assert_eq!(stats.successes, ok);
    assert_eq!(stats.kept, kept);
    assert_eq!(stats.failures.values().sum::<usize>(), failed);
    assert_eq!(stats.mean_time_s, mean(&times));
    for c in Channel::ALL {
        assert_eq!(stats.mean_peak_n[c.index()], mean(&peaks[c.index()]));
        assert_eq!(stats.mean_log_impulse[c.index()], mean(&lni[c.index()]));
    }
    assert_eq!(stats.success_rate(), ok as f64 / n as f64);
    assert_eq!(stats.kept_fraction(), kept as f64 / n as f64);
    // One verbose line per episode, in seed order.
    assert_eq!(lines.len(), n as usize);
    for (k, line) in lines.iter().enumerate() {
        let head = format!("  novice seed {}: ", first_seed + k as u64);
        assert!(line.starts_with(&head), "{line}");
    }
    // The row has as many cells as the header.
    let cells = |s: &str| s.matches('|').count();
    assert_eq!(cells(&stats.table_row()), cells(TABLE_HEADER[0]));
    assert!(stats
        .table_row()
        .starts_with(&format!("| sim novice | {:.2} |", ok as f64 / n as f64)));
}

#[test]
fn no_episode_gives_nan_means_and_zero_rates() {
    let kind = OperatorKind::Doctor;
    let mut called = false;
    let s = operator_stats(
        &PhantomConfig::default(),
        kind,
        kind.profile(),
        7,
        0,
        true,
        |_| called = true,
    )
    .unwrap();
    assert!(!called);
    assert_eq!((s.successes, s.kept, s.success_rate()), (0, 0, 0.0));
    assert!(s.mean_time_s.is_nan() && s.mean_peak_n.iter().all(|m| m.is_nan()));
    assert_eq!(
        s.table_row(),
        "| sim doctor | 0.00 | - | NaN | NaN | NaN | NaN | NaN | NaN | NaN | NaN | NaN | NaN | NaN | 0.00 |"
    );
}

#[test]
fn merge_is_recursive_and_replaces_leaves() {
    let mut base = json!({"a": {"x": 1, "y": {"p": 2, "q": 3}}, "b": [1, 2], "c": 4});
    merge_json(
        &mut base,
        &json!({"a": {"y": {"q": 30}, "z": 5}, "b": [9], "c": {"new": true}}),
    );
    assert_eq!(
        base,
        json!({"a": {"x": 1, "y": {"p": 2, "q": 30}, "z": 5}, "b": [9], "c": {"new": true}})
    );
}

#[test]
fn overrides_merge_nested_fields_and_keep_the_rest() {
    let base = PhantomConfig::default();
    let c = overridden(
        base,
        r#"{"contact":{"nostril_stiffness_n_per_m2":3e5}}"#,
        "NTI_SIM_CONFIG",
    )
    .unwrap();
    let mut expected = base;
    expected.contact.nostril_stiffness_n_per_m2 = 3e5;
    assert_eq!(c, expected);
    // An empty object changes nothing.
    assert_eq!(overridden(base, "{}", "NTI_SIM_CONFIG").unwrap(), base);
    let p: OperatorProfile = overridden(OperatorKind::Novice.profile(), "{}", "P").unwrap();
    assert_eq!(p, OperatorKind::Novice.profile());
}

#[test]
fn bad_overrides_are_errors_naming_the_source() {
    let base = PhantomConfig::default();
    for bad in [
        r#"{"contact":"#,
        "[1",
        r#"{"contact":{"nostril_stiffness_n_per_m2":"soft"}}"#,
    ] {
        match overridden(base, bad, "NTI_SIM_CONFIG") {
            Err(e @ SimError::Config(_)) => {
                assert!(e.to_string().contains("NTI_SIM_CONFIG: "), "{e}")
            }
            other => panic!("{bad}: {other:?}"),
        }
    }
    assert_eq!(
        profile_var(OperatorKind::Experienced),
        "NTI_SIM_PROFILE_EXPERIENCED"
    );
}
