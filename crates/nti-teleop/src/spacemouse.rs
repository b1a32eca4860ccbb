//! 3Dconnexion SpaceMouse: HID report parsing (always available, pure) and,
//! behind the off-by-default `spacemouse` feature, a Linux device read
//! straight from `/dev/hidrawN` (pure Rust, no hidapi or libusb).
//!
//! Reports (little-endian `i16` values, about ±350 at full deflection):
//! - id 1, 6 bytes: translation tx, ty, tz (older devices);
//! - id 1, 12 bytes: translation then rotation (newer devices);
//! - id 2, 6 bytes: rotation rx, ry, rz;
//! - id 3: buttons as a bit mask over the following bytes.
//!
//! The device's axes come out in the order `[tx, ty, tz, rx, ry, rz]`,
//! normalised and clamped to `[-1, 1]`; choose and invert them in the
//! [`crate::MapperConfig`].

use crate::{DeviceInput, TeleopError};

/// USB vendor ids of 3Dconnexion devices (Logitech-era and 3Dconnexion).
pub const VENDOR_IDS: [u16; 2] = [0x046d, 0x256f];

/// The state a stream of SpaceMouse reports amounts to.
#[derive(Debug, Clone, PartialEq)]
pub struct SpaceMouseState {
    /// Raw value that counts as full deflection (350 for most devices).
    pub full_scale: f64,
    /// How long a deflected device may stay silent before its reading is
    /// reported with its old time stamp (so the mapper sees it as stale),
    /// seconds; SpaceMice report continuously while deflected.
    pub report_timeout_s: f64,
    axes: [f64; 6],
    buttons: u32,
    last_report_s: Option<f64>,
}

impl Default for SpaceMouseState {
    fn default() -> Self {
        Self::new(350.0)
    }
}

impl SpaceMouseState {
    /// A state at rest with the given full-scale raw value.
    pub fn new(full_scale: f64) -> Self {
        Self {
            full_scale,
            report_timeout_s: 0.1,
            axes: [0.0; 6],
            buttons: 0,
            last_report_s: None,
        }
    }

    fn axes_from(&self, bytes: &[u8]) -> [f64; 3] {
        let mut out = [0.0; 3];
        for (i, o) in out.iter_mut().enumerate() {
            let raw = i16::from_le_bytes([bytes[2 * i], bytes[2 * i + 1]]);
            *o = (f64::from(raw) / self.full_scale).clamp(-1.0, 1.0);
        }
        out
    }

    /// Apply one HID report (report id first) received at `time_s`.
    pub fn apply_report(&mut self, report: &[u8], time_s: f64) -> Result<(), TeleopError> {
        let short = |need: usize| {
            TeleopError::Malformed(format!(
                "SpaceMouse report id {} has {} bytes, needs {need}",
                report.first().copied().unwrap_or(0),
                report.len()
            ))
        };
        match report.first() {
            Some(1) => {
                if report.len() >= 13 {
                    let t = self.axes_from(&report[1..7]);
                    let r = self.axes_from(&report[7..13]);
                    self.axes[..3].copy_from_slice(&t);
                    self.axes[3..].copy_from_slice(&r);
                } else if report.len() >= 7 {
                    let t = self.axes_from(&report[1..7]);
                    self.axes[..3].copy_from_slice(&t);
                } else {
                    return Err(short(7));
                }
            }
            Some(2) => {
                if report.len() < 7 {
                    return Err(short(7));
                }
                let r = self.axes_from(&report[1..7]);
                self.axes[3..].copy_from_slice(&r);
            }
            Some(3) => {
                let mut mask = 0u32;
                for (i, b) in report[1..].iter().take(4).enumerate() {
                    mask |= u32::from(*b) << (8 * i);
                }
                self.buttons = mask;
            }
            // Other reports (LEDs, battery) carry no motion.
            Some(_) => return Ok(()),
            None => return Err(TeleopError::Malformed("empty SpaceMouse report".into())),
        }
        self.last_report_s = Some(time_s);
        Ok(())
    }

    /// The device input at `now_s`. A deflected device whose last report is
    /// older than `report_timeout_s` keeps that report's time stamp, so a
    /// mapper flags it stale instead of replaying it.
    pub fn input(&self, now_s: f64) -> DeviceInput {
        let at_rest = self.axes.iter().all(|a| *a == 0.0);
        let time_s = match self.last_report_s {
            Some(t) if !at_rest && now_s - t > self.report_timeout_s => t,
            _ => now_s,
        };
        DeviceInput {
            time_s,
            axes: self.axes,
            buttons: self.buttons,
        }
    }
}

#[cfg(all(feature = "spacemouse", target_os = "linux"))]
pub use linux::SpaceMouse;

#[cfg(all(feature = "spacemouse", target_os = "linux"))]
mod linux {
    use super::{SpaceMouseState, VENDOR_IDS};
    use crate::{DeviceInput, TeleopDevice, TeleopError};
    use std::io::Read;
    use std::path::{Path, PathBuf};
    use std::sync::{Arc, Mutex};
    use std::time::Instant;

    #[derive(Debug)]
    struct Shared {
        state: SpaceMouseState,
        failure: Option<String>,
    }

    /// A SpaceMouse read from a Linux hidraw node by a background thread.
    pub struct SpaceMouse {
        epoch: Instant,
        shared: Arc<Mutex<Shared>>,
        path: PathBuf,
    }

