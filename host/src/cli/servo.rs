//! `vservo servo`: the live servo loop on a real arm and camera (teach, run, jog, play).
//!
//! Every subcommand runs the servo loop the simulator runs ([`crate::servo::run()`]), with the
//! live backend: the wall clock, the joints on the configured bus, and the camera and tracker in
//! their own threads. Ctrl-C (or Enter on a terminal) stops every joint.

use crate::config::JointPath;
use crate::control::joint_move::JointMove;
use crate::servo;
use crate::servo::arm::*;
use crate::servo::operate::*;
use crate::servo::teach::*;
use anyhow::bail;
use nalgebra::Vector6;
use std::path::{Path, PathBuf};

/// Arguments of `vservo servo`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// `vservo servo` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Record the desired image and pick the features at the current pose.
    Teach {
        /// The arm configuration.
        #[arg(long)]
        config: PathBuf,
        /// Where to write the goal (the desired image goes beside it, as a PNG).
        #[arg(long)]
        out: PathBuf,
        /// A feature to track, U,V in pixels (repeatable; default: the strongest corners).
        #[arg(long = "feature", value_parser = parse_uv)]
        features: Vec<(f64, f64)>,
        /// How many corners to pick when no --feature is given.
        #[arg(long, default_value_t = 4)]
        corners: usize,
    },
    /// Servo back to a taught goal.
    Run {
        /// The arm configuration.
        #[arg(long)]
        config: PathBuf,
        /// The goal written by `teach`.
        #[arg(long)]
        goal: PathBuf,
        /// Longest run (s).
        #[arg(long, default_value_t = 60.0)]
        duration: f64,
        /// The run log (CSV, flushed line by line).
        #[arg(long, default_value = "servo-run.csv")]
        log: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Rehearse losing the view: from T s into the run (the clock of the report's times;
        /// for D s, default to the end) the frames are black, as if a hand covered the lens. The loop must hold, then
        /// stop every joint.
        #[arg(long, value_name = "T[+D]")]
        occlude: Option<crate::camera::cover::CoverWindow>,
        /// Rehearse a stalled camera: from T s into the run (for D s, default to the end) no
        /// frame arrives. The loop must hold, then stop every joint (`camera-stalled`).
        #[arg(long, value_name = "T[+D]")]
        stall: Option<crate::camera::cover::CoverWindow>,
        /// Clear the boards' latched faults before starting (printing what was cleared).
        #[arg(long)]
        clear_faults: bool,
    },
    /// Move one joint to an angle (deg), or by an angle with --by.
    Jog {
        /// The arm configuration.
        #[arg(long)]
        config: PathBuf,
        /// Joint number (1-based).
        #[arg(long)]
        joint: usize,
        /// Target angle (deg), or the step with --by.
        #[arg(long, allow_hyphen_values = true)]
        value: f64,
        /// Move by --value instead of to it.
        #[arg(long)]
        by: bool,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Also write the run log (CSV, one line per tick), as `run` does.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Clear the boards' latched faults before starting (printing what was cleared).
        #[arg(long)]
        clear_faults: bool,
    },
    /// Follow a joint path file (one pose per line: t_s q1 .. q6 in degrees).
    Play {
        /// The arm configuration.
        #[arg(long)]
        config: PathBuf,
        /// The path file.
        path: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        /// Also write the run log (CSV, one line per tick), as `run` does.
        #[arg(long)]
        log: Option<PathBuf>,
        /// Clear the boards' latched faults before starting (printing what was cleared).
        #[arg(long)]
        clear_faults: bool,
    },
}

fn parse_uv(s: &str) -> Result<(f64, f64), String> {
    let (u, v) = s
        .split_once(',')
        .ok_or_else(|| format!("bad feature {s:?}: expected U,V"))?;
    let p = |x: &str| {
        x.trim()
            .parse::<f64>()
            .map_err(|_| format!("bad feature {s:?}"))
    };
    Ok((p(u)?, p(v)?))
}

/// Runs `vservo servo`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Command::Teach {
            config,
            out,
            features,
            corners,
        } => {
            let cfg = load(&config)?;
            check_faults(&cfg, false)?;
            teach(&cfg, &out, &features, corners)
        }
        Command::Run {
            config,
            goal,
            duration,
            log,
            json,
            occlude,
            stall,
            clear_faults,
        } => {
            let cfg = load(&config)?;
            check_faults(&cfg, clear_faults)?;
            let rehearse = Rehearsal { occlude, stall };
            servo_run(&cfg, &goal, duration, &log, json, rehearse)
        }
        Command::Jog {
            config,
            joint,
            value,
            by,
            json,
            log,
            clear_faults,
        } => {
            let cfg = load(&config)?;
            check_faults(&cfg, clear_faults)?;
            jog(&cfg, joint, value, by, json, log.as_deref())
        }
        Command::Play {
            config,
            path,
            json,
            log,
            clear_faults,
        } => {
            let cfg = load(&config)?;
            check_faults(&cfg, clear_faults)?;
            play(&cfg, &path, json, log.as_deref())
        }
    }
}

fn load(path: &Path) -> anyhow::Result<Arm> {
    Arm::load(path)
}

/// Reads every board's faults before anything moves ([`faults::gate`]): a latched fault stops
/// the command unless `clear` (the operator's `--clear-faults`); prints what was cleared.
fn check_faults(cfg: &Arm, clear: bool) -> anyhow::Result<()> {
    for line in gate_faults(cfg, clear)? {
        println!("{line}");
    }
    Ok(())
}

