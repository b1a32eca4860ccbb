//! An FRI robot emulator: the robot side of the protocol, on any UDP
//! address (loopback for tests and dry runs).
//!
//! One thread, one non-blocking socket: every `period_s` it reads the
//! replies queued since the last period, updates the session, and sends a
//! monitoring message. Each expected reply slot (one per
//! `receive_multiplier` messages) is *on time* when a valid command message
//! reflecting one of the slot's sequence counters reached the socket before
//! the slot closed — one period after its last message's period, a grace
//! for the scheduling of both sides — and *missed* otherwise (a reply that
//! comes later counts as late). The connection quality is the
//! share of missed slots in the last `quality_window` slots: 0 →
//! EXCELLENT, ≤ 2 % → GOOD, ≤ 10 % → FAIR, else POOR.
//!
//! Session walk: IDLE → (a valid reply) MONITORING_WAIT → (`ready_slots`
//! on-time slots in a row, quality ≥ GOOD) MONITORING_READY → (commanding
//! requested) COMMANDING_WAIT → (`ready_slots` replies whose joints match
//! the interpolator within 1 mrad) COMMANDING_ACTIVE. While commanding, the
//! measured joints move towards the commanded ones at the data-sheet speed
//! (clamped to the joint limits). A quality of POOR while commanding drops
//! the session to MONITORING_WAIT and withdraws the commanding request, as
//! the controller aborts the motion; `idle_after_slots` missed slots in a
//! row drop it to IDLE.

use super::messages::*;
use super::version::FriVersion;
use crate::kinematics::Lbr;
use crate::IiwaError;
use nalgebra::{SVector, Vector6};
use nti_core::Force3;
use prost::Message;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// Faults the emulator injects, each with its own probability per message.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Faults {
    /// The client's replies are discarded as if lost on the wire.
    pub reply_loss_probability: f64,
    /// Monitoring messages are not sent.
    pub monitoring_loss_probability: f64,
    /// Monitoring messages are sent this late, seconds.
    pub monitoring_delay_s: f64,
    /// Monitoring messages are replaced by garbage bytes.
    pub malformed_probability: f64,
    /// Monitoring messages carry a wrong message identifier.
    pub wrong_id_probability: f64,
    /// Monitoring messages are sent twice.
    pub duplicate_probability: f64,
    /// Monitoring messages are held back and sent after the next one.
    pub reorder_probability: f64,
}

/// Settings of the emulator.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmulatorConfig {
    /// Send period, seconds (1–10 ms; FRI sends whole milliseconds).
    pub period_s: f64,
    /// The client answers every `receive_multiplier`-th message.
    pub receive_multiplier: u32,
    /// The FRI version spoken: its messages and framing (default 2.5,
    /// plain datagrams).
    pub version: FriVersion,
    /// The emulated arm.
    pub lbr: Lbr,
    /// Joints at start, radians.
    pub initial_joints_rad: [f64; 7],
    /// A constant external force on the TCP, base frame, newtons; the
    /// emulator reports `τ_ext = Jᵀ [F; 0]`.
    pub external_force_n: Force3,
    /// Request commanding once MONITORING_READY (as a robot application
    /// that starts an FRI motion overlay).
    pub request_commanding: bool,
    /// On-time slots before MONITORING_READY, and synchronised replies
    /// before COMMANDING_ACTIVE.
    pub ready_slots: u32,
    /// Slots the connection quality is computed over.
    pub quality_window: usize,
    /// Missed slots in a row that end the session (IDLE).
    pub idle_after_slots: u32,
    /// Seed of the fault injection.
    pub seed: u64,
    /// `SCHED_FIFO` priority of the sending thread (Linux, needs
    /// `CAP_SYS_NICE`); `None` keeps the default scheduler.
    pub realtime_priority: Option<i32>,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        Self {
            period_s: 0.005,
            receive_multiplier: 1,
            version: FriVersion::V2_5,
            lbr: Lbr::iiwa7(),
            // Tool pointing forwards (+x) at about x = 0.55, z = 0.45 m.
            initial_joints_rad: [0.0, 0.3257, 0.0, -1.9827, 0.0, -0.7375, 0.0],
            external_force_n: Force3::ZERO,
            request_commanding: true,
            ready_slots: 10,
            quality_window: 100,
            idle_after_slots: 100,
            seed: 1,
            realtime_priority: None,
        }
    }
}

