//! Checkpoint directories: `config.json` (the [`PolicyConfig`]), `stats.json` (the
//! [`NormStats`]) and `model.safetensors` (every tensor under its `vb.pp(..)` name).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use crate::config::PolicyConfig;
use crate::normalise::NormStats;
use crate::PolicyError;

/// Format tag written into `config.json`.
pub const FORMAT: &str = "nti-policy/1";
/// File of the model configuration.
pub const CONFIG_FILE: &str = "config.json";
/// File of the normalisation statistics.
pub const STATS_FILE: &str = "stats.json";
/// File of the weights.
pub const WEIGHTS_FILE: &str = "model.safetensors";

#[derive(Serialize, Deserialize)]
struct ConfigFile {
    format: String,
    policy: PolicyConfig,
}

fn ckpt_err(path: &Path, reason: impl Into<String>) -> PolicyError {
    PolicyError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

pub(crate) fn read(path: &Path) -> Result<Vec<u8>, PolicyError> {
    std::fs::read(path).map_err(|source| PolicyError::Io {
        path: path.to_path_buf(),
        source,
    })
}

pub(crate) fn write(path: &Path, bytes: &[u8]) -> Result<(), PolicyError> {
    std::fs::write(path, bytes).map_err(|source| PolicyError::Io {
        path: path.to_path_buf(),
        source,
    })
}

pub(crate) fn create_dir(dir: &Path) -> Result<(), PolicyError> {
    std::fs::create_dir_all(dir).map_err(|source| PolicyError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

pub(crate) fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T, PolicyError> {
    let bytes = read(path)?;
    serde_json::from_slice(&bytes).map_err(|e| ckpt_err(path, format!("malformed JSON: {e}")))
}

pub(crate) fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), PolicyError> {
    let text = serde_json::to_string_pretty(value)?;
    write(path, text.as_bytes())
}

/// Writes `config.json`, `stats.json` and `model.safetensors` into `dir` (created).
pub fn save(
    dir: &Path,
    cfg: &PolicyConfig,
    stats: &NormStats,
    varmap: &VarMap,
) -> Result<(), PolicyError> {
    create_dir(dir)?;
    write_json(
        &dir.join(CONFIG_FILE),
        &ConfigFile {
            format: FORMAT.into(),
            policy: cfg.clone(),
        },
    )?;
    write_json(&dir.join(STATS_FILE), stats)?;
    save_tensors(&dir.join(WEIGHTS_FILE), &named_tensors(varmap)?)
}

/// Reads the configuration of a checkpoint directory.
pub fn load_config(dir: &Path) -> Result<PolicyConfig, PolicyError> {
    let path = dir.join(CONFIG_FILE);
    let file: ConfigFile = read_json(&path)?;
    if file.format != FORMAT {
        return Err(ckpt_err(
            &path,
            format!("format `{}` is not `{FORMAT}`", file.format),
        ));
    }
    file.policy.validate()?;
    Ok(file.policy)
}

/// Reads the normalisation statistics of a checkpoint directory.
pub fn load_stats(dir: &Path) -> Result<NormStats, PolicyError> {
    read_json(&dir.join(STATS_FILE))
}

pub(crate) fn named_tensors(varmap: &VarMap) -> Result<HashMap<String, Tensor>, PolicyError> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| PolicyError::Config("variable map lock poisoned".into()))?;
    Ok(data
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect())
}

pub(crate) fn save_tensors(
    path: &Path,
    tensors: &HashMap<String, Tensor>,
) -> Result<(), PolicyError> {
    candle_core::safetensors::save(tensors, path).map_err(|e| ckpt_err(path, e.to_string()))
}

/// Reads every f32 tensor of a safetensors file, with errors that name the file and the
/// tensor (truncated files, other dtypes).
pub(crate) fn load_tensors(
    path: &Path,
    device: &Device,
) -> Result<HashMap<String, Tensor>, PolicyError> {
    let bytes = read(path)?;
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| {
        ckpt_err(
            path,
            format!("not a valid safetensors file (truncated?): {e}"),
        )
    })?;
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(ckpt_err(
                path,
                format!("tensor `{name}` has dtype {:?}, expected F32", view.dtype()),
            ));
        }
        let values: Vec<f32> = view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        let t = Tensor::from_vec(values, view.shape(), device)?;
        out.insert(name, t);
    }
    Ok(out)
}

/// Sets every variable of `varmap` from `tensors` (names and shapes must match).
/// Tensors for which `ignore` holds are skipped; any other unknown tensor is an error
/// (a checkpoint of another configuration).
pub(crate) fn assign(
    varmap: &VarMap,
    mut tensors: HashMap<String, Tensor>,
    path: &Path,
    ignore: &dyn Fn(&str) -> bool,
) -> Result<(), PolicyError> {
    let data = varmap
        .data()
        .lock()
        .map_err(|_| PolicyError::Config("variable map lock poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let var = &data[name];
        let t = tensors.remove(name.as_str()).ok_or_else(|| {
            ckpt_err(
                path,
                format!("tensor `{name}` is missing (checkpoint of another configuration?)"),
            )
        })?;
        if t.dims() != var.dims() {
            return Err(ckpt_err(
                path,
                format!(
                    "tensor `{name}` has shape {:?}, the model expects {:?}",
                    t.dims(),
                    var.dims()
                ),
            ));
        }
        var.set(&t)?;
    }
    let mut extra: Vec<String> = tensors.into_keys().filter(|k| !ignore(k)).collect();
    extra.sort();
    if let Some(first) = extra.first() {
        return Err(ckpt_err(
            path,
            format!(
                "{} unexpected tensor(s), first `{first}` (checkpoint of another configuration?)",
                extra.len()
            ),
        ));
    }
    Ok(())
}

/// Sets every variable of `varmap` from the safetensors file at `path`: names, shapes
/// and dtypes (F32) must match exactly, and no tensor may be left over.
pub fn load_weights(varmap: &VarMap, path: &Path, device: &Device) -> Result<(), PolicyError> {
    assign(varmap, load_tensors(path, device)?, path, &|_| false)
}

/// Path of the weights file of a checkpoint directory.
pub fn weights_path(dir: &Path) -> PathBuf {
    dir.join(WEIGHTS_FILE)
}
