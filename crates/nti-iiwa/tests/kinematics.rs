//! Kinematics against analytic values, finite differences and round trips.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use nti_core::PlanarPose;
use nti_iiwa::{DlsConfig, Elbow, IiwaError, JointLimits, Lbr, TcpOffset};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn random_q(rng: &mut ChaCha8Rng, frac: f64) -> [f64; 7] {
    let lim = JointLimits::position_limits_rad();
    std::array::from_fn(|i| rng.random_range(-frac..frac) * lim[i])
}

#[test]
fn iiwa7_flange_at_zero_is_1_266_m_above_the_base() {
    let t = Lbr::iiwa7().fk_flange(&[0.0; 7]);
    assert!((t.translation.z - 1.266).abs() < 1e-12);
    assert!(t.translation.x.abs() < 1e-12 && t.translation.y.abs() < 1e-12);
    assert!(t.rotation.angle() < 1e-12);
}

#[test]
fn iiwa14_flange_at_zero_is_1_306_m_above_the_base() {
    let t = Lbr::iiwa14().fk_flange(&[0.0; 7]);
    assert!((t.translation.z - 1.306).abs() < 1e-12);
}

#[test]
fn link_frames_sit_at_shoulder_elbow_wrist_at_zero() {
    let f = Lbr::iiwa7().link_frames(&[0.0; 7]);
    let z: Vec<f64> = f.iter().map(|t| t.translation.z).collect();
    let want = [0.0, 0.34, 0.34, 0.74, 0.74, 1.14, 1.14, 1.266, 1.266];
    for (a, b) in z.iter().zip(want) {
        assert!((a - b).abs() < 1e-12, "{z:?}");
    }
}

#[test]
fn a2_of_90_deg_lays_the_arm_along_plus_x() {
    let q = [0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0];
    let t = Lbr::iiwa7().fk_flange(&q);
    assert!((t.translation.x - 0.926).abs() < 1e-12);
    assert!((t.translation.z - 0.34).abs() < 1e-12);
}

#[test]
fn tcp_offset_is_applied_in_the_flange_frame() {
    let arm = Lbr::iiwa7().with_tcp(TcpOffset::straight(0.2));
    let q = [0.0, std::f64::consts::FRAC_PI_2, 0.0, 0.0, 0.0, 0.0, 0.0];
    assert!((arm.fk(&q).translation.x - 1.126).abs() < 1e-12);
}

#[test]
fn jacobian_equals_finite_differences_of_fk() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let arm = Lbr::iiwa14().with_tcp(TcpOffset {
        x_m: 0.03,
        y_m: -0.01,
        z_m: 0.15,
        pitch_rad: 0.3,
    });
    for _ in 0..20 {
        let q = random_q(&mut rng, 0.9);
        let j = arm.jacobian(&q);
        let h = 1e-6;
        for i in 0..7 {
            let (mut qp, mut qm) = (q, q);
            qp[i] += h;
            qm[i] -= h;
            let (tp, tm) = (arm.fk(&qp), arm.fk(&qm));
            let dv = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            let dw = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
            for r in 0..3 {
                assert!((j[(r, i)] - dv[r]).abs() < 1e-7, "linear row {r} joint {i}");
                assert!(
                    (j[(r + 3, i)] - dw[r]).abs() < 1e-7,
                    "angular row {r} joint {i}"
                );
            }
        }
    }
}

fn planar_q(rng: &mut ChaCha8Rng) -> [f64; 7] {
    let l = JointLimits::position_limits_rad();
    [
        0.0,
        rng.random_range(-0.95..0.95) * l[1],
        0.0,
        rng.random_range(-0.95..0.95) * l[3],
        0.0,
        rng.random_range(-0.95..0.95) * l[5],
        0.0,
    ]
}

#[test]
fn planar_ik_round_trips_random_reachable_poses_below_1e_9_m() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    for arm in [
        Lbr::iiwa7(),
        Lbr::iiwa14().with_tcp(TcpOffset {
            x_m: 0.02,
            y_m: 0.0,
            z_m: 0.18,
            pitch_rad: -0.4,
        }),
    ] {
        for _ in 0..500 {
            let q = planar_q(&mut rng);
            if q[3].abs() < 1e-3 {
                continue; // stretched elbow: both solutions coincide
            }
            let pose = arm.fk_planar(&q);
            let elbow = arm.elbow_of(&q);
            let back = arm
                .planar_ik(&pose, elbow)
                .expect("reachable by construction");
            let got = arm.fk_planar(&back);
            assert!((got.x_m - pose.x_m).abs() < 1e-9 && (got.z_m - pose.z_m).abs() < 1e-9);
            let dth = (got.theta_rad - pose.theta_rad + 3.0 * std::f64::consts::PI)
                .rem_euclid(std::f64::consts::TAU)
                - std::f64::consts::PI;
            assert!(dth.abs() < 1e-9);
            for i in [1, 3, 5] {
                assert!(
                    (back[i] - q[i]).abs() < 1e-7,
                    "joint A{} {back:?} vs {q:?}",
                    i + 1
                );
            }
            assert_eq!([back[0], back[2], back[4], back[6]], [0.0; 4]);
        }
    }
}

