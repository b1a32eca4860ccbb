//! How a protobuf message travels in a UDP datagram.

use crate::IiwaError;
use serde::{Deserialize, Serialize};

/// The datagram framing; each [`super::FriVersion`] has its own
/// ([`super::FriVersion::framing`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub enum Framing {
    /// The bare protobuf message, as the FRI 1.15 and 2.5 SDKs send and
    /// receive it (the default).
    #[default]
    Bare,
    /// The FRI 2.7 frame, as the published 2.7 SDK's encoder writes and its
    /// decoder checks it: `u32` little-endian payload length, the payload,
    /// `u32` little-endian CRC-32 (IEEE) of the payload. nti is stricter than
    /// the SDK's decoder: the length must match the datagram exactly.
    LengthCrc32,
}

/// Bytes of header plus trailer of [`Framing::LengthCrc32`].
pub const LENGTH_CRC_OVERHEAD: usize = 8;

impl Framing {
    /// Writes `payload` framed into `out` (cleared first).
    pub fn encode_into(&self, payload: &[u8], out: &mut Vec<u8>) {
        out.clear();
        match self {
            Framing::Bare => out.extend_from_slice(payload),
            Framing::LengthCrc32 => {
                out.extend_from_slice(&(payload.len() as u32).to_le_bytes());
                out.extend_from_slice(payload);
                out.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
            }
        }
    }

    /// The payload of a received datagram; errors say what is wrong.
    pub fn decode<'a>(&self, datagram: &'a [u8]) -> Result<&'a [u8], IiwaError> {
        match self {
            Framing::Bare => Ok(datagram),
            Framing::LengthCrc32 => {
                if datagram.len() < LENGTH_CRC_OVERHEAD {
                    return Err(IiwaError::Malformed(format!(
                        "frame of {} bytes is shorter than its 8-byte length and CRC",
                        datagram.len()
                    )));
                }
                let mut len4 = [0u8; 4];
                len4.copy_from_slice(&datagram[..4]);
                let len = u32::from_le_bytes(len4) as usize;
                if len != datagram.len() - LENGTH_CRC_OVERHEAD {
                    return Err(IiwaError::Malformed(format!(
                        "frame announces {len} payload bytes but carries {}",
                        datagram.len() - LENGTH_CRC_OVERHEAD
                    )));
                }
                let payload = &datagram[4..4 + len];
                let mut crc4 = [0u8; 4];
                crc4.copy_from_slice(&datagram[4 + len..]);
                let want = u32::from_le_bytes(crc4);
                let got = crc32fast::hash(payload);
                if want != got {
                    return Err(IiwaError::Malformed(format!(
                        "CRC-32 mismatch: frame says {want:#010x}, payload hashes to {got:#010x}"
                    )));
                }
                Ok(payload)
            }
        }
    }
}