    impl SpaceMouse {
        /// The first hidraw node whose HID id names a 3Dconnexion vendor.
        pub fn find() -> Result<PathBuf, TeleopError> {
            let dir = Path::new("/sys/class/hidraw");
            let entries = std::fs::read_dir(dir)
                .map_err(|e| TeleopError::Device(format!("{}: {e}", dir.display())))?;
            for entry in entries.flatten() {
                let uevent = entry.path().join("device/uevent");
                let Ok(text) = std::fs::read_to_string(&uevent) else {
                    continue;
                };
                // HID_ID=0003:0000046D:0000C626
                let vendor = text
                    .lines()
                    .find_map(|l| l.strip_prefix("HID_ID="))
                    .and_then(|id| id.split(':').nth(1))
                    .and_then(|v| u32::from_str_radix(v, 16).ok());
                if vendor.is_some_and(|v| VENDOR_IDS.iter().any(|id| u32::from(*id) == v)) {
                    return Ok(Path::new("/dev").join(entry.file_name()));
                }
            }
            Err(TeleopError::Device(
                "no 3Dconnexion device under /sys/class/hidraw".into(),
            ))
        }

        /// Open `path` (a `/dev/hidrawN` node); time stamps are seconds since
        /// `epoch`.
        pub fn open(path: &Path, epoch: Instant) -> Result<Self, TeleopError> {
            let mut file = std::fs::File::open(path)
                .map_err(|e| TeleopError::Device(format!("{}: {e}", path.display())))?;
            let shared = Arc::new(Mutex::new(Shared {
                state: SpaceMouseState::default(),
                failure: None,
            }));
            let reader = Arc::clone(&shared);
            let name = path.display().to_string();
            std::thread::Builder::new()
                .name("spacemouse".into())
                .spawn(move || {
                    let mut buf = [0u8; 64];
                    loop {
                        let outcome = match file.read(&mut buf) {
                            Ok(0) => Err(format!("{name}: end of file")),
                            Ok(n) => Ok(n),
                            Err(e) => Err(format!("{name}: {e}")),
                        };
                        let Ok(mut s) = reader.lock() else { return };
                        match outcome {
                            Ok(n) => {
                                let now_s = epoch.elapsed().as_secs_f64();
                                if let Err(e) = s.state.apply_report(&buf[..n], now_s) {
                                    s.failure = Some(e.to_string());
                                    return;
                                }
                            }
                            Err(e) => {
                                s.failure = Some(e);
                                return;
                            }
                        }
                    }
                })
                .map_err(|e| TeleopError::Device(format!("spawn reader: {e}")))?;
            Ok(Self {
                epoch,
                shared,
                path: path.to_path_buf(),
            })
        }
    }

    impl TeleopDevice for SpaceMouse {
        fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
            let s = self.shared.lock().map_err(|_| {
                TeleopError::Device(format!("{}: reader thread died", self.path.display()))
            })?;
            if let Some(f) = &s.failure {
                return Err(TeleopError::Disconnected(f.clone()));
            }
            Ok(s.state.input(self.epoch.elapsed().as_secs_f64()))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn le(v: [i16; 3]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    #[test]
    fn separate_translation_rotation_and_button_reports() {
        let mut s = SpaceMouseState::default();
        let mut t = vec![1u8];
        t.extend(le([350, -175, 0]));
        s.apply_report(&t, 0.0).unwrap();
        let mut r = vec![2u8];
        r.extend(le([0, 700, -35]));
        s.apply_report(&r, 0.01).unwrap();
        s.apply_report(&[3, 0b10, 0x01], 0.02).unwrap();
        let i = s.input(0.03);
        assert_eq!(i.axes, [1.0, -0.5, 0.0, 0.0, 1.0, -0.1]);
        assert_eq!(i.buttons, 0b1_0000_0010);
        assert_eq!(i.time_s, 0.03);
    }

    #[test]
    fn combined_report_of_newer_devices() {
        let mut s = SpaceMouseState::default();
        let mut rep = vec![1u8];
        rep.extend(le([35, 0, 0]));
        rep.extend(le([0, 0, 70]));
        s.apply_report(&rep, 0.0).unwrap();
        assert_eq!(s.input(0.0).axes, [0.1, 0.0, 0.0, 0.0, 0.0, 0.2]);
    }

    #[test]
    fn short_reports_are_errors() {
        let mut s = SpaceMouseState::default();
        let e = s.apply_report(&[1, 0, 0], 0.0).unwrap_err();
        assert!(e.to_string().contains("3 bytes"));
        assert!(s.apply_report(&[], 0.0).is_err());
    }

    #[test]
    fn a_deflected_but_silent_device_keeps_its_old_time_stamp() {
        let mut s = SpaceMouseState::default();
        let mut t = vec![1u8];
        t.extend(le([100, 0, 0]));
        s.apply_report(&t, 1.0).unwrap();
        assert_eq!(s.input(1.05).time_s, 1.05);
        assert_eq!(s.input(1.5).time_s, 1.0);
        // At rest, silence is normal.
        let mut z = vec![1u8];
        z.extend(le([0, 0, 0]));
        s.apply_report(&z, 2.0).unwrap();
        assert_eq!(s.input(5.0).time_s, 5.0);
    }
}
