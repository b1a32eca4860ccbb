//! The FRI monitoring and command messages as protobuf (prost derive).
//!
//! Written by hand from the publicly documented layout of the FRI messages
//! (field names and numbers as the FRI client SDKs use them); no KUKA file is
//! copied. Only the fields nti needs are declared: a protobuf decoder skips
//! unknown fields, so messages with more fields decode. Check the numbers
//! against your controller's FRI version before a first run on hardware;
//! the emulator speaks exactly this layout.
//!
//! One field is an **nti extension**: [`MessageMonitorData::measured_cartesian_pose`]
//! (tag 100, not sent by a KUKA controller) carries the TCP pose from the
//! emulator; when absent the client computes the pose by kinematics.

/// `messageIdentifier` of every monitoring message (robot to client).
pub const MONITOR_MESSAGE_ID: u32 = 0x245142;
/// `messageIdentifier` of every command message (client to robot).
pub const COMMAND_MESSAGE_ID: u32 = 0x34001;

/// The FRI session states.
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

/// The connection quality the robot reports.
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

/// The robot's safety state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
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

/// The operating mode of the controller.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum OperationMode {
    /// Manual reduced velocity.
    Test1 = 0,
    /// Manual high velocity.
    Test2 = 1,
    /// Automatic.
    Automatic = 2,
}

/// What the client commands.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, prost::Enumeration)]
#[repr(i32)]
pub enum ClientCommandMode {
    /// Monitoring only.
    NoCommandMode = 0,
    /// Joint positions.
    Position = 1,
    /// Cartesian wrench on top of positions.
    Wrench = 2,
    /// Joint torques on top of positions.
    Torque = 3,
}

/// A list of joint values (radians or newton metres).
#[derive(Clone, PartialEq, prost::Message)]
pub struct JointValues {
    /// One value per joint.
    #[prost(double, repeated, packed = "false", tag = "1")]
    pub value: Vec<f64>,
}

/// Controller time.
#[derive(Clone, PartialEq, prost::Message)]
pub struct TimeStamp {
    /// Seconds.
    #[prost(uint32, required, tag = "1")]
    pub sec: u32,
    /// Nanoseconds.
    #[prost(uint32, required, tag = "2")]
    pub nanosec: u32,
}

/// A Cartesian vector (for example a wrench).
#[derive(Clone, PartialEq, prost::Message)]
pub struct CartesianVector {
    /// The elements.
    #[prost(double, repeated, packed = "false", tag = "1")]
    pub element: Vec<f64>,
}

/// A checksum.
#[derive(Clone, PartialEq, prost::Message)]
pub struct Checksum {
    /// CRC-32.
    #[prost(int32, optional, tag = "1")]
    pub crc32: Option<i32>,
}

/// Header of every message.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageHeader {
    /// [`MONITOR_MESSAGE_ID`] or [`COMMAND_MESSAGE_ID`].
    #[prost(fixed32, required, tag = "1")]
    pub message_identifier: u32,
    /// The sender's own counter, +1 per message.
    #[prost(fixed32, required, tag = "2")]
    pub sequence_counter: u32,
    /// The last sequence counter received from the other side.
    #[prost(fixed32, required, tag = "3")]
    pub reflected_sequence_counter: u32,
}

/// Session and connection data.
#[derive(Clone, PartialEq, prost::Message)]
pub struct ConnectionInfo {
    /// A [`SessionState`].
    #[prost(enumeration = "SessionState", required, tag = "1")]
    pub session_state: i32,
    /// A [`ConnectionQuality`].
    #[prost(enumeration = "ConnectionQuality", required, tag = "2")]
    pub quality: i32,
    /// Robot send period, milliseconds.
    #[prost(uint32, optional, tag = "3")]
    pub send_period: Option<u32>,
    /// The client answers every `receive_multiplier`-th monitoring message.
    #[prost(uint32, optional, tag = "4")]
    pub receive_multiplier: Option<u32>,
}

