//! The FRI monitoring and command messages as protobuf (prost derive).
//!
//! Every field nti reads or writes carries the tag and wire type of the
//! nanopb descriptors (`FRIMessages.pb.c`) published with KUKA's FRI client
//! SDK 1.15, 2.5 and 2.7 (in the public lbr-stack/fri repository, one branch
//! per version). The facts (tags, types, enum values, message ids) were
//! transcribed from there; no code was copied. One set of structs serves
//! every version: where versions differ the field exists in only some of
//! them, and its documentation says which (see [`super::FriVersion`]). The
//! tags never collide across versions, and protobuf skips fields a decoder
//! does not know, so the structs decode any of the three versions' messages.
//! Fields the SDK declares but nti never touches (I/O values, requested
//! transformations, drive states' neighbours such as redundancy
//! information) are not declared and are skipped on decoding.
//!
//! Wire details that matter for byte-exact agreement with the SDK:
//! - `MessageHeader`'s three counters are `uint32` (varints).
//! - `JointValues.value` is a nanopb callback field that the SDK writes
//!   *unpacked* (one key per double); [`JointValues`] encodes it so.
//! - Static repeated doubles (`CartesianVector.element`,
//!   `QuaternionTransformation.element`) are written *packed* by nanopb 0.2.8.
//! - Every decoder here accepts both packed and unpacked repeated fields,
//!   as protobuf requires.
//!
//! `testdata/fri/` holds golden byte strings made by Google's protobuf from
//! a `.proto` transcribed independently (`scripts/fri_goldens.py`); the tests
//! in `tests/fri_goldens.rs` hold this module to them.

/// `messageIdentifier` of every monitoring message (robot to client):
/// `LBRMONITORMESSAGEID` of the SDK.
pub const MONITOR_MESSAGE_ID: u32 = 0x245142;
/// `messageIdentifier` of every command message (client to robot):
/// `LBRCOMMANDMESSAGEID` of the SDK.
pub const COMMAND_MESSAGE_ID: u32 = 0x34001;

/// The FRI session states (`FRISessionState`).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    prost::Enumeration,
    serde::Serialize,
    serde::Deserialize,
)]
#[repr(i32)]
pub enum SessionState {
    /// No FRI connection.
    Idle = 0,
    /// Monitoring, connection quality not yet sufficient.
    MonitoringWait = 1,
    /// Monitoring, ready to command.
    MonitoringReady = 2,
    /// Commanding requested; the client must synchronise.
    CommandingWait = 3,
    /// The client's commands move the robot.
    CommandingActive = 4,
}

/// The connection quality the robot reports (`FRIConnectionQuality`).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    prost::Enumeration,
    serde::Serialize,
    serde::Deserialize,
)]
#[repr(i32)]
pub enum ConnectionQuality {
    /// Too many late or missing replies; commanding is not possible.
    Poor = 0,
    /// Some replies late or missing.
    Fair = 1,
    /// Almost every reply on time.
    Good = 2,
    /// Every reply on time.
    Excellent = 3,
}

/// The robot's safety state (`SafetyState`).
#[derive(
    Clone,
    Copy,
    Debug,
    PartialEq,
    Eq,
    Hash,
    PartialOrd,
    Ord,
    prost::Enumeration,
    serde::Serialize,
    serde::Deserialize,
)]
#[repr(i32)]
pub enum SafetyState {
    /// No safety stop.
    NormalOperation = 0,
    /// Safety stop 0.
    SafetyStop0 = 1,
    /// Safety stop 1.
    SafetyStop1 = 2,
    /// Safety stop 2.
    SafetyStop2 = 3,
}

/// The operating mode of the controller (`OperationMode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum OperationMode {
    /// Manual reduced velocity (T1).
    Test1 = 0,
    /// Manual high velocity (T2).
    Test2 = 1,
    /// Automatic.
    Automatic = 2,
}

/// The state of one drive (`DriveState`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum DriveState {
    /// Off.
    Off = 0,
    /// Switching on or off.
    Transitioning = 1,
    /// Active.
    Active = 2,
}

/// The controller's control mode (`ControlMode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum ControlMode {
    /// Position control.
    PositionControl = 0,
    /// Cartesian impedance control.
    CartesianImpedance = 1,
    /// Joint impedance control.
    JointImpedance = 2,
    /// No control mode.
    NoControl = 3,
}

/// What the client commands (`ClientCommandMode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum ClientCommandMode {
    /// Monitoring only.
    NoCommandMode = 0,
    /// Joint positions (`POSITION` in 1.15, `JOINT_POSITION` in 2.x): the
    /// only mode nti commands in.
    JointPosition = 1,
    /// Cartesian wrench on top of positions.
    Wrench = 2,
    /// Joint torques on top of positions.
    Torque = 3,
    /// Cartesian pose (FRI 2.x only).
    CartesianPose = 4,
}

/// The overlay the robot application runs (`OverlayType`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum OverlayType {
    /// No overlay.
    NoOverlay = 0,
    /// Joint overlay.
    Joint = 1,
    /// Cartesian overlay.
    Cartesian = 2,
}

