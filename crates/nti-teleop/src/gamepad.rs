//! A gamepad through gilrs (feature `gamepad`, off by default: gilrs needs
//! libudev on Linux).
//!
//! Axes: `[left x, left y, right x, right y, left trigger, right trigger]`
//! (gilrs' `LeftStickX, LeftStickY, RightStickX, RightStickY, LeftZ,
//! RightZ`), in `[-1, 1]`. Buttons, bit by bit: South, East, North, West,
//! LeftTrigger, RightTrigger, LeftTrigger2, RightTrigger2, Select, Start,
//! Mode, LeftThumb, RightThumb, DPadUp, DPadDown, DPadLeft, DPadRight.

use crate::{DeviceInput, TeleopDevice, TeleopError};
use gilrs::{Axis, Button, EventType, GamepadId, Gilrs};
use std::time::Instant;

const AXES: [Axis; 6] = [
    Axis::LeftStickX,
    Axis::LeftStickY,
    Axis::RightStickX,
    Axis::RightStickY,
    Axis::LeftZ,
    Axis::RightZ,
];

const BUTTONS: [Button; 17] = [
    Button::South,
    Button::East,
    Button::North,
    Button::West,
    Button::LeftTrigger,
    Button::RightTrigger,
    Button::LeftTrigger2,
    Button::RightTrigger2,
    Button::Select,
    Button::Start,
    Button::Mode,
    Button::LeftThumb,
    Button::RightThumb,
    Button::DPadUp,
    Button::DPadDown,
    Button::DPadLeft,
    Button::DPadRight,
];

/// The first connected gamepad (or the one chosen at open).
pub struct Gamepad {
    gilrs: Gilrs,
    id: GamepadId,
    epoch: Instant,
    disconnected: bool,
}

impl Gamepad {
    /// Open the first connected gamepad; time stamps are seconds since
    /// `epoch`.
    pub fn open_first(epoch: Instant) -> Result<Self, TeleopError> {
        let gilrs = Gilrs::new().map_err(|e| TeleopError::Device(format!("gilrs: {e}")))?;
        let id = gilrs
            .gamepads()
            .find(|(_, g)| g.is_connected())
            .map(|(id, _)| id)
            .ok_or_else(|| TeleopError::Device("no gamepad connected".into()))?;
        Ok(Self {
            gilrs,
            id,
            epoch,
            disconnected: false,
        })
    }

    /// The gamepad's name as the system reports it.
    pub fn name(&self) -> String {
        self.gilrs.gamepad(self.id).name().to_string()
    }
}

impl TeleopDevice for Gamepad {
    fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
        while let Some(ev) = self.gilrs.next_event() {
            if ev.id == self.id && ev.event == EventType::Disconnected {
                self.disconnected = true;
            }
        }
        let pad = self.gilrs.gamepad(self.id);
        if self.disconnected || !pad.is_connected() {
            return Err(TeleopError::Disconnected(format!(
                "gamepad '{}'",
                pad.name()
            )));
        }
        let mut axes = [0.0; 6];
        for (a, axis) in axes.iter_mut().zip(AXES) {
            *a = f64::from(pad.value(axis)).clamp(-1.0, 1.0);
        }
        let mut buttons = 0u32;
        for (i, b) in BUTTONS.into_iter().enumerate() {
            if pad.is_pressed(b) {
                buttons |= 1 << i;
            }
        }
        Ok(DeviceInput {
            time_s: self.epoch.elapsed().as_secs_f64(),
            axes,
            buttons,
        })
    }
}
