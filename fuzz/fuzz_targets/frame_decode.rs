//! cargo-fuzz target `frame_decode`: see `fuzz/harness.rs` (the same entry point replays the
//! committed corpus in `cargo test`, `tests/fuzz_corpora.rs`).
#![no_main]

#[allow(dead_code)]
#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::frame_decode(data));
