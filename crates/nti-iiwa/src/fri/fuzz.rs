//! The FRI entry point the fuzzer drives (`fuzz/fuzz_targets/fri_packet.rs`)
//! and the corpus replay test runs (`tests/fri_fuzz_corpus.rs`).

use super::client::{FriConfig, Handled, PacketHandler};
use super::framing::Framing;
use super::messages::FriCommandMessage;
use super::version::FriVersion;
use prost::Message;
use std::net::SocketAddr;

/// Feeds arbitrary bytes to the client's packet handler: the first byte
/// picks the version setting (auto, 1.15, 2.5, 2.7) and the guard cycle,
/// the rest is split into datagrams at `0xFF 0x00`, each handled in turn
/// (with a target offered before each). Panics only if an invariant
/// breaks: every reply must decode as a command message in the version's
/// framing, and every commanded joint must be finite.
pub fn fuzz_packets(data: &[u8]) {
    let Some((&sel, rest)) = data.split_first() else {
        return;
    };
    let _ = FriVersion::detect(rest);
    let _ = Framing::LengthCrc32.decode(rest);
    let mut cfg = FriConfig::new(SocketAddr::from(([127, 0, 0, 1], 30200)));
    cfg.version = match sel & 3 {
        0 => None,
        1 => Some(FriVersion::V1_15),
        2 => Some(FriVersion::V2_5),
        _ => Some(FriVersion::V2_7),
    };
    cfg.guard.cycle_s = [0.001, 0.002, 0.005, 0.01][((sel >> 2) & 3) as usize];
    let mut h = PacketHandler::new(cfg);
    let mut parts = rest;
    for _ in 0..64 {
        let (d, next) = match parts.windows(2).position(|w| w == [0xFF, 0x00]) {
            Some(i) => (&parts[..i], Some(&parts[i + 2..])),
            None => (parts, None),
        };
        h.set_target(nti_core::PlanarPose::new(0.55, 0.45, 1.5));
        if h.handle(d) == Handled::Reply {
            let version = h.version().expect("a reply implies a version");
            let payload = version
                .framing()
                .decode(h.reply())
                .expect("a reply is framed as its version frames");
            let reply = FriCommandMessage::decode(payload).expect("a reply decodes");
            if let Some(q) = reply.command_data.and_then(|c| c.joint_position) {
                assert!(q.value.iter().all(|v| v.is_finite()), "non-finite command");
            }
        }
        match next {
            Some(n) => parts = n,
            None => break,
        }
    }
}
