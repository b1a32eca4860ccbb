//! The examples refuse a bad flag with exit status 2 and a message naming
//! the flag, before anything runs: a NaN or out-of-range safety limit, a
//! seed range past `u64::MAX`, an unknown operator or device, zero trials.
//!
//! `cargo test` builds the examples next to the test binaries; run alone
//! (`cargo test --test cli_flags`) before they are built, the tests say so
//! and check nothing.

use std::path::PathBuf;
use std::process::Command;

/// The example binary built beside this test, if it was built.
fn example(name: &str) -> Option<PathBuf> {
    let exe = std::env::current_exe().ok()?;
    let path = exe
        .parent()? // deps
        .parent()? // debug or release
        .join("examples")
        .join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    if path.exists() {
        Some(path)
    } else {
        eprintln!(
            "{} is not built: run `cargo build --examples` (or plain `cargo test`) first",
            path.display()
        );
        None
    }
}

/// Run `name` with `args`; its exit status and stderr.
fn run(name: &str, args: &[&str]) -> Option<(Option<i32>, String)> {
    let out = Command::new(example(name)?).args(args).output().unwrap();
    Some((
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    ))
}

fn assert_refused(name: &str, args: &[&str], flag: &str) {
    let Some((code, stderr)) = run(name, args) else {
        return;
    };
    assert_eq!(code, Some(2), "{name} {args:?}: {stderr}");
    assert!(
        stderr.contains(flag),
        "{name} {args:?} must name {flag}: {stderr}"
    );
}

#[test]
fn autonomous_nti_refuses_a_nan_force_limit_naming_the_flag() {
    assert_refused(
        "autonomous_nti",
        &["--max-ee-force-n", "NaN"],
        "--max-ee-force-n",
    );
    assert_refused(
        "autonomous_nti",
        &["--max-ee-force-n", "nan"],
        "--max-ee-force-n",
    );
    assert_refused(
        "autonomous_nti",
        &["--max-ee-force-n", "inf"],
        "--max-ee-force-n",
    );
}

#[test]
fn autonomous_nti_refuses_a_nan_confidence_floor_naming_the_flag() {
    assert_refused(
        "autonomous_nti",
        &["--min-confidence", "NaN"],
        "--min-confidence",
    );
    assert_refused(
        "autonomous_nti",
        &["--max-ee-force-n", "8", "--min-confidence", "NaN"],
        "--min-confidence",
    );
}

#[test]
fn autonomous_nti_refuses_out_of_range_safety_limits() {
    for v in [
        "--max-ee-force-n=-1",
        "--max-ee-force-n=0",
        "--max-ee-force-n=1e9",
    ] {
        assert_refused("autonomous_nti", &[v], "--max-ee-force-n");
    }
    for v in ["--min-confidence=-0.1", "--min-confidence=1.5"] {
        assert_refused("autonomous_nti", &[v], "--min-confidence");
    }
    let Some((_, stderr)) = run("autonomous_nti", &["--max-ee-force-n=1e9"]) else {
        return;
    };
    assert!(
        stderr.contains("(0, 100] N"),
        "the range is stated: {stderr}"
    );
}

#[test]
fn autonomous_nti_refuses_zero_trials_and_seeds_past_the_end() {
    assert_refused("autonomous_nti", &["--trials", "0"], "--trials");
    assert_refused(
        "autonomous_nti",
        &["--seed", "18446744073709551615", "--trials", "2"],
        "--seed",
    );
}

#[test]
fn collect_demos_refuses_unknown_operators_devices_and_empty_runs() {
    let out = std::env::temp_dir().join("nti-cli-flags-never-written");
    let out = out.to_str().unwrap();
    assert_refused(
        "collect_demos",
        &["--out", out, "--operator", "surgeon"],
        "--operator",
    );
    assert_refused(
        "collect_demos",
        &["--out", out, "--device", "joystick"],
        "--device",
    );
    assert_refused(
        "collect_demos",
        &["--out", out, "--episodes", "0"],
        "--episodes",
    );
    assert_refused(
        "collect_demos",
        &["--out", out, "--seed", "18446744073709551615"],
        "--seed",
    );
    assert!(
        !std::path::Path::new(out).exists(),
        "a refused run wrote nothing"
    );
}

