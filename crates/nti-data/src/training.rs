//! Training samples for nti-policy: the observation at step `t` with the
//! action chunk `t..t+k` and its padding mask, from frames decoded once.
//!
//! [`TrainingSet::build`] decodes every Camera-1 frame of the chosen
//! episodes once (on all cores), downsamples it to the training resolution
//! and keeps it in memory as `u8`; with [`TrainingConfig::cache_dir`] set it
//! also stores each episode's frames as one safetensors file (a `u8`
//! tensor `frames` of shape `[T, H, W, 3]`), reused while the PNG files are
//! unchanged (a fingerprint of their names, sizes and modification times).
//! Samples and batches are flat `Vec<f32>` buffers in row-major order with
//! their shapes documented, ready for `candle_core::Tensor::from_vec`.

use crate::format::features;
use crate::reader::Dataset;
use crate::stats::{DatasetStats, FeatureStats};
use crate::writer::DATA_FILE;
use crate::DataError;
use image::imageops::FilterType;
use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::fs;
use std::path::{Path, PathBuf};

/// Options of a [`TrainingSet`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainingConfig {
    /// Actions per chunk, `k` (paper: 80).
    pub chunk_size: usize,
    /// Width frames are downsampled to, pixels.
    pub image_width_px: u32,
    /// Height frames are downsampled to, pixels.
    pub image_height_px: u32,
    /// Z-score `state`, `ee_force` and `actions` with the set's
    /// [`DatasetStats`] (images stay in `[0, 1]`).
    pub normalize: bool,
    /// Where decoded frames are cached on disk; `None` keeps them in memory
    /// only.
    pub cache_dir: Option<PathBuf>,
    /// Decoding threads; 0 uses every core.
    pub threads: usize,
}

impl Default for TrainingConfig {
    /// Chunk of 80 (paper), 160 × 120 frames (a quarter of Camera 1's
    /// 640 × 480 in each direction), normalised, memory cache only.
    fn default() -> Self {
        Self {
            chunk_size: 80,
            image_width_px: 160,
            image_height_px: 120,
            normalize: true,
            cache_dir: None,
            threads: 0,
        }
    }
}

/// One training sample.
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingSample {
    /// Position of the episode in the [`Dataset`].
    pub episode_position: usize,
    /// The step `t` within the episode.
    pub step: usize,
    /// Camera-1 frame at `t`, `[3, H, W]`, RGB in `[0, 1]`.
    pub image: Vec<f32>,
    /// `observation.state` at `t`, `[3]` (x, z, θ; normalised if configured).
    pub state: Vec<f32>,
    /// `observation.ee_force` at `t`, `[3]` (normalised if configured).
    pub ee_force: Vec<f32>,
    /// Actions `t..t+k`, `[k, 3]` (normalised if configured); rows past the
    /// episode's end are zero.
    pub actions: Vec<f32>,
    /// `[k]`: true where the action row is padding past the episode's end.
    pub action_is_pad: Vec<bool>,
}

/// A batch of samples as flat buffers.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrainingBatch {
    /// Number of samples `B`.
    pub batch_size: usize,
    /// Chunk size `k`.
    pub chunk_size: usize,
    /// Image height `H`, pixels.
    pub height_px: usize,
    /// Image width `W`, pixels.
    pub width_px: usize,
    /// `[B, 3, H, W]`, RGB in `[0, 1]`.
    pub images: Vec<f32>,
    /// `[B, 3]`.
    pub state: Vec<f32>,
    /// `[B, 3]`.
    pub ee_force: Vec<f32>,
    /// `[B, k, 3]`.
    pub actions: Vec<f32>,
    /// `[B, k]`, 1 where the action is padding.
    pub action_is_pad: Vec<u8>,
}

#[derive(Debug, Clone)]
struct CachedEpisode {
    position: usize,
    /// `[T, H, W, 3]` u8.
    frames: Vec<u8>,
    state: Vec<f32>,
    ee_force: Vec<f32>,
    actions: Vec<f32>,
    len: usize,
}

