//! Replays the committed corpus of the `fri_packet` fuzz target
//! (`fuzz/corpus/fri_packet/`, made by `cargo +nightly fuzz run fri_packet`)
//! through the same entry point, so that the stable test suite keeps every
//! input the fuzzer found interesting; and the FRI goldens, each behind
//! every version setting.

use nti_iiwa::fri::fuzz::fuzz_packets;
use std::path::PathBuf;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

#[test]
fn the_fri_packet_corpus_replays_cleanly() {
    let dir = root().join("fuzz/corpus/fri_packet");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.unwrap().path();
        if path.is_file() {
            fuzz_packets(&std::fs::read(&path).unwrap());
            n += 1;
        }
    }
    assert!(n >= 100, "only {n} corpus files in {}", dir.display());
}

#[test]
fn every_golden_replays_behind_every_version_setting() {
    for v in ["1.15", "2.5", "2.7"] {
        let dir = root().join("testdata/fri").join(v);
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "bin") {
                let bytes = std::fs::read(&path).unwrap();
                for sel in 0u8..16 {
                    let mut d = vec![sel];
                    d.extend_from_slice(&bytes);
                    fuzz_packets(&d);
                }
            }
        }
    }
}
