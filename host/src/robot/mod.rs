//! Robot model: PUMA 560 kinematics and dynamics (standard DH, `shared/spec/puma560.md`),
//! motors and H-bridges, the camera on the tool. Issue #7.
