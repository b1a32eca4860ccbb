//! The autonomy safety layer tested by injecting faults into the control loop:
//! a force spike, a camera that returns no tube, a confidence collapse and a
//! stalled robot link. Each fault is injected through the device traits, and
//! the test checks what the loop then sends to the arm.

use image::{Rgb, RgbImage};
use nti::perception::{Perception, PerceptionConfig};
use nti::safety_layer::HaltReason;
use nti::system::{run_autonomous_trial, Devices, TrialConfig, TrialEnd};
use nti_core::{Force3, PlanarPose, Stamped};
use nti_iiwa::{Arm, ArmState, IiwaError};
use nti_policy::{Observation, Policy, PolicyAction, PolicyError};
use nti_seg::{FrameSource, SegError};

/// An arm that integrates commands exactly; faults are injected by step.
struct FakeArm {
    pose: PlanarPose,
    time_s: f64,
    steps: usize,
    force_spike_at: Option<usize>,
    stall_after: Option<usize>,
    commands: Vec<PlanarPose>,
    stopped: bool,
}

impl FakeArm {
    fn new() -> Self {
        Self {
            pose: PlanarPose::new(0.5, 0.3, 0.0),
            time_s: 0.0,
            steps: 0,
            force_spike_at: None,
            stall_after: None,
            commands: Vec::new(),
            stopped: false,
        }
    }
}

impl Arm for FakeArm {
    fn state(&mut self) -> Result<ArmState, IiwaError> {
        let spike = self.force_spike_at.is_some_and(|k| self.steps >= k);
        Ok(ArmState {
            time_s: self.time_s,
            pose: self.pose,
            commanded_pose: self.pose,
            joint_positions_rad: None,
            ee_force: if spike {
                Force3::new(9.5, 0.0, 0.0)
            } else {
                Force3::new(0.4, 0.0, 0.1)
            },
        })
    }
    fn command(&mut self, target: PlanarPose) -> Result<(), IiwaError> {
        self.commands.push(target);
        self.pose = target;
        self.steps += 1;
        if self.stall_after.is_none_or(|k| self.steps <= k) {
            self.time_s += 0.1;
        }
        Ok(())
    }
    fn hold(&mut self) -> Result<(), IiwaError> {
        Ok(())
    }
    fn stop(&mut self) -> Result<(), IiwaError> {
        self.stopped = true;
        Ok(())
    }
}

/// A camera that sees a blue tube on a grey background, or nothing.
struct FakeCamera {
    tube: bool,
    t: f64,
}

impl FrameSource for FakeCamera {
    fn next_frame(&mut self) -> Result<Option<Stamped<RgbImage>>, SegError> {
        let mut img = RgbImage::from_pixel(320, 240, Rgb([90, 90, 90]));
        if self.tube {
            for x in 40..280u32 {
                let yc = 0.004 * (x as f64 - 160.0).powi(2) + 60.0;
                for dy in -4i32..=4 {
                    let y = (yc as i32 + dy) as u32;
                    img.put_pixel(x, y, Rgb([30, 60, 200]));
                }
            }
        }
        self.t += 0.1;
        Ok(Some(Stamped::new(self.t, img)))
    }
}

/// A policy that pushes forward with a fixed confidence.
struct FakePolicy {
    confidence: f32,
}

impl Policy for FakePolicy {
    fn reset(&mut self) {}
    fn act(&mut self, observation: &Observation) -> Result<PolicyAction, PolicyError> {
        assert_eq!(observation.state.len(), 6);
        Ok(PolicyAction {
            action: vec![0.002, -0.001, 0.0],
            confidence: self.confidence,
        })
    }
}

fn run(
    arm: &mut FakeArm,
    camera: &mut FakeCamera,
    policy: &mut FakePolicy,
    max_steps: usize,
) -> nti::system::TrialLog {
    let perception = Perception::new(PerceptionConfig::default());
    let mut config = TrialConfig {
        max_steps,
        ..Default::default()
    };
    // No prosthesis on this bench.
    config.safety.max_prosthesis_age_s = None;
    let mut forces = nti::hardware::NoProsthesis;
    run_autonomous_trial(
        Devices {
            arm,
            camera,
            forces: &mut forces,
        },
        policy,
        &perception,
        &config,
        &mut || None,
        &mut |_, _, _| {},
    )
    .expect("trial runs")
}

