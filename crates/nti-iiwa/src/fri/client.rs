//! The FRI client: a dedicated real-time thread answers every monitoring
//! message; [`FriArm`] is the caller's handle and implements [`Arm`].

use super::messages::*;
use super::version::FriVersion;
use crate::arm::{Arm, ArmState};
use crate::guard::{CommandGuard, GuardConfig, GuardOutput};
use crate::kinematics::{project_planar, Lbr};
use crate::IiwaError;
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use nti_core::{Force3, PlanarPose};
use prost::Message;
use serde::{Deserialize, Serialize};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Settings of the FRI client.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FriConfig {
    /// The robot controller's address; datagrams from anywhere else are
    /// dropped (and counted as foreign).
    pub robot_addr: SocketAddr,
    /// Ignore [`FriConfig::robot_addr`] and take the sender of the first
    /// valid monitoring message as the robot (for a client run against an
    /// unknown robot-side peer); everything else is then foreign.
    pub learn_robot_addr: bool,
    /// Local address to listen on (KUKA's default port is 30200).
    pub bind_addr: SocketAddr,
    /// The controller's FRI version (messages and framing); `None` takes
    /// the version of the first monitoring datagram
    /// ([`FriVersion::detect`]) and keeps it for the connection.
    pub version: Option<FriVersion>,
    /// Use the controller's `measuredCartesianPose` (FRI 2.x) as the pose of
    /// [`ArmState`]; `false`, or a version without it, computes the pose
    /// from the measured joints with [`FriConfig::lbr`]. The controller's
    /// pose is of *its* configured tool: it must be nti's TCP
    /// ([`Telemetry::pose_disagreement_max_mm`] shows any difference).
    pub use_measured_cartesian_pose: bool,
    /// Arm kinematics (for the pose when the message has none, and forces).
    pub lbr: Lbr,
    /// The command guard every target passes. Its
    /// [`GuardConfig::cycle_s`] is this side's command period, the time
    /// between two replies (the robot's send period × receive multiplier):
    /// the guard steps with it, and a monitoring message announcing another
    /// period is a fault that stops commanding.
    pub guard: GuardConfig,
    /// Damping λ of the force estimate from external torques.
    pub force_damping: f64,
    /// Latency samples kept for the percentiles.
    pub latency_window: usize,
    /// Run the real-time thread under `SCHED_FIFO` with this priority
    /// (Linux, needs `CAP_SYS_NICE`); `None` keeps the default scheduler.
    /// [`Telemetry::realtime`] says whether it took effect.
    pub realtime_priority: Option<i32>,
}

impl FriConfig {
    /// Defaults for a robot at `robot_addr`, listening on `0.0.0.0:30200`.
    pub fn new(robot_addr: SocketAddr) -> Self {
        Self {
            robot_addr,
            learn_robot_addr: false,
            bind_addr: SocketAddr::from(([0, 0, 0, 0], 30200)),
            version: None,
            use_measured_cartesian_pose: true,
            lbr: Lbr::iiwa7(),
            guard: GuardConfig::default(),
            force_damping: 0.01,
            latency_window: 1 << 16,
            realtime_priority: None,
        }
    }
}

