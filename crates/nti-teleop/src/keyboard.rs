//! The keyboard of a terminal as a teleoperation device.
//!
//! Terminals report key presses (and the auto-repeat of a held key), not
//! key releases, so a held key is emulated: a key counts as held for
//! [`KeyboardConfig::initial_hold_s`] after its first press (which covers
//! the terminal's auto-repeat delay) and, once repeats arrive, for
//! [`KeyboardConfig::repeat_hold_s`] after the latest one. Letting go of the
//! key therefore stops the motion within `repeat_hold_s`. Where the terminal
//! supports the kitty keyboard protocol, [`TerminalKeyboard`] asks for
//! release events and a release stops the key at once.
//!
//! A terminal cannot report two keys held together reliably (auto-repeat
//! follows the last key pressed), so the dead-man button of the keyboard is
//! a toggle: [`KeyboardConfig::dead_man_toggle`] (space by default) arms and
//! disarms button 0. Escape or Ctrl-C ends the device (it reports a
//! disconnect, so the mapper stops).
//!
//! [`KeyboardState`] holds the whole logic and needs no terminal;
//! [`TerminalKeyboard`] feeds it from crossterm in raw mode.

use crate::{DeviceInput, TeleopDevice, TeleopError};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::time::{Duration, Instant};

/// A key that can be bound.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Key {
    /// A character key (compared in lower case).
    Char(char),
    /// Arrow up.
    Up,
    /// Arrow down.
    Down,
    /// Arrow left.
    Left,
    /// Arrow right.
    Right,
    /// Page up.
    PageUp,
    /// Page down.
    PageDown,
}

impl Key {
    fn normalised(self) -> Self {
        match self {
            Key::Char(c) => Key::Char(c.to_ascii_lowercase()),
            k => k,
        }
    }
}

/// A key that pushes one device axis while held.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KeyBinding {
    /// The key.
    pub key: Key,
    /// The device axis it drives (0..6).
    pub axis: usize,
    /// The axis value while held, in `[-1, 1]`.
    pub value: f64,
}

/// Key bindings and hold emulation of the keyboard device.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct KeyboardConfig {
    /// Keys and the axes they push.
    pub bindings: Vec<KeyBinding>,
    /// The key that toggles the dead-man button (bit 0).
    pub dead_man_toggle: Key,
    /// How long a single press counts as held, seconds (covers the
    /// auto-repeat delay, typically 0.25–0.6 s). A single tap therefore
    /// moves for this long; lower it (at the price of a stutter before
    /// auto-repeat starts) where taps must be short, or use a terminal
    /// with the kitty protocol, which reports releases.
    pub initial_hold_s: f64,
    /// How long a key counts as held after an auto-repeat, seconds
    /// (auto-repeat comes every 30–50 ms).
    pub repeat_hold_s: f64,
}

