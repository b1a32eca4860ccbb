//! LeRobot's feature statistics: per episode (the `stats/…` columns of the
//! episodes table) and aggregated over the dataset (`meta/stats.json`).
//!
//! Each feature gets `min`, `max`, `mean`, `std` (population), `count` and
//! the quantiles `q01, q10, q50, q90, q99`, per component. Image features
//! get them per colour channel over every pixel of every frame, scaled to
//! [0, 1], shaped `[3, 1, 1]`; `count` is then the number of frames, as in
//! LeRobot. Quantiles of an episode are exact (linear interpolation between
//! order statistics, numpy's default; LeRobot estimates them from a
//! histogram); the dataset's are the count-weighted mean of the episodes',
//! and its mean and variance combine the episodes' exactly, as LeRobot's
//! `aggregate_stats` does.

use image::RgbImage;
use serde_json::{json, Value};

/// The quantiles LeRobot records, with their key names.
pub(crate) const QUANTILES: [(&str, f64); 5] = [
    ("q01", 0.01),
    ("q10", 0.10),
    ("q50", 0.50),
    ("q90", 0.90),
    ("q99", 0.99),
];

/// How a feature's statistics are written.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum StatKind {
    /// A float vector: every statistic a list of floats.
    Float,
    /// An int64 scalar: `min` and `max` are integers.
    Int,
    /// An image: per channel, `[3, 1, 1]`.
    Image,
}

/// One feature's statistics, each a value per component (per channel for
/// images).
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct FeatureStats {
    pub kind: StatKind,
    pub min: Vec<f64>,
    pub max: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub count: u64,
    /// In the order of [`QUANTILES`].
    pub quantiles: [Vec<f64>; 5],
}

