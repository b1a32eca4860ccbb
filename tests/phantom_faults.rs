//! Every fault ends in a safe state: faults injected into the phantom's own
//! devices (the arm, Camera 1, the prosthesis force sensor) and into the
//! policy, through decorators that fail from a given phantom time on. Each
//! test checks how the trial ended (the reason names the fault), what the
//! arm was sent after the fault (nothing but a retraction within the
//! per-step limits, then hold; or stop), and the wall-clock time from the
//! fault to the first safe-state command (at most one control period).

use nti::perception::{Perception, PerceptionConfig};
use nti::safety_layer::{Fault, HaltReason};
use nti::system::{run_autonomous_trial, ArmLeft, Devices, TrialConfig, TrialEnd, TrialLog};
use nti_core::{Force3, PlanarPose, ProsthesisSample, Stamped};
use nti_forces::{ForceError, ForceSource};
use nti_iiwa::{Arm, ArmState, IiwaError};
use nti_policy::{Observation, Policy, PolicyAction, PolicyError};
use nti_seg::{FrameSource, SegError};
use nti_sim::{
    CameraConfig, Controller, OperatorKind, Phantom, PhantomArm, PhantomCamera, PhantomConfig,
    PhantomForceSensor, ScriptedOperator, SharedPhantom,
};
use std::cell::RefCell;
use std::rc::Rc;
use std::time::Instant;

const SEED: u64 = 7;
/// Phantom time of the fault, seconds (15 control steps in).
const FAULT_AT_S: f64 = 1.5;

/// What the devices saw and were sent, with wall-clock times.
#[derive(Debug, Clone, PartialEq)]
enum Event {
    /// A decorator injected its fault (or, for a stale device, delivered
    /// nothing new once more).
    Fault,
    Command(PlanarPose),
    Hold,
    Stop,
}

type Events = Rc<RefCell<Vec<(Instant, Event)>>>;

fn record(events: &Events, e: Event) {
    events.borrow_mut().push((Instant::now(), e));
}

/// What goes wrong, and from which phantom time on.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Injected {
    ArmStateError,
    ArmStateStalled,
    ArmForceNan,
    ArmForce(f64),
    CommandError,
    CameraError,
    CameraEnded,
    PolicyError,
    PolicyNan,
    PolicyPanic,
    ForceSourceError,
    ForceSourceFrozen,
}

struct Bench {
    phantom: SharedPhantom,
    events: Events,
    faults: Vec<(Injected, f64)>,
}

impl Bench {
    fn active(&self, fault: Injected) -> bool {
        let t = self.phantom.borrow().time_s();
        self.faults
            .iter()
            .any(|&(f, from_s)| f == fault && t >= from_s - 1e-9)
    }
}

struct FaultyArm {
    inner: PhantomArm,
    bench: Rc<Bench>,
    frozen: Option<ArmState>,
}

impl Arm for FaultyArm {
    fn state(&mut self) -> Result<ArmState, IiwaError> {
        let b = &self.bench;
        if b.active(Injected::ArmStateError) {
            record(&b.events, Event::Fault);
            return Err(IiwaError::Arm("injected: FRI connection lost".into()));
        }
        let mut s = self.inner.state()?;
        if b.active(Injected::ArmStateStalled) {
            record(&b.events, Event::Fault);
            s = *self.frozen.get_or_insert(s);
        }
        if b.active(Injected::ArmForceNan) {
            record(&b.events, Event::Fault);
            s.ee_force = Force3::new(f64::NAN, 0.0, 0.0);
        }
        for &(f, from_s) in &b.faults {
            if let Injected::ArmForce(n) = f {
                if s.time_s >= from_s - 1e-9 {
                    record(&b.events, Event::Fault);
                    s.ee_force = Force3::new(n, 0.0, 0.0);
                }
            }
        }
        Ok(s)
    }
    fn command(&mut self, target: PlanarPose) -> Result<(), IiwaError> {
        if self.bench.active(Injected::CommandError) {
            record(&self.bench.events, Event::Fault);
            return Err(IiwaError::Arm("injected: command refused".into()));
        }
        record(&self.bench.events, Event::Command(target));
        self.inner.command(target)
    }
    fn hold(&mut self) -> Result<(), IiwaError> {
        record(&self.bench.events, Event::Hold);
        self.inner.hold()
    }
    fn stop(&mut self) -> Result<(), IiwaError> {
        record(&self.bench.events, Event::Stop);
        self.inner.stop()
    }
}