/// Counters and timing of the client, as seen from the client.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Telemetry {
    /// Datagrams received from any address.
    pub datagrams_received: u64,
    /// Valid monitoring messages received.
    pub monitoring_received: u64,
    /// Command messages sent.
    pub replies_sent: u64,
    /// Monitoring messages never seen (gaps in the robot's sequence counter).
    pub missed: u64,
    /// Monitoring messages dropped as duplicates or older than one already
    /// handled (up to [`STALE_WINDOW`] behind); they are not answered and
    /// never step the guard.
    pub stale: u64,
    /// Datagrams that failed framing or protobuf decoding.
    pub malformed: u64,
    /// Messages with a wrong message identifier.
    pub wrong_id: u64,
    /// Datagrams from an address other than the robot's (dropped).
    pub foreign: u64,
    /// Handling time (receipt to reply sent), microseconds: median over the
    /// last [`FriConfig::latency_window`] replies.
    pub latency_p50_us: f64,
    /// 99th percentile of the handling time, microseconds.
    pub latency_p99_us: f64,
    /// Largest handling time since the start, microseconds.
    pub latency_max_us: f64,
    /// Mean |inter-arrival time − send period|, microseconds.
    pub jitter_mean_us: f64,
    /// Largest |inter-arrival time − send period|, microseconds.
    pub jitter_max_us: f64,
    /// Last connection quality the robot reported.
    pub quality: Option<ConnectionQuality>,
    /// Last session state the robot reported.
    pub session_state: Option<SessionState>,
    /// Valid monitoring messages per session state (IDLE first).
    pub messages_per_state: [u64; 5],
    /// Whether the real-time thread runs under `SCHED_FIFO`.
    pub realtime: bool,
    /// The FRI version spoken (configured or detected).
    pub fri_version: Option<FriVersion>,
    /// Last safety state the robot reported.
    pub safety_state: Option<SafetyState>,
    /// Monitoring messages that raised a fault (period mismatch, safety
    /// stop, unsupported command mode); see [`FriArm::fault`].
    pub faults: u64,
    /// Largest distance between the controller's `measuredCartesianPose`
    /// and nti's kinematics at the measured joints, millimetres (0 when the
    /// version sends no pose).
    pub pose_disagreement_max_mm: f64,
}

/// How far behind the newest sequence counter a monitoring message counts
/// as stale (a duplicate or reordered datagram); one further behind is
/// taken as a restarted robot counter.
pub const STALE_WINDOW: u32 = 64;

/// The latest measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Snapshot {
    time_s: f64,
    joints: [f64; 7],
    external_torque: Option<[f64; 7]>,
    pose_from_message: Option<PlanarPose>,
    commanded: Option<GuardOutput>,
}

#[derive(Debug)]
struct Shared {
    pending_target: Option<PlanarPose>,
    hold_request: bool,
    stop_request: bool,
    stopped: bool,
    snapshot: Option<Snapshot>,
    telemetry: Telemetry,
    latencies_us: Vec<f32>,
    latency_next: usize,
    jitter_sum_us: f64,
    jitter_n: u64,
    period_us: f64,
    error: Option<String>,
    fault: Option<String>,
    robot_addr: Option<SocketAddr>,
}

impl Shared {
    fn new(window: usize) -> Self {
        Self {
            pending_target: None,
            hold_request: false,
            stop_request: false,
            stopped: false,
            snapshot: None,
            telemetry: Telemetry::default(),
            latencies_us: Vec::with_capacity(window),
            latency_next: 0,
            jitter_sum_us: 0.0,
            jitter_n: 0,
            period_us: 1000.0,
            error: None,
            fault: None,
            robot_addr: None,
        }
    }

    /// Latches a fault: stops commanding until [`FriArm::restart`].
    fn raise(&mut self, reason: String) {
        self.telemetry.faults += 1;
        self.pending_target = None;
        self.stopped = true;
        if self.fault.is_none() {
            self.fault = Some(reason);
        }
    }
}

