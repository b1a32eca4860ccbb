//! An optional decoded-frame cache: [`FrameCache`].
//!
//! [`FrameCache::build`] decodes every Camera-1 frame of the chosen episodes
//! once (on all cores), optionally downsamples it, and keeps it in memory as
//! `u8` `[H, W, 3]`; with [`FrameCacheConfig::cache_dir`] set it also stores
//! each episode's frames as one safetensors file (a `u8` tensor `frames` of
//! shape `[T, H, W, 3]`), reused while the PNG files are unchanged (a
//! fingerprint of their names, sizes and modification times). The cache is
//! derived data: deleting it is always safe. It knows nothing of a policy:
//! what a model sees of a frame is decided above this crate.

use crate::format::DATA_FILE;
use crate::reader::Dataset;
use crate::stats::FeatureSummary;
use crate::DataError;
use image::imageops::FilterType;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

/// Options of a [`FrameCache`].
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct FrameCacheConfig {
    /// Width and height frames are downsampled to, pixels; `None` keeps the
    /// dataset's resolution.
    pub size_px: Option<(u32, u32)>,
    /// Where decoded frames are cached on disk; `None` keeps them in memory
    /// only.
    pub cache_dir: Option<PathBuf>,
    /// Decoding threads; 0 uses every core.
    pub threads: usize,
}

#[derive(Debug, Clone)]
struct CachedEpisode {
    position: usize,
    /// `[T, H, W, 3]` u8.
    frames: Vec<u8>,
    len: usize,
}

/// The decoded frames of a set of episodes; see the module docs.
#[derive(Debug, Clone)]
pub struct FrameCache {
    width_px: u32,
    height_px: u32,
    episodes: Vec<CachedEpisode>,
    cache_hits: usize,
}

fn fingerprint(dataset: &Dataset, position: usize, w: u32, h: u32) -> Result<String, DataError> {
    let e = dataset.episode(position)?;
    let mut hasher = crc32fast::Hasher::new();
    hasher.update(&w.to_le_bytes());
    hasher.update(&h.to_le_bytes());
    for k in 0..e.values.len() {
        let p = e.frame_path(k);
        let m = fs::metadata(&p).map_err(DataError::io(&p))?;
        hasher.update(p.to_string_lossy().as_bytes());
        hasher.update(&m.len().to_le_bytes());
        let mtime = m
            .modified()
            .ok()
            .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
            .map_or(0, |d| d.as_nanos());
        hasher.update(&mtime.to_le_bytes());
    }
    let data = e.dir.join(DATA_FILE);
    let m = fs::metadata(&data).map_err(DataError::io(&data))?;
    hasher.update(&m.len().to_le_bytes());
    Ok(format!("{:08x}-{}", hasher.finalize(), e.values.len()))
}

fn cache_path(
    dir: &Path,
    dataset: &Dataset,
    position: usize,
    w: u32,
    h: u32,
) -> Result<PathBuf, DataError> {
    let index = dataset.episode(position)?.meta.episode_index;
    Ok(dir.join(format!("episode_{index:06}_{w}x{h}.safetensors")))
}

fn read_cache(path: &Path, fp: &str, expected_len: usize) -> Option<Vec<u8>> {
    let bytes = fs::read(path).ok()?;
    let (_, meta) = SafeTensors::read_metadata(&bytes).ok()?;
    if meta.metadata().as_ref()?.get("fingerprint")? != fp {
        return None;
    }
    let st = SafeTensors::deserialize(&bytes).ok()?;
    let t = st.tensor("frames").ok()?;
    (t.dtype() == Dtype::U8 && t.data().len() == expected_len).then(|| t.data().to_vec())
}

fn write_cache(path: &Path, fp: &str, frames: &[u8], shape: Vec<usize>) -> Result<(), DataError> {
    let st_err = |e: safetensors::SafeTensorError| DataError::Safetensors {
        path: path.to_path_buf(),
        message: e.to_string(),
    };
    let view = TensorView::new(Dtype::U8, shape, frames).map_err(st_err)?;
    let meta = HashMap::from([("fingerprint".to_string(), fp.to_string())]);
    let bytes = safetensors::serialize([("frames", view)], Some(meta)).map_err(st_err)?;
    let tmp = path.with_extension("tmp");
    fs::write(&tmp, bytes).map_err(DataError::io(&tmp))?;
    fs::rename(&tmp, path).map_err(DataError::io(path))
}

