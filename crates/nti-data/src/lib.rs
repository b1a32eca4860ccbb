//! Crash-safe demonstration episodes on disk (LeRobot-style, safetensors + PNG), validation, force filtering and training samples (nti). (work in progress).
#![deny(missing_docs)]