#[test]
fn without_faults_the_loop_runs_to_its_step_limit() {
    let mut arm = FakeArm::new();
    let log = run(
        &mut arm,
        &mut FakeCamera { tube: true, t: 0.0 },
        &mut FakePolicy { confidence: 0.9 },
        12,
    );
    assert_eq!(log.end, TrialEnd::StepLimit);
    assert_eq!(arm.commands.len(), 12);
    assert!(
        log.steps.iter().all(|s| s.tube_found),
        "the fake tube must be tracked"
    );
    assert!((arm.pose.x_m - (0.5 + 12.0 * 0.002)).abs() < 1e-6); // f32 actions
}

#[test]
fn force_spike_halts_and_retracts_along_the_way_in() {
    let mut arm = FakeArm {
        force_spike_at: Some(6),
        ..FakeArm::new()
    };
    let log = run(
        &mut arm,
        &mut FakeCamera { tube: true, t: 0.0 },
        &mut FakePolicy { confidence: 0.9 },
        50,
    );
    assert!(
        matches!(log.end, TrialEnd::Halted(HaltReason::EeForce { .. })),
        "{:?}",
        log.end
    );
    assert!(log.retract_steps > 0);
    // Six forward steps, then retraction commands that move back out.
    let forward = &arm.commands[..6];
    let back = &arm.commands[6..];
    assert_eq!(back.len(), log.retract_steps);
    assert!(back
        .windows(2)
        .all(|w| w[1].x_m < w[0].x_m && w[1].z_m > w[0].z_m));
    assert!(back.last().unwrap().x_m < forward.last().unwrap().x_m);
    // The policy's action of the halting step was not sent.
    assert!(back[0].x_m < forward[5].x_m);
}

#[test]
fn camera_without_tube_halts_after_the_patience() {
    let mut arm = FakeArm::new();
    let log = run(
        &mut arm,
        &mut FakeCamera {
            tube: false,
            t: 0.0,
        },
        &mut FakePolicy { confidence: 0.9 },
        50,
    );
    let patience = TrialConfig::default().safety.lost_tube_patience_steps;
    assert_eq!(
        log.end,
        TrialEnd::Halted(HaltReason::TubeLost { steps: patience })
    );
    assert_eq!(log.steps.len(), patience);
    assert_eq!(arm.commands.len(), (patience - 1) + log.retract_steps);
}

#[test]
fn confidence_collapse_halts() {
    let mut arm = FakeArm::new();
    let log = run(
        &mut arm,
        &mut FakeCamera { tube: true, t: 0.0 },
        &mut FakePolicy { confidence: 0.0005 },
        50,
    );
    assert!(
        matches!(
            log.end,
            TrialEnd::Halted(HaltReason::ConfidenceCollapse { .. })
        ),
        "{:?}",
        log.end
    );
    let patience = TrialConfig::default().safety.confidence_patience_steps;
    assert_eq!(log.steps.len(), patience);
}

#[test]
fn stalled_robot_link_stops_the_arm_without_moving_it() {
    let mut arm = FakeArm {
        stall_after: Some(3),
        ..FakeArm::new()
    };
    let log = run(
        &mut arm,
        &mut FakeCamera { tube: true, t: 0.0 },
        &mut FakePolicy { confidence: 0.9 },
        50,
    );
    assert!(
        matches!(log.end, TrialEnd::Halted(HaltReason::StalledLink { .. })),
        "{:?}",
        log.end
    );
    assert!(arm.stopped);
    assert_eq!(log.retract_steps, 0);
    // Commands stopped once the state was older than the allowed age.
    let max_age = TrialConfig::default().safety.max_state_age_s;
    assert!(arm.commands.len() <= 3 + (max_age / 0.1).ceil() as usize + 1);
}

