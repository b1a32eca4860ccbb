//! What nti's reader reads of a dataset, as JSON: every value as the export stores it
//! and pixel checksums of every frame, for `scripts/check_lerobot_export.py` to compare
//! with what LeRobot loads from the export.

use super::LeRobotFloat;
use crate::{DataError, Dataset};
use image::RgbImage;
use serde_json::{json, Value};

/// Per-channel sums and a position-weighted sum of a frame's RGB bytes (row-major,
/// channel last; byte `i` weighs `i mod 251 + 1`, the sum wrapping at 2^64): what the
/// check script recomputes from LeRobot's image.
///
/// ```
/// use image::{Rgb, RgbImage};
/// let frame = RgbImage::from_pixel(2, 1, Rgb([1, 2, 3]));
/// let sums = nti_data::lerobot::pixel_checksums(&frame);
/// assert_eq!(sums["channel_sums"], serde_json::json!([2, 4, 6]));
/// // Bytes 1 2 3 1 2 3 weighted 1..6: 1 + 4 + 9 + 4 + 10 + 18.
/// assert_eq!(sums["weighted_sum"], 46);
/// ```
pub fn pixel_checksums(frame: &RgbImage) -> Value {
    let mut sums = [0u64; 3];
    let mut weighted = 0u64;
    for (i, &p) in frame.as_raw().iter().enumerate() {
        sums[i % 3] += u64::from(p);
        weighted = weighted.wrapping_add((i as u64 % 251 + 1) * u64::from(p));
    }
    json!({"channel_sums": sums, "weighted_sum": weighted})
}

/// nti's reading of `dataset` as an export with `float` stores it: `fps`, the frame
/// size, and per episode its operator, seed, outcome and steps (time stamp, state =
/// pose then end-effector force, action, prosthesis channels, frame path and
/// [`pixel_checksums`]).
pub fn reference_reading(dataset: &Dataset, float: LeRobotFloat) -> Result<Value, DataError> {
    let stored = |x: f64| float.stored(x);
    let mut episodes = Vec::new();
    for (i, e) in dataset.episodes().iter().enumerate() {
        let mut steps = Vec::new();
        for (k, v) in e.values.iter().enumerate() {
            let frame = dataset.read_frame(i, k)?;
            let mut state = v.pose.to_array().to_vec();
            state.extend(v.ee_force.to_array());
            steps.push(json!({
                "timestamp": stored(v.time_s),
                "state": state.into_iter().map(stored).collect::<Vec<_>>(),
                "action": v.action.to_array().map(stored),
                "prosthesis": v.prosthesis.forces_n.map(stored),
                "frame_path": e.frame_path(k),
                "frame": pixel_checksums(&frame),
            }));
        }
        episodes.push(json!({
            "operator": e.meta.source.operator,
            "seed": e.meta.source.seed,
            "outcome": e.meta.outcome,
            "steps": steps,
        }));
    }
    let (w, h) = dataset.info().frame_size()?;
    Ok(json!({
        "fps": dataset.info().fps,
        "width_px": w,
        "height_px": h,
        "episodes": episodes,
    }))
}
