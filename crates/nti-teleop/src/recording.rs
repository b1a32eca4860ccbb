//! [`RecordingDevice`]: pass a device through and keep every reading, for
//! replay with [`crate::ScriptedDevice::from_json_lines`].

use crate::{DeviceInput, TeleopDevice, TeleopError};

/// Wraps a device; every successful reading is kept in order.
#[derive(Debug, Clone)]
pub struct RecordingDevice<D> {
    inner: D,
    readings: Vec<DeviceInput>,
}

impl<D: TeleopDevice> RecordingDevice<D> {
    /// Record what `inner` reports.
    pub fn new(inner: D) -> Self {
        Self {
            inner,
            readings: Vec::new(),
        }
    }

    /// The readings so far.
    pub fn readings(&self) -> &[DeviceInput] {
        &self.readings
    }

    /// The readings as JSON lines, one [`DeviceInput`] per line.
    pub fn to_json_lines(&self) -> String {
        let mut out = String::new();
        for r in &self.readings {
            // A DeviceInput is plain numbers: serialising it cannot fail,
            // but a non-finite value is written as null and then refused on
            // replay, which is the right outcome for a broken reading.
            if let Ok(line) = serde_json::to_string(r) {
                out.push_str(&line);
                out.push('\n');
            }
        }
        out
    }

    /// The wrapped device.
    pub fn into_inner(self) -> D {
        self.inner
    }
}

impl<D: TeleopDevice> TeleopDevice for RecordingDevice<D> {
    fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
        let r = self.inner.poll()?;
        self.readings.push(r);
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ScriptedDevice;

    #[test]
    fn a_recording_replays_to_the_same_readings() {
        let readings: Vec<DeviceInput> = (0..4)
            .map(|k| DeviceInput {
                time_s: 0.1 * k as f64,
                axes: [0.25 * k as f64, -0.5, 0.0, 0.0, 0.0, 1.0],
                buttons: k,
            })
            .collect();
        let mut rec = RecordingDevice::new(ScriptedDevice::new(readings.clone()));
        for _ in 0..4 {
            rec.poll().unwrap();
        }
        assert!(rec.poll().is_err());
        assert_eq!(rec.readings(), &readings[..]);
        let mut replay = ScriptedDevice::from_json_lines(&rec.to_json_lines()).unwrap();
        for r in &readings {
            assert_eq!(&replay.poll().unwrap(), r);
        }
    }
}