/// The value at quantile `q` of `sorted` (non-empty), interpolating
/// linearly between the order statistics around `q (n - 1)`.
fn quantile_sorted(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let lo = pos.floor() as usize;
    let hi = (lo + 1).min(sorted.len() - 1);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// Statistics of a vector feature given as one column of values per
/// component (each column non-empty, all of one length).
pub(crate) fn vector_stats(components: &[Vec<f64>], kind: StatKind) -> FeatureStats {
    let n = components.first().map_or(0, Vec::len);
    let mut s = FeatureStats {
        kind,
        min: Vec::new(),
        max: Vec::new(),
        mean: Vec::new(),
        std: Vec::new(),
        count: n as u64,
        quantiles: Default::default(),
    };
    for column in components {
        let mut sorted = column.clone();
        sorted.sort_by(f64::total_cmp);
        let mean = column.iter().sum::<f64>() / n as f64;
        let var = column.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        s.min.push(sorted[0]);
        s.max.push(sorted[n - 1]);
        s.mean.push(mean);
        s.std.push(var.sqrt());
        for (i, (_, q)) in QUANTILES.iter().enumerate() {
            s.quantiles[i].push(quantile_sorted(&sorted, *q));
        }
    }
    s
}

/// Per-channel histograms of an episode's frames.
#[derive(Debug, Clone)]
pub(crate) struct ImageStatsAccumulator {
    histograms: [[u64; 256]; 3],
    frames: u64,
}

impl ImageStatsAccumulator {
    pub(crate) fn new() -> Self {
        Self {
            histograms: [[0; 256]; 3],
            frames: 0,
        }
    }

    pub(crate) fn add(&mut self, frame: &RgbImage) {
        for p in frame.pixels() {
            for c in 0..3 {
                self.histograms[c][usize::from(p[c])] += 1;
            }
        }
        self.frames += 1;
    }

    /// The statistics of the frames added (at least one), scaled to [0, 1].
    pub(crate) fn finish(&self) -> FeatureStats {
        let mut s = FeatureStats {
            kind: StatKind::Image,
            min: Vec::new(),
            max: Vec::new(),
            mean: Vec::new(),
            std: Vec::new(),
            count: self.frames,
            quantiles: Default::default(),
        };
        for hist in &self.histograms {
            let n: u64 = hist.iter().sum();
            // The k-th smallest pixel value (0-based).
            let order = |k: u64| -> f64 {
                let mut seen = 0;
                for (v, &c) in hist.iter().enumerate() {
                    seen += c;
                    if seen > k {
                        return v as f64;
                    }
                }
                255.0
            };
            let sum: f64 = hist
                .iter()
                .enumerate()
                .map(|(v, &c)| v as f64 * c as f64)
                .sum();
            let mean = sum / n as f64;
            let var = hist
                .iter()
                .enumerate()
                .map(|(v, &c)| (v as f64 - mean) * (v as f64 - mean) * c as f64)
                .sum::<f64>()
                / n as f64;
            s.min.push(order(0) / 255.0);
            s.max.push(order(n - 1) / 255.0);
            s.mean.push(mean / 255.0);
            s.std.push(var.sqrt() / 255.0);
            for (i, (_, q)) in QUANTILES.iter().enumerate() {
                let pos = q * (n - 1) as f64;
                let lo = pos.floor() as u64;
                let (a, b) = (order(lo), order((lo + 1).min(n - 1)));
                s.quantiles[i].push((a + (b - a) * (pos - lo as f64)) / 255.0);
            }
        }
        s
    }
}

/// The dataset's statistics from its episodes' (non-empty, one kind and
/// width): extrema of extrema, count-weighted means, the exact combined
/// variance, count-weighted quantiles.
pub(crate) fn aggregate(episodes: &[&FeatureStats]) -> FeatureStats {
    let first = episodes[0];
    let width = first.mean.len();
    let total: u64 = episodes.iter().map(|s| s.count).sum();
    let weight = |s: &FeatureStats| s.count as f64 / total as f64;
    let mut out = FeatureStats {
        kind: first.kind,
        min: vec![f64::INFINITY; width],
        max: vec![f64::NEG_INFINITY; width],
        mean: vec![0.0; width],
        std: vec![0.0; width],
        count: total,
        quantiles: std::array::from_fn(|_| vec![0.0; width]),
    };
    for s in episodes {
        for j in 0..width {
            out.min[j] = out.min[j].min(s.min[j]);
            out.max[j] = out.max[j].max(s.max[j]);
            out.mean[j] += s.mean[j] * weight(s);
            for (q, v) in out.quantiles.iter_mut().zip(&s.quantiles) {
                q[j] += v[j] * weight(s);
            }
        }
    }
    for j in 0..width {
        let var: f64 = episodes
            .iter()
            .map(|s| (s.std[j] * s.std[j] + (s.mean[j] - out.mean[j]).powi(2)) * weight(s))
            .sum();
        out.std[j] = var.sqrt();
    }
    out
}

impl FeatureStats {
    /// Every statistic by its LeRobot name, in LeRobot's order, as JSON
    /// (`count` a one-element list; image statistics `[3, 1, 1]`).
    pub(crate) fn named(&self) -> Vec<(&'static str, Value)> {
        let list = |v: &[f64]| -> Value {
            match self.kind {
                StatKind::Float => json!(v),
                StatKind::Int => json!(v),
                StatKind::Image => json!(v.iter().map(|x| [[*x]]).collect::<Vec<_>>()),
            }
        };
        let ints = |v: &[f64]| -> Value {
            match self.kind {
                StatKind::Int => json!(v.iter().map(|x| *x as i64).collect::<Vec<_>>()),
                _ => list(v),
            }
        };
        let mut out = vec![
            ("min", ints(&self.min)),
            ("max", ints(&self.max)),
            ("mean", list(&self.mean)),
            ("std", list(&self.std)),
            ("count", json!([self.count])),
        ];
        for (i, (name, _)) in QUANTILES.iter().enumerate() {
            out.push((name, list(&self.quantiles[i])));
        }
        out
    }

    /// The statistics as a `stats.json` object.
    pub(crate) fn to_json(&self) -> Value {
        Value::Object(
            self.named()
                .into_iter()
                .map(|(k, v)| (k.to_string(), v))
                .collect(),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let s = vector_stats(&[vec![4.0, 1.0, 3.0, 2.0]], StatKind::Float);
        assert_eq!(s.min, vec![1.0]);
        assert_eq!(s.max, vec![4.0]);
        assert_eq!(s.mean, vec![2.5]);
        assert!((s.std[0] - 1.25f64.sqrt()).abs() < 1e-15);
        // numpy.quantile([1, 2, 3, 4], 0.5) = 2.5, 0.1 -> 1.3
        assert!((s.quantiles[2][0] - 2.5).abs() < 1e-15);
        assert!((s.quantiles[1][0] - 1.3).abs() < 1e-12);
    }

    #[test]
    fn aggregating_two_halves_gives_the_whole() {
        let a = vector_stats(&[vec![1.0, 2.0, 3.0]], StatKind::Float);
        let b = vector_stats(&[vec![10.0, 20.0]], StatKind::Float);
        let all = vector_stats(&[vec![1.0, 2.0, 3.0, 10.0, 20.0]], StatKind::Float);
        let agg = aggregate(&[&a, &b]);
        assert_eq!(agg.count, 5);
        assert_eq!((agg.min[0], agg.max[0]), (1.0, 20.0));
        assert!((agg.mean[0] - all.mean[0]).abs() < 1e-12);
        assert!((agg.std[0] - all.std[0]).abs() < 1e-12);
    }

    #[test]
    fn image_stats_are_per_channel_in_unit_range() {
        let mut acc = ImageStatsAccumulator::new();
        acc.add(&RgbImage::from_fn(2, 1, |x, _| {
            image::Rgb([0, 255, if x == 0 { 0 } else { 255 }])
        }));
        let s = acc.finish();
        assert_eq!(s.count, 1);
        assert_eq!(s.min, vec![0.0, 1.0, 0.0]);
        assert_eq!(s.max, vec![0.0, 1.0, 1.0]);
        assert_eq!(s.mean, vec![0.0, 1.0, 0.5]);
        assert_eq!(s.std, vec![0.0, 0.0, 0.5]);
        assert_eq!(s.quantiles[2], vec![0.0, 1.0, 0.5]);
    }
}
