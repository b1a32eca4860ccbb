//! The device switch and the path every non-CPU device takes, tested on the CPU.
//!
//! On a GPU the crate's fast CPU kernels step aside and Candle's stock ops run the same
//! model (`nti_policy::device`). `with_stock_kernels` forces that stock path on the
//! CPU; these tests check that it trains and acts like the fast path, so the math a GPU
//! runs is tested on machines without one (`tests/cuda.rs` compares a real GPU with
//! this stock path).

mod common;

use candle_core::Device;
use common::{device_run, paper_structure, run_difference, tiny};
use nti_policy::device::{with_stock_kernels, DeviceChoice};
use nti_policy::{PolicyError, Trainer, Variant};

/// The paper preset's structure, trained three steps and run four control steps:
/// losses, actions and confidences of the stock path within 1e-4 of the fast path's.
#[test]
fn the_stock_path_trains_and_acts_like_the_fast_kernels_on_the_paper_structure() {
    for variant in [Variant::Racct, Variant::Act] {
        let cfg = paper_structure(variant);
        let fast = device_run(&cfg, 3, &Device::Cpu);
        let stock = with_stock_kernels(|| device_run(&cfg, 3, &Device::Cpu));
        let (loss, action) = run_difference(&fast, &stock, 1e-3);
        println!("{variant:?}: stock vs fast, loss {loss:.1e}, action {action:.1e}");
        assert!(
            loss < 1e-4,
            "{variant:?}: losses differ by {loss:e} (relative)"
        );
        assert!(action < 1e-4, "{variant:?}: actions differ by {action:e}");
        // The runs did something: the loss moved and the actions are not all zero.
        assert!(fast.losses.windows(2).any(|w| w[0] != w[1]));
        assert!(fast
            .actions
            .iter()
            .any(|(a, _)| a.iter().any(|&x| x != 0.0)));
    }
}

/// The stock path also covers the small preset's CNN (another backbone).
#[test]
fn the_stock_path_matches_the_fast_kernels_on_the_small_cnn() {
    let cfg = tiny(Variant::Racct);
    let fast = device_run(&cfg, 3, &Device::Cpu);
    let stock = with_stock_kernels(|| device_run(&cfg, 3, &Device::Cpu));
    let (loss, action) = run_difference(&fast, &stock, 1e-3);
    assert!(
        loss < 1e-4 && action < 1e-4,
        "loss {loss:e}, action {action:e}"
    );
}

/// `Trainer::new_on` the CPU is `Trainer::new`, bit for bit.
#[test]
fn training_on_the_cpu_device_is_the_default_training() {
    let cfg = tiny(Variant::Act);
    let eps = || vec![common::episode(&cfg, 10, 0.1)];
    let mut a = Trainer::new(&cfg, &common::quick(2), eps()).unwrap();
    let mut b = Trainer::new_on(&cfg, &common::quick(2), eps(), &Device::Cpu).unwrap();
    for _ in 0..2 {
        assert_eq!(a.step().unwrap().loss, b.step().unwrap().loss);
    }
}

/// A GPU named on the command line opens only in a CUDA build on a machine with one;
/// otherwise the error says what is missing, and nothing panics.
#[test]
fn asking_for_a_gpu_is_a_device_or_an_error_never_a_panic() {
    for name in ["cuda", "cuda:0", "cuda:7"] {
        let choice: DeviceChoice = name.parse().unwrap();
        match choice.open() {
            Ok(dev) => assert!(nti_policy::device::cuda_compiled() && dev.is_cuda()),
            Err(PolicyError::Device(msg)) => {
                assert!(msg.contains(&choice.to_string()), "{msg}");
                if !nti_policy::device::cuda_compiled() {
                    assert!(msg.contains("--features cuda"), "{msg}");
                }
            }
            Err(e) => panic!("{name}: not a device error: {e}"),
        }
    }
    let err = "cuda:one".parse::<DeviceChoice>().unwrap_err();
    assert!(err
        .to_string()
        .starts_with("device: unknown device `cuda:one`"));
}