/// A list of joint values (radians or newton metres).
#[derive(Clone, PartialEq, prost::Message)]
pub struct JointValues {
    /// One value per joint (tag 1, `double`, written unpacked).
    #[prost(double, repeated, packed = "false", tag = "1")]
    pub value: Vec<f64>,
}

/// Controller time.
#[derive(Clone, PartialEq, prost::Message)]
pub struct TimeStamp {
    /// Seconds (tag 1, `uint32`).
    #[prost(uint32, required, tag = "1")]
    pub sec: u32,
    /// Nanoseconds (tag 2, `uint32`).
    #[prost(uint32, required, tag = "2")]
    pub nanosec: u32,
}

/// A Cartesian vector (for example a wrench).
#[derive(Clone, PartialEq, prost::Message)]
pub struct CartesianVector {
    /// The elements (tag 1, `double`, packed as nanopb writes it).
    #[prost(double, repeated, tag = "1")]
    pub element: Vec<f64>,
}

/// A checksum (FRI 1.15 and 2.5; dropped in 2.7).
#[derive(Clone, PartialEq, prost::Message)]
pub struct Checksum {
    /// CRC-32 (tag 1, `int32`).
    #[prost(int32, optional, tag = "1")]
    pub crc32: Option<i32>,
}

/// A pose as a quaternion transformation (FRI 2.x).
#[derive(Clone, PartialEq, prost::Message)]
pub struct QuaternionTransformation {
    /// Name of the frame (tag 1, required `string`).
    #[prost(string, required, tag = "1")]
    pub name: String,
    /// Seven elements (tag 2, `double`, packed): translation x, y, z in
    /// **millimetres**, then the unit quaternion w, x, y, z.
    #[prost(double, repeated, tag = "2")]
    pub element: Vec<f64>,
    /// Time of the pose (tag 3).
    #[prost(message, optional, tag = "3")]
    pub timestamp: Option<TimeStamp>,
}

/// Header of every message.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageHeader {
    /// [`MONITOR_MESSAGE_ID`] or [`COMMAND_MESSAGE_ID`] (tag 1, `uint32`).
    #[prost(uint32, required, tag = "1")]
    pub message_identifier: u32,
    /// The sender's own counter, +1 per message (tag 2, `uint32`).
    #[prost(uint32, required, tag = "2")]
    pub sequence_counter: u32,
    /// The last sequence counter received from the other side (tag 3,
    /// `uint32`).
    #[prost(uint32, required, tag = "3")]
    pub reflected_sequence_counter: u32,
}

/// Session and connection data.
#[derive(Clone, PartialEq, prost::Message)]
pub struct ConnectionInfo {
    /// A [`SessionState`] (tag 1, required enum).
    #[prost(enumeration = "SessionState", required, tag = "1")]
    pub session_state: i32,
    /// A [`ConnectionQuality`] (tag 2, required enum).
    #[prost(enumeration = "ConnectionQuality", required, tag = "2")]
    pub quality: i32,
    /// Robot send period, milliseconds (tag 3, `uint32`).
    #[prost(uint32, optional, tag = "3")]
    pub send_period: Option<u32>,
    /// The client answers every `receive_multiplier`-th monitoring message
    /// (tag 4, `uint32`).
    #[prost(uint32, optional, tag = "4")]
    pub receive_multiplier: Option<u32>,
}

/// Robot data.
#[derive(Clone, PartialEq, prost::Message)]
pub struct RobotInfo {
    /// Number of joints (tag 1, `int32`).
    #[prost(int32, optional, tag = "1")]
    pub number_of_joints: Option<i32>,
    /// A [`SafetyState`] (tag 2, enum).
    #[prost(enumeration = "SafetyState", optional, tag = "2")]
    pub safety_state: Option<i32>,
    /// One [`DriveState`] per joint (tag 5, repeated enum, written unpacked).
    #[prost(enumeration = "DriveState", repeated, packed = "false", tag = "5")]
    pub drive_state: Vec<i32>,
    /// An [`OperationMode`] (tag 6, enum).
    #[prost(enumeration = "OperationMode", optional, tag = "6")]
    pub operation_mode: Option<i32>,
    /// A [`ControlMode`] (tag 7, enum).
    #[prost(enumeration = "ControlMode", optional, tag = "7")]
    pub control_mode: Option<i32>,
}

/// Measurements.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageMonitorData {
    /// Measured joint positions, radians (tag 1).
    #[prost(message, optional, tag = "1")]
    pub measured_joint_position: Option<JointValues>,
    /// Measured joint torques, newton metres (tag 2).
    #[prost(message, optional, tag = "2")]
    pub measured_torque: Option<JointValues>,
    /// Commanded joint positions, radians (tag 3; **FRI 1.15 only**, 2.x
    /// dropped it).
    #[prost(message, optional, tag = "3")]
    pub commanded_joint_position: Option<JointValues>,
    /// Commanded torques, newton metres (tag 4).
    #[prost(message, optional, tag = "4")]
    pub commanded_torque: Option<JointValues>,
    /// Estimated external joint torques, newton metres (tag 5).
    #[prost(message, optional, tag = "5")]
    pub external_torque: Option<JointValues>,
    /// The TCP relative to the robot base (tag 9; **FRI 2.x only**).
    #[prost(message, optional, tag = "9")]
    pub measured_cartesian_pose: Option<QuaternionTransformation>,
    /// Controller time of the measurement (tag 15).
    #[prost(message, optional, tag = "15")]
    pub timestamp: Option<TimeStamp>,
}