struct FaultyCamera {
    inner: PhantomCamera,
    bench: Rc<Bench>,
}

impl FrameSource for FaultyCamera {
    fn next_frame(&mut self) -> Result<Option<Stamped<image::RgbImage>>, SegError> {
        if self.bench.active(Injected::CameraError) {
            record(&self.bench.events, Event::Fault);
            return Err(SegError::Source("injected: camera unplugged".into()));
        }
        if self.bench.active(Injected::CameraEnded) {
            record(&self.bench.events, Event::Fault);
            return Ok(None);
        }
        self.inner.next_frame()
    }
}

struct FaultyForces {
    inner: PhantomForceSensor,
    bench: Rc<Bench>,
    last: Option<Stamped<ProsthesisSample>>,
}

impl ForceSource for FaultyForces {
    fn read_sample(&mut self) -> Result<Option<Stamped<ProsthesisSample>>, ForceError> {
        if self.bench.active(Injected::ForceSourceError) {
            record(&self.bench.events, Event::Fault);
            return Err(ForceError::Source("injected: serial line lost".into()));
        }
        if self.bench.active(Injected::ForceSourceFrozen) {
            // A stuck monitor repeating its last line: nothing new.
            record(&self.bench.events, Event::Fault);
            return Ok(self.last);
        }
        let s = self.inner.read_sample()?;
        self.last = s.or(self.last);
        Ok(s)
    }
}

/// The experienced scripted operator as the policy (it reads the phantom,
/// so the tests need no checkpoint).
struct OperatorPolicy {
    bench: Rc<Bench>,
    operator: ScriptedOperator,
}

impl Policy for OperatorPolicy {
    fn reset(&mut self) {}
    fn act(&mut self, observation: &Observation) -> Result<PolicyAction, PolicyError> {
        assert_eq!(observation.state.len(), 6);
        if self.bench.active(Injected::PolicyError) {
            record(&self.bench.events, Event::Fault);
            return Err(PolicyError::Config("injected: inference failed".into()));
        }
        if self.bench.active(Injected::PolicyPanic) {
            record(&self.bench.events, Event::Fault);
            // Unwinds as a panic does, without the panic hook (whose
            // backtrace, under RUST_BACKTRACE, takes longer than a period).
            std::panic::resume_unwind(Box::new("injected: a bug in the model"));
        }
        let nan = self.bench.active(Injected::PolicyNan);
        if nan {
            record(&self.bench.events, Event::Fault);
        }
        let inc = self.operator.act(&self.bench.phantom.borrow());
        let mut action: Vec<f32> = inc.to_array().iter().map(|&v| v as f32).collect();
        if nan {
            action[1] = f32::NAN;
        }
        Ok(PolicyAction {
            action,
            confidence: 0.5,
        })
    }
}

struct Outcome {
    log: TrialLog,
    events: Vec<(Instant, Event)>,
    phantom: SharedPhantom,
    config: TrialConfig,
}