#[test]
fn a_nan_or_out_of_range_limit_is_refused_before_anything_moves() {
    let perception = Perception::new(PerceptionConfig::default());
    let mut cases = Vec::new();
    for (field, set) in [
        (
            "safety.max_ee_force_n",
            (|c: &mut TrialConfig| c.safety.max_ee_force_n = f64::NAN) as fn(&mut TrialConfig),
        ),
        ("safety.min_confidence", |c| {
            c.safety.min_confidence = f64::NAN
        }),
        ("safety.max_ee_force_n", |c| c.safety.max_ee_force_n = 1e300),
        ("safety.min_confidence", |c| c.safety.min_confidence = -0.5),
        ("safety.max_state_age_s", |c| {
            c.safety.max_state_age_s = f64::INFINITY
        }),
        ("control_period_s", |c| c.control_period_s = 0.0),
        ("limits.max_translation_m", |c| {
            c.limits.max_translation_m = f64::NAN
        }),
    ] {
        let mut config = TrialConfig::default();
        config.safety.max_prosthesis_age_s = None;
        set(&mut config);
        cases.push((field, config));
    }
    for (field, config) in cases {
        // Before validation, a NaN force limit let this 9.5 N spike through
        // to the step limit.
        let mut arm = FakeArm {
            force_spike_at: Some(2),
            ..FakeArm::new()
        };
        let e = run_autonomous_trial(
            Devices {
                arm: &mut arm,
                camera: &mut FakeCamera { tube: true, t: 0.0 },
                forces: &mut nti::hardware::NoProsthesis,
            },
            &mut FakePolicy { confidence: 0.9 },
            &perception,
            &config,
            &mut || None,
            &mut |_, _, _| {},
        )
        .unwrap_err();
        assert!(
            matches!(&e, nti::Error::Setting { field: f, .. } if f == field),
            "{field}: {e}"
        );
        assert!(arm.commands.is_empty(), "{field}: the arm moved");
    }
}

#[test]
fn a_trial_config_file_is_validated_on_load() {
    let e = serde_json::from_str::<TrialConfig>(r#"{"safety": {"max_ee_force_n": 1e300}}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("max_ee_force_n"), "{e}");
    let e = serde_json::from_str::<TrialConfig>(r#"{"control_period_s": -1}"#)
        .unwrap_err()
        .to_string();
    assert!(e.contains("control_period_s"), "{e}");
    let c: TrialConfig = serde_json::from_str(r#"{"max_steps": 40}"#).unwrap();
    assert_eq!(c.max_steps, 40);
    assert_eq!(c.safety, nti::safety_layer::SafetyLayerConfig::default());
}

#[test]
fn a_paced_loop_and_its_retraction_send_one_command_per_control_period() {
    let perception = Perception::new(PerceptionConfig::default());
    let mut config = TrialConfig {
        max_steps: 50,
        control_period_s: 0.02,
        pace_to_wall_clock: true,
        ..Default::default()
    };
    config.safety.max_prosthesis_age_s = None;
    let mut arm = TimedArm {
        inner: FakeArm {
            force_spike_at: Some(6),
            ..FakeArm::new()
        },
        reads: Vec::new(),
    };
    let log = run_autonomous_trial(
        Devices {
            arm: &mut arm,
            camera: &mut FakeCamera { tube: true, t: 0.0 },
            forces: &mut nti::hardware::NoProsthesis,
        },
        &mut FakePolicy { confidence: 0.9 },
        &perception,
        &config,
        &mut || None,
        &mut |_, _, _| {},
    )
    .unwrap();
    assert!(matches!(
        log.end,
        TrialEnd::Halted(HaltReason::EeForce { .. })
    ));
    assert!(log.retract_steps >= 2);
    // Each step and each retraction step starts by reading the arm. The
    // k-th read of the loop comes no earlier than k periods after the first
    // (a fixed schedule: a late wake-up does not shift the rest), and so do
    // the retraction's reads after its first, which follows the halt at
    // once (1 ms of timer slack).
    let forward = log.steps.len();
    assert_eq!(arm.reads.len(), forward + log.retract_steps);
    let period = config.control_period_s;
    for reads in [&arm.reads[..forward], &arm.reads[forward..]] {
        for (k, t) in reads.iter().enumerate() {
            let since = (*t - reads[0]).as_secs_f64();
            assert!(
                since >= k as f64 * period - 1e-3,
                "read {k} came {since} s after the first"
            );
        }
    }
    assert!(log.halt_to_command_s.unwrap() < period);
}

/// Records when each step read the arm.
struct TimedArm {
    inner: FakeArm,
    reads: Vec<std::time::Instant>,
}

impl Arm for TimedArm {
    fn state(&mut self) -> Result<ArmState, IiwaError> {
        self.reads.push(std::time::Instant::now());
        self.inner.state()
    }
    fn command(&mut self, target: PlanarPose) -> Result<(), IiwaError> {
        self.inner.command(target)
    }
    fn hold(&mut self) -> Result<(), IiwaError> {
        self.inner.hold()
    }
    fn stop(&mut self) -> Result<(), IiwaError> {
        self.inner.stop()
    }
}
