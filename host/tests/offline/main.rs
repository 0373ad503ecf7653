//! The host's tests that run on simulated time only: calibration, the robot model and the laws,
//! the renderer, the scenarios and the closed-loop simulations. They share one test binary,
//! which links once instead of sixteen times; each file is a module, so a test is named by its
//! file, e.g. `cargo test -p host --test offline sim_section7::`.
//!
//! The tests that run against the wall clock (the CLI on a bus, the live loop, the station)
//! stay binaries of their own, so none of them shares its threads with these.

/// Element-wise closeness of two nalgebra matrices (nalgebra's approx version differs from ours).
macro_rules! close {
    ($a:expr, $b:expr, $eps:expr) => {{
        let (a, b) = ($a, $b);
        let d = (&a - &b).amax();
        assert!(
            d <= $eps,
            "max difference {d:e} > {:e}\n left: {a}\nright: {b}",
            $eps
        );
    }};
}

mod calib_boards;
mod calib_capture;
mod calib_corners;
mod calib_distortion;
mod calib_input;
mod common;
mod control_laws;
mod render_camera_model;
mod render_geometry;
mod render_sensor;
mod robot_camera;
mod robot_model;
mod scenario_targets;
mod sim_ablation;
mod sim_chain;
mod sim_plant;
mod sim_scenarios;
mod sim_section7;
