//! [`ScriptedDevice`]: a device that plays back a fixed list of readings
//! (tests, and replays of an operator's recorded input).

use crate::{DeviceInput, TeleopDevice, TeleopError};
use std::collections::VecDeque;

/// Plays back readings (or errors) in order, then reports a disconnect on
/// every further poll: the end of a script is never a replay of its last
/// reading.
#[derive(Debug, Clone, Default)]
pub struct ScriptedDevice {
    script: VecDeque<Result<DeviceInput, TeleopError>>,
    played: usize,
}

impl ScriptedDevice {
    /// A device that returns `readings` one per poll.
    pub fn new(readings: Vec<DeviceInput>) -> Self {
        Self::with_results(readings.into_iter().map(Ok).collect())
    }

    /// A device that returns each entry of `script` one per poll, errors
    /// included (to rehearse faults).
    pub fn with_results(script: Vec<Result<DeviceInput, TeleopError>>) -> Self {
        Self {
            script: script.into(),
            played: 0,
        }
    }

    /// A device replaying JSON lines, one [`DeviceInput`] object per line
    /// (`{"time_s":0.1,"axes":[...6 numbers],"buttons":1}`); blank lines are
    /// skipped. The error names the offending line.
    pub fn from_json_lines(text: &str) -> Result<Self, TeleopError> {
        let mut readings = Vec::new();
        for (i, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let r: DeviceInput = serde_json::from_str(line)
                .map_err(|e| TeleopError::Malformed(format!("script line {}: {e}", i + 1)))?;
            readings.push(r);
        }
        Ok(Self::new(readings))
    }

    /// Readings still to be played.
    pub fn remaining(&self) -> usize {
        self.script.len()
    }
}

impl TeleopDevice for ScriptedDevice {
    fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
        match self.script.pop_front() {
            Some(r) => {
                self.played += 1;
                r
            }
            None => Err(TeleopError::Disconnected(format!(
                "script ended after {} readings",
                self.played
            ))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plays_in_order_then_disconnects() {
        let a = DeviceInput {
            time_s: 0.0,
            axes: [0.5; 6],
            buttons: 1,
        };
        let b = DeviceInput { time_s: 0.1, ..a };
        let mut d = ScriptedDevice::new(vec![a, b]);
        assert_eq!(d.poll().unwrap(), a);
        assert_eq!(d.poll().unwrap(), b);
        assert!(matches!(d.poll(), Err(TeleopError::Disconnected(m)) if m.contains("2 readings")));
        assert!(d.poll().is_err());
    }

    #[test]
    fn json_lines_replay_and_errors_name_the_line() {
        let text = "{\"time_s\":0.0,\"axes\":[1,0,0,0,0,0],\"buttons\":1}\n\n{\"time_s\":0.1,\"axes\":[0,1,0,0,0,0],\"buttons\":0}\n";
        let mut d = ScriptedDevice::from_json_lines(text).unwrap();
        assert_eq!(d.remaining(), 2);
        assert_eq!(d.poll().unwrap().axes[0], 1.0);
        assert_eq!(d.poll().unwrap().buttons, 0);
        let bad =
            ScriptedDevice::from_json_lines("{\"time_s\":0.0,\"axes\":[1,0],\"buttons\":1}\n")
                .unwrap_err();
        assert!(bad.to_string().contains("line 1"));
    }
}
