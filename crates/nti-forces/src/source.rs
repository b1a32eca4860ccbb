//! Where prosthesis force samples come from: the [`ForceSource`] trait, a
//! replay of a recorded trace, and ASCII line-protocol force monitors (any
//! reader; a serial port behind the `serial` feature).

use crate::{ForceError, ForceTrace};
use nti_core::{Channel, ProsthesisSample, Stamped};
use serde::{Deserialize, Serialize};
use std::io::BufRead;
use std::time::Instant;

/// A source of prosthesis force samples: a force monitor, a replayed trace,
/// or the phantom's embedded sensors.
pub trait ForceSource {
    /// The next sample of the five channels, newtons, stamped with the
    /// source's monotonic time in seconds. `Ok(None)` means the source is
    /// exhausted (the end of a replayed trace); live sources never return it.
    fn read_sample(&mut self) -> Result<Option<Stamped<ProsthesisSample>>, ForceError>;
}

/// Replays a recorded trace sample by sample (for example a CSV written by a
/// force monitor), with the trace's own time stamps.
///
/// ```
/// use nti_forces::{ForceSource, ReplaySource};
/// let csv = "t,Fx,Fy,Fz,F1,F2\n0,1,0,0,0,0\n0.01,1.2,0,0,0,0\n";
/// let mut src = ReplaySource::from_csv_reader(csv.as_bytes()).unwrap();
/// assert_eq!(src.read_sample().unwrap().unwrap().value.forces_n[0], 1.0);
/// assert_eq!(src.read_sample().unwrap().unwrap().time_s, 0.01);
/// assert!(src.read_sample().unwrap().is_none());
/// ```
#[derive(Debug, Clone)]
pub struct ReplaySource {
    trace: ForceTrace,
    next: usize,
}

impl ReplaySource {
    /// Replay a validated trace.
    pub fn new(trace: ForceTrace) -> Self {
        Self { trace, next: 0 }
    }

    /// Replay a CSV trace (`t,Fx,Fy,Fz,F1,F2`).
    pub fn from_csv_reader(reader: impl std::io::Read) -> Result<Self, ForceError> {
        Ok(Self::new(ForceTrace::from_csv_reader(reader)?))
    }

    /// Replay a CSV trace file.
    pub fn from_csv_path(path: impl AsRef<std::path::Path>) -> Result<Self, ForceError> {
        Ok(Self::new(ForceTrace::from_csv_path(path)?))
    }

    /// Start again from the first sample.
    pub fn rewind(&mut self) {
        self.next = 0;
    }
}

impl ForceSource for ReplaySource {
    fn read_sample(&mut self) -> Result<Option<Stamped<ProsthesisSample>>, ForceError> {
        let s = self.trace.sample(self.next);
        if s.is_some() {
            self.next += 1;
        }
        Ok(s)
    }
}

/// How a force monitor's ASCII lines are laid out and calibrated.
///
/// A line holds one number per channel, in `channel_order`, separated by
/// commas, semicolons, tabs or spaces. Each raw value `r` of channel `c`
/// becomes `scale[c] * r + offset[c] - tare[c]` newtons.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct LineProtocol {
    /// Which channel each field of a line is (its length is the number of
    /// fields expected).
    pub channel_order: Vec<Channel>,
    /// Per-channel gain, newtons per raw unit, [`Channel::ALL`] order.
    pub scale: [f64; 5],
    /// Per-channel offset, newtons.
    pub offset: [f64; 5],
}

impl Default for LineProtocol {
    fn default() -> Self {
        Self {
            channel_order: Channel::ALL.to_vec(),
            scale: [1.0; 5],
            offset: [0.0; 5],
        }
    }
}

impl LineProtocol {
    /// Parse one line into calibrated forces (before tare). Errors say which
    /// field was wrong.
    pub fn parse(&self, line: &str) -> Result<ProsthesisSample, ForceError> {
        let fields: Vec<&str> = line
            .trim()
            .split(|c: char| c == ',' || c == ';' || c.is_whitespace())
            .filter(|f| !f.is_empty())
            .collect();
        if fields.len() != self.channel_order.len() {
            return Err(ForceError::Protocol(format!(
                "expected {} fields, got {} in line '{}'",
                self.channel_order.len(),
                fields.len(),
                line.trim()
            )));
        }
        let mut s = ProsthesisSample::zero();
        for (field, &c) in fields.iter().zip(&self.channel_order) {
            let raw: f64 = field.parse().map_err(|_| {
                ForceError::Protocol(format!("field for {c}: '{field}' is not a number"))
            })?;
            let v = self.scale[c.index()] * raw + self.offset[c.index()];
            if !v.is_finite() {
                return Err(ForceError::Protocol(format!(
                    "field for {c}: '{field}' is not finite"
                )));
            }
            s[c] = v;
        }
        Ok(s)
    }
}