/// A trial on the phantom of [`SEED`] with `faults` injected; only the
/// injected faults can halt it (no tube or confidence patience).
fn trial(faults: &[(Injected, f64)]) -> Outcome {
    let phantom = nti_sim::share(Phantom::new(PhantomConfig::default(), SEED).unwrap());
    let bench = Rc::new(Bench {
        phantom: phantom.clone(),
        events: Rc::new(RefCell::new(Vec::new())),
        faults: faults.to_vec(),
    });
    let mut arm = FaultyArm {
        inner: PhantomArm::new(phantom.clone()),
        bench: bench.clone(),
        frozen: None,
    };
    let mut camera = FaultyCamera {
        inner: PhantomCamera::new(phantom.clone(), CameraConfig::default()),
        bench: bench.clone(),
    };
    let mut forces = FaultyForces {
        inner: PhantomForceSensor::new(phantom.clone()),
        bench: bench.clone(),
        last: None,
    };
    let mut policy = OperatorPolicy {
        bench: bench.clone(),
        operator: ScriptedOperator::new(OperatorKind::Experienced, SEED),
    };
    let mut config = TrialConfig {
        max_steps: 60,
        ..Default::default()
    };
    config.safety.lost_tube_patience_steps = 1000;
    config.safety.min_confidence = 0.0;
    let perception = Perception::new(PerceptionConfig::default());
    let judge_phantom = phantom.clone();
    let mut judge = move || {
        nti_sim::termination(&judge_phantom.borrow()).map(|r| r.map_err(|m| format!("{m:?}")))
    };
    let devices = Devices {
        arm: &mut arm,
        camera: &mut camera,
        forces: &mut forces,
    };
    let log = run_autonomous_trial(
        devices,
        &mut policy,
        &perception,
        &config,
        &mut judge,
        &mut |_, _, _| {},
    )
    .expect("a valid configuration never gives Err");
    let events = bench.events.borrow().clone();
    Outcome {
        log,
        events,
        phantom,
        config,
    }
}

impl Outcome {
    fn first_fault(&self) -> usize {
        self.events
            .iter()
            .position(|(_, e)| *e == Event::Fault)
            .expect("the fault was injected")
    }

    /// Index of the first safe-state command (the first stop or hold, or
    /// the first retraction step: every command after the forward ones),
    /// and the wall-clock time to it from the last fault event before it
    /// (for a stale device the staleness is known at its last read).
    fn fault_to_safe_command(&self) -> (usize, f64) {
        let commands = self.commands_after(0).len();
        let forward = commands - self.log.retract_steps;
        let mut sent = 0;
        let safe = self
            .events
            .iter()
            .position(|(_, e)| match e {
                Event::Command(_) => {
                    sent += 1;
                    sent > forward
                }
                Event::Hold | Event::Stop => true,
                Event::Fault => false,
            })
            .expect("a safe-state command after the fault");
        let fault_at = self.events[..safe]
            .iter()
            .rev()
            .find(|(_, e)| *e == Event::Fault)
            .expect("the fault came first")
            .0;
        (safe, (self.events[safe].0 - fault_at).as_secs_f64())
    }

    fn commands_after(&self, i: usize) -> Vec<PlanarPose> {
        self.events[i..]
            .iter()
            .filter_map(|(_, e)| match e {
                Event::Command(p) => Some(*p),
                _ => None,
            })
            .collect()
    }

    fn last_commanded_before(&self, i: usize) -> PlanarPose {
        self.events[..i]
            .iter()
            .rev()
            .find_map(|(_, e)| match e {
                Event::Command(p) => Some(*p),
                _ => None,
            })
            .expect("the arm moved before the fault")
    }

    /// The halt reached the arm within one control period, as the loop
    /// itself measured it too.
    fn assert_fast(&self) -> usize {
        let (safe, wall_s) = self.fault_to_safe_command();
        let period = self.config.control_period_s;
        eprintln!("fault to safe command: {:.3} ms", wall_s * 1e3);
        assert!(wall_s <= period, "fault to safe command took {wall_s} s");
        let own = self.log.halt_to_command_s.expect("a halt");
        assert!(own <= period, "the loop measured {own} s");
        safe
    }

    /// Stopped in place: nothing but the stop after the fault, the phantom
    /// refuses motion.
    fn assert_stopped_in_place(&self) {
        let safe = self.assert_fast();
        assert_eq!(
            self.events[safe].1,
            Event::Stop,
            "{:?}",
            &self.events[safe..]
        );
        assert!(self.commands_after(safe).is_empty());
        assert_eq!(self.log.arm_left, Some(ArmLeft::Stopped));
        assert_eq!(self.log.retract_steps, 0);
        assert!(self.phantom.borrow().is_stopped());
    }

