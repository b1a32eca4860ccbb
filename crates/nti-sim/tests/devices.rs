//! The device traits on a shared phantom.

use nti_forces::ForceSource;
use nti_iiwa::Arm;
use nti_seg::FrameSource;
use nti_sim::{
    share, CameraConfig, Controller, OperatorKind, Phantom, PhantomArm, PhantomCamera,
    PhantomConfig, PhantomForceSensor, ScriptedOperator, ScriptedTeleop,
};
use nti_teleop::TeleopDevice;

#[test]
fn arm_command_advances_one_control_period_and_clamps_the_step() {
    let shared = share(Phantom::new(PhantomConfig::default(), 1).unwrap());
    let mut arm = PhantomArm::new(shared.clone());
    let s0 = arm.state().unwrap();
    let mut far = s0.commanded_pose;
    far.x_m += 0.05; // far beyond the 3 mm limit
    arm.command(far).unwrap();
    let s1 = arm.state().unwrap();
    assert!((s1.time_s - s0.time_s - 0.1).abs() < 1e-9);
    assert!((s1.commanded_pose.x_m - s0.commanded_pose.x_m - 0.003).abs() < 1e-12);
    // The measured pose lags behind the command.
    assert!(s1.pose.x_m > s0.pose.x_m && s1.pose.x_m <= s1.commanded_pose.x_m + 1e-12);
    arm.stop().unwrap();
    assert!(arm.command(far).is_err(), "a stopped arm refuses targets");
    let mut nan = far;
    nan.z_m = f64::NAN;
    assert!(PhantomArm::new(shared).command(nan).is_err());
}

#[test]
fn force_sensor_streams_the_sub_step_samples_in_time_order() {
    let shared = share(Phantom::new(PhantomConfig::default(), 2).unwrap());
    let mut arm = PhantomArm::new(shared.clone());
    let mut sensor = PhantomForceSensor::new(shared.clone());
    arm.hold().unwrap();
    let mut last = -1.0;
    for _ in 0..10 {
        let s = sensor.read_sample().unwrap().unwrap();
        assert!(s.time_s > last);
        last = s.time_s;
    }
    assert!(
        (last - 0.1).abs() < 1e-9,
        "ten 100 Hz samples per control step"
    );
    // Nothing new queued: the latest sample again.
    assert_eq!(sensor.read_sample().unwrap().unwrap().time_s, last);
    let mut cam = PhantomCamera::new(shared.clone(), CameraConfig::default());
    let f = cam.next_frame().unwrap().unwrap();
    assert_eq!(f.value.dimensions(), (640, 480));
    assert!((f.time_s - last).abs() < 1e-12);
}

#[test]
fn scripted_teleop_through_the_increment_mapper_gives_back_the_operators_increments() {
    let cfg = PhantomConfig::default();
    let shared = share(Phantom::new(cfg, 4).unwrap());
    let mut dev = ScriptedTeleop::new(
        shared.clone(),
        ScriptedOperator::new(OperatorKind::Experienced, 4),
    );
    let mut twin = ScriptedOperator::new(OperatorKind::Experienced, 4);
    let mut mapper =
        nti_teleop::IncrementMapper::new(ScriptedTeleop::mapper_config(cfg.control.limits, 0.1))
            .unwrap();
    for _ in 0..20 {
        let expected = twin.act(&shared.borrow());
        let now = shared.borrow().time_s();
        let mapped = mapper.poll(&mut dev, now);
        let got = mapped.increment;
        assert!(
            (got.dx_m - expected.dx_m).abs() < 1e-12 && (got.dz_m - expected.dz_m).abs() < 1e-12
        );
        assert!((got.dtheta_rad - expected.dtheta_rad).abs() < 1e-12);
        shared.borrow_mut().step(got).unwrap();
    }
}

#[test]
fn scripted_teleop_reports_normalised_axes_with_the_dead_man_held() {
    let shared = share(Phantom::new(PhantomConfig::default(), 3).unwrap());
    let mut dev = ScriptedTeleop::new(shared, ScriptedOperator::new(OperatorKind::Novice, 3));
    for _ in 0..5 {
        let d = dev.poll().unwrap();
        assert_eq!(d.buttons & 1, 1);
        assert!(d.axes.iter().all(|a| (-1.0..=1.0).contains(a)));
        assert!(d.axes[0] > 0.0, "the operator pushes towards the nose");
    }
}