/// Robot data.
#[derive(Clone, PartialEq, prost::Message)]
pub struct RobotInfo {
    /// Number of joints.
    #[prost(int32, optional, tag = "1")]
    pub number_of_joints: Option<i32>,
    /// A [`SafetyState`].
    #[prost(enumeration = "SafetyState", optional, tag = "2")]
    pub safety_state: Option<i32>,
    /// An [`OperationMode`].
    #[prost(enumeration = "OperationMode", optional, tag = "8")]
    pub operation_mode: Option<i32>,
    /// A [`ClientCommandMode`].
    #[prost(enumeration = "ClientCommandMode", optional, tag = "9")]
    pub client_command_mode: Option<i32>,
}

/// nti extension: a TCP pose (position, metres; unit quaternion w, x, y, z).
#[derive(Clone, PartialEq, prost::Message)]
pub struct CartesianPose {
    /// x, y, z in metres.
    #[prost(double, repeated, packed = "false", tag = "1")]
    pub position_m: Vec<f64>,
    /// w, x, y, z.
    #[prost(double, repeated, packed = "false", tag = "2")]
    pub quaternion: Vec<f64>,
}

/// Measurements.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageMonitorData {
    /// Measured joint positions, radians.
    #[prost(message, optional, tag = "1")]
    pub measured_joint_position: Option<JointValues>,
    /// Measured joint torques, newton metres.
    #[prost(message, optional, tag = "2")]
    pub measured_torque: Option<JointValues>,
    /// Commanded joint positions, radians.
    #[prost(message, optional, tag = "3")]
    pub commanded_joint_position: Option<JointValues>,
    /// Commanded torques, newton metres.
    #[prost(message, optional, tag = "4")]
    pub commanded_torque: Option<JointValues>,
    /// Estimated external joint torques, newton metres.
    #[prost(message, optional, tag = "5")]
    pub external_torque: Option<JointValues>,
    /// Controller time of the measurement.
    #[prost(message, optional, tag = "15")]
    pub timestamp: Option<TimeStamp>,
    /// nti extension (see the module docs).
    #[prost(message, optional, tag = "100")]
    pub measured_cartesian_pose: Option<CartesianPose>,
}

/// The controller's interpolator.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageIpoData {
    /// Interpolated joint positions, radians (what a client syncs to).
    #[prost(message, optional, tag = "1")]
    pub joint_position: Option<JointValues>,
    /// Tracking performance in [0, 1].
    #[prost(double, optional, tag = "6")]
    pub tracking_performance: Option<f64>,
}

/// Commands.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageCommandData {
    /// Commanded joint positions, radians.
    #[prost(message, optional, tag = "1")]
    pub joint_position: Option<JointValues>,
    /// Cartesian wrench feed-forward.
    #[prost(message, optional, tag = "2")]
    pub cartesian_wrench_feed_forward: Option<CartesianVector>,
    /// Joint torques, newton metres.
    #[prost(message, optional, tag = "3")]
    pub joint_torque: Option<JointValues>,
}

/// End-of-message data.
#[derive(Clone, PartialEq, prost::Message)]
pub struct MessageEndOf {
    /// Message length, bytes.
    #[prost(int32, optional, tag = "1")]
    pub message_length: Option<i32>,
    /// Checksum.
    #[prost(message, optional, tag = "2")]
    pub message_checksum: Option<Checksum>,
}

/// Robot to client, once per send period.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FriMonitoringMessage {
    /// Header.
    #[prost(message, required, tag = "1")]
    pub header: MessageHeader,
    /// Robot data.
    #[prost(message, optional, tag = "2")]
    pub robot_info: Option<RobotInfo>,
    /// Measurements.
    #[prost(message, optional, tag = "3")]
    pub monitor_data: Option<MessageMonitorData>,
    /// Session and connection.
    #[prost(message, optional, tag = "4")]
    pub connection_info: Option<ConnectionInfo>,
    /// Interpolator.
    #[prost(message, optional, tag = "5")]
    pub ipo_data: Option<MessageIpoData>,
    /// End of message.
    #[prost(message, optional, tag = "15")]
    pub end_of_message_data: Option<MessageEndOf>,
}

/// Client to robot, answering a monitoring message.
#[derive(Clone, PartialEq, prost::Message)]
pub struct FriCommandMessage {
    /// Header.
    #[prost(message, required, tag = "1")]
    pub header: MessageHeader,
    /// Commands (absent while only monitoring).
    #[prost(message, optional, tag = "2")]
    pub command_data: Option<MessageCommandData>,
    /// End of message.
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