/// Area-average downsampling by the integer factors `src / (w, h)`: every
/// output pixel is the rounded mean of its block (exact anti-aliasing, and
/// several times faster than a general resampling filter).
fn box_downsample(src: &image::RgbImage, w: u32, h: u32, dst: &mut [u8]) {
    let (fx, fy) = ((src.width() / w) as usize, (src.height() / h) as usize);
    let (w, h, sw) = (w as usize, h as usize, src.width() as usize);
    let raw = src.as_raw();
    let n = (fx * fy) as u32;
    let mut row = vec![0u32; 3 * w];
    for oy in 0..h {
        row.fill(0);
        for sy in oy * fy..(oy + 1) * fy {
            let line = &raw[3 * sw * sy..3 * sw * (sy + 1)];
            for (ox, acc) in row.chunks_exact_mut(3).enumerate() {
                for px in line[3 * fx * ox..3 * fx * (ox + 1)].chunks_exact(3) {
                    acc[0] += u32::from(px[0]);
                    acc[1] += u32::from(px[1]);
                    acc[2] += u32::from(px[2]);
                }
            }
        }
        for (o, acc) in dst[3 * w * oy..3 * w * (oy + 1)].iter_mut().zip(&row) {
            *o = ((acc + n / 2) / n) as u8;
        }
    }
}

/// Decode and downsample every frame of one episode, on `threads` threads.
fn decode_episode(
    dataset: &Dataset,
    position: usize,
    w: u32,
    h: u32,
    threads: usize,
) -> Result<Vec<u8>, DataError> {
    let len = dataset.episode(position)?.values.len();
    let frame_bytes = (w * h * 3) as usize;
    let mut out = vec![0u8; len * frame_bytes];
    let per = len.div_ceil(threads.max(1)).max(1);
    std::thread::scope(|scope| {
        let handles: Vec<_> = out
            .chunks_mut(per * frame_bytes)
            .enumerate()
            .map(|(chunk, buf)| {
                scope.spawn(move || -> Result<(), DataError> {
                    for (j, dst) in buf.chunks_mut(frame_bytes).enumerate() {
                        let img = dataset.read_frame(position, chunk * per + j)?;
                        let (sw, sh) = img.dimensions();
                        if (sw, sh) == (w, h) {
                            dst.copy_from_slice(img.as_raw());
                        } else if sw % w == 0 && sh % h == 0 {
                            box_downsample(&img, w, h, dst);
                        } else {
                            let small = image::imageops::resize(&img, w, h, FilterType::Triangle);
                            dst.copy_from_slice(small.as_raw());
                        }
                    }
                    Ok(())
                })
            })
            .collect();
        for hdl in handles {
            match hdl.join() {
                Ok(r) => r?,
                Err(_) => return Err(DataError::Config("a frame decoding thread panicked".into())),
            }
        }
        Ok(())
    })?;
    Ok(out)
}