impl Default for KeyboardConfig {
    /// Up/Down: axis 0 (x, along the nasal floor) ±1; W/S: axis 1 (z) ±1;
    /// A/D: axis 2 (rotation) ∓1/±1; space toggles the dead-man; a press
    /// holds 0.5 s, a repeat 0.1 s.
    fn default() -> Self {
        let b = |key, axis, value| KeyBinding { key, axis, value };
        Self {
            bindings: vec![
                b(Key::Up, 0, 1.0),
                b(Key::Down, 0, -1.0),
                b(Key::Char('w'), 1, 1.0),
                b(Key::Char('s'), 1, -1.0),
                b(Key::Char('d'), 2, 1.0),
                b(Key::Char('a'), 2, -1.0),
            ],
            dead_man_toggle: Key::Char(' '),
            initial_hold_s: 0.5,
            repeat_hold_s: 0.1,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct Held {
    last_s: f64,
    repeated: bool,
}

/// The keyboard's emulated state: feed it key events with their times and
/// read the device input it amounts to.
#[derive(Debug, Clone)]
pub struct KeyboardState {
    config: KeyboardConfig,
    held: HashMap<Key, Held>,
    armed: bool,
}

impl KeyboardState {
    /// A state with no key held and the dead-man disarmed.
    pub fn new(config: KeyboardConfig) -> Result<Self, TeleopError> {
        for b in &config.bindings {
            if b.axis >= 6 || !(b.value.is_finite() && b.value.abs() <= 1.0) {
                return Err(TeleopError::Config(format!(
                    "key binding {b:?}: axis must be in 0..6 and value in [-1, 1]"
                )));
            }
        }
        for (name, v) in [
            ("initial_hold_s", config.initial_hold_s),
            ("repeat_hold_s", config.repeat_hold_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(TeleopError::Config(format!("{name} {v} must be positive")));
            }
        }
        Ok(Self {
            config,
            held: HashMap::new(),
            armed: false,
        })
    }

    /// A key press or auto-repeat at `time_s`.
    pub fn press(&mut self, key: Key, time_s: f64) {
        let key = key.normalised();
        if key == self.config.dead_man_toggle.normalised() {
            // Auto-repeat of the toggle key must not flip it back and forth.
            let repeat = self
                .held
                .get(&key)
                .is_some_and(|h| time_s - h.last_s <= self.hold_for(h));
            if !repeat {
                self.armed = !self.armed;
            }
        }
        let repeated = self
            .held
            .get(&key)
            .is_some_and(|h| time_s - h.last_s <= self.hold_for(h));
        self.held.insert(
            key,
            Held {
                last_s: time_s,
                repeated,
            },
        );
    }

    /// A key release (only terminals with the kitty protocol send them).
    pub fn release(&mut self, key: Key) {
        self.held.remove(&key.normalised());
    }

    /// Disarm the dead-man and forget every held key.
    pub fn clear(&mut self) {
        self.held.clear();
        self.armed = false;
    }

    /// Whether the dead-man toggle is armed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    fn hold_for(&self, h: &Held) -> f64 {
        if h.repeated {
            self.config.repeat_hold_s
        } else {
            self.config.initial_hold_s
        }
    }

    /// Whether `key` counts as held at `time_s`.
    pub fn is_held(&self, key: Key, time_s: f64) -> bool {
        self.held
            .get(&key.normalised())
            .is_some_and(|h| time_s - h.last_s <= self.hold_for(h))
    }

    /// The device input at `time_s`: every held binding adds its value to
    /// its axis (then clamped to `[-1, 1]`); button 0 is the dead-man.
    pub fn input(&self, time_s: f64) -> DeviceInput {
        let mut axes = [0.0; 6];
        for b in &self.config.bindings {
            if self.is_held(b.key, time_s) {
                axes[b.axis] += b.value;
            }
        }
        for a in &mut axes {
            *a = a.clamp(-1.0, 1.0);
        }
        DeviceInput {
            time_s,
            axes,
            buttons: u32::from(self.armed),
        }
    }
}

/// The terminal's keyboard through crossterm in raw mode. Raw mode is left
/// (and the kitty flags popped) when the device is dropped.
pub struct TerminalKeyboard {
    epoch: Instant,
    state: KeyboardState,
    enhanced: bool,
    quit: bool,
}

impl TerminalKeyboard {
    /// Enter raw mode and read keys; time stamps are seconds since `epoch`
    /// (give the mapper the same clock).
    pub fn open(epoch: Instant, config: KeyboardConfig) -> Result<Self, TeleopError> {
        use crossterm::event::{KeyboardEnhancementFlags, PushKeyboardEnhancementFlags};
        let state = KeyboardState::new(config)?;
        crossterm::terminal::enable_raw_mode()
            .map_err(|e| TeleopError::Device(format!("cannot enter raw mode: {e}")))?;
        let enhanced = matches!(
            crossterm::terminal::supports_keyboard_enhancement(),
            Ok(true)
        ) && crossterm::execute!(
            std::io::stdout(),
            PushKeyboardEnhancementFlags(KeyboardEnhancementFlags::REPORT_EVENT_TYPES)
        )
        .is_ok();
        Ok(Self {
            epoch,
            state,
            enhanced,
            quit: false,
        })
    }

    /// Whether the terminal reports key releases (kitty protocol).
    pub fn reports_releases(&self) -> bool {
        self.enhanced
    }

    /// The emulated key state.
    pub fn state(&self) -> &KeyboardState {
        &self.state
    }

    fn key(code: crossterm::event::KeyCode) -> Option<Key> {
        use crossterm::event::KeyCode;
        Some(match code {
            KeyCode::Char(c) => Key::Char(c),
            KeyCode::Up => Key::Up,
            KeyCode::Down => Key::Down,
            KeyCode::Left => Key::Left,
            KeyCode::Right => Key::Right,
            KeyCode::PageUp => Key::PageUp,
            KeyCode::PageDown => Key::PageDown,
            _ => return None,
        })
    }
}

impl TeleopDevice for TerminalKeyboard {
    fn poll(&mut self) -> Result<DeviceInput, TeleopError> {
        use crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
        if self.quit {
            return Err(TeleopError::Disconnected("operator quit".into()));
        }
        let read_err = |e: std::io::Error| TeleopError::Device(format!("terminal read: {e}"));
        while event::poll(Duration::ZERO).map_err(read_err)? {
            let now_s = self.epoch.elapsed().as_secs_f64();
            if let Event::Key(k) = event::read().map_err(read_err)? {
                let ctrl_c =
                    k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
                if ctrl_c || k.code == KeyCode::Esc {
                    self.quit = true;
                    self.state.clear();
                    return Err(TeleopError::Disconnected("operator quit".into()));
                }
                if let Some(key) = Self::key(k.code) {
                    match k.kind {
                        KeyEventKind::Release => self.state.release(key),
                        KeyEventKind::Press | KeyEventKind::Repeat => self.state.press(key, now_s),
                    }
                }
            }
        }
        Ok(self.state.input(self.epoch.elapsed().as_secs_f64()))
    }
}

impl Drop for TerminalKeyboard {
    fn drop(&mut self) {
        if self.enhanced {
            let _ = crossterm::execute!(
                std::io::stdout(),
                crossterm::event::PopKeyboardEnhancementFlags
            );
        }
        let _ = crossterm::terminal::disable_raw_mode();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> KeyboardState {
        KeyboardState::new(KeyboardConfig::default()).unwrap()
    }

    #[test]
    fn a_single_press_holds_for_the_initial_window_only() {
        let mut k = state();
        k.press(Key::Up, 1.0);
        assert_eq!(k.input(1.4).axes[0], 1.0);
        assert_eq!(k.input(1.6).axes[0], 0.0);
    }

    #[test]
    fn auto_repeat_keeps_the_key_held_and_release_is_seen_within_the_repeat_window() {
        let mut k = state();
        k.press(Key::Char('w'), 0.0);
        // Auto-repeat starts after 0.4 s, every 40 ms, until 1.0 s.
        let mut t = 0.4;
        while t <= 1.0 + 1e-9 {
            k.press(Key::Char('w'), t);
            assert_eq!(k.input(t + 0.02).axes[1], 1.0);
            t += 0.04;
        }
        assert_eq!(k.input(1.05).axes[1], 1.0);
        assert_eq!(k.input(1.15).axes[1], 0.0);
    }

    #[test]
    fn a_release_event_stops_the_key_at_once() {
        let mut k = state();
        k.press(Key::Char('S'), 0.0);
        assert_eq!(k.input(0.05).axes[1], -1.0);
        k.release(Key::Char('s'));
        assert_eq!(k.input(0.06).axes[1], 0.0);
    }

    #[test]
    fn space_toggles_the_dead_man_and_its_auto_repeat_does_not_flip_it() {
        let mut k = state();
        assert_eq!(k.input(0.0).buttons, 0);
        k.press(Key::Char(' '), 0.0);
        k.press(Key::Char(' '), 0.45); // repeat while still held
        k.press(Key::Char(' '), 0.49);
        assert!(k.armed());
        assert_eq!(k.input(0.5).buttons, 1);
        k.press(Key::Char(' '), 2.0); // a new press
        assert!(!k.armed());
    }

    #[test]
    fn opposite_keys_cancel_and_bad_bindings_are_rejected() {
        let mut k = state();
        k.press(Key::Up, 0.0);
        k.press(Key::Down, 0.0);
        assert_eq!(k.input(0.1).axes[0], 0.0);
        let bad = KeyboardConfig {
            bindings: vec![KeyBinding {
                key: Key::Up,
                axis: 7,
                value: 1.0,
            }],
            ..KeyboardConfig::default()
        };
        assert!(KeyboardState::new(bad).is_err());
    }
}