/// A force monitor that prints one ASCII line per sample on any reader (a
/// serial port, a pipe, a file). Samples are stamped with the time since
/// the source was created. Blank lines are skipped; a malformed line is an
/// error for that read only, so a single glitch does not end the stream.
#[derive(Debug)]
pub struct LineForceSource<R> {
    reader: R,
    protocol: LineProtocol,
    tare_n: [f64; 5],
    started: Instant,
    line: String,
}

impl<R: BufRead> LineForceSource<R> {
    /// Read from `reader` with `protocol`.
    pub fn new(reader: R, protocol: LineProtocol) -> Self {
        Self {
            reader,
            protocol,
            tare_n: [0.0; 5],
            started: Instant::now(),
            line: String::new(),
        }
    }

    /// Zero the sensor: average the next `samples` readings and subtract
    /// that mean from every later reading.
    pub fn tare(&mut self, samples: usize) -> Result<(), ForceError> {
        self.tare_n = [0.0; 5];
        let mut sum = [0.0; 5];
        let mut n = 0usize;
        while n < samples.max(1) {
            match self.read_sample()? {
                Some(s) => {
                    for (acc, v) in sum.iter_mut().zip(s.value.forces_n) {
                        *acc += v;
                    }
                    n += 1;
                }
                None => {
                    return Err(ForceError::Source(format!(
                        "stream ended after {n} of {samples} tare samples"
                    )))
                }
            }
        }
        self.tare_n = sum.map(|v| v / n as f64);
        Ok(())
    }

    /// The current tare per channel, newtons.
    pub fn tare_n(&self) -> [f64; 5] {
        self.tare_n
    }
}

impl<R: BufRead> ForceSource for LineForceSource<R> {
    fn read_sample(&mut self) -> Result<Option<Stamped<ProsthesisSample>>, ForceError> {
        loop {
            self.line.clear();
            let n = self
                .reader
                .read_line(&mut self.line)
                .map_err(|e| ForceError::Source(e.to_string()))?;
            if n == 0 {
                return Ok(None);
            }
            if self.line.trim().is_empty() {
                continue;
            }
            let mut s = self.protocol.parse(&self.line)?;
            for (v, t) in s.forces_n.iter_mut().zip(self.tare_n) {
                *v -= t;
            }
            return Ok(Some(Stamped::new(self.started.elapsed().as_secs_f64(), s)));
        }
    }
}

/// A serial-port force monitor speaking the ASCII line protocol (feature
/// `serial`, pure Rust, no libudev).
#[cfg(feature = "serial")]
pub fn open_serial(
    port: &str,
    baud_rate: u32,
    protocol: LineProtocol,
) -> Result<LineForceSource<std::io::BufReader<Box<dyn serialport::SerialPort>>>, ForceError> {
    let p = serialport::new(port, baud_rate)
        .timeout(std::time::Duration::from_millis(200))
        .open()
        .map_err(|e| ForceError::Source(format!("{port}: {e}")))?;
    Ok(LineForceSource::new(std::io::BufReader::new(p), protocol))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_protocol_reorders_and_calibrates() {
        let mut p = LineProtocol {
            channel_order: vec![
                Channel::F2,
                Channel::F1,
                Channel::Fz,
                Channel::Fy,
                Channel::Fx,
            ],
            ..Default::default()
        };
        p.scale[Channel::Fx.index()] = 0.01;
        p.offset[Channel::F2.index()] = -0.5;
        let s = p.parse("1.0; 2.0; 3.0; 4.0; 500\r\n").unwrap();
        assert_eq!(s.forces_n, [5.0, 4.0, 3.0, 2.0, 0.5]);
    }

    #[test]
    fn malformed_lines_are_errors_that_name_the_field() {
        let p = LineProtocol::default();
        assert!(p
            .parse("1,2,3")
            .unwrap_err()
            .to_string()
            .contains("expected 5 fields"));
        assert!(p.parse("1,2,x,4,5").unwrap_err().to_string().contains("Fz"));
        assert!(p
            .parse("1,2,nan,4,5")
            .unwrap_err()
            .to_string()
            .contains("not finite"));
    }

    #[test]
    fn line_source_skips_blank_lines_survives_a_glitch_and_tares() {
        let text = "1,1,1,1,1\n\n1,1,1,1,1\ngarbage\n2,1,1,1,3\n";
        let mut src = LineForceSource::new(text.as_bytes(), LineProtocol::default());
        src.tare(2).unwrap();
        assert_eq!(src.tare_n(), [1.0; 5]);
        assert!(src.read_sample().is_err());
        let s = src.read_sample().unwrap().unwrap();
        assert_eq!(s.value.forces_n, [1.0, 0.0, 0.0, 0.0, 2.0]);
        assert!(src.read_sample().unwrap().is_none());
    }

    #[test]
    fn tare_on_a_short_stream_is_an_error() {
        let mut src = LineForceSource::new("1,1,1,1,1\n".as_bytes(), LineProtocol::default());
        assert!(src.tare(3).is_err());
    }
}
