//! Candle's element-wise pool does not change a training: the small preset's RACCT
//! trained for three steps at batch 8 (its first convolution's output and the encoder's
//! feed-forward activations are above the 64 k values from which Candle hands an
//! element-wise op to its pool) gives the same bytes of weights, optimiser state and
//! losses with the pool at two threads (Candle's default here) and with the ops run on
//! the calling thread (`nti_policy::threads::candle_elementwise_inline`, what the
//! examples do). Candle reads `CANDLE_NUM_THREADS` once per process, so each setting
//! trains in a child process of this test binary.

mod common;

use common::{episode, quick};
use nti_policy::threads::{candle_elementwise_inline, candle_elementwise_threads};
use nti_policy::{PolicyConfig, TrainConfig, Trainer, Variant};

/// Where a child run writes its bytes (set only for the children).
const OUT_VAR: &str = "NTI_TEST_THREADS_OUT";

/// Whether this process runs Candle's element-wise pool worker (its threads are named
/// `candle-bp-N` and start when the pool is first used).
fn pool_thread_running() -> bool {
    std::fs::read_dir("/proc/self/task")
        .map(|tasks| {
            tasks.filter_map(|t| t.ok()).any(|t| {
                std::fs::read_to_string(t.path().join("comm"))
                    .is_ok_and(|c| c.trim().starts_with("candle-bp-"))
            })
        })
        .unwrap_or(false)
}

/// The saved weights and optimiser state after three steps, then every step's loss.
fn trained_bytes() -> Vec<u8> {
    let cfg = PolicyConfig::small(Variant::Racct);
    let eps = vec![episode(&cfg, 12, 0.0), episode(&cfg, 10, 0.4)];
    let train = TrainConfig {
        batch_size: 8,
        ..quick(3)
    };
    let mut trainer = Trainer::new(&cfg, &train, eps).unwrap();
    let report = trainer.run(None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    trainer.save(dir.path()).unwrap();
    let mut files: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "safetensors"))
        .collect();
    files.sort();
    assert!(!files.is_empty());
    let mut bytes = Vec::new();
    for path in files {
        bytes.extend(std::fs::read(&path).unwrap());
    }
    for r in &report.history {
        bytes.extend(r.loss.to_bits().to_le_bytes());
    }
    bytes
}

/// Runs the child test with `CANDLE_NUM_THREADS` set to `threads` (or unset) and
/// returns its bytes.
fn child(threads: Option<&str>) -> Vec<u8> {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("bytes.bin");
    let mut cmd = std::process::Command::new(std::env::current_exe().unwrap());
    cmd.args(["--exact", "child_training", "--test-threads=1"])
        .env(OUT_VAR, &out)
        .env("RAYON_NUM_THREADS", "2");
    match threads {
        Some(n) => cmd.env("CANDLE_NUM_THREADS", n),
        None => cmd.env_remove("CANDLE_NUM_THREADS"),
    };
    let status = cmd.status().unwrap();
    assert!(status.success(), "the child run with {threads:?} failed");
    std::fs::read(&out).unwrap()
}

#[test]
fn a_training_is_the_same_bits_with_candles_pool_on_and_inline() {
    if std::env::var_os(OUT_VAR).is_some() {
        return; // the children run only `child_training`
    }
    let pooled = child(Some("2"));
    let inline = child(None);
    assert_eq!(pooled.len(), inline.len());
    assert!(
        pooled == inline,
        "the same training differs between Candle's pool at 2 threads and inline"
    );
}

/// The other half of the test above, run only in its child processes: with
/// `CANDLE_NUM_THREADS` unset, [`candle_elementwise_inline`] sets it to 1 and no pool
/// worker starts; with it set to 2 it is kept, and the worker did run.
#[test]
fn child_training() {
    let Some(out) = std::env::var_os(OUT_VAR) else {
        return;
    };
    let was = std::env::var("CANDLE_NUM_THREADS").ok();
    let now = candle_elementwise_inline();
    match was.as_deref() {
        None => assert_eq!(now, "1"),
        Some(v) => assert_eq!(now, v),
    }
    assert_eq!(candle_elementwise_threads(), now.parse().ok());
    let bytes = trained_bytes();
    assert_eq!(
        pool_thread_running(),
        now != "1",
        "Candle's pool worker should run only with more than one thread"
    );
    std::fs::write(out, bytes).unwrap();
}
