//! Where the policy's tensors live: the CPU (always) or a CUDA GPU (with the crate's
//! `cuda` feature, Candle's CUDA back-end).
//!
//! [`DeviceChoice`] is what a command line names (`cpu`, `cuda`, `cuda:N`); its
//! [`DeviceChoice::open`] gives the Candle [`Device`] that [`ChunkingModel::new`],
//! [`ChunkingPolicy::load_on`], [`Trainer::new_on`] and [`Trainer::resume_on`] take.
//! Asking for a GPU from a build without the `cuda` feature, or on a machine without
//! a usable GPU, is a [`PolicyError::Device`], never a panic.
//!
//! The crate's hand-written CPU kernels (the fused convolutions, Winograd, attention,
//! AdamW; private module `nn::fast`) serve f32 tensors on the CPU only; on any other
//! device the same model runs Candle's stock ops. [`with_stock_kernels`] forces that
//! stock path on the CPU too, which is how the tests check, without a GPU, the math a
//! GPU runs (`tests/device.rs`), and how a GPU's results can be compared with the CPU's
//! (`tests/cuda.rs`, run by `scripts/gpu_check.sh`).
//!
//! ```
//! use nti_policy::device::DeviceChoice;
//!
//! let cpu: DeviceChoice = "cpu".parse()?;
//! assert!(cpu.open()?.is_cpu());
//! let gpu: DeviceChoice = "cuda:1".parse()?;
//! assert_eq!(gpu, DeviceChoice::Cuda(1));
//! assert_eq!(gpu.to_string(), "cuda:1");
//! if !nti_policy::device::cuda_compiled() {
//!     // A build without the `cuda` feature says so.
//!     let err = gpu.open().unwrap_err().to_string();
//!     assert!(err.contains("--features cuda"), "{err}");
//! }
//! assert!("tpu".parse::<DeviceChoice>().is_err());
//! # Ok::<(), nti_policy::PolicyError>(())
//! ```
//!
//! [`ChunkingModel::new`]: crate::ChunkingModel::new
//! [`ChunkingPolicy::load_on`]: crate::ChunkingPolicy::load_on
//! [`Trainer::new_on`]: crate::Trainer::new_on
//! [`Trainer::resume_on`]: crate::Trainer::resume_on

use std::fmt;
use std::str::FromStr;

pub use candle_core::Device;

use crate::PolicyError;

/// A device named on a command line: `cpu`, `cuda` (GPU 0) or `cuda:N`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DeviceChoice {
    /// The CPU, with the crate's fast CPU kernels.
    #[default]
    Cpu,
    /// The CUDA GPU of this ordinal (0 for the first), with Candle's CUDA ops.
    Cuda(usize),
}

impl DeviceChoice {
    /// Opens the device. A CUDA device needs a build with the `cuda` feature and a
    /// machine whose driver sees a GPU of that ordinal; otherwise a
    /// [`PolicyError::Device`] says which is missing.
    pub fn open(&self) -> Result<Device, PolicyError> {
        match *self {
            DeviceChoice::Cpu => Ok(Device::Cpu),
            DeviceChoice::Cuda(ordinal) => {
                if !cuda_compiled() {
                    return Err(PolicyError::Device(format!(
                        "{self} asked for, but nti-policy was built without CUDA: rebuild \
                         with `--features cuda` (scripts/cuda_env.sh sets up the toolkit)"
                    )));
                }
                Device::new_cuda(ordinal).map_err(|e| {
                    // Candle's message, without the backtrace it appends under
                    // RUST_BACKTRACE.
                    let e = e.to_string();
                    let first = e.lines().next().unwrap_or("").trim();
                    PolicyError::Device(format!(
                        "{self}: no usable CUDA GPU (driver, device {ordinal}): {first}"
                    ))
                })
            }
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceChoice::Cpu => write!(f, "cpu"),
            DeviceChoice::Cuda(n) => write!(f, "cuda:{n}"),
        }
    }
}

impl FromStr for DeviceChoice {
    type Err = PolicyError;

