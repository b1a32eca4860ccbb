//! FRI (placeholder while writing).
