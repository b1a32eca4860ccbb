//! Device specifications on the command line: `fri:HOST:PORT` for the arm,
//! `v4l:/dev/videoN` for Camera 1, `serial:/dev/ttyX[:BAUD]` for the
//! prosthesis force monitor. Each opens the hardware back-end behind the
//! device trait; back-ends that need system libraries are cargo features of
//! this crate (`v4l`, `serial`), and asking for one that was not compiled in
//! says how to rebuild.

use crate::Error;
use nti_forces::ForceSource;
use nti_iiwa::Arm;
use nti_seg::FrameSource;
use std::net::{SocketAddr, ToSocketAddrs};

/// A parsed device specification.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum DeviceSpec {
    /// A KUKA robot controller speaking FRI at this address.
    Fri(String),
    /// A V4L2 camera device path.
    V4l(String),
    /// A serial force monitor: device path and baud rate.
    Serial(String, u32),
}

impl DeviceSpec {
    /// Parse `fri:HOST:PORT`, `v4l:/dev/videoN` or `serial:/dev/ttyX[:BAUD]`.
    ///
    /// ```
    /// use nti::hardware::DeviceSpec;
    /// assert_eq!(DeviceSpec::parse("serial:/dev/ttyUSB0:9600").unwrap(), DeviceSpec::Serial("/dev/ttyUSB0".into(), 9600));
    /// assert_eq!(DeviceSpec::parse("fri:192.168.1.10:30200").unwrap(), DeviceSpec::Fri("192.168.1.10:30200".into()));
    /// assert!(DeviceSpec::parse("usb:3").is_err());
    /// ```
    pub fn parse(spec: &str) -> Result<Self, Error> {
        let (kind, rest) = spec.split_once(':').ok_or_else(|| {
            Error::Config(format!(
                "device '{spec}': expected KIND:ADDRESS (fri:, v4l:, serial:)"
            ))
        })?;
        if rest.is_empty() {
            return Err(Error::Config(format!(
                "device '{spec}': the address is empty"
            )));
        }
        match kind {
            "fri" => Ok(DeviceSpec::Fri(rest.to_string())),
            "v4l" => Ok(DeviceSpec::V4l(rest.to_string())),
            "serial" => match rest.rsplit_once(':') {
                Some((path, baud))
                    if baud.chars().all(|c| c.is_ascii_digit()) && !baud.is_empty() =>
                {
                    let baud = baud
                        .parse()
                        .map_err(|_| Error::Config(format!("device '{spec}': bad baud rate")))?;
                    Ok(DeviceSpec::Serial(path.to_string(), baud))
                }
                _ => Ok(DeviceSpec::Serial(rest.to_string(), 115_200)),
            },
            other => Err(Error::Config(format!(
                "device '{spec}': unknown kind '{other}' (fri, v4l, serial)"
            ))),
        }
    }
}

/// Open an FRI arm (`fri:HOST:PORT`) and wait until it is commanding.
pub fn open_arm(spec: &str) -> Result<Box<dyn Arm>, Error> {
    match DeviceSpec::parse(spec)? {
        DeviceSpec::Fri(addr) => {
            let robot: SocketAddr = addr
                .to_socket_addrs()
                .map_err(|e| Error::Config(format!("arm '{spec}': {e}")))?
                .next()
                .ok_or_else(|| Error::Config(format!("arm '{spec}': no address")))?;
            let arm = nti_iiwa::fri::FriArm::start(nti_iiwa::fri::FriConfig::new(robot))?;
            arm.wait_for_state(
                nti_iiwa::fri::SessionState::CommandingActive,
                std::time::Duration::from_secs(30),
            )?;
            Ok(Box::new(arm))
        }
        _ => Err(Error::Config(format!(
            "arm '{spec}': expected fri:HOST:PORT"
        ))),
    }
}

/// Open a camera (`v4l:/dev/videoN`, feature `v4l`).
pub fn open_camera(spec: &str) -> Result<Box<dyn FrameSource>, Error> {
    match DeviceSpec::parse(spec)? {
        DeviceSpec::V4l(path) => open_v4l(&path),
        _ => Err(Error::Config(format!(
            "camera '{spec}': expected v4l:/dev/videoN"
        ))),
    }
}

#[cfg(feature = "v4l")]
fn open_v4l(path: &str) -> Result<Box<dyn FrameSource>, Error> {
    let index: usize = path
        .trim_start_matches("/dev/video")
        .parse()
        .map_err(|_| Error::Config(format!("camera '{path}': expected /dev/videoN")))?;
    Ok(Box::new(nti_seg::source::V4lCamera::open(index, 640, 480)?))
}

#[cfg(not(feature = "v4l"))]
fn open_v4l(path: &str) -> Result<Box<dyn FrameSource>, Error> {
    Err(Error::Config(format!(
        "camera '{path}': this build has no V4L2 support; rebuild with `--features v4l`"
    )))
}

/// Open a serial force monitor (`serial:/dev/ttyX[:BAUD]`, feature `serial`).
pub fn open_forces(spec: &str) -> Result<Box<dyn ForceSource>, Error> {
    match DeviceSpec::parse(spec)? {
        DeviceSpec::Serial(path, baud) => open_serial(&path, baud),
        _ => Err(Error::Config(format!(
            "forces '{spec}': expected serial:/dev/ttyX[:BAUD]"
        ))),
    }
}

#[cfg(feature = "serial")]
fn open_serial(path: &str, baud: u32) -> Result<Box<dyn ForceSource>, Error> {
    Ok(Box::new(nti_forces::source::open_serial(
        path,
        baud,
        nti_forces::LineProtocol::default(),
    )?))
}

#[cfg(not(feature = "serial"))]
fn open_serial(path: &str, _baud: u32) -> Result<Box<dyn ForceSource>, Error> {
    Err(Error::Config(format!(
        "forces '{path}': this build has no serial support; rebuild with `--features serial`"
    )))
}

/// A force source for setups without a prosthesis (a patient, or a dry
/// run): it never has a sample.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProsthesis;

impl ForceSource for NoProsthesis {
    fn read_sample(
        &mut self,
    ) -> Result<Option<nti_core::Stamped<nti_core::ProsthesisSample>>, nti_forces::ForceError> {
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse_with_defaults_and_errors() {
        assert_eq!(
            DeviceSpec::parse("serial:/dev/ttyACM0").unwrap(),
            DeviceSpec::Serial("/dev/ttyACM0".into(), 115_200)
        );
        assert_eq!(
            DeviceSpec::parse("v4l:/dev/video2").unwrap(),
            DeviceSpec::V4l("/dev/video2".into())
        );
        assert!(DeviceSpec::parse("fri:").is_err());
        assert!(DeviceSpec::parse("nothing").is_err());
    }

    #[test]
    fn wrong_kind_for_a_role_is_an_error() {
        assert!(open_camera("serial:/dev/ttyS0").is_err());
        assert!(open_forces("v4l:/dev/video0").is_err());
        assert!(open_arm("v4l:/dev/video0").is_err());
    }

    #[cfg(not(feature = "v4l"))]
    #[test]
    fn missing_backend_says_how_to_rebuild() {
        let e = open_camera("v4l:/dev/video0").err().unwrap();
        assert!(e.to_string().contains("--features v4l"), "{e}");
    }
}