    /// `cpu`, `cuda` or `cuda:N` (N a GPU ordinal), in any case.
    fn from_str(s: &str) -> Result<Self, PolicyError> {
        let lower = s.trim().to_ascii_lowercase();
        let bad = || {
            PolicyError::Device(format!(
                "unknown device `{s}`: expected cpu, cuda or cuda:N (N a GPU ordinal)"
            ))
        };
        match lower.as_str() {
            "cpu" => Ok(DeviceChoice::Cpu),
            "cuda" => Ok(DeviceChoice::Cuda(0)),
            other => {
                let n = other.strip_prefix("cuda:").ok_or_else(bad)?;
                if n.is_empty() || !n.bytes().all(|b| b.is_ascii_digit()) {
                    return Err(bad());
                }
                n.parse().map(DeviceChoice::Cuda).map_err(|_| bad())
            }
        }
    }
}

/// Whether this build has Candle's CUDA back-end (the `cuda` feature).
pub fn cuda_compiled() -> bool {
    cfg!(feature = "cuda")
}

/// A device's name as [`DeviceChoice`] writes it (`cpu`, `cuda:0`; `metal:N` for
/// Apple's).
pub fn device_name(device: &Device) -> String {
    match device.location() {
        candle_core::DeviceLocation::Cpu => "cpu".to_string(),
        candle_core::DeviceLocation::Cuda { gpu_id } => format!("cuda:{gpu_id}"),
        candle_core::DeviceLocation::Metal { gpu_id } => format!("metal:{gpu_id}"),
    }
}

/// Runs `f` with Candle's stock ops in place of the crate's CPU kernels, on this
/// thread and on the thread-pool steps it starts: on the CPU, the ops and the order of
/// operations that every other device runs. Results agree with the fast kernels'
/// within float rounding (about 1e-5 relative; `tests/device.rs`), and are slower.
///
/// ```
/// use nti_policy::device::with_stock_kernels;
/// assert_eq!(with_stock_kernels(|| 2 + 2), 4);
/// ```
pub fn with_stock_kernels<R>(f: impl FnOnce() -> R) -> R {
    crate::nn::fast::with_stock_ops(f)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_and_print_back() {
        for (text, want) in [
            ("cpu", DeviceChoice::Cpu),
            ("CPU", DeviceChoice::Cpu),
            (" cuda ", DeviceChoice::Cuda(0)),
            ("cuda:0", DeviceChoice::Cuda(0)),
            ("Cuda:3", DeviceChoice::Cuda(3)),
        ] {
            let got: DeviceChoice = text.parse().unwrap();
            assert_eq!(got, want, "{text}");
            assert_eq!(got.to_string().parse::<DeviceChoice>().unwrap(), want);
        }
        assert_eq!(DeviceChoice::default(), DeviceChoice::Cpu);
    }

    #[test]
    fn malformed_names_are_errors_that_say_what_is_expected() {
        for text in [
            "",
            "gpu",
            "cuda:",
            "cuda:x",
            "cuda:-1",
            "cuda:+1",
            "cuda:1:2",
            "cuda0",
            "metal",
            "cuda:99999999999999999999999",
        ] {
            let err = text.parse::<DeviceChoice>().unwrap_err();
            assert!(matches!(err, PolicyError::Device(_)), "{text}");
            assert!(err.to_string().contains("cpu, cuda or cuda:N"), "{text}");
        }
    }

    #[test]
    fn the_cpu_opens_and_is_named_cpu() {
        let dev = DeviceChoice::Cpu.open().unwrap();
        assert!(dev.is_cpu());
        assert_eq!(device_name(&dev), "cpu");
    }

    #[cfg(not(feature = "cuda"))]
    #[test]
    fn a_gpu_from_a_build_without_cuda_is_an_error_naming_the_feature() {
        for choice in [DeviceChoice::Cuda(0), DeviceChoice::Cuda(2)] {
            let err = choice.open().unwrap_err();
            assert!(matches!(err, PolicyError::Device(_)));
            let text = err.to_string();
            assert!(text.contains("--features cuda"), "{text}");
            assert!(text.contains(&choice.to_string()), "{text}");
        }
        assert!(!cuda_compiled());
    }
}