/// What the emulator saw, robot side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmulatorStats {
    /// Monitoring messages sent (including garbage from fault injection).
    pub monitoring_sent: u64,
    /// Valid replies accepted.
    pub replies_received: u64,
    /// Reply slots with no valid reply in time.
    pub replies_missed: u64,
    /// Replies that reflected an old sequence counter (late).
    pub replies_late: u64,
    /// Received datagrams that did not decode as command messages.
    pub malformed_received: u64,
    /// Replies discarded by the loss fault.
    pub replies_dropped_by_fault: u64,
    /// Times commanding was aborted for poor quality.
    pub commanding_aborts: u64,
    /// Largest change of any commanded joint per client reply between two
    /// commands accepted in a row in COMMANDING_ACTIVE, radians: the change
    /// divided by the gap in the client's sequence counter, so that lost or
    /// late replies do not count as one big step (what the client's guard
    /// let through per cycle, seen from the robot).
    pub max_command_step_rad: f64,
    /// Current session state.
    pub session_state: SessionState,
    /// Current connection quality.
    pub quality: ConnectionQuality,
    /// Measured joints, radians.
    pub joints_rad: [f64; 7],
}

#[derive(Debug)]
struct EmuShared {
    faults: Faults,
    stats: EmulatorStats,
    request_commanding: bool,
    external_force_n: Force3,
    safety_state: SafetyState,
}