#[test]
fn autonomous_nti_refuses_half_a_hardware_setup_and_wrong_device_kinds() {
    assert_refused(
        "autonomous_nti",
        &["--arm", "fri:192.168.1.10:30200"],
        "--camera",
    );
    assert_refused(
        "autonomous_nti",
        &["--arm", "v4l:/dev/video0", "--camera", "v4l:/dev/video0"],
        "--arm",
    );
    assert_refused("autonomous_nti", &["--forces", "usb:3"], "--forces");
}

#[test]
fn the_perceiving_examples_refuse_an_unknown_segmenter_naming_the_flag() {
    let out = std::env::temp_dir().join("nti-cli-flags-never-written");
    let out = out.to_str().unwrap();
    assert_refused("autonomous_nti", &["--segmenter", "sam"], "--segmenter");
    assert_refused(
        "collect_demos",
        &["--out", out, "--segmenter", "repvit-sam:"],
        "--segmenter",
    );
    assert_refused(
        "track_tube",
        &["frame.png", "--segmenter", "HSV"],
        "--segmenter",
    );
    assert_refused("track_tube", &["frame.png", "--box", "9,0,1,5"], "--box");
    assert!(!std::path::Path::new(out).exists());
}

/// The goldens' RepViT-SAM directory (`testdata/repvit_sam`) with its weights cut short.
fn truncated_repvit_sam(dir: &std::path::Path) -> String {
    let goldens = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("testdata/repvit_sam");
    let bytes = std::fs::read(goldens.join("weights.safetensors")).unwrap();
    std::fs::write(dir.join("weights.safetensors"), &bytes[..bytes.len() / 2]).unwrap();
    std::fs::copy(goldens.join("model.json"), dir.join("model.json")).unwrap();
    dir.to_str().unwrap().to_owned()
}

#[test]
fn a_truncated_repvit_sam_checkpoint_exits_non_zero_naming_the_tensor() {
    let dir = tempfile::tempdir().unwrap();
    let ckpt = truncated_repvit_sam(dir.path());
    let spec = format!("repvit-sam:{ckpt}");
    let report = dir.path().join("report");
    let data = dir.path().join("dataset");
    let weights = format!("{ckpt}/weights.safetensors");
    let mask = dir.path().join("mask.png");
    let goldens = concat!(env!("CARGO_MANIFEST_DIR"), "/testdata/repvit_sam");
    let (config, frame) = (
        format!("{goldens}/model.json"),
        format!("{goldens}/frame.png"),
    );
    let runs: [(&str, Vec<&str>); 4] = [
        (
            "autonomous_nti",
            vec![
                "--trials",
                "1",
                "--report",
                report.to_str().unwrap(),
                "--segmenter",
                &spec,
            ],
        ),
        (
            "collect_demos",
            vec![
                "--out",
                data.to_str().unwrap(),
                "--episodes",
                "1",
                "--segmenter",
                &spec,
            ],
        ),
        ("track_tube", vec!["frame.png", "--segmenter", &spec]),
        (
            "segment_tube",
            vec![
                "--checkpoint",
                &weights,
                "--config",
                &config,
                "--image",
                &frame,
                "--box",
                "12,30,145,90",
                "--out",
                mask.to_str().unwrap(),
            ],
        ),
    ];
    for (name, args) in runs {
        let Some((code, stderr)) = run(name, &args) else {
            continue;
        };
        assert_eq!(code, Some(1), "{name}: {stderr}");
        assert!(
            stderr.contains("tensor ") && stderr.contains("truncated"),
            "{name} must name the tensor cut short: {stderr}"
        );
    }
    assert!(!report.exists() && !data.exists() && !mask.exists());
}
