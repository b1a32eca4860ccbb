//! Training is bit-identical run to run on one machine: two trainers built with the
//! same seed, fed the same episodes, end with the same bytes of weights and optimiser
//! state (the fast convolution kernels, gemm and the thread pool included).

mod common;

use common::{episode, quick, tiny, tiny_resnet};
use nti_policy::{PolicyConfig, Trainer, Variant};

fn trained_bytes(cfg: &PolicyConfig, steps: usize) -> (Vec<u8>, Vec<f32>) {
    let eps = vec![episode(cfg, 12, 0.0), episode(cfg, 10, 0.4)];
    let mut trainer = Trainer::new(cfg, &quick(steps), eps).unwrap();
    let report = trainer.run(None).unwrap();
    let dir = tempfile::tempdir().unwrap();
    trainer.save(dir.path()).unwrap();
    let mut bytes = std::fs::read(dir.path().join("model.safetensors")).unwrap();
    for entry in std::fs::read_dir(dir.path()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "safetensors") {
            bytes.extend(std::fs::read(&path).unwrap());
        }
    }
    (bytes, report.history.iter().map(|r| r.loss).collect())
}

#[test]
fn two_trainings_with_one_seed_give_identical_weights() {
    for cfg in [tiny(Variant::Racct), tiny_resnet()] {
        let (a, loss_a) = trained_bytes(&cfg, 3);
        let (b, loss_b) = trained_bytes(&cfg, 3);
        assert_eq!(loss_a, loss_b);
        assert!(a == b, "weights differ between two identical trainings");
        // The training did move the weights (the comparison is not of two fresh inits).
        let (c, _) = trained_bytes(&cfg, 1);
        assert!(a != c);
    }
}