fn lock(m: &Mutex<EmuShared>) -> MutexGuard<'_, EmuShared> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A running emulator; dropping it stops its thread.
#[derive(Debug)]
pub struct Emulator {
    addr: SocketAddr,
    shared: Arc<Mutex<EmuShared>>,
    shutdown: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Emulator {
    /// Starts the robot side on `socket` (already bound: its address is the
    /// robot address the client must accept), sending to `client_addr`.
    pub fn start(
        socket: UdpSocket,
        client_addr: SocketAddr,
        cfg: EmulatorConfig,
    ) -> Result<Self, IiwaError> {
        if !(0.001 - 1e-12..=0.010 + 1e-12).contains(&cfg.period_s) {
            return Err(IiwaError::Config(format!(
                "emulator period must be 1-10 ms, got {} s",
                cfg.period_s
            )));
        }
        if cfg.receive_multiplier == 0 || cfg.quality_window == 0 {
            return Err(IiwaError::Config(
                "receive multiplier and quality window must be at least 1".into(),
            ));
        }
        if cfg.initial_joints_rad.iter().any(|v| !v.is_finite()) {
            return Err(IiwaError::NotFinite {
                what: "emulator initial joints",
            });
        }
        let addr = socket.local_addr()?;
        socket.set_nonblocking(true)?;
        let shared = Arc::new(Mutex::new(EmuShared {
            faults: Faults::default(),
            stats: EmulatorStats {
                monitoring_sent: 0,
                replies_received: 0,
                replies_missed: 0,
                replies_late: 0,
                malformed_received: 0,
                replies_dropped_by_fault: 0,
                commanding_aborts: 0,
                max_command_step_rad: 0.0,
                session_state: SessionState::Idle,
                quality: ConnectionQuality::Poor,
                joints_rad: cfg.initial_joints_rad,
            },
            request_commanding: cfg.request_commanding,
            external_force_n: cfg.external_force_n,
            safety_state: SafetyState::NormalOperation,
        }));
        let shutdown = Arc::new(AtomicBool::new(false));
        let mut robot = Robot::new(cfg, socket, client_addr, shared.clone(), shutdown.clone());
        let thread = std::thread::Builder::new()
            .name("nti-fri-emulator".into())
            .spawn(move || robot.run())?;
        Ok(Self {
            addr,
            shared,
            shutdown,
            thread: Some(thread),
        })
    }

    /// The robot address (the emulator's socket).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Counters and state.
    pub fn stats(&self) -> EmulatorStats {
        lock(&self.shared).stats
    }

    /// Replace the injected faults.
    pub fn set_faults(&self, faults: Faults) {
        lock(&self.shared).faults = faults;
    }

    /// Request (or withdraw) commanding, as the robot application does.
    pub fn request_commanding(&self, on: bool) {
        lock(&self.shared).request_commanding = on;
    }

    /// Report `state` as the robot's safety state from the next message on.
    pub fn set_safety_state(&self, state: SafetyState) {
        lock(&self.shared).safety_state = state;
    }

    /// Change the external force on the TCP (base frame).
    pub fn set_external_force(&self, f: Force3) {
        lock(&self.shared).external_force_n = f;
    }

    /// Stops the thread (also done on drop).
    pub fn shutdown(&mut self) {
        self.shutdown.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Emulator {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// One expected reply.
#[derive(Debug, Clone, Copy)]
struct Slot {
    first_seq: u32,
    ok: bool,
    synced: bool,
}

struct Robot {
    cfg: EmulatorConfig,
    socket: UdpSocket,
    client: SocketAddr,
    shared: Arc<Mutex<EmuShared>>,
    shutdown: Arc<AtomicBool>,
    rng: ChaCha8Rng,
    state: SessionState,
    quality: ConnectionQuality,
    joints: [f64; 7],
    commanded: [f64; 7],
    seq: u32,
    last_client_seq: u32,
    window: VecDeque<bool>,
    streak: u32,
    sync_streak: u32,
    missed_in_row: u32,
    /// Sequence counters of the current slot.
    /// Reply slots still open (a slot closes one period after its last
    /// message's period ended, a grace for the scheduling of both sides).
    slots: VecDeque<Slot>,
    slot_count: u32,
    last_active_command: Option<(u32, [f64; 7])>,
}

impl Robot {
    fn new(
        cfg: EmulatorConfig,
        socket: UdpSocket,
        client: SocketAddr,
        shared: Arc<Mutex<EmuShared>>,
        shutdown: Arc<AtomicBool>,
    ) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            joints: cfg.initial_joints_rad,
            commanded: cfg.initial_joints_rad,
            cfg,
            socket,
            client,
            shared,
            shutdown,
            state: SessionState::Idle,
            quality: ConnectionQuality::Poor,
            seq: 0,
            last_client_seq: 0,
            window: VecDeque::new(),
            streak: 0,
            sync_streak: 0,
            missed_in_row: 0,
            slots: VecDeque::new(),
            slot_count: 0,
            last_active_command: None,
        }
    }

    fn run(&mut self) {
        if let Some(p) = self.cfg.realtime_priority {
            // Best effort: a dry run without the capability still runs.
            let _ = super::set_realtime_priority(p);
        }
        let period = Duration::from_secs_f64(self.cfg.period_s);
        let mut next = Instant::now();
        let mut payload = Vec::with_capacity(2048);
        let mut out = Vec::with_capacity(2048);
        let mut buf = vec![0u8; 65536];
        let mut held: Option<Vec<u8>> = None;
        while !self.shutdown.load(Ordering::Relaxed) {
            let (faults, request, force, safety) = {
                let s = lock(&self.shared);
                (
                    s.faults,
                    s.request_commanding,
                    s.external_force_n,
                    s.safety_state,
                )
            };
            // Replies queued in the socket since the last tick belong to the
            // slots still open. Draining here, in this thread, judges them by
            // when they reached the socket, not by when a thread woke up.
            self.drain_replies(&mut buf, faults.reply_loss_probability);
            // A slot holds `receive_multiplier` messages and closes one
            // period after the last one's period ended.
            while let Some(first) = self.slots.front().map(|s| s.first_seq) {
                if self.seq.wrapping_sub(first) < self.cfg.receive_multiplier {
                    break;
                }
                if let Some(slot) = self.slots.pop_front() {
                    self.close_slot(slot, request);
                }
            }
            if self.slot_count == self.cfg.receive_multiplier {
                self.slot_count = 0;
            }
            if self.state == SessionState::CommandingActive {
                self.integrate();
            }
            self.seq = self.seq.wrapping_add(1);
            if self.slot_count == 0 {
                self.slots.push_back(Slot {
                    first_seq: self.seq,
                    ok: false,
                    synced: false,
                });
            }
            self.slot_count += 1;
            let msg = self.monitoring(force, safety, faults.wrong_id_probability);
            payload.clear();
            if msg.encode(&mut payload).is_ok() {
                self.cfg.version.framing().encode_into(&payload, &mut out);
                if self
                    .rng
                    .random_bool(faults.malformed_probability.clamp(0.0, 1.0))
                {
                    let n = out.len().clamp(1, 64);
                    out.truncate(n);
                    for b in out.iter_mut() {
                        *b = self.rng.random();
                    }
                    out[0] = 0xff; // never a valid field key
                }
                if faults.monitoring_delay_s > 0.0 {
                    std::thread::sleep(Duration::from_secs_f64(faults.monitoring_delay_s.min(1.0)));
                }
                let lose = self
                    .rng
                    .random_bool(faults.monitoring_loss_probability.clamp(0.0, 1.0));
                let twice = self
                    .rng
                    .random_bool(faults.duplicate_probability.clamp(0.0, 1.0));
                let hold_back = held.is_none()
                    && self
                        .rng
                        .random_bool(faults.reorder_probability.clamp(0.0, 1.0));
                if lose {
                } else if hold_back {
                    held = Some(out.clone());
                } else {
                    let copies = if twice { 2 } else { 1 };
                    for _ in 0..copies {
                        if self.socket.send_to(&out, self.client).is_ok() {
                            lock(&self.shared).stats.monitoring_sent += 1;
                        }
                    }
                    // A held-back message follows the one after it.
                    if let Some(late) = held.take() {
                        if self.socket.send_to(&late, self.client).is_ok() {
                            lock(&self.shared).stats.monitoring_sent += 1;
                        }
                    }
                }
            }
            {
                let mut s = lock(&self.shared);
                s.stats.session_state = self.state;
                s.stats.quality = self.quality;
                s.stats.joints_rad = self.joints;
            }
            next += period;
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            } else {
                next = now; // fell behind (delay fault): no burst
            }
        }
    }

    /// Reads every datagram queued on the (non-blocking) socket.
    fn drain_replies(&mut self, buf: &mut [u8], loss: f64) {
        while let Ok((n, src)) = self.socket.recv_from(buf) {
            if src != self.client {
                continue;
            }
            let msg = self
                .cfg
                .version
                .framing()
                .decode(&buf[..n])
                .ok()
                .and_then(|p| FriCommandMessage::decode(p).ok())
                .filter(|m| m.header.message_identifier == COMMAND_MESSAGE_ID);
            match msg {
                Some(m) => self.accept_reply(&m, loss),
                None => lock(&self.shared).stats.malformed_received += 1,
            }
        }
    }

    /// Books one decoded reply for the open slot.
    fn accept_reply(&mut self, msg: &FriCommandMessage, loss: f64) {
        if self.rng.random_bool(loss.clamp(0.0, 1.0)) {
            lock(&self.shared).stats.replies_dropped_by_fault += 1;
            return;
        }
        let r = msg.header.reflected_sequence_counter;
        let (m, seq) = (self.cfg.receive_multiplier, self.seq);
        let Some(slot) = self.slots.iter_mut().find(|s| {
            let offset = r.wrapping_sub(s.first_seq);
            offset < m && offset <= seq.wrapping_sub(s.first_seq)
        }) else {
            lock(&self.shared).stats.replies_late += 1;
            return;
        };
        slot.ok = true;
        self.last_client_seq = msg.header.sequence_counter;
        lock(&self.shared).stats.replies_received += 1;
        let cmd = msg
            .command_data
            .as_ref()
            .and_then(|c| joints7(&c.joint_position));
        match (self.state, cmd) {
            (SessionState::CommandingWait, Some(q)) => {
                slot.synced = q
                    .iter()
                    .zip(self.joints.iter())
                    .all(|(a, b)| (a - b).abs() < 1e-3);
            }
            (SessionState::CommandingActive, Some(q)) => {
                let client_seq = msg.header.sequence_counter;
                if let Some((prev_seq, prev)) = self.last_active_command {
                    let replies = client_seq.wrapping_sub(prev_seq).max(1) as f64;
                    let step = q
                        .iter()
                        .zip(prev.iter())
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max)
                        / replies;
                    let mut s = lock(&self.shared);
                    if step > s.stats.max_command_step_rad {
                        s.stats.max_command_step_rad = step;
                    }
                }
                self.last_active_command = Some((client_seq, q));
                self.commanded = self.cfg.lbr.limits.clamp(&q, 0.0);
            }
            _ => self.last_active_command = None,
        }
    }

