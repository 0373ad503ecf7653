//! Vision: grey images and their primitives, the AIS feature tracker (thesis-facts §4) and
//! camera calibration (§3). Issue #6.
