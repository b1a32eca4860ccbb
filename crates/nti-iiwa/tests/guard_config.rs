//! The command guard's configuration is validated when the guard is made
//! and when a configuration is loaded: every limit finite and in its
//! stated range, the error naming the field.

use nti_core::PlanarPose;
use nti_iiwa::{CommandGuard, Elbow, GuardConfig, IiwaError, Lbr};

/// Planar joints of a pose inside the default workspace.
fn q0() -> [f64; 7] {
    let pose = PlanarPose::new(0.55, 0.45, std::f64::consts::FRAC_PI_2);
    Lbr::iiwa7().planar_ik(&pose, Elbow::Up).unwrap()
}

fn refused(cfg: GuardConfig) -> String {
    match CommandGuard::new(Lbr::iiwa7(), cfg, q0(), 0.0) {
        Err(IiwaError::Config(m)) => m,
        Err(e) => panic!("expected a configuration error, got {e}"),
        Ok(_) => panic!("accepted {cfg:?}"),
    }
}

#[test]
fn the_default_guard_config_is_valid() {
    assert!(GuardConfig::default().validate().is_ok());
    assert!(CommandGuard::new(Lbr::iiwa7(), GuardConfig::default(), q0(), 0.0).is_ok());
}

#[test]
fn a_nan_or_infinite_increment_limit_is_refused_naming_the_field() {
    // A NaN per-step limit would let `clamp` pass any step.
    let mut cfg = GuardConfig::default();
    cfg.increment_limits.max_translation_m = f64::NAN;
    let m = refused(cfg);
    assert!(m.contains("increment_limits.max_translation_m"), "{m}");
    let mut cfg = GuardConfig::default();
    cfg.increment_limits.max_rotation_rad = f64::INFINITY;
    let m = refused(cfg);
    assert!(m.contains("increment_limits.max_rotation_rad"), "{m}");
    let mut cfg = GuardConfig::default();
    cfg.increment_limits.max_translation_m = 0.5; // half a metre per step
    let m = refused(cfg);
    assert!(m.contains("(0, 0.01]"), "{m}");
}

#[test]
fn limits_out_of_their_range_are_refused_naming_the_field() {
    let cases: [(GuardConfig, &str); 8] = [
        (
            GuardConfig {
                velocity_scale: 3.0,
                ..Default::default()
            },
            "velocity_scale",
        ),
        (
            GuardConfig {
                velocity_scale: 0.0,
                ..Default::default()
            },
            "velocity_scale",
        ),
        (
            GuardConfig {
                joint_margin_rad: -0.1,
                ..Default::default()
            },
            "joint_margin_rad",
        ),
        (
            GuardConfig {
                max_joint_acceleration_rad_s2: 1e9,
                ..Default::default()
            },
            "max_joint_acceleration_rad_s2",
        ),
        (
            GuardConfig {
                smoothing_time_constant_s: f64::NAN,
                ..Default::default()
            },
            "smoothing_time_constant_s",
        ),
        (
            GuardConfig {
                watchdog_timeout_s: f64::INFINITY,
                ..Default::default()
            },
            "watchdog_timeout_s",
        ),
        (
            GuardConfig {
                cycle_s: 1.0,
                ..Default::default()
            },
            "cycle_s",
        ),
        (
            GuardConfig {
                cycle_s: 0.0,
                ..Default::default()
            },
            "cycle_s",
        ),
    ];
    for (cfg, field) in cases {
        let m = refused(cfg);
        assert!(m.contains(field), "{field}: {m}");
    }
}

#[test]
fn a_workspace_box_out_of_reach_or_inverted_is_refused() {
    let mut cfg = GuardConfig::default();
    cfg.workspace.x_max_m = 1e6;
    let m = refused(cfg);
    assert!(m.contains("workspace.x_max_m"), "{m}");
    let mut cfg = GuardConfig::default();
    cfg.workspace.z_min_m = f64::NAN;
    let m = refused(cfg);
    assert!(m.contains("workspace.z_min_m"), "{m}");
    let mut cfg = GuardConfig::default();
    cfg.workspace.x_min_m = 0.9; // above x_max_m = 0.85
    let m = refused(cfg);
    assert!(m.contains("min <= max"), "{m}");
}

#[test]
fn a_guard_config_file_is_validated_on_load() {
    let mut json = serde_json::to_value(GuardConfig::default()).unwrap();
    let back: GuardConfig = serde_json::from_value(json.clone()).unwrap();
    assert_eq!(back, GuardConfig::default());
    json["velocity_scale"] = serde_json::json!(40.0);
    let e = serde_json::from_value::<GuardConfig>(json)
        .unwrap_err()
        .to_string();
    assert!(e.contains("velocity_scale"), "{e}");
}