/// The controller's interpolator.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageIpoData {
    /// Interpolated joint positions, radians, what a client syncs to (tag 1).
    #[prost(message, optional, tag = "1")]
    pub joint_position: Option<JointValues>,
    /// Interpolated Cartesian pose (tag 2; **FRI 2.x only**).
    #[prost(message, optional, tag = "2")]
    pub cartesian_pose: Option<QuaternionTransformation>,
    /// The [`ClientCommandMode`] the robot application expects (tag 10).
    #[prost(enumeration = "ClientCommandMode", optional, tag = "10")]
    pub client_command_mode: Option<i32>,
    /// The [`OverlayType`] (tag 11).
    #[prost(enumeration = "OverlayType", optional, tag = "11")]
    pub overlay_type: Option<i32>,
    /// Tracking performance in [0, 1] (tag 12, `double`).
    #[prost(double, optional, tag = "12")]
    pub tracking_performance: Option<f64>,
}

/// Commands.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageCommandData {
    /// Commanded joint positions, radians (tag 1).
    #[prost(message, optional, tag = "1")]
    pub joint_position: Option<JointValues>,
    /// Cartesian wrench feed-forward (tag 2).
    #[prost(message, optional, tag = "2")]
    pub cartesian_wrench_feed_forward: Option<CartesianVector>,
    /// Joint torques, newton metres (tag 3).
    #[prost(message, optional, tag = "3")]
    pub joint_torque: Option<JointValues>,
    /// Commanded Cartesian pose (tag 6; **FRI 2.x only**).
    #[prost(message, optional, tag = "6")]
    pub cartesian_pose: Option<QuaternionTransformation>,
}

/// End-of-message data (FRI 1.15 and 2.5; dropped in 2.7).
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageEndOf {
    /// Message length, bytes (tag 1, `int32`).
    #[prost(int32, optional, tag = "1")]
    pub message_length: Option<i32>,
    /// Checksum (tag 2).
    #[prost(message, optional, tag = "2")]
    pub message_checksum: Option<Checksum>,
}

/// Robot to client, once per send period.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FriMonitoringMessage {
    /// Header (tag 1).
    #[prost(message, required, tag = "1")]
    pub header: MessageHeader,
    /// Robot data (tag 2).
    #[prost(message, optional, tag = "2")]
    pub robot_info: Option<RobotInfo>,
    /// Measurements (tag 3).
    #[prost(message, optional, tag = "3")]
    pub monitor_data: Option<MessageMonitorData>,
    /// Session and connection (tag 4).
    #[prost(message, optional, tag = "4")]
    pub connection_info: Option<ConnectionInfo>,
    /// Interpolator (tag 5).
    #[prost(message, optional, tag = "5")]
    pub ipo_data: Option<MessageIpoData>,
    /// End of message (tag 15; FRI 1.15 and 2.5 only).
    #[prost(message, optional, tag = "15")]
    pub end_of_message_data: Option<MessageEndOf>,
}

/// Client to robot, answering a monitoring message.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FriCommandMessage {
    /// Header (tag 1).
    #[prost(message, required, tag = "1")]
    pub header: MessageHeader,
    /// Commands, absent while only monitoring (tag 2).
    #[prost(message, optional, tag = "2")]
    pub command_data: Option<MessageCommandData>,
    /// End of message (tag 15; FRI 1.15 and 2.5 only; nti never sends it,
    /// as the SDK does not).
    #[prost(message, optional, tag = "15")]
    pub end_of_message_data: Option<MessageEndOf>,
}

/// The first 7 values of `v` as joints, if there are 7 finite ones.
pub fn joints7(v: &Option<JointValues>) -> Option<[f64; 7]> {
    let v = v.as_ref()?;
    if v.value.len() < 7 || v.value[..7].iter().any(|x| !x.is_finite()) {
        return None;
    }
    Some(std::array::from_fn(|i| v.value[i]))
}

/// Joints as a [`JointValues`].
pub fn joint_values(q: &[f64; 7]) -> JointValues {
    JointValues { value: q.to_vec() }
}

/// A pose (metres, unit quaternion w, x, y, z) as FRI 2.x sends it: a
/// [`QuaternionTransformation`] with the translation in millimetres.
pub fn quaternion_transformation(
    name: &str,
    position_m: [f64; 3],
    quaternion_wxyz: [f64; 4],
) -> QuaternionTransformation {
    let mut element = Vec::with_capacity(7);
    element.extend(position_m.iter().map(|v| v * 1e3));
    element.extend_from_slice(&quaternion_wxyz);
    QuaternionTransformation {
        name: name.to_string(),
        element,
        timestamp: None,
    }
}
