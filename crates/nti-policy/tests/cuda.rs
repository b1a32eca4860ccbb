//! A CUDA GPU computes what the CPU computes (built only with `--features cuda`; run by
//! `scripts/gpu_check.sh` on a machine with a GPU). Fails, saying so, where no GPU is
//! usable: this test is for GPU machines.
//!
//! The reference is the CPU's stock path (`with_stock_kernels`: the same Candle ops a
//! GPU runs, in f32) and the fast CPU kernels; cuBLAS and Candle's CUDA kernels sum in
//! other orders, so the agreement is to float rounding, amplified a little by three
//! training steps.

mod common;

use candle_core::Device;
use common::{device_run, paper_structure, run_difference, tiny};
use nti_policy::device::{with_stock_kernels, DeviceChoice};
use nti_policy::Variant;

fn gpu() -> Device {
    let choice: DeviceChoice = std::env::var("NTI_CUDA_DEVICE")
        .unwrap_or_else(|_| "cuda:0".into())
        .parse()
        .expect("NTI_CUDA_DEVICE: cuda or cuda:N");
    match choice.open() {
        Ok(dev) => dev,
        Err(e) => panic!("this test needs a CUDA GPU: {e}"),
    }
}

#[test]
fn the_gpu_trains_and_acts_like_the_cpu() {
    let dev = gpu();
    for cfg in [
        paper_structure(Variant::Racct),
        paper_structure(Variant::Act),
        tiny(Variant::Racct),
    ] {
        let on_gpu = device_run(&cfg, 3, &dev);
        let stock = with_stock_kernels(|| device_run(&cfg, 3, &Device::Cpu));
        let fast = device_run(&cfg, 3, &Device::Cpu);
        for (name, cpu) in [("stock CPU", &stock), ("fast CPU", &fast)] {
            let (loss, action) = run_difference(cpu, &on_gpu, 1e-3);
            println!(
                "{:?} {:?}: GPU vs {name}: loss {loss:.1e}, action {action:.1e}",
                cfg.variant(),
                cfg.backbone
            );
            assert!(loss < 1e-3, "{name}: losses differ by {loss:e} (relative)");
            assert!(action < 1e-3, "{name}: actions differ by {action:e}");
        }
    }
}