    /// Retracted along the way in, each step within the per-step limits,
    /// then held.
    fn assert_retracted_and_held(&self) {
        let safe = self.assert_fast();
        let at_fault = self.last_commanded_before(safe);
        let back = self.commands_after(safe);
        assert_eq!(back.len(), self.log.retract_steps);
        assert!(!back.is_empty(), "no retraction");
        assert_eq!(self.log.retract_aborted, None);
        assert_eq!(self.log.arm_left, Some(ArmLeft::Held));
        assert_eq!(self.events.last().unwrap().1, Event::Hold);
        let limits = self.config.limits;
        let mut previous = at_fault;
        for p in &back {
            let step = previous.increment_to(p);
            assert!(
                step.dx_m.abs() <= limits.max_translation_m + 1e-9
                    && step.dz_m.abs() <= limits.max_translation_m + 1e-9
                    && step.dtheta_rad.abs() <= limits.max_rotation_rad + 1e-9,
                "retraction step {step:?} beyond the limits"
            );
            previous = *p;
        }
        // Back out towards where the trial started, by at most the
        // configured distance.
        let start = self.commands_after(0)[0];
        let dist = |a: &PlanarPose, b: &PlanarPose| (a.x_m - b.x_m).hypot(a.z_m - b.z_m);
        let end = back.last().unwrap();
        assert!(dist(end, &start) < dist(&at_fault, &start));
        assert!(dist(end, &at_fault) <= self.config.safety.retract_distance_m + 1e-6);
        assert!(!self.phantom.borrow().is_stopped());
    }

    fn halted_for(&self) -> &HaltReason {
        match &self.log.end {
            TrialEnd::Halted(r) => r,
            other => panic!("expected a halt, the trial ended {other}"),
        }
    }
}

#[test]
fn without_faults_the_bench_runs_until_the_judge_or_the_step_limit() {
    let o = trial(&[]);
    assert!(
        matches!(
            o.log.end,
            TrialEnd::StepLimit | TrialEnd::Success | TrialEnd::Failure(_)
        ),
        "{}",
        o.log.end
    );
    assert_eq!(o.log.arm_left, None);
    assert!(o.events.iter().all(|(_, e)| matches!(e, Event::Command(_))));
}