/// Training samples over a set of episodes with their frames decoded once;
/// see the module docs.
#[derive(Debug, Clone)]
pub struct TrainingSet {
    config: TrainingConfig,
    stats: DatasetStats,
    episodes: Vec<CachedEpisode>,
    /// (episode slot, step) of every sample.
    index: Vec<(usize, usize)>,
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

impl TrainingSet {
    /// Build the set over the episodes of `dataset` at `positions` (for
    /// instance [`crate::FilterReport::kept_positions`]). Statistics are
    /// computed over the same episodes.
    pub fn build(
        dataset: &Dataset,
        positions: &[usize],
        config: TrainingConfig,
    ) -> Result<Self, DataError> {
        if config.chunk_size == 0 {
            return Err(DataError::Config("chunk_size must be at least 1".into()));
        }
        if config.image_width_px == 0 || config.image_height_px == 0 {
            return Err(DataError::Config(
                "the training image size must be positive".into(),
            ));
        }
        let (w, h) = (config.image_width_px, config.image_height_px);
        let threads = if config.threads == 0 {
            std::thread::available_parallelism().map_or(1, |n| n.get())
        } else {
            config.threads
        };
        let stats = DatasetStats::compute(dataset, positions)?;
        if let Some(dir) = &config.cache_dir {
            fs::create_dir_all(dir).map_err(DataError::io(dir))?;
        }
        let mut episodes = Vec::with_capacity(positions.len());
        let mut index = Vec::new();
        let mut cache_hits = 0;
        for (slot, &position) in positions.iter().enumerate() {
            let e = dataset.episode(position)?;
            let len = e.values.len();
            let frame_bytes = (w * h * 3) as usize;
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
            let mut state: Vec<f32> = e
                .values
                .iter()
                .flat_map(|v| v.pose.to_array())
                .map(|x| x as f32)
                .collect();
            let mut ee_force: Vec<f32> = e
                .values
                .iter()
                .flat_map(|v| v.ee_force.to_array())
                .map(|x| x as f32)
                .collect();
            let mut actions: Vec<f32> = e
                .values
                .iter()
                .flat_map(|v| v.action.to_array())
                .map(|x| x as f32)
                .collect();
            if config.normalize {
                stats.get(features::STATE)?.normalize(&mut state);
                stats.get(features::EE_FORCE)?.normalize(&mut ee_force);
                stats.get(features::ACTION)?.normalize(&mut actions);
            }
            index.extend((0..len).map(|t| (slot, t)));
            episodes.push(CachedEpisode {
                position,
                frames,
                state,
                ee_force,
                actions,
                len,
            });
        }
        Ok(Self {
            config,
            stats,
            episodes,
            index,
            cache_hits,
        })
    }

    /// Number of samples (every step of every episode).
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// Whether there is no sample.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// The configuration used.
    pub fn config(&self) -> &TrainingConfig {
        &self.config
    }

    /// Statistics over the set's episodes (for normalising at inference).
    pub fn stats(&self) -> &DatasetStats {
        &self.stats
    }

    /// Episodes whose frames came from the disk cache when the set was built.
    pub fn cache_hits(&self) -> usize {
        self.cache_hits
    }

    /// `[3, H, W]` of the images.
    pub fn image_shape(&self) -> [usize; 3] {
        [
            3,
            self.config.image_height_px as usize,
            self.config.image_width_px as usize,
        ]
    }

    /// Per-channel statistics (R, G, B) of the cached training frames, in
    /// the `[0, 1]` scale of [`TrainingSample::image`] (LeRobot keeps the
    /// same for its image features). Computed on each call.
    pub fn image_stats(&self) -> FeatureStats {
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
        FeatureStats {
            mean: mean.iter().map(|m| m / 255.0).collect(),
            std,
            min: min.iter().map(|v| f64::from(*v) / 255.0).collect(),
            max: max.iter().map(|v| f64::from(*v) / 255.0).collect(),
            count: n as usize,
        }
    }

