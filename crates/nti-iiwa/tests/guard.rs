//! Each limit of the command guard: inject the violation, check what the
//! robot is sent.

#![allow(clippy::needless_range_loop)] // joint-indexed checks read best as loops

use nti_core::{Force3, PlanarPose};
use nti_iiwa::{Arm, ArmState, CommandGuard, Elbow, GuardConfig, GuardedArm, IiwaError, Lbr};
use std::f64::consts::FRAC_PI_2;

const DT: f64 = 0.001;

fn start_pose() -> PlanarPose {
    PlanarPose::new(0.55, 0.45, FRAC_PI_2)
}

fn guard_with(lbr: Lbr, cfg: GuardConfig) -> CommandGuard {
    let q0 = lbr.planar_ik(&start_pose(), Elbow::Up).unwrap();
    CommandGuard::new(lbr, cfg, q0, 0.0).unwrap()
}

/// Defaults with a watchdog that stays quiet for the long settling runs.
fn patient() -> GuardConfig {
    GuardConfig {
        watchdog_timeout_s: 100.0,
        ..GuardConfig::default()
    }
}

/// Runs `cycles` robot cycles from `t0`, returning the outputs.
fn run(g: &mut CommandGuard, t0: f64, cycles: usize) -> Vec<nti_iiwa::GuardOutput> {
    (1..=cycles)
        .map(|k| g.step(t0 + k as f64 * DT, DT))
        .collect()
}

#[test]
fn a_target_far_away_is_cut_to_one_increment() {
    let mut g = guard_with(Lbr::iiwa7(), patient());
    let p0 = start_pose();
    let acc = g
        .set_target(
            PlanarPose::new(p0.x_m + 0.10, p0.z_m, p0.theta_rad + 0.5),
            0.0,
        )
        .unwrap();
    assert!((acc.x_m - (p0.x_m + 0.003)).abs() < 1e-12);
    assert!((acc.theta_rad - (p0.theta_rad + 1.5f64.to_radians())).abs() < 1e-12);
    let out = run(&mut g, 0.0, 2000);
    let last = out.last().unwrap();
    assert!(last.flags.increment_clamped);
    assert!(
        (last.pose.x_m - (p0.x_m + 0.003)).abs() < 1e-6,
        "{:?}",
        last.pose
    );
    assert!(out.iter().all(|o| o.pose.x_m <= p0.x_m + 0.003 + 1e-9));
}

#[test]
fn a_target_outside_the_workspace_box_is_clamped_to_its_edge() {
    let mut cfg = patient();
    let p0 = start_pose();
    cfg.workspace.z_max_m = p0.z_m + 0.001;
    let mut g = guard_with(Lbr::iiwa7(), cfg);
    let acc = g
        .set_target(PlanarPose::new(p0.x_m, p0.z_m + 0.003, p0.theta_rad), 0.0)
        .unwrap();
    assert_eq!(acc.z_m, p0.z_m + 0.001);
    let out = run(&mut g, 0.0, 2000);
    assert!(out
        .iter()
        .all(|o| o.pose.z_m <= cfg.workspace.z_max_m + 1e-9));
    assert!(out.last().unwrap().flags.workspace_clamped);
    assert!((out.last().unwrap().pose.z_m - cfg.workspace.z_max_m).abs() < 1e-6);
}

#[test]
fn joints_never_come_closer_to_a_limit_than_the_margin() {
    let mut lbr = Lbr::iiwa7();
    let q0 = lbr.planar_ik(&start_pose(), Elbow::Up).unwrap();
    // Put A4's limit just beyond the start, so pulling the tool in breaks it.
    lbr.limits.position_rad[3] = q0[3].abs() + 0.02;
    let cfg = GuardConfig {
        joint_margin_rad: 0.01,
        ..GuardConfig::default()
    };
    let bound = lbr.limits.position_rad[3] - cfg.joint_margin_rad;
    let mut g = CommandGuard::new(lbr, cfg, q0, 0.0).unwrap();
    let mut t = 0.0;
    let mut target = start_pose();
    let mut limited = false;
    for _ in 0..40 {
        target.x_m -= 0.003;
        g.set_target(target, t).unwrap();
        for o in run(&mut g, t, 100) {
            assert!(
                o.joints_rad[3].abs() <= bound + 1e-12,
                "A4 {}",
                o.joints_rad[3]
            );
            limited |= o.flags.joint_limited;
        }
        t += 0.1;
    }
    assert!(limited, "the test must reach the limit");
}