fn lock(m: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panicking holder leaves plain data behind; keep using it.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// The caller's handle on an FRI connection: state, targets, telemetry.
/// Dropping it stops the real-time thread.
#[derive(Debug)]
pub struct FriArm {
    cfg: FriConfig,
    local_addr: SocketAddr,
    shared: Arc<Mutex<Shared>>,
    shutdown: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl FriArm {
    /// Binds the socket and starts the real-time thread.
    pub fn start(cfg: FriConfig) -> Result<Self, IiwaError> {
        if !(cfg.force_damping.is_finite() && cfg.force_damping >= 0.0) {
            return Err(IiwaError::Config(format!(
                "force damping must be finite and >= 0, got {}",
                cfg.force_damping
            )));
        }
        // A guard that cannot be built would leave the client holding without saying why.
        cfg.guard.validate()?;
        let socket = UdpSocket::bind(cfg.bind_addr)?;
        socket.set_read_timeout(Some(Duration::from_millis(20)))?;
        let local_addr = socket.local_addr()?;
        let window = cfg.latency_window.max(16);
        let shared = Arc::new(Mutex::new(Shared::new(window)));
        let shutdown = Arc::new(AtomicBool::new(false));
        let mut rt = RtLoop::new(cfg, socket, shared.clone(), shutdown.clone(), window);
        let thread = std::thread::Builder::new()
            .name("nti-fri-rt".into())
            .spawn(move || rt.run())?;
        Ok(Self {
            cfg,
            local_addr,
            shared,
            shutdown,
            thread: Some(thread),
        })
    }

    /// The address the client listens on (give it to the robot or emulator).
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// The configuration.
    pub fn config(&self) -> &FriConfig {
        &self.cfg
    }

    /// Counters, latency percentiles and the robot's reported quality.
    pub fn telemetry(&self) -> Telemetry {
        let s = lock(&self.shared);
        let mut t = s.telemetry;
        let mut lat = s.latencies_us.clone();
        let (jsum, jn) = (s.jitter_sum_us, s.jitter_n);
        drop(s);
        if jn > 0 {
            t.jitter_mean_us = jsum / jn as f64;
        }
        if !lat.is_empty() {
            lat.sort_by(f32::total_cmp);
            let pct = |p: f64| lat[((lat.len() - 1) as f64 * p).round() as usize] as f64;
            t.latency_p50_us = pct(0.5);
            t.latency_p99_us = pct(0.99);
        }
        t
    }

    /// The last session state the robot reported.
    pub fn session_state(&self) -> Option<SessionState> {
        lock(&self.shared).telemetry.session_state
    }

    /// Waits until the robot reports `state`, up to `timeout`.
    pub fn wait_for_state(&self, state: SessionState, timeout: Duration) -> Result<(), IiwaError> {
        let t0 = Instant::now();
        loop {
            let now = self.session_state();
            if now == Some(state) {
                return Ok(());
            }
            if t0.elapsed() > timeout {
                return Err(IiwaError::Session(format!(
                    "still {now:?} after {timeout:?}, waiting for {state:?}"
                )));
            }
            std::thread::sleep(Duration::from_millis(1));
        }
    }

    /// Accept targets again after [`Arm::stop`] or a fault (a fault that
    /// persists is raised again by the next monitoring message).
    pub fn restart(&mut self) {
        let mut s = lock(&self.shared);
        s.stopped = false;
        s.stop_request = false;
        s.fault = None;
    }

    /// The robot's address: [`FriConfig::robot_addr`], or with
    /// [`FriConfig::learn_robot_addr`] the first valid sender (`None`
    /// before it).
    pub fn robot_addr(&self) -> Option<SocketAddr> {
        if self.cfg.learn_robot_addr {
            lock(&self.shared).robot_addr
        } else {
            Some(self.cfg.robot_addr)
        }
    }

    /// The fault that stopped commanding, if any: the robot announced a
    /// command period other than [`GuardConfig::cycle_s`], reported a
    /// safety stop, or expects a command mode other than joint positions.
    /// While a fault is latched the client holds (the guard decelerates to
    /// its setpoint and stays there) and [`Arm::command`] is refused.
    pub fn fault(&self) -> Option<String> {
        lock(&self.shared).fault.clone()
    }

    /// Stops the real-time thread (also done on drop).
    pub fn shutdown(&mut self) {
        self.shutdown.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for FriArm {
    fn drop(&mut self) {
        self.shutdown();
    }
}

impl Arm for FriArm {
    fn state(&mut self) -> Result<ArmState, IiwaError> {
        let s = lock(&self.shared);
        if let Some(e) = &s.error {
            return Err(IiwaError::Session(format!("real-time thread failed: {e}")));
        }
        let snap = s
            .snapshot
            .ok_or_else(|| IiwaError::Session("no monitoring message received yet".into()))?;
        drop(s);
        let lbr = &self.cfg.lbr;
        let pose = snap
            .pose_from_message
            .unwrap_or_else(|| lbr.fk_planar(&snap.joints));
        let ee_force = match snap.external_torque {
            Some(tau) => {
                lbr.tcp_force_from_external_torque(&snap.joints, &tau, self.cfg.force_damping)?
            }
            None => Force3::ZERO,
        };
        Ok(ArmState {
            time_s: snap.time_s,
            pose,
            commanded_pose: snap.commanded.map(|c| c.pose).unwrap_or(pose),
            joint_positions_rad: Some(snap.joints),
            ee_force,
        })
    }

    /// Hands `target` to the real-time thread's guard. Refused while the
    /// session is not commanding.
    fn command(&mut self, target: PlanarPose) -> Result<(), IiwaError> {
        if !target.is_finite() {
            return Err(IiwaError::NotFinite {
                what: "planar target",
            });
        }
        let mut s = lock(&self.shared);
        if let Some(f) = &s.fault {
            return Err(IiwaError::Session(format!("FRI fault: {f}")));
        }
        if s.stopped || s.stop_request {
            return Err(IiwaError::Stopped);
        }
        match s.telemetry.session_state {
            Some(SessionState::CommandingWait | SessionState::CommandingActive) => {
                s.pending_target = Some(target);
                Ok(())
            }
            other => Err(IiwaError::Session(format!(
                "cannot command in session state {other:?}"
            ))),
        }
    }

    fn hold(&mut self) -> Result<(), IiwaError> {
        let mut s = lock(&self.shared);
        s.pending_target = None;
        s.hold_request = true;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), IiwaError> {
        let mut s = lock(&self.shared);
        s.pending_target = None;
        s.stop_request = true;
        Ok(())
    }
}

/// The real-time side. Public so that benchmarks can time one packet.
#[derive(Debug)]
pub struct PacketHandler {
    cfg: FriConfig,
    version: Option<FriVersion>,
    guard: Option<CommandGuard>,
    sequence: u32,
    last_robot_seq: Option<u32>,
    multiplier_count: u32,
    last_state: SessionState,
    payload: Vec<u8>,
    out: Vec<u8>,
    t0: Instant,
    scratch: Option<Box<Shared>>,
}

/// What [`PacketHandler::handle`] made of one datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Handled {
    /// A reply is in [`PacketHandler::reply`].
    Reply,
    /// A valid monitoring message that needs no reply (receive multiplier).
    NoReply,
    /// Undecodable.
    Malformed,
    /// Decoded, but not a monitoring message.
    WrongId,
    /// A duplicate or reordered monitoring message: dropped unanswered.
    Stale,
}

impl PacketHandler {
    /// A handler with `cfg`'s version, kinematics and guard.
    pub fn new(cfg: FriConfig) -> Self {
        Self {
            version: cfg.version,
            cfg,
            guard: None,
            sequence: 0,
            last_robot_seq: None,
            multiplier_count: 0,
            last_state: SessionState::Idle,
            payload: Vec::with_capacity(2048),
            out: Vec::with_capacity(2048),
            t0: Instant::now(),
            scratch: None,
        }
    }

    /// The framed reply of the last [`Handled::Reply`].
    pub fn reply(&self) -> &[u8] {
        &self.out
    }

    /// The FRI version spoken: configured, or detected from the first
    /// monitoring datagram; `None` before that.
    pub fn version(&self) -> Option<FriVersion> {
        self.version
    }

    /// The fault latched by [`PacketHandler::handle`], if any.
    pub fn fault(&self) -> Option<&str> {
        self.scratch.as_ref().and_then(|s| s.fault.as_deref())
    }

    /// The telemetry [`PacketHandler::handle`] has gathered.
    pub fn telemetry(&self) -> Telemetry {
        self.scratch
            .as_ref()
            .map(|s| s.telemetry)
            .unwrap_or_default()
    }

    /// Offers a planar target to [`PacketHandler::handle`] (as
    /// [`Arm::command`] does; refused silently while faulted or stopped).
    pub fn set_target(&mut self, target: PlanarPose) {
        let s = self
            .scratch
            .get_or_insert_with(|| Box::new(Shared::new(16)));
        if s.fault.is_none() && !s.stopped {
            s.pending_target = Some(target);
        }
    }

    /// The joints of the last reply's command data, if it had any.
    pub fn commanded_joints(&self) -> Option<[f64; 7]> {
        self.scratch
            .as_ref()
            .and_then(|s| s.snapshot)
            .and_then(|s| s.commanded)
            .map(|c| c.joints_rad)
    }

    /// Decodes one datagram, updates `shared`, and builds the reply.
    fn handle_with(&mut self, datagram: &[u8], shared: &mut Shared) -> Handled {
        let version = match self.version {
            Some(v) => v,
            None => match FriVersion::detect(datagram) {
                Some(v) => {
                    self.version = Some(v);
                    v
                }
                None => return Handled::Malformed,
            },
        };
        shared.telemetry.fri_version = Some(version);
        let payload = match version.framing().decode(datagram) {
            Ok(p) => p,
            Err(_) => return Handled::Malformed,
        };
        let msg = match FriMonitoringMessage::decode(payload) {
            Ok(m) => m,
            Err(_) => return Handled::Malformed,
        };
        if msg.header.message_identifier != MONITOR_MESSAGE_ID {
            return Handled::WrongId;
        }
        let seq = msg.header.sequence_counter;
        if let Some(last) = self.last_robot_seq {
            if last.wrapping_sub(seq) <= STALE_WINDOW {
                shared.telemetry.stale += 1;
                return Handled::Stale;
            }
        }
        let Some(joints) = msg
            .monitor_data
            .as_ref()
            .and_then(|m| joints7(&m.measured_joint_position))
        else {
            return Handled::Malformed;
        };
        let conn = msg.connection_info.as_ref();
        let state = conn
            .and_then(|c| SessionState::try_from(c.session_state).ok())
            .unwrap_or(SessionState::Idle);
        let quality = conn.and_then(|c| ConnectionQuality::try_from(c.quality).ok());
        let multiplier = conn.and_then(|c| c.receive_multiplier).unwrap_or(1);
        let cycle_s = self.cfg.guard.cycle_s;
        // The robot's announced period only feeds the jitter figure and the
        // consistency check; the guard steps with this side's cycle.
        match conn.and_then(|c| c.send_period) {
            Some(ms) => {
                let announced_s = ms as f64 * 1e-3 * multiplier as f64;
                if multiplier == 0 || (announced_s - cycle_s).abs() > 1e-6 {
                    shared.raise(format!(
                        "robot announces send period {ms} ms x receive multiplier \
                         {multiplier}, this side is configured for {:.3} ms between commands",
                        cycle_s * 1e3
                    ));
                }
                if ms > 0 {
                    shared.period_us = ms as f64 * 1e3;
                }
            }
            None => shared.period_us = cycle_s * 1e6 / multiplier.max(1) as f64,
        }
        let multiplier = multiplier.max(1);
        let safety = msg
            .robot_info
            .as_ref()
            .and_then(|r| r.safety_state)
            .map(|v| SafetyState::try_from(v).unwrap_or(SafetyState::SafetyStop0));
        if let Some(sst) = safety.filter(|s| *s != SafetyState::NormalOperation) {
            shared.raise(format!("robot reports safety state {sst:?}"));
        }
        let t = &mut shared.telemetry;
        t.safety_state = safety;
        if let Some(last) = self.last_robot_seq {
            let gap = seq.wrapping_sub(last);
            if gap > 1 && gap < u32::MAX / 2 {
                t.missed += (gap - 1) as u64;
            }
        }
        self.last_robot_seq = Some(seq);
        t.monitoring_received += 1;
        t.messages_per_state[state as usize] += 1;
        t.session_state = Some(state);
        t.quality = quality;
        let now_s = self.t0.elapsed().as_secs_f64();
        let monitor = msg.monitor_data.as_ref();
        let external_torque = monitor.and_then(|m| joints7(&m.external_torque));
        let measured_pose = if version.has_measured_cartesian_pose() {
            monitor
                .and_then(|m| m.measured_cartesian_pose.as_ref())
                .and_then(pose_of)
        } else {
            None
        };
        if let Some(iso) = &measured_pose {
            let fk = self.cfg.lbr.fk(&joints);
            let d_mm = (fk.translation.vector - iso.translation.vector).norm() * 1e3;
            if d_mm > t.pose_disagreement_max_mm {
                t.pose_disagreement_max_mm = d_mm;
            }
        }
        let pose_from_message = measured_pose
            .filter(|_| self.cfg.use_measured_cartesian_pose)
            .map(|iso| project_planar(&iso));

        self.multiplier_count += 1;
        let replying = self.multiplier_count >= multiplier;
        if replying {
            self.multiplier_count = 0;
        }

        // Commanding: sync the guard when commanding starts, then stream it.
        let commanding = matches!(
            state,
            SessionState::CommandingWait | SessionState::CommandingActive
        );
        let mut commanded = None;
        if commanding {
            let ipo_data = msg.ipo_data.as_ref();
            let ipo = ipo_data
                .and_then(|i| joints7(&i.joint_position))
                .unwrap_or(joints);
            let mode = ipo_data.and_then(|i| i.client_command_mode);
            if let Some(m) = mode.filter(|m| *m != ClientCommandMode::JointPosition as i32) {
                let name = ClientCommandMode::try_from(m)
                    .map(|m| format!("{m:?}"))
                    .unwrap_or_else(|_| format!("unknown ({m})"));
                shared.raise(format!(
                    "robot application expects client command mode {name}; \
                     nti commands joint positions only"
                ));
            }
            let entering = !matches!(
                self.last_state,
                SessionState::CommandingWait | SessionState::CommandingActive
            );
            if entering || self.guard.is_none() {
                // The configuration was validated at start, so this fails only for the
                // robot's pose (out of the plane the guard works in): then hold, below.
                self.guard = CommandGuard::new(self.cfg.lbr, self.cfg.guard, ipo, now_s).ok();
            }
            let hold = GuardOutput {
                joints_rad: ipo,
                pose: self.cfg.lbr.fk_planar(&ipo),
                flags: Default::default(),
            };
            match self.guard.as_mut() {
                Some(g) => {
                    if shared.stop_request {
                        shared.stop_request = false;
                        shared.stopped = true;
                    }
                    if shared.stopped && !g.is_stopped() {
                        g.stop();
                    }
                    if !shared.stopped && g.is_stopped() {
                        g.restart(now_s); // FriArm::restart
                    }
                    if shared.hold_request {
                        g.hold();
                        shared.hold_request = false;
                    }
                    if state == SessionState::CommandingActive {
                        if let Some(target) = shared.pending_target.take() {
                            // A refused target (NaN, stopped) is simply not used.
                            let _ = g.set_target(target, now_s);
                        }
                        commanded = Some(if replying {
                            g.step(now_s, cycle_s)
                        } else {
                            g.last_output()
                        });
                    } else {
                        // Waiting: echo the interpolator to synchronise.
                        commanded = Some(hold);
                    }
                }
                // No guard (the robot is not in the plane the guard works
                // in): never move, keep the interpolator where it is.
                None => commanded = Some(hold),
            }
        } else {
            self.guard = None;
        }
        self.last_state = state;
        shared.snapshot = Some(Snapshot {
            time_s: now_s,
            joints,
            external_torque,
            pose_from_message,
            commanded,
        });

        if !replying {
            return Handled::NoReply;
        }
        self.sequence = self.sequence.wrapping_add(1);
        let reply = FriCommandMessage {
            header: MessageHeader {
                message_identifier: COMMAND_MESSAGE_ID,
                sequence_counter: self.sequence,
                reflected_sequence_counter: seq,
            },
            command_data: commanded.map(|c| MessageCommandData {
                joint_position: Some(joint_values(&c.joints_rad)),
                ..Default::default()
            }),
            end_of_message_data: None,
        };
        self.payload.clear();
        if reply.encode(&mut self.payload).is_err() {
            return Handled::Malformed;
        }
        version.framing().encode_into(&self.payload, &mut self.out);
        Handled::Reply
    }

    /// Handles one datagram without a connection (for benchmarks, tests and
    /// fuzzing): returns what it made of it; the reply is in
    /// [`PacketHandler::reply`], faults in [`PacketHandler::fault`].
    pub fn handle(&mut self, datagram: &[u8]) -> Handled {
        let mut scratch = self
            .scratch
            .take()
            .unwrap_or_else(|| Box::new(Shared::new(16)));
        let h = self.handle_with(datagram, &mut scratch);
        match h {
            Handled::Malformed => scratch.telemetry.malformed += 1,
            Handled::WrongId => scratch.telemetry.wrong_id += 1,
            Handled::Reply => scratch.telemetry.replies_sent += 1,
            Handled::NoReply | Handled::Stale => {}
        }
        self.scratch = Some(scratch);
        h
    }
}

/// The pose of an FRI 2.x quaternion transformation (millimetres, w x y z),
/// if it is well formed.
fn pose_of(p: &QuaternionTransformation) -> Option<Isometry3<f64>> {
    let e = &p.element;
    if e.len() != 7 || e.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let q = Quaternion::new(e[3], e[4], e[5], e[6]);
    if (q.norm() - 1.0).abs() > 1e-3 {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(e[0] * 1e-3, e[1] * 1e-3, e[2] * 1e-3),
        UnitQuaternion::from_quaternion(q),
    ))
}

struct RtLoop {
    socket: UdpSocket,
    shared: Arc<Mutex<Shared>>,
    shutdown: Arc<AtomicBool>,
    handler: PacketHandler,
    robot_addr: Option<SocketAddr>,
    window: usize,
}

impl RtLoop {
    fn new(
        cfg: FriConfig,
        socket: UdpSocket,
        shared: Arc<Mutex<Shared>>,
        shutdown: Arc<AtomicBool>,
        window: usize,
    ) -> Self {
        Self {
            socket,
            shared,
            shutdown,
            handler: PacketHandler::new(cfg),
            robot_addr: (!cfg.learn_robot_addr).then_some(cfg.robot_addr),
            window,
        }
    }

    fn run(&mut self) {
        if let Some(p) = self.handler.cfg.realtime_priority {
            let ok = super::set_realtime_priority(p).is_ok();
            lock(&self.shared).telemetry.realtime = ok;
        }
        let mut buf = vec![0u8; 65536];
        let mut last_rx: Option<Instant> = None;
        while !self.shutdown.load(Ordering::Relaxed) {
            let (n, src) = match self.socket.recv_from(&mut buf) {
                Ok(x) => x,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock
                            | std::io::ErrorKind::TimedOut
                            | std::io::ErrorKind::Interrupted
                    ) =>
                {
                    continue
                }
                Err(e) => {
                    lock(&self.shared).error = Some(e.to_string());
                    return;
                }
            };
            let t_rx = Instant::now();
            let mut s = lock(&self.shared);
            s.telemetry.datagrams_received += 1;
            if self.robot_addr.is_some_and(|r| r != src) {
                s.telemetry.foreign += 1;
                continue;
            }
            let handled = self.handler.handle_with(&buf[..n], &mut s);
            if self.robot_addr.is_none()
                && matches!(handled, Handled::Reply | Handled::NoReply | Handled::Stale)
            {
                self.robot_addr = Some(src);
                s.robot_addr = Some(src);
            }
            let Some(robot_addr) = self.robot_addr else {
                match handled {
                    Handled::WrongId => s.telemetry.wrong_id += 1,
                    _ => s.telemetry.malformed += 1,
                }
                continue;
            };
            match handled {
                Handled::Malformed => {
                    s.telemetry.malformed += 1;
                    continue;
                }
                Handled::WrongId => {
                    s.telemetry.wrong_id += 1;
                    continue;
                }
                Handled::NoReply => {}
                Handled::Stale => continue,
                Handled::Reply => {
                    drop(s);
                    let sent = self.socket.send_to(self.handler.reply(), robot_addr);
                    let t_tx = Instant::now();
                    s = lock(&self.shared);
                    match sent {
                        Ok(_) => s.telemetry.replies_sent += 1,
                        Err(e) => s.error = Some(e.to_string()),
                    }
                    let lat = (t_tx - t_rx).as_secs_f64() * 1e6;
                    if s.latencies_us.len() < self.window {
                        s.latencies_us.push(lat as f32);
                    } else {
                        let i = s.latency_next;
                        s.latencies_us[i] = lat as f32;
                        s.latency_next = (i + 1) % self.window;
                    }
                    if lat > s.telemetry.latency_max_us {
                        s.telemetry.latency_max_us = lat;
                    }
                }
            }
            // Jitter against the send period (valid monitoring messages only).
            let period_us = s.period_us;
            if let Some(prev) = last_rx {
                let dev = ((t_rx - prev).as_secs_f64() * 1e6 - period_us).abs();
                s.jitter_sum_us += dev;
                s.jitter_n += 1;
                if dev > s.telemetry.jitter_max_us {
                    s.telemetry.jitter_max_us = dev;
                }
            }
            last_rx = Some(t_rx);
        }
    }
}