    /// The sample indices of each episode, in the order of the positions
    /// the set was built from. Samples of one episode are contiguous and in
    /// step order, so `range.start + t` is step `t`: consecutive indices
    /// inside one range form the windows of consecutive steps a recurrent
    /// decoder is unrolled over.
    pub fn episode_ranges(&self) -> Vec<std::ops::Range<usize>> {
        let mut start = 0;
        self.episodes
            .iter()
            .map(|e| {
                let r = start..start + e.len;
                start += e.len;
                r
            })
            .collect()
    }

    /// The cached frame of sample `i` as `[H, W, 3]` u8.
    pub fn frame_u8(&self, i: usize) -> Result<&[u8], DataError> {
        let (slot, t) = *self.index.get(i).ok_or(DataError::NoSuchSample {
            index: i,
            len: self.index.len(),
        })?;
        let fb = self.image_shape().iter().product::<usize>();
        Ok(&self.episodes[slot].frames[t * fb..(t + 1) * fb])
    }

    fn fill(
        &self,
        i: usize,
        image: &mut [f32],
        state: &mut [f32],
        force: &mut [f32],
        actions: &mut [f32],
        pad: &mut [u8],
    ) -> Result<(usize, usize), DataError> {
        let (slot, t) = *self.index.get(i).ok_or(DataError::NoSuchSample {
            index: i,
            len: self.index.len(),
        })?;
        let e = &self.episodes[slot];
        let [_, h, w] = self.image_shape();
        let hw = h * w;
        let frame = &e.frames[t * hw * 3..(t + 1) * hw * 3];
        for (p, px) in frame.chunks_exact(3).enumerate() {
            image[p] = f32::from(px[0]) / 255.0;
            image[hw + p] = f32::from(px[1]) / 255.0;
            image[2 * hw + p] = f32::from(px[2]) / 255.0;
        }
        state.copy_from_slice(&e.state[3 * t..3 * t + 3]);
        force.copy_from_slice(&e.ee_force[3 * t..3 * t + 3]);
        let k = self.config.chunk_size;
        for j in 0..k {
            let s = t + j;
            if s < e.len {
                actions[3 * j..3 * j + 3].copy_from_slice(&e.actions[3 * s..3 * s + 3]);
                pad[j] = 0;
            } else {
                actions[3 * j..3 * j + 3].fill(0.0);
                pad[j] = 1;
            }
        }
        Ok((e.position, t))
    }

    /// Sample `i` (in `0..len()`).
    pub fn sample(&self, i: usize) -> Result<TrainingSample, DataError> {
        let k = self.config.chunk_size;
        let mut image = vec![0.0; self.image_shape().iter().product()];
        let mut state = vec![0.0; 3];
        let mut ee_force = vec![0.0; 3];
        let mut actions = vec![0.0; 3 * k];
        let mut pad = vec![0u8; k];
        let (episode_position, step) = self.fill(
            i,
            &mut image,
            &mut state,
            &mut ee_force,
            &mut actions,
            &mut pad,
        )?;
        Ok(TrainingSample {
            episode_position,
            step,
            image,
            state,
            ee_force,
            actions,
            action_is_pad: pad.into_iter().map(|p| p == 1).collect(),
        })
    }

    /// The samples at `indices` as one batch.
    pub fn batch(&self, indices: &[usize]) -> Result<TrainingBatch, DataError> {
        let b = indices.len();
        let k = self.config.chunk_size;
        let [_, h, w] = self.image_shape();
        let img = 3 * h * w;
        let mut batch = TrainingBatch {
            batch_size: b,
            chunk_size: k,
            height_px: h,
            width_px: w,
            images: vec![0.0; b * img],
            state: vec![0.0; b * 3],
            ee_force: vec![0.0; b * 3],
            actions: vec![0.0; b * k * 3],
            action_is_pad: vec![0; b * k],
        };
        for (n, &i) in indices.iter().enumerate() {
            self.fill(
                i,
                &mut batch.images[n * img..(n + 1) * img],
                &mut batch.state[3 * n..3 * n + 3],
                &mut batch.ee_force[3 * n..3 * n + 3],
                &mut batch.actions[3 * k * n..3 * k * (n + 1)],
                &mut batch.action_is_pad[k * n..k * (n + 1)],
            )?;
        }
        Ok(batch)
    }
}