#[test]
fn joint_speed_never_exceeds_the_scaled_data_sheet_limit() {
    let cfg = GuardConfig {
        velocity_scale: 0.001,
        ..GuardConfig::default()
    };
    let lbr = Lbr::iiwa7();
    let mut g = guard_with(lbr, cfg);
    let p0 = start_pose();
    g.set_target(
        PlanarPose::new(p0.x_m + 0.003, p0.z_m - 0.003, p0.theta_rad),
        0.0,
    )
    .unwrap();
    let mut prev = g.last_output().joints_rad;
    let mut limited = false;
    for o in run(&mut g, 0.0, 200) {
        for i in 0..7 {
            let v = (o.joints_rad[i] - prev[i]) / DT;
            assert!(
                v.abs() <= 0.001 * lbr.limits.velocity_rad_s[i] + 1e-9,
                "A{} {v}",
                i + 1
            );
        }
        limited |= o.flags.velocity_limited;
        prev = o.joints_rad;
    }
    assert!(limited);
}

#[test]
fn joint_acceleration_never_exceeds_its_limit() {
    let cfg = GuardConfig {
        max_joint_acceleration_rad_s2: 0.05,
        ..GuardConfig::default()
    };
    let mut g = guard_with(Lbr::iiwa7(), cfg);
    let p0 = start_pose();
    g.set_target(PlanarPose::new(p0.x_m + 0.003, p0.z_m, p0.theta_rad), 0.0)
        .unwrap();
    let mut q_prev = g.last_output().joints_rad;
    let mut v_prev = [0.0; 7];
    let mut limited = false;
    for o in run(&mut g, 0.0, 400) {
        for i in 0..7 {
            let v = (o.joints_rad[i] - q_prev[i]) / DT;
            let a = (v - v_prev[i]) / DT;
            assert!(a.abs() <= 0.05 + 1e-6, "A{} {a}", i + 1);
            v_prev[i] = v;
        }
        limited |= o.flags.acceleration_limited;
        q_prev = o.joints_rad;
    }
    assert!(limited);
}

#[test]
fn slow_targets_are_interpolated_with_bounded_jerk_and_no_overshoot() {
    let mut g = guard_with(Lbr::iiwa7(), GuardConfig::default());
    let bound = g.jerk_bound_m_s3(DT, 0.1);
    let p0 = start_pose();
    let mut xs = vec![p0.x_m; 3];
    let mut t = 0.0;
    let mut max_jerk: f64 = 0.0;
    for step in 1..=20 {
        // A 10 Hz caller walking +x at the full increment.
        g.set_target(
            PlanarPose::new(p0.x_m + 0.003 * step as f64, p0.z_m, p0.theta_rad),
            t,
        )
        .unwrap();
        for o in run(&mut g, t, 100) {
            assert!(!o.flags.velocity_limited && !o.flags.acceleration_limited);
            let n = xs.len();
            assert!(o.pose.x_m >= xs[n - 1] - 1e-12, "x must not move backwards");
            let jerk = (o.pose.x_m - 3.0 * xs[n - 1] + 3.0 * xs[n - 2] - xs[n - 3]) / DT.powi(3);
            max_jerk = max_jerk.max(jerk.abs());
            xs.push(o.pose.x_m);
        }
        t += 0.1;
    }
    assert!(
        max_jerk <= bound * (1.0 + 1e-6),
        "jerk {max_jerk} > bound {bound}"
    );
    // The bound is of the analytic order A/τ³ (3 mm / (0.05 s)³ = 24 m/s³).
    assert!(
        bound < 2.0 * 24.0 && max_jerk > 0.05 * bound,
        "{bound} {max_jerk}"
    );
    assert!(*xs.last().unwrap() <= p0.x_m + 0.060 + 1e-9);
}

#[test]
fn the_watchdog_holds_when_targets_stop_arriving() {
    let cfg = GuardConfig::default();
    let mut g = guard_with(Lbr::iiwa7(), cfg);
    let p0 = start_pose();
    let mut t = 0.0;
    for step in 1..=3 {
        g.set_target(
            PlanarPose::new(p0.x_m + 0.003 * step as f64, p0.z_m, p0.theta_rad),
            t,
        )
        .unwrap();
        let out = run(&mut g, t, 100);
        assert!(out.iter().all(|o| !o.flags.watchdog_hold));
        t += 0.1;
    }
    // Silence: the last target was at t = 0.2 s, the timeout is 0.5 s.
    let out = run(&mut g, t, 3000);
    let fired = out.iter().position(|o| o.flags.watchdog_hold).unwrap();
    let fired_s = t + (fired + 1) as f64 * DT;
    assert!((fired_s - 0.7).abs() < 2.0 * DT, "fired at {fired_s}");
    let a = out[fired + 2000].pose;
    let b = out[out.len() - 1].pose;
    assert!((a.x_m - b.x_m).abs() < 1e-9 && (a.z_m - b.z_m).abs() < 1e-9);
    // Held where the setpoint was, not snapped back.
    assert!(b.x_m > p0.x_m + 0.008);
}