    fn integrate(&mut self) {
        let lim = &self.cfg.lbr.limits;
        for i in 0..7 {
            let step = lim.velocity_rad_s[i] * self.cfg.period_s;
            let d = (self.commanded[i] - self.joints[i]).clamp(-step, step);
            let bound = lim.position_rad[i];
            self.joints[i] = (self.joints[i] + d).clamp(-bound, bound);
        }
    }

    fn close_slot(&mut self, slot: Slot, request: bool) {
        let ok = slot.ok;
        self.window.push_back(ok);
        while self.window.len() > self.cfg.quality_window {
            self.window.pop_front();
        }
        if !ok {
            lock(&self.shared).stats.replies_missed += 1;
            self.missed_in_row += 1;
            self.streak = 0;
        } else {
            self.missed_in_row = 0;
            self.streak += 1;
        }
        let missed = self.window.iter().filter(|v| !**v).count() as f64;
        let frac = missed / self.cfg.quality_window as f64;
        self.quality = if frac == 0.0 {
            ConnectionQuality::Excellent
        } else if frac <= 0.02 {
            ConnectionQuality::Good
        } else if frac <= 0.10 {
            ConnectionQuality::Fair
        } else {
            ConnectionQuality::Poor
        };
        use SessionState::*;
        if self.missed_in_row >= self.cfg.idle_after_slots && self.state != Idle {
            self.state = Idle;
            self.streak = 0;
            return;
        }
        self.state = match self.state {
            Idle if ok => MonitoringWait,
            MonitoringWait
                if self.streak >= self.cfg.ready_slots
                    && self.quality >= ConnectionQuality::Good =>
            {
                MonitoringReady
            }
            MonitoringReady if request => {
                self.sync_streak = 0;
                CommandingWait
            }
            MonitoringReady if self.quality < ConnectionQuality::Good => MonitoringWait,
            CommandingWait | CommandingActive if self.quality == ConnectionQuality::Poor => {
                let mut s = lock(&self.shared);
                s.stats.commanding_aborts += 1;
                s.request_commanding = false;
                self.commanded = self.joints;
                MonitoringWait
            }
            CommandingWait if !request => MonitoringReady,
            CommandingWait => {
                self.sync_streak = if slot.synced { self.sync_streak + 1 } else { 0 };
                if self.sync_streak >= self.cfg.ready_slots {
                    CommandingActive
                } else {
                    CommandingWait
                }
            }
            CommandingActive if !request => {
                self.commanded = self.joints;
                MonitoringReady
            }
            s => s,
        };
    }

