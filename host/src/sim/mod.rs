//! Closed-loop simulation: composes robot, control, vision and bus. Issues #7 and #8.
