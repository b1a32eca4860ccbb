//! cargo-fuzz target `fri_packet`: FRI framing, version detection, protobuf
//! decoding and the client's packet handler on arbitrary datagrams (entry
//! point `nti_iiwa::fri::fuzz::fuzz_packets`; its committed corpus is
//! replayed by `cargo test -p nti-iiwa --test fri_fuzz_corpus`).
#![no_main]

libfuzzer_sys::fuzz_target!(|data: &[u8]| nti_iiwa::fri::fuzz::fuzz_packets(data));