impl FrameCache {
    /// Decode the frames of the episodes of `dataset` at `positions` (for
    /// instance [`crate::FilterReport::kept_positions`]).
    pub fn build(
        dataset: &Dataset,
        positions: &[usize],
        config: &FrameCacheConfig,
    ) -> Result<Self, DataError> {
        let (w, h) = match config.size_px {
            Some(size) => size,
            None => dataset.info().frame_size()?,
        };
        if w == 0 || h == 0 {
            return Err(DataError::Config(
                "the cached frame size must be positive".into(),
            ));
        }
        let threads = if config.threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            config.threads
        };
        if let Some(dir) = &config.cache_dir {
            fs::create_dir_all(dir).map_err(DataError::io(dir))?;
        }
        let frame_bytes = (w * h * 3) as usize;
        let mut episodes = Vec::with_capacity(positions.len());
        let mut cache_hits = 0;
        for &position in positions {
            let len = dataset.episode(position)?.values.len();
            let frames = match &config.cache_dir {
                Some(dir) => {
                    let fp = fingerprint(dataset, position, w, h)?;
                    let path = cache_path(dir, dataset, position, w, h)?;
                    match read_cache(&path, &fp, len * frame_bytes) {
                        Some(f) => {
                            cache_hits += 1;
                            f
                        }
                        None => {
                            let f = decode_episode(dataset, position, w, h, threads)?;
                            write_cache(&path, &fp, &f, vec![len, h as usize, w as usize, 3])?;
                            f
                        }
                    }
                }
                None => decode_episode(dataset, position, w, h, threads)?,
            };
            episodes.push(CachedEpisode {
                position,
                frames,
                len,
            });
        }
        Ok(Self {
            width_px: w,
            height_px: h,
            episodes,
            cache_hits,
        })
    }

    /// `[H, W, 3]` of every cached frame.
    pub fn frame_shape(&self) -> [usize; 3] {
        [self.height_px as usize, self.width_px as usize, 3]
    }

    /// The dataset positions of the cached episodes, in the order given to
    /// [`FrameCache::build`].
    pub fn positions(&self) -> Vec<usize> {
        self.episodes.iter().map(|e| e.position).collect()
    }

    /// Number of cached frames (every step of every cached episode).
    pub fn frame_count(&self) -> usize {
        self.episodes.iter().map(|e| e.len).sum()
    }

    /// Episodes whose frames came from the disk cache when the cache was built.
    pub fn cache_hits(&self) -> usize {
        self.cache_hits
    }

    fn episode(&self, position: usize, step: usize) -> Result<&CachedEpisode, DataError> {
        self.episodes
            .iter()
            .find(|e| e.position == position)
            .ok_or(DataError::NoSuchFrame {
                position,
                step,
                len: 0,
            })
    }

    /// Every frame of the episode at dataset `position`, `[T, H, W, 3]` u8.
    pub fn episode_frames(&self, position: usize) -> Result<&[u8], DataError> {
        Ok(&self.episode(position, 0)?.frames)
    }

    /// Frame `step` of the episode at dataset `position`, `[H, W, 3]` u8.
    pub fn frame(&self, position: usize, step: usize) -> Result<&[u8], DataError> {
        let e = self.episode(position, step)?;
        if step >= e.len {
            return Err(DataError::NoSuchFrame {
                position,
                step,
                len: e.len,
            });
        }
        let fb: usize = self.frame_shape().iter().product();
        Ok(&e.frames[step * fb..(step + 1) * fb])
    }

    /// Frame `step` of the episode at dataset `position` as an image.
    pub fn frame_image(&self, position: usize, step: usize) -> Result<image::RgbImage, DataError> {
        let raw = self.frame(position, step)?.to_vec();
        image::RgbImage::from_raw(self.width_px, self.height_px, raw).ok_or_else(|| {
            DataError::Config("a cached frame does not have the cache's size".into())
        })
    }

    /// Per-channel statistics (R, G, B) of every cached pixel, in the `[0, 1]`
    /// scale (`value / 255`). Computed on each call.
    pub fn channel_stats(&self) -> FeatureSummary {
        let mut sum = [0u64; 3];
        let mut sum_sq = [0u64; 3];
        let mut min = [u8::MAX; 3];
        let mut max = [0u8; 3];
        let mut n = 0u64;
        for e in &self.episodes {
            for px in e.frames.chunks_exact(3) {
                for c in 0..3 {
                    let v = px[c];
                    sum[c] += u64::from(v);
                    sum_sq[c] += u64::from(v) * u64::from(v);
                    min[c] = min[c].min(v);
                    max[c] = max[c].max(v);
                }
            }
            n += (e.frames.len() / 3) as u64;
        }
        let nf = n.max(1) as f64;
        // Integer sums are exact, so the one-pass variance has no
        // cancellation beyond the final division.
        let mean: Vec<f64> = sum.iter().map(|s| *s as f64 / nf).collect();
        let std = (0..3)
            .map(|c| ((sum_sq[c] as f64 / nf - mean[c] * mean[c]).max(0.0)).sqrt() / 255.0)
            .collect();
        FeatureSummary {
            mean: mean.iter().map(|m| m / 255.0).collect(),
            std,
            min: min.iter().map(|v| f64::from(*v) / 255.0).collect(),
            max: max.iter().map(|v| f64::from(*v) / 255.0).collect(),
            count: n as usize,
        }
    }
}
