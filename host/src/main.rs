//! The `vservo` command line. Every subcommand lives in [`vservo::cli`].

use clap::{Parser, Subcommand};
use vservo::cli;

/// Visual servoing of a retrofitted 6-DOF arm: joint bus, feature tracking, controllers,
/// simulation.
#[derive(Debug, Parser)]
#[command(name = "vservo", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the closed-loop visual-servo simulation (no hardware needed).
    Sim(cli::sim::Args),
    /// Sweep one parameter of the reference's experiments over all controllers.
    Sweep(cli::sweep::Args),
    /// Talk to joint boards on a bus: scan, read, duty, zero, estop, watch.
    Bus(cli::bus::Args),
    /// A joint board's configuration word (address, mode, baud rate), printed or written for
    /// flashing.
    BoardConfig(cli::board_config::Args),
    /// Serve simulated joint boards (v2 or legacy) on TCP or a pty.
    MockBus(cli::mock_bus::Args),
    /// Track features through a sequence of frames with the AIS tracker.
    Track(cli::track::Args),
    /// Calibrate the camera from 3D-2D correspondences or checkerboard images.
    Calibrate(cli::calibrate::Args),
    /// Evaluate the PUMA 560 model: forward kinematics, Jacobian, inverse dynamics.
    Robot(cli::robot::Args),
    /// The live servo loop on a real arm and camera: teach, run, jog, play.
    Servo(cli::servo::Args),
    /// The operator's station: a web page to watch and drive the arm (loopback by default).
    Station(cli::station::Args),
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Sim(a) => cli::sim::run(a),
        Command::Sweep(a) => cli::sweep::run(a),
        Command::Bus(a) => cli::bus::run(a),
        Command::MockBus(a) => cli::mock_bus::run(a),
        Command::BoardConfig(a) => cli::board_config::run(a),
        Command::Track(a) => cli::track::run(a),
        Command::Calibrate(a) => cli::calibrate::run(a),
        Command::Robot(a) => cli::robot::run(a),
        Command::Servo(a) => cli::servo::run(a),
        Command::Station(a) => cli::station::run(a),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}
