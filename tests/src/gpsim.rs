//! Launches legacy PIC18F1220 boards under gpsim.
