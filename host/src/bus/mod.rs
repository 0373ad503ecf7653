//! Bus layer: transports (serial, TCP, in-process), the v2 client, the legacy (PIC)
//! compatibility client and the mock bus of simulated boards. Issue #4.
