//! Training data as flat f32 buffers with shapes, so that any episode store (nti-data,
//! a LeRobot dataset, a lab's own logs) adapts to it with a copy.

use crate::PolicyError;

/// One demonstration: per step an image, a state vector and the action taken.
///
/// The action at step t is the one executed after observing step t; the chunk target
/// of step t is actions t .. t + k − 1 (padded past the end of the episode).
#[derive(Debug, Clone, PartialEq)]
pub struct TrainingEpisode {
    image_shape: [usize; 3],
    images: Vec<f32>,
    state_dim: usize,
    states: Vec<f32>,
    action_dim: usize,
    actions: Vec<f32>,
    len: usize,
}

impl TrainingEpisode {
    /// Builds an episode of `len` steps from row-major buffers: `images` (len, C, H, W)
    /// with `image_shape` = [C, H, W], `states` (len, state_dim), `actions`
    /// (len, action_dim). Checks every length and that every value is finite.
    pub fn new(
        image_shape: [usize; 3],
        images: Vec<f32>,
        state_dim: usize,
        states: Vec<f32>,
        action_dim: usize,
        actions: Vec<f32>,
    ) -> Result<Self, PolicyError> {
        let per_image: usize = image_shape.iter().product();
        if per_image == 0 || state_dim == 0 || action_dim == 0 {
            return Err(PolicyError::Data(format!(
                "episode sizes must be positive (image {image_shape:?}, state {state_dim}, action {action_dim})"
            )));
        }
        let len = states.len() / state_dim;
        if len == 0 {
            return Err(PolicyError::Data("episode has no steps".into()));
        }
        for (name, got, want) in [
            ("images", images.len(), len * per_image),
            ("states", states.len(), len * state_dim),
            ("actions", actions.len(), len * action_dim),
        ] {
            if got != want {
                return Err(PolicyError::Data(format!(
                    "episode `{name}` has {got} values, expected {want} for {len} steps"
                )));
            }
        }
        for (name, buf, per) in [
            ("images", &images, per_image),
            ("states", &states, state_dim),
            ("actions", &actions, action_dim),
        ] {
            if let Some(i) = buf.iter().position(|v| !v.is_finite()) {
                return Err(PolicyError::Data(format!(
                    "episode `{name}` value at step {} (entry {}) is not finite",
                    i / per,
                    i % per
                )));
            }
        }
        Ok(TrainingEpisode {
            image_shape,
            images,
            state_dim,
            states,
            action_dim,
            actions,
            len,
        })
    }

    /// Number of steps.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the episode has no steps (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// [C, H, W] of every image.
    pub fn image_shape(&self) -> [usize; 3] {
        self.image_shape
    }

    /// Length of the state vector.
    pub fn state_dim(&self) -> usize {
        self.state_dim
    }

    /// Length of the action vector.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// All images, (len, C, H, W).
    pub fn images(&self) -> &[f32] {
        &self.images
    }

    /// All states, (len, state_dim).
    pub fn states(&self) -> &[f32] {
        &self.states
    }

    /// All actions, (len, action_dim).
    pub fn actions(&self) -> &[f32] {
        &self.actions
    }

    /// The image of step t.
    pub fn image(&self, t: usize) -> &[f32] {
        let n: usize = self.image_shape.iter().product();
        &self.images[t * n..(t + 1) * n]
    }

    /// The state of step t.
    pub fn state(&self, t: usize) -> &[f32] {
        &self.states[t * self.state_dim..(t + 1) * self.state_dim]
    }

    /// The chunk target of step t: `chunk` actions (row-major) and their padding flags
    /// (1.0 past the end; padded entries repeat the last action).
    pub fn action_chunk(&self, t: usize, chunk: usize) -> (Vec<f32>, Vec<f32>) {
        let a = self.action_dim;
        let mut values = Vec::with_capacity(chunk * a);
        let mut pad = Vec::with_capacity(chunk);
        for j in 0..chunk {
            let s = (t + j).min(self.len - 1);
            values.extend_from_slice(&self.actions[s * a..(s + 1) * a]);
            pad.push(if t + j < self.len { 0.0 } else { 1.0 });
        }
        (values, pad)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 3-step episode whose state and action of step t are `t` and `10 t`.
    fn ramp() -> TrainingEpisode {
        TrainingEpisode::new(
            [1, 1, 2],
            (0..6).map(|i| i as f32).collect(),
            1,
            vec![0.0, 1.0, 2.0],
            2,
            vec![0.0, 0.5, 10.0, 10.5, 20.0, 20.5],
        )
        .unwrap()
    }

    #[test]
    fn the_observation_of_step_t_is_its_image_and_state() {
        let e = ramp();
        assert_eq!(e.len(), 3);
        assert_eq!(e.image(1), &[2.0, 3.0]);
        assert_eq!(e.state(2), &[2.0]);
    }

    #[test]
    fn the_chunk_of_step_t_is_actions_t_to_t_plus_k_padded_with_the_last() {
        let e = ramp();
        let (a, pad) = e.action_chunk(0, 2);
        assert_eq!(a, vec![0.0, 0.5, 10.0, 10.5]);
        assert_eq!(pad, vec![0.0, 0.0]);
        // Steps 3 and 4 are past the end: the last action, flagged as padding.
        let (a, pad) = e.action_chunk(1, 4);
        assert_eq!(a, vec![10.0, 10.5, 20.0, 20.5, 20.0, 20.5, 20.0, 20.5]);
        assert_eq!(pad, vec![0.0, 0.0, 1.0, 1.0]);
    }

    #[test]
    fn lengths_that_disagree_and_non_finite_values_are_refused() {
        let short = TrainingEpisode::new([1, 1, 2], vec![0.0; 5], 1, vec![0.0; 3], 2, vec![0.0; 6]);
        assert!(short.unwrap_err().to_string().contains("images"));
        let nan = TrainingEpisode::new(
            [1, 1, 2],
            vec![0.0; 6],
            1,
            vec![0.0, f32::NAN, 0.0],
            2,
            vec![0.0; 6],
        );
        assert!(nan.unwrap_err().to_string().contains("step 1"));
    }
}