#[test]
fn fri_connection_loss_stops_the_arm_in_place() {
    let o = trial(&[(Injected::ArmStateError, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::Fault(Fault::ArmState(e)) if e.contains("FRI connection lost")),
        "{}",
        o.log.end
    );
    assert_eq!(
        o.log.end.to_string(),
        "halted by the safety layer: arm state fault: arm: injected: FRI connection lost"
    );
    o.assert_stopped_in_place();
}

#[test]
fn a_stalled_robot_link_stops_the_arm_in_place() {
    let o = trial(&[(Injected::ArmStateStalled, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::StalledLink { .. }),
        "{}",
        o.log.end
    );
    o.assert_stopped_in_place();
}

#[test]
fn a_non_finite_end_effector_force_stops_the_arm_in_place() {
    let o = trial(&[(Injected::ArmForceNan, FAULT_AT_S)]);
    assert_eq!(o.halted_for(), &HaltReason::EeForceFault);
    o.assert_stopped_in_place();
}

#[test]
fn a_refused_command_stops_the_arm_in_place() {
    let o = trial(&[(Injected::CommandError, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::Fault(Fault::Command(e)) if e.contains("command refused")),
        "{}",
        o.log.end
    );
    o.assert_stopped_in_place();
}

#[test]
fn a_camera_error_retracts_and_holds() {
    let o = trial(&[(Injected::CameraError, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::Fault(Fault::Camera(e)) if e.contains("unplugged")),
        "{}",
        o.log.end
    );
    o.assert_retracted_and_held();
}

#[test]
fn a_camera_that_stops_delivering_retracts_and_holds() {
    let o = trial(&[(Injected::CameraEnded, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::Fault(Fault::Camera(e)) if e.contains("stopped delivering")),
        "{}",
        o.log.end
    );
    o.assert_retracted_and_held();
}

#[test]
fn a_policy_error_retracts_and_holds() {
    let o = trial(&[(Injected::PolicyError, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::Fault(Fault::Policy(e)) if e.contains("inference failed")),
        "{}",
        o.log.end
    );
    o.assert_retracted_and_held();
}

#[test]
fn a_non_finite_policy_action_is_never_sent_and_retracts() {
    let o = trial(&[(Injected::PolicyNan, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::Fault(Fault::Policy(e)) if e.contains("non-finite")),
        "{}",
        o.log.end
    );
    o.assert_retracted_and_held();
    // Every pose sent is finite.
    assert!(o
        .events
        .iter()
        .all(|(_, e)| !matches!(e, Event::Command(p) if !p.is_finite())));
}

#[test]
fn a_panic_in_the_policy_retracts_and_holds() {
    let o = trial(&[(Injected::PolicyPanic, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::Fault(Fault::Policy(e)) if e.contains("panicked: injected")),
        "{}",
        o.log.end
    );
    o.assert_retracted_and_held();
}

#[test]
fn a_force_source_error_retracts_and_holds() {
    let o = trial(&[(Injected::ForceSourceError, FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::Fault(Fault::ForceSource(e)) if e.contains("serial line lost")),
        "{}",
        o.log.end
    );
    o.assert_retracted_and_held();
}

#[test]
fn stale_prosthesis_forces_retract_and_hold() {
    let o = trial(&[(Injected::ForceSourceFrozen, FAULT_AT_S)]);
    let limit = o.config.safety.max_prosthesis_age_s.unwrap();
    assert!(
        matches!(o.halted_for(), HaltReason::StaleProsthesis { age_s, limit_s } if *age_s > limit && *limit_s == limit),
        "{}",
        o.log.end
    );
    // Halted at the first step whose newest sample was older than allowed.
    let period = o.config.control_period_s;
    let commands_after_freeze = o.commands_after(o.first_fault()).len() - o.log.retract_steps;
    assert!(
        commands_after_freeze as f64 <= (limit / period).ceil() + 1.0,
        "{commands_after_freeze} commands after the force source froze"
    );
    // The way out is checked on the arm's own state and force.
    o.assert_retracted_and_held();
}

#[test]
fn losing_the_arm_during_a_retraction_stops_it_where_it_is() {
    // The camera fails first; the FRI link is lost while retracting.
    let o = trial(&[
        (Injected::CameraError, FAULT_AT_S),
        (Injected::ArmStateError, FAULT_AT_S + 0.25),
    ]);
    assert!(matches!(
        o.halted_for(),
        HaltReason::Fault(Fault::Camera(_))
    ));
    assert!(
        matches!(
            &o.log.retract_aborted,
            Some(HaltReason::Fault(Fault::ArmState(_)))
        ),
        "{:?}",
        o.log.retract_aborted
    );
    assert!(o.log.retract_steps >= 1);
    assert_eq!(o.log.arm_left, Some(ArmLeft::Stopped));
    assert_eq!(o.events.last().unwrap().1, Event::Stop);
    assert!(o.phantom.borrow().is_stopped());
}

#[test]
fn a_force_that_a_retraction_would_raise_further_stops_the_arm_instead() {
    // 13 N at the end effector: above the 8 N halt and above the 12 N the
    // way out may reach, so the first retraction check refuses to move.
    let o = trial(&[(Injected::ArmForce(13.0), FAULT_AT_S)]);
    assert!(
        matches!(o.halted_for(), HaltReason::EeForce { force_n, .. } if *force_n == 13.0),
        "{}",
        o.log.end
    );
    assert!(
        matches!(o.log.retract_aborted, Some(HaltReason::EeForce { limit_n, .. }) if limit_n == 12.0),
        "{:?}",
        o.log.retract_aborted
    );
    o.assert_stopped_in_place();
}

#[test]
fn a_force_between_the_halt_and_the_retraction_limit_retracts() {
    let o = trial(&[(Injected::ArmForce(9.0), FAULT_AT_S)]);
    assert!(matches!(o.halted_for(), HaltReason::EeForce { .. }));
    o.assert_retracted_and_held();
}
