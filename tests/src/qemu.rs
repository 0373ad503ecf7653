//! Launches joint firmware under `qemu-system-arm -machine netduinoplus2`.
