//! Device specifications on the command line: `fri:HOST:PORT` for the arm,
//! `v4l:/dev/videoN` for Camera 1, `serial:/dev/ttyX[:BAUD]` for the
//! prosthesis force monitor, and a person's teleoperation handle by name. Each opens the hardware back-end behind the
//! device trait; back-ends that need system libraries are cargo features of
//! this crate (`v4l`, `serial`), and asking for one that was not compiled in
//! says how to rebuild.

use crate::system::Devices;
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

/// What a device is for in an autonomous trial, each with its kind of
/// specification.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DeviceRole {
    /// The arm: `fri:HOST:PORT`.
    Arm,
    /// Camera 1: `v4l:/dev/videoN`.
    Camera,
    /// The prosthesis force monitor: `serial:/dev/ttyX[:BAUD]`.
    Forces,
}

impl DeviceRole {
    /// The form of this role's specification, as the flags' help writes it.
    pub fn expected(self) -> &'static str {
        match self {
            DeviceRole::Arm => "fri:HOST:PORT",
            DeviceRole::Camera => "v4l:/dev/videoN",
            DeviceRole::Forces => "serial:/dev/ttyX[:BAUD]",
        }
    }

    /// `spec` back when it parses as a device of this role's kind, otherwise
    /// why not (a command-line flag's value parser).
    ///
    /// ```
    /// use nti::hardware::DeviceRole;
    /// assert!(DeviceRole::Arm.check("fri:10.0.0.2:30200").is_ok());
    /// assert_eq!(DeviceRole::Arm.check("v4l:/dev/video0").unwrap_err(), "expected fri:HOST:PORT");
    /// ```
    pub fn check(self, spec: &str) -> Result<String, String> {
        match (self, DeviceSpec::parse(spec)) {
            (DeviceRole::Arm, Ok(DeviceSpec::Fri(_)))
            | (DeviceRole::Camera, Ok(DeviceSpec::V4l(_)))
            | (DeviceRole::Forces, Ok(DeviceSpec::Serial(..))) => Ok(spec.to_string()),
            (_, Ok(_)) => Err(format!("expected {}", self.expected())),
            (_, Err(e)) => Err(e.to_string()),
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

/// The hardware of an autonomous trial, opened from its specifications:
/// an FRI arm, a V4L2 Camera 1, and a serial force monitor or
/// [`NoProsthesis`].
pub struct HardwareDevices {
    arm: Box<dyn Arm>,
    camera: Box<dyn FrameSource>,
    forces: Box<dyn ForceSource>,
    has_prosthesis: bool,
}

impl HardwareDevices {
    /// Open the arm (`fri:HOST:PORT`, waiting until it is commanding), the
    /// camera (`v4l:/dev/videoN`) and, when given, the force monitor
    /// (`serial:/dev/ttyX[:BAUD]`; without one, [`NoProsthesis`]).
    pub fn open(arm: &str, camera: &str, forces: Option<&str>) -> Result<Self, Error> {
        let arm = open_arm(arm)?;
        let camera = open_camera(camera)?;
        let (forces, has_prosthesis): (Box<dyn ForceSource>, bool) = match forces {
            Some(spec) => (open_forces(spec)?, true),
            None => (Box::new(NoProsthesis), false),
        };
        Ok(Self {
            arm,
            camera,
            forces,
            has_prosthesis,
        })
    }

    /// Whether a force monitor was opened (otherwise no force sample is
    /// expected, and the loop must not wait for one).
    pub fn has_prosthesis(&self) -> bool {
        self.has_prosthesis
    }

    /// The devices, for [`crate::system::run_autonomous_trial`].
    pub fn devices(&mut self) -> Devices<'_> {
        Devices {
            arm: self.arm.as_mut(),
            camera: self.camera.as_mut(),
            forces: self.forces.as_mut(),
        }
    }
}

/// Open a person's teleoperation handle by name, its readings stamped in
/// seconds since `epoch`: `keyboard` (this terminal), `gamepad` (feature
/// `gamepad`), `spacemouse` (Linux, feature `spacemouse`).
pub fn open_teleop(
    name: &str,
    epoch: std::time::Instant,
) -> Result<Box<dyn nti_teleop::TeleopDevice>, Error> {
    let failed = |e: nti_teleop::TeleopError| Error::Config(e.to_string());
    match name {
        "keyboard" => Ok(Box::new(
            nti_teleop::keyboard::TerminalKeyboard::open(
                epoch,
                nti_teleop::KeyboardConfig::default(),
            )
            .map_err(failed)?,
        )),
        #[cfg(feature = "gamepad")]
        "gamepad" => Ok(Box::new(
            nti_teleop::gamepad::Gamepad::open_first(epoch).map_err(failed)?,
        )),
        #[cfg(not(feature = "gamepad"))]
        "gamepad" => Err(Error::Config(
            "--device gamepad needs a build with `--features gamepad` (libudev)".into(),
        )),
        #[cfg(all(feature = "spacemouse", target_os = "linux"))]
        "spacemouse" => {
            let path = nti_teleop::spacemouse::SpaceMouse::find().map_err(failed)?;
            Ok(Box::new(
                nti_teleop::spacemouse::SpaceMouse::open(&path, epoch).map_err(failed)?,
            ))
        }
        #[cfg(not(all(feature = "spacemouse", target_os = "linux")))]
        "spacemouse" => Err(Error::Config(
            "--device spacemouse needs Linux and a build with `--features spacemouse`".into(),
        )),
        other => Err(Error::Config(format!(
            "--device {other}: expected keyboard, gamepad or spacemouse"
        ))),
    }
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
