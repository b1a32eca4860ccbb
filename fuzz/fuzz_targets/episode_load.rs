//! cargo-fuzz target `episode_load`: see `fuzz/harness.rs` (the same entry point replays the
//! committed corpus in `cargo test`, `tests/fuzz_corpora.rs`).
#![no_main]

#[allow(dead_code)]
#[path = "../harness.rs"]
mod harness;

libfuzzer_sys::fuzz_target!(|data: &[u8]| harness::episode_load(data));
