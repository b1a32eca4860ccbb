//! FRI versions: what each one puts on the wire, and how to tell them apart.

use super::framing::Framing;
use super::messages::FriMonitoringMessage;
use crate::IiwaError;
use prost::Message;
use serde::{Deserialize, Serialize};

/// An FRI client SDK version whose published message descriptors nti
/// implements (the `FRIMessages.pb.c` of the SDKs in lbr-stack/fri).
///
/// | version | framing | monitoring carries | dropped |
/// |---|---|---|---|
/// | 1.15 | plain datagram | `commandedJointPosition` (tag 3) | — |
/// | 2.5 | plain datagram | `measuredCartesianPose` (tag 9) | `commandedJointPosition` |
/// | 2.7 | u32 LE length, message, u32 LE CRC-32 | `measuredCartesianPose` (tag 9) | `endOfMessageData` |
///
/// The command message nti sends (header, joint positions) is the same
/// protobuf in all three; only the 2.7 framing differs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub enum FriVersion {
    /// FRI 1.15 (KUKA Sunrise 1.15).
    V1_15,
    /// FRI 2.5.
    V2_5,
    /// FRI 2.7.
    V2_7,
}

impl FriVersion {
    /// Every supported version, oldest first.
    pub const ALL: [FriVersion; 3] = [FriVersion::V1_15, FriVersion::V2_5, FriVersion::V2_7];
    /// The newest supported version.
    pub const NEWEST: FriVersion = FriVersion::V2_7;

    /// How this version's datagrams are framed: the 2.7 SDK's encoder and
    /// decoder put a little-endian `fixed32` length before the message and a
    /// little-endian CRC-32 (IEEE, reflected, init and final XOR all ones)
    /// of the message after it; 1.15 and 2.5 send the bare message.
    pub fn framing(self) -> Framing {
        match self {
            FriVersion::V1_15 | FriVersion::V2_5 => Framing::Bare,
            FriVersion::V2_7 => Framing::LengthCrc32,
        }
    }

    /// Whether monitoring messages carry `commandedJointPosition` (tag 3).
    pub fn has_commanded_joint_position(self) -> bool {
        self == FriVersion::V1_15
    }

    /// Whether monitoring messages carry `measuredCartesianPose` (tag 9).
    pub fn has_measured_cartesian_pose(self) -> bool {
        self != FriVersion::V1_15
    }

    /// Whether the messages declare `endOfMessageData` (tag 15).
    pub fn has_end_of_message_data(self) -> bool {
        self != FriVersion::V2_7
    }

    /// The version number as written on the command line (`"2.5"`).
    pub fn as_str(self) -> &'static str {
        match self {
            FriVersion::V1_15 => "1.15",
            FriVersion::V2_5 => "2.5",
            FriVersion::V2_7 => "2.7",
        }
    }

    /// Parses `"1.15"`, `"2.5"` or `"2.7"`.
    pub fn parse(s: &str) -> Result<Self, IiwaError> {
        FriVersion::ALL
            .into_iter()
            .find(|v| v.as_str() == s.trim())
            .ok_or_else(|| {
                IiwaError::Config(format!(
                    "FRI version '{s}' is not supported (1.15, 2.5 or 2.7)"
                ))
            })
    }

    /// The version a robot speaks, judged from one of its monitoring
    /// datagrams: a valid 2.7 frame (length and CRC agree) is 2.7; a bare
    /// message with `commandedJointPosition` is 1.15; any other bare message
    /// is the newest bare version, 2.5 (1.15 and 2.5 command messages are the
    /// same bytes, so the choice only decides which measurements are read).
    /// `None` when the datagram is no monitoring message in any framing.
    pub fn detect(datagram: &[u8]) -> Option<FriVersion> {
        if let Ok(payload) = Framing::LengthCrc32.decode(datagram) {
            if FriMonitoringMessage::decode(payload).is_ok() {
                return Some(FriVersion::V2_7);
            }
        }
        let msg = FriMonitoringMessage::decode(datagram).ok()?;
        let commanded = msg
            .monitor_data
            .as_ref()
            .is_some_and(|m| m.commanded_joint_position.is_some());
        Some(if commanded {
            FriVersion::V1_15
        } else {
            FriVersion::V2_5
        })
    }
}

impl std::fmt::Display for FriVersion {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