#[test]
fn planar_ik_elbow_up_and_down_reach_the_same_pose_with_opposite_a4() {
    let arm = Lbr::iiwa7();
    let pose = PlanarPose::new(0.5, 0.5, 2.0);
    let up = arm.planar_ik(&pose, Elbow::Up).unwrap();
    let down = arm.planar_ik(&pose, Elbow::Down).unwrap();
    assert!(up[3] * down[3] < 0.0);
    assert_eq!(arm.elbow_of(&up), Elbow::Up);
    assert_eq!(arm.elbow_of(&down), Elbow::Down);
    // Elbow up: the elbow is higher than the straight shoulder-wrist line.
    let eu = arm.link_frames(&up)[3].translation.z;
    let ed = arm.link_frames(&down)[3].translation.z;
    assert!(eu > ed);
    for q in [up, down] {
        let p = arm.fk_planar(&q);
        assert!((p.x_m - 0.5).abs() < 1e-12 && (p.z_m - 0.5).abs() < 1e-12);
    }
}

#[test]
fn planar_ik_reports_a_pose_beyond_reach() {
    let err = Lbr::iiwa7()
        .planar_ik(
            &PlanarPose::new(1.5, 0.34, std::f64::consts::FRAC_PI_2),
            Elbow::Up,
        )
        .unwrap_err();
    assert!(matches!(err, IiwaError::Unreachable { .. }), "{err}");
}

#[test]
fn planar_ik_reports_a_pose_inside_the_inner_radius() {
    // iiwa 14: shoulder-elbow 0.42, elbow-wrist 0.40: wrist within 2 cm of the shoulder.
    let arm = Lbr::iiwa14();
    let err = arm
        .planar_ik(&PlanarPose::new(0.0, 0.36 + 0.126 + 0.01, 0.0), Elbow::Up)
        .unwrap_err();
    assert!(matches!(err, IiwaError::Unreachable { .. }), "{err}");
}

#[test]
fn planar_ik_refuses_solutions_beyond_joint_limits() {
    // Folded arm: the elbow must bend more than 120 degrees.
    let arm = Lbr::iiwa7();
    let q = [0.0, 0.3, 0.0, 2.3, 0.0, 0.0, 0.0];
    let mut free = arm;
    free.limits.position_rad = [10.0; 7];
    let pose = free.fk_planar(&q);
    let err = arm.planar_ik(&pose, free.elbow_of(&q)).unwrap_err();
    assert!(
        matches!(err, IiwaError::JointLimit { joint: 4, .. }),
        "{err}"
    );
}

#[test]
fn planar_ik_rejects_nan() {
    let err = Lbr::iiwa7()
        .planar_ik(&PlanarPose::new(f64::NAN, 0.5, 0.0), Elbow::Up)
        .unwrap_err();
    assert!(matches!(err, IiwaError::NotFinite { .. }));
}

#[test]
fn dls_ik_round_trips_random_full_poses_below_1e_9_m() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let arm = Lbr::iiwa7().with_tcp(TcpOffset::straight(0.1));
    let cfg = DlsConfig::default();
    let mut solved = 0;
    for _ in 0..50 {
        let q = random_q(&mut rng, 0.7);
        let target = arm.fk(&q);
        let start: [f64; 7] = std::array::from_fn(|i| q[i] + rng.random_range(-0.15..0.15));
        let sol = arm
            .ik(&target, &start, &cfg)
            .expect("converges from nearby");
        let got = arm.fk(&sol);
        assert!((got.translation.vector - target.translation.vector).norm() < 1e-9);
        assert!((got.rotation * target.rotation.inverse()).angle() < 1e-9);
        assert!(arm.limits.first_violation(&sol, 0.0).is_none());
        solved += 1;
    }
    assert_eq!(solved, 50);
}

#[test]
fn dls_ik_reports_non_convergence_for_an_unreachable_target() {
    let arm = Lbr::iiwa7();
    let far = Isometry3::from_parts(Translation3::new(2.0, 0.0, 0.3), UnitQuaternion::identity());
    let cfg = DlsConfig {
        max_iterations: 100,
        ..DlsConfig::default()
    };
    let err = arm.ik(&far, &[0.1; 7], &cfg).unwrap_err();
    assert!(matches!(err, IiwaError::IkNotConverged { .. }), "{err}");
}

#[test]
fn external_torques_of_a_known_force_give_back_that_force() {
    let arm = Lbr::iiwa7().with_tcp(TcpOffset::straight(0.15));
    let q = [0.1, 0.6, -0.2, -1.1, 0.3, 0.8, 0.2];
    let j = arm.jacobian(&q);
    let w = nalgebra::Vector6::new(2.0, -1.0, 3.5, 0.0, 0.0, 0.0);
    let tau = j.transpose() * w;
    let tau: [f64; 7] = tau.into();
    let got = arm.wrench_from_external_torque(&q, &tau, 1e-6).unwrap();
    for (a, b) in got.force.to_array().iter().zip([2.0, -1.0, 3.5]) {
        assert!((a - b).abs() < 1e-6, "{got:?}");
    }
    // In the TCP frame: R^T f.
    let f_tcp = arm.tcp_force_from_external_torque(&q, &tau, 1e-6).unwrap();
    let r = arm.fk(&q).rotation;
    let back = r * Vector3::from(f_tcp.to_array());
    assert!((back - Vector3::new(2.0, -1.0, 3.5)).norm() < 1e-6);
}

#[test]
fn velocity_limits_follow_the_data_sheets() {
    let v7 = JointLimits::for_model(nti_iiwa::LbrModel::Iiwa7R800).velocity_rad_s;
    let v14 = JointLimits::for_model(nti_iiwa::LbrModel::Iiwa14R820).velocity_rad_s;
    assert!((v7[0].to_degrees() - 98.0).abs() < 1e-9);
    assert!((v7[6].to_degrees() - 180.0).abs() < 1e-9);
    assert!((v14[3].to_degrees() - 75.0).abs() < 1e-9);
    assert!((JointLimits::position_limits_rad()[6].to_degrees() - 175.0).abs() < 1e-9);
}