fn teach(cfg: &Arm, out: &Path, given: &[(f64, f64)], corners: usize) -> anyhow::Result<()> {
    let (q, frame) = view(cfg)?;
    let picked: Vec<(f64, f64)> = if given.is_empty() {
        suggest_features(&frame, corners)
    } else {
        given.to_vec()
    };
    let goal = save_goal(cfg, &q, &frame, &picked, out)?;
    println!(
        "taught {} features (raw image pixels) at joints {:?} deg; wrote {}",
        goal.features_px.len(),
        goal.joints_deg
            .iter()
            .map(|x| (x * 100.0).round() / 100.0)
            .collect::<Vec<_>>(),
        out.display()
    );
    Ok(())
}

fn servo_run(
    cfg: &Arm,
    goal_path: &Path,
    duration: f64,
    log: &Path,
    json: bool,
    rehearse: Rehearsal,
) -> anyhow::Result<()> {
    let out = servo_to_goal(cfg, goal_path, duration, log, rehearse)?;
    print_report(&out, json)?;
    if let Some(p) = &out.log {
        println!("run log {}", p.display());
    }
    if out.report.end.is_fault() {
        bail!(
            "the run ended on {:?}; every joint was stopped",
            out.report.end
        );
    }
    Ok(())
}

fn print_report(out: &Outcome, json: bool) -> anyhow::Result<()> {
    let r = &out.report;
    let dropped = out.frames_dropped;
    if json {
        let mut v = serde_json::to_value(r)?;
        v["frames_dropped"] = dropped.into();
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(());
    }
    let t = &r.timings;
    println!("ended          {}", serde_json::to_string(&r.end)?);
    println!(
        "control        {} ticks in {:.2} s ({:.0} Hz; asked {:.0} Hz)",
        r.ticks,
        r.t_end,
        r.ticks as f64 / r.t_end.max(1e-9),
        1.0 / t.period_s
    );
    println!(
        "jitter         tick start late by mean {:.3} ms, p99 {:.3} ms, max {:.3} ms; {} missed deadlines",
        t.lateness.mean_s * 1e3,
        t.lateness.p99_s * 1e3,
        t.lateness.max_s * 1e3,
        t.missed_deadlines
    );
    if r.frames > 0 {
        println!(
            "camera         {} frames used, {} dropped; exposure to control: mean {:.1} ms, p99 {:.1} ms",
            r.frames,
            dropped,
            t.latency.mean_s * 1e3,
            t.latency.p99_s * 1e3
        );
        println!(
            "features       error {:.2} px at the end (initial {:.1} px)",
            r.final_error_px, r.initial_error_px
        );
    }
    println!(
        "joints         stopped at the end: {}; {} bus errors",
        r.joints_stopped, r.bus_errors
    );
    Ok(())
}

/// Runs a joint move through the loop; ends when the joints have followed it to its end.
fn run_move(
    cfg: &Arm,
    mv: JointMove,
    end_target: Vector6<f64>,
    duration: f64,
    json: bool,
    log: Option<&Path>,
) -> anyhow::Result<()> {
    let out = move_joints(cfg, mv, end_target, duration, log)?;
    print_report(&out, json)?;
    if let Some(p) = &out.log {
        println!("run log {}", p.display());
    }
    let report = out.report;
    if report.end.is_fault() {
        bail!(
            "the move ended on {:?}; every joint was stopped",
            report.end
        );
    }
    if report.end != servo::EndReason::Finished {
        bail!("the joints did not reach the target within {duration:.1} s");
    }
    Ok(())
}

fn jog(
    cfg: &Arm,
    joint: usize,
    value: f64,
    by: bool,
    json: bool,
    log: Option<&Path>,
) -> anyhow::Result<()> {
    let j = plan_jog(cfg, joint, value, by)?;
    run_move(cfg, j.motion, j.target, j.duration_s, json, log)
}

fn play(cfg: &Arm, path: &Path, json: bool, log: Option<&Path>) -> anyhow::Result<()> {
    let p = JointPath::load(path)?;
    p.check(path, cfg)?;
    let from = read_pose(cfg)?;
    let n = cfg.joints.len();
    let start: Vec<f64> = p.at_rad(p.start());
    let far = (0..n).any(|i| (start[i] - from[i]).abs() > 2f64.to_radians());
    if far {
        bail!(
            "{}: the path starts {:.1} deg away from where the arm is; jog there first",
            path.display(),
            (0..n)
                .map(|i| (start[i] - from[i]).abs().to_degrees())
                .fold(0.0, f64::max)
        );
    }
    let (t0, t1) = (p.start(), p.end());
    let end: Vec<f64> = p.at_rad(t1);
    let mut end_v = from;
    for i in 0..n {
        end_v[i] = end[i];
    }
    let drives = cfg.drives(&robot());
    let gains = cfg.controller.gains.proportional().pid;
    let mv = JointMove::with_gains(
        Box::new(move |t| {
            let q = p.at_rad(t0 + t);
            let mut v = from;
            for i in 0..n {
                v[i] = q[i];
            }
            v
        }),
        gains,
        &drives,
    )
    .with_gravity(robot());
    run_move(cfg, mv, end_v, t1 - t0 + 10.0, json, log)
}
