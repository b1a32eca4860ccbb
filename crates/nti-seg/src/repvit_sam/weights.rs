//! Reading a RepViT-SAM checkpoint (safetensors, the official state dict's names) with
//! errors that name the tensor: missing, mis-shaped, of an unusable dtype, cut short by
//! a truncated file, or present but unknown to the model.

use std::cell::RefCell;
use std::collections::{BTreeSet, HashMap};

use candle_core::{DType, Device, Tensor};

use crate::SegError;

/// One tensor's entry in the safetensors header.
#[derive(Debug, Clone)]
struct Entry {
    dtype: String,
    shape: Vec<usize>,
    /// Byte range inside the data section.
    start: usize,
    end: usize,
}

/// A safetensors checkpoint held in memory, with a record of which tensors the model
/// asked for (so that unexpected ones can be reported).
#[derive(Debug)]
pub struct Checkpoint {
    label: String,
    bytes: Vec<u8>,
    data_start: usize,
    entries: HashMap<String, Entry>,
    used: RefCell<BTreeSet<String>>,
}

impl Checkpoint {
    /// Reads the file at `path`.
    pub fn open(path: impl AsRef<std::path::Path>) -> Result<Self, SegError> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| SegError::Checkpoint {
            path: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_bytes(bytes, path.display().to_string())
    }

    /// Parses a safetensors file already in memory; `label` names it in errors.
    pub fn from_bytes(bytes: Vec<u8>, label: impl Into<String>) -> Result<Self, SegError> {
        let label = label.into();
        let bad = |reason: String| SegError::Checkpoint {
            path: label.clone(),
            reason,
        };
        let Some(len_bytes) = bytes.get(..8) else {
            return Err(bad(format!(
                "{} bytes: too short for a safetensors header",
                bytes.len()
            )));
        };
        let header_len = u64::from_le_bytes(len_bytes.try_into().unwrap_or([0; 8]));
        let data_start = usize::try_from(header_len)
            .ok()
            .and_then(|n| n.checked_add(8))
            .filter(|&end| end <= bytes.len())
            .ok_or_else(|| {
                bad(format!(
                    "header of {header_len} bytes does not fit the file's {} bytes \
                     (truncated, or not a safetensors file)",
                    bytes.len()
                ))
            })?;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..data_start])
            .map_err(|e| bad(format!("header is not JSON: {e}")))?;
        let serde_json::Value::Object(map) = header else {
            return Err(bad("header is not a JSON object".into()));
        };
        let mut entries = HashMap::new();
        for (name, v) in map {
            if name == "__metadata__" {
                continue;
            }
            let field = |k: &str| v.get(k);
            let dtype = field("dtype").and_then(|d| d.as_str()).map(str::to_owned);
            let shape = field("shape").and_then(|s| s.as_array()).and_then(|a| {
                a.iter()
                    .map(|d| d.as_u64().and_then(|d| usize::try_from(d).ok()))
                    .collect::<Option<Vec<usize>>>()
            });
            let offsets = field("data_offsets")
                .and_then(|s| s.as_array())
                .and_then(|a| {
                    a.iter()
                        .map(|d| d.as_u64().and_then(|d| usize::try_from(d).ok()))
                        .collect::<Option<Vec<usize>>>()
                });
            let (Some(dtype), Some(shape), Some(offsets)) = (dtype, shape, offsets) else {
                return Err(SegError::CheckpointTensor {
                    path: label,
                    tensor: name,
                    reason: "header entry lacks dtype, shape or data_offsets".into(),
                });
            };
            let &[start, end] = offsets.as_slice() else {
                return Err(SegError::CheckpointTensor {
                    path: label,
                    tensor: name,
                    reason: format!("data_offsets {offsets:?} is not [start, end]"),
                });
            };
            entries.insert(
                name,
                Entry {
                    dtype,
                    shape,
                    start,
                    end,
                },
            );
        }
        Ok(Self {
            label,
            bytes,
            data_start,
            entries,
            used: RefCell::new(BTreeSet::new()),
        })
    }

    /// The file's name in errors.
    pub fn label(&self) -> &str {
        &self.label
    }

    /// Names of every tensor in the file, sorted.
    pub fn names(&self) -> Vec<&str> {
        let mut v: Vec<&str> = self.entries.keys().map(String::as_str).collect();
        v.sort_unstable();
        v
    }

    fn tensor_error(&self, name: &str, reason: String) -> SegError {
        SegError::CheckpointTensor {
            path: self.label.clone(),
            tensor: name.to_owned(),
            reason,
        }
    }

    /// The tensor `name` as f32 on `device`, which must have `shape`.
    pub fn get(&self, name: &str, shape: &[usize], device: &Device) -> Result<Tensor, SegError> {
        let e = self.entries.get(name).ok_or_else(|| {
            self.tensor_error(
                name,
                format!(
                    "missing (the file has {} tensors; is it a RepViT-SAM checkpoint \
                     converted with scripts/convert_repvit_sam.py, for this config?)",
                    self.entries.len()
                ),
            )
        })?;
        if e.shape != shape {
            return Err(self.tensor_error(
                name,
                format!("shape {:?}, the model expects {shape:?}", e.shape),
            ));
        }
        let dtype = match e.dtype.as_str() {
            "F32" => DType::F32,
            "F16" => DType::F16,
            "BF16" => DType::BF16,
            other => {
                return Err(self.tensor_error(
                    name,
                    format!("dtype {other}; floating-point F32, F16 or BF16 expected"),
                ))
            }
        };
        let elems: usize = shape.iter().product();
        let want = elems * dtype.size_in_bytes();
        let (start, end) = (
            self.data_start.saturating_add(e.start),
            self.data_start.saturating_add(e.end),
        );
        if e.end < e.start || e.end - e.start != want {
            return Err(self.tensor_error(
                name,
                format!(
                    "data_offsets [{}, {}) hold {} bytes, {want} expected for {shape:?} {}",
                    e.start,
                    e.end,
                    e.end.saturating_sub(e.start),
                    e.dtype
                ),
            ));
        }
        if end > self.bytes.len() {
            return Err(self.tensor_error(
                name,
                format!(
                    "its data ends at byte {end} but the file has {} bytes (truncated file)",
                    self.bytes.len()
                ),
            ));
        }
        self.used.borrow_mut().insert(name.to_owned());
        let t = Tensor::from_raw_buffer(&self.bytes[start..end], dtype, shape, device)
            .and_then(|t| t.to_dtype(DType::F32))
            .map_err(|err| self.tensor_error(name, err.to_string()))?;
        Ok(t)
    }

    /// The tensor `name` as a flat f32 vector of `shape`.
    pub fn get_vec(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, SegError> {
        let t = self.get(name, shape, &Device::Cpu)?;
        t.flatten_all()
            .and_then(|t| t.to_vec1::<f32>())
            .map_err(|err| self.tensor_error(name, err.to_string()))
    }

    /// Fails on the first tensor under one of `prefixes` that no `get` asked for
    /// (batch norms' `num_batches_tracked` counters excepted).
    pub fn check_all_used(&self, prefixes: &[&str]) -> Result<(), SegError> {
        let used = self.used.borrow();
        for name in self.names() {
            if !prefixes.iter().any(|p| name.starts_with(p))
                || name.ends_with("num_batches_tracked")
                || used.contains(name)
            {
                continue;
            }
            return Err(self.tensor_error(
                name,
                "not part of the model this config describes (a different RepViT-SAM \
                 variant, or a wrong config?)"
                    .into(),
            ));
        }
        Ok(())
    }
}

