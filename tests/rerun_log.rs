//! The Rerun recorder (feature `rerun`): an autonomous trial and a scripted
//! demonstration on the phantom are written to an `.rrd` file and read back
//! with Rerun's own decoder ([`nti::rerun_log::read_rrd`]); every entity of
//! the module's table is there, once per control step, on the one timeline.

use nti::observe::{RerunTarget, RunObserver};
use nti::perception::{Perception, PerceptionConfig};
use nti::rerun_log::{read_rrd, RerunLog, TIMELINE};
use nti::system::{record_episode, run_phantom_trial, shipped_checkpoint, TrialConfig};
use nti_core::Channel;
use nti_policy::{load_policy, Policy};
use nti_sim::{CameraConfig, OperatorKind, PhantomConfig, ScriptedOperator};

const SEED: u64 = 1000;
/// Control steps of the autonomous trial.
const STEPS: usize = 6;

/// The autonomous entities logged at every step.
fn per_step_entities() -> Vec<String> {
    let mut e: Vec<String> = [
        "camera/frame",
        "mask",
        "perception/tube_found",
        "forces/ee/x_n",
        "forces/ee/y_n",
        "forces/ee/z_n",
        "forces/ee/norm_n",
        "pose/x_m",
        "pose/z_m",
        "pose/theta_rad",
        "command/dx_m",
        "command/dz_m",
        "command/dtheta_rad",
        "policy/confidence",
        "policy/chunk/dx_m",
        "policy/chunk/dz_m",
        "policy/chunk/dtheta_rad",
        "policy/chunk/confidence",
        "safety/verdict",
        "safety/halt",
        // A skeleton and its fit when a tube was found, a clear otherwise.
        "camera/skeleton",
        "camera/fit",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    e.extend(
        Channel::ALL
            .iter()
            .map(|c| format!("forces/prosthesis/{c}")),
    );
    e
}

#[test]
fn an_autonomous_trial_is_recorded_step_by_step_and_reads_back() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("run.rrd");
    let mut policy = load_policy(shipped_checkpoint()).unwrap();
    assert!(policy.last_chunk().is_none());
    let perception = Perception::new(PerceptionConfig::for_model(policy.config()));
    let config = TrialConfig {
        max_steps: STEPS,
        ..TrialConfig::default()
    };
    let mut rerun = RerunLog::open("nti_test", &RerunTarget::File(path.clone())).unwrap();
    rerun.begin(0, SEED, "racct-small");
    let log = run_phantom_trial(
        &mut policy,
        &perception,
        &PhantomConfig::default(),
        &CameraConfig::default(),
        SEED,
        &config,
        &mut |step, frame, detail| rerun.step(step, frame, detail),
    )
    .unwrap();
    rerun.end(&log.end.to_string());
    let n = log.steps.len();
    assert!(n > 0 && n <= STEPS, "{n} steps");
    assert_eq!(rerun.steps_logged(), n as i64);
    rerun.finish().unwrap();
    drop(rerun);

    let summary = read_rrd(&path).unwrap();
    assert_eq!(summary.application_id.as_deref(), Some("nti_test"));
    assert!(
        summary.timelines.iter().any(|t| t == TIMELINE),
        "{:?}",
        summary.timelines
    );
    for entity in per_step_entities() {
        assert_eq!(
            summary.rows.get(&entity).copied(),
            Some(n),
            "{entity}: {:?}",
            summary.rows
        );
    }
    // The start and the outcome.
    assert_eq!(summary.rows.get("run").copied(), Some(2));
    // Nothing else was logged (the recording's own properties aside).
    let known = per_step_entities();
    for entity in summary.rows.keys() {
        assert!(
            known.contains(entity) || entity == "run" || entity.starts_with("__properties"),
            "unexpected entity {entity}: {:?}",
            summary.rows
        );
    }
}

#[test]
fn a_demonstration_is_recorded_with_its_frames_forces_and_increments() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("demo.rrd");
    let mut phantom = PhantomConfig::default();
    // A short episode: the phantom's timeout after a few control steps.
    phantom.control.timeout_s = 5.0 / phantom.control.control_rate_hz;
    let mut op = ScriptedOperator::new(OperatorKind::Experienced, 3);
    let record = record_episode(&phantom, &CameraConfig::default(), &mut op, 3).unwrap();
    let n = record.steps.len();
    assert!(n > 0);
    let mut rerun = RerunLog::open("nti_test", &RerunTarget::File(path.clone())).unwrap();
    rerun.begin(0, 3, "experienced");
    rerun.episode(&record);
    rerun.end("timeout");
    rerun.finish().unwrap();
    drop(rerun);

    let summary = read_rrd(&path).unwrap();
    for entity in per_step_entities() {
        let want = if entity.starts_with("policy/") || entity.starts_with("safety/") {
            None
        } else {
            Some(n)
        };
        assert_eq!(summary.rows.get(&entity).copied(), want, "{entity}");
    }
}

#[test]
fn a_file_that_is_not_a_recording_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("not.rrd");
    std::fs::write(&path, b"certainly not a Rerun recording").unwrap();
    let err = read_rrd(&path).unwrap_err().to_string();
    assert!(err.contains("not.rrd"), "{err}");
    let missing = read_rrd(&dir.path().join("missing.rrd")).unwrap_err();
    assert!(missing.to_string().contains("missing.rrd"), "{missing}");
}