    fn monitoring(
        &mut self,
        force: Force3,
        safety: SafetyState,
        wrong_id_probability: f64,
    ) -> FriMonitoringMessage {
        let lbr = &self.cfg.lbr;
        let version = self.cfg.version;
        let j = lbr.jacobian(&self.joints);
        let w = Vector6::new(force.x_n, force.y_n, force.z_n, 0.0, 0.0, 0.0);
        let tau: SVector<f64, 7> = j.transpose() * w;
        let tau: [f64; 7] = tau.into();
        let wrong = self.rng.random_bool(wrong_id_probability.clamp(0.0, 1.0));
        let pose = version.has_measured_cartesian_pose().then(|| {
            let t = lbr.fk(&self.joints);
            let q = t.rotation.into_inner();
            quaternion_transformation("tcp", t.translation.vector.into(), [q.w, q.i, q.j, q.k])
        });
        let elapsed = self.seq as f64 * self.cfg.period_s;
        FriMonitoringMessage {
            header: MessageHeader {
                message_identifier: if wrong {
                    COMMAND_MESSAGE_ID
                } else {
                    MONITOR_MESSAGE_ID
                },
                sequence_counter: self.seq,
                reflected_sequence_counter: self.last_client_seq,
            },
            robot_info: Some(RobotInfo {
                number_of_joints: Some(7),
                safety_state: Some(safety as i32),
                drive_state: vec![DriveState::Active as i32; 7],
                operation_mode: Some(OperationMode::Automatic as i32),
                control_mode: Some(ControlMode::PositionControl as i32),
            }),
            monitor_data: Some(MessageMonitorData {
                measured_joint_position: Some(joint_values(&self.joints)),
                measured_torque: Some(joint_values(&tau)),
                commanded_joint_position: version
                    .has_commanded_joint_position()
                    .then(|| joint_values(&self.commanded)),
                commanded_torque: None,
                external_torque: Some(joint_values(&tau)),
                measured_cartesian_pose: pose,
                timestamp: Some(TimeStamp {
                    sec: elapsed as u32,
                    nanosec: (elapsed.fract() * 1e9) as u32,
                }),
            }),
            connection_info: Some(ConnectionInfo {
                session_state: self.state as i32,
                quality: self.quality as i32,
                send_period: Some((self.cfg.period_s * 1e3).round() as u32),
                receive_multiplier: Some(self.cfg.receive_multiplier),
            }),
            ipo_data: Some(MessageIpoData {
                joint_position: Some(joint_values(&self.joints)),
                cartesian_pose: None,
                client_command_mode: Some(ClientCommandMode::JointPosition as i32),
                overlay_type: Some(OverlayType::Joint as i32),
                tracking_performance: Some(1.0),
            }),
            end_of_message_data: None,
        }
    }
}