#[test]
fn a_nan_target_is_refused_and_changes_nothing() {
    let mut g = guard_with(Lbr::iiwa7(), GuardConfig::default());
    let before = g.accepted_target();
    let err = g
        .set_target(PlanarPose::new(f64::NAN, 0.4, 0.0), 0.0)
        .unwrap_err();
    assert!(matches!(err, IiwaError::NotFinite { .. }));
    assert_eq!(g.accepted_target(), before);
}

#[test]
fn a_stopped_guard_refuses_targets_until_restarted() {
    let mut g = guard_with(Lbr::iiwa7(), GuardConfig::default());
    g.stop();
    assert!(matches!(
        g.set_target(start_pose(), 0.0),
        Err(IiwaError::Stopped)
    ));
    g.restart(0.0);
    assert!(g.set_target(start_pose(), 0.0).is_ok());
}

#[test]
fn a_non_planar_start_is_refused() {
    let mut q = [0.0, 0.5, 0.0, -1.0, 0.0, 0.5, 0.0];
    q[2] = 0.2;
    let err = CommandGuard::new(Lbr::iiwa7(), GuardConfig::default(), q, 0.0).unwrap_err();
    assert!(matches!(err, IiwaError::NotPlanar { joint: 3, .. }));
}

/// An arm that goes where it is told, on a clock the test drives.
struct MockArm {
    time_s: f64,
    pose: PlanarPose,
    received: Vec<PlanarPose>,
}

impl Arm for MockArm {
    fn state(&mut self) -> Result<ArmState, IiwaError> {
        Ok(ArmState {
            time_s: self.time_s,
            pose: self.pose,
            commanded_pose: self.pose,
            joint_positions_rad: None,
            ee_force: Force3::ZERO,
        })
    }
    fn command(&mut self, target: PlanarPose) -> Result<(), IiwaError> {
        self.received.push(target);
        self.pose = target;
        Ok(())
    }
    fn hold(&mut self) -> Result<(), IiwaError> {
        Ok(())
    }
    fn stop(&mut self) -> Result<(), IiwaError> {
        Ok(())
    }
}

#[test]
fn guarded_arm_sends_the_inner_arm_only_guarded_setpoints() {
    let mock = MockArm {
        time_s: 0.0,
        pose: start_pose(),
        received: vec![],
    };
    let mut arm = GuardedArm::new(mock, Lbr::iiwa7(), GuardConfig::default()).unwrap();
    let far = PlanarPose::new(0.80, 0.20, 0.0);
    for _ in 0..10 {
        arm.inner_mut().time_s += 0.1; // a 10 Hz caller
        arm.command(far).unwrap();
    }
    let got = arm.inner().received.clone();
    assert_eq!(got.len(), 10);
    let (s, mut prev) = (start_pose(), start_pose());
    for (k, p) in got.iter().enumerate() {
        // Monotone, and never ahead of one increment per caller step.
        let steps = (k + 1) as f64;
        assert!(
            p.x_m >= prev.x_m && p.x_m <= s.x_m + 0.003 * steps + 1e-12,
            "{got:?}"
        );
        assert!(p.z_m <= prev.z_m && p.z_m >= s.z_m - 0.003 * steps - 1e-12);
        let max_rot = 1.5f64.to_radians() * steps;
        assert!(p.theta_rad <= prev.theta_rad && p.theta_rad >= s.theta_rad - max_rot - 1e-12);
        prev = *p;
    }
    assert!(
        prev.x_m > start_pose().x_m + 0.02,
        "it moved towards the target"
    );
    let state = arm.state().unwrap();
    assert_eq!(Some(&state.commanded_pose), arm.inner().received.last());
}

#[test]
fn guarded_arm_state_reads_run_the_watchdog_when_commands_stop() {
    let mock = MockArm {
        time_s: 0.0,
        pose: start_pose(),
        received: vec![],
    };
    let mut arm = GuardedArm::new(mock, Lbr::iiwa7(), GuardConfig::default()).unwrap();
    let p0 = start_pose();
    arm.inner_mut().time_s = 0.1;
    arm.command(PlanarPose::new(p0.x_m + 0.003, p0.z_m, p0.theta_rad))
        .unwrap();
    assert!(!arm.guard().last_output().flags.watchdog_hold);
    // Only reads from now on: after the 0.5 s timeout the guard holds.
    for k in 2..=10 {
        arm.inner_mut().time_s = 0.1 * k as f64;
        arm.state().unwrap();
    }
    assert!(arm.guard().last_output().flags.watchdog_hold);
}