/// A view of a [`Checkpoint`] under a name prefix, as candle-nn's `VarBuilder::pp`:
/// `w.pp("neck").pp(0).vec("weight", ..)` reads `image_encoder.neck.0.weight` when `w`
/// is at `image_encoder`, so every official tensor name can be found by grepping the
/// code that reads it.
#[derive(Debug, Clone)]
pub(crate) struct Weights<'a> {
    ckpt: &'a Checkpoint,
    prefix: String,
}

impl<'a> Weights<'a> {
    /// The root view (no prefix).
    pub(crate) fn root(ckpt: &'a Checkpoint) -> Self {
        Self {
            ckpt,
            prefix: String::new(),
        }
    }

    /// The view one level down, at `prefix.name`.
    pub(crate) fn pp(&self, name: impl std::fmt::Display) -> Weights<'a> {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        };
        Weights {
            ckpt: self.ckpt,
            prefix,
        }
    }

    fn full(&self, name: &str) -> String {
        if self.prefix.is_empty() {
            name.to_owned()
        } else {
            format!("{}.{name}", self.prefix)
        }
    }

    /// The tensor `prefix.name` of `shape`, as a Candle tensor on `device`.
    pub(crate) fn tensor(
        &self,
        name: &str,
        shape: &[usize],
        device: &Device,
    ) -> Result<Tensor, SegError> {
        self.ckpt.get(&self.full(name), shape, device)
    }

    /// The tensor `prefix.name` of `shape`, as a flat f32 vector.
    pub(crate) fn vec(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>, SegError> {
        self.ckpt.get_vec(&self.full(name), shape)
    }
}
