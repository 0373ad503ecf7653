//! Camera calibration.
