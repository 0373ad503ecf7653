//! `vservo sweep`: the reference's parameter sweeps (docs/reference.md §7) over the controllers, as a
//! table, JSON and an SVG plot, with a progress bar.

use crate::control::Kind;
use crate::sim::plot::{plot_err, register_font, COLOURS};
use crate::sim::scenario::{
    builtin, initial_depth, initial_rotation, jacobian_depth, target_position, Scenario,
};
use crate::sim::{RunOptions, Summary};
use anyhow::Context;
use plotters::prelude::*;
use rayon::prelude::*;

/// Which sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Sweep {
    /// Depth used in J, 50..150 cm (true 100 cm); the reference tried 80..120.
    JacobianDepth,
    /// Initial depth error 7.5..52.5 cm in 7.5 cm steps (the camera starts farther; Z* = 100 cm).
    InitialDepth,
    /// Initial rotation about the vertical 7.5..67.5 deg in 7.5 deg steps (Z = 85 cm).
    InitialRotation,
    /// The six target positions of Table 5.3.
    TargetPosition,
    /// The three single on-robot rows: 1 planar translation, 2 translation + rotation, 3 the 3D
    /// scene (for `--model-error`).
    RobotRows,
    /// The robust law's terms at work: robust in full, without rho, without adaptation, without
    /// both, P and quasi-Newton on `--arms` perturbed arms (payload 0..2.5 kg, masses +-30 %,
    /// friction +-50 %) for the planar translation, rotation, translation + rotation rows and
    /// the 3D scene; `--out DIR` gets ablation.md, ablation.json and ablation.svg.
    Ablation,
}

/// Which controllers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Controllers {
    /// All three.
    All,
    /// Robust adaptive only.
    Robust,
    /// Proportional only.
    Proportional,
    /// Quasi-Newton only.
    QuasiNewton,
}

/// Arguments of `vservo sweep`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The sweep.
    #[arg(value_enum)]
    pub sweep: Sweep,
    /// Controllers to run.
    #[arg(long, value_enum, default_value_t = Controllers::All)]
    pub controllers: Controllers,
    /// Print the results as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Write the JSON results here too.
    #[arg(long)]
    pub out: Option<std::path::PathBuf>,
    /// Write the plot (SVG) here.
    #[arg(long, default_value = "sweep.svg")]
    pub plot: std::path::PathBuf,
    /// Simulated seconds per run (default: each scenario's duration).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Cap on the controllers' joint reference speeds, rad/s (default 1; the reference names
    /// none, and the P and quasi-Newton outcomes depend on it).
    #[arg(long, value_name = "RAD_S")]
    pub max_joint_speed: Option<f64>,
    /// Run on arms whose model is wrong: up to this fraction of error in every image-Jacobian
    /// entry, drawn once per arm (the reference's simulation used 0.25).
    #[arg(long, value_name = "FRACTION")]
    pub model_error: Option<f64>,
    /// Run on arms whose camera mounting is off by up to this many degrees about each axis,
    /// drawn once per arm.
    #[arg(long, value_name = "DEG")]
    pub hand_eye_error: Option<f64>,
    /// Number of arms (model-error draws, seeds 1..N) per point; needs --model-error or
    /// --hand-eye-error [default: 10]
    #[arg(long, value_name = "N")]
    pub draws: Option<u64>,
    /// Perturbed arms per cell of the ablation (seeds 1..N)
    #[arg(long, value_name = "N", default_value_t = 50)]
    pub arms: u64,
}

/// The model-error draws of a sweep: `draws` arms, each with its own fixed errors.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ModelError {
    /// Largest error of each image-Jacobian entry (fraction).
    pub jacobian: f64,
    /// Largest error of the camera mounting about each axis (deg).
    pub hand_eye_deg: f64,
    /// Draws per point (seeds 1..=draws).
    pub draws: u64,
}

impl ModelError {
    /// From `--model-error`, `--hand-eye-error` and `--draws`: none without the first two;
    /// `--draws` alone or out of 1..=1000 is an error.
    pub fn from_flags(
        jacobian: Option<f64>,
        hand_eye_deg: Option<f64>,
        draws: Option<u64>,
    ) -> anyhow::Result<Option<Self>> {
        if jacobian.is_none() && hand_eye_deg.is_none() {
            anyhow::ensure!(
                draws.is_none(),
                "--draws needs --model-error or --hand-eye-error"
            );
            return Ok(None);
        }
        let draws = draws.unwrap_or(10);
        anyhow::ensure!(
            (1..=1000).contains(&draws),
            "--draws must be in 1..=1000, got {draws}"
        );
        Ok(Some(ModelError {
            jacobian: jacobian.unwrap_or(0.0),
            hand_eye_deg: hand_eye_deg.unwrap_or(0.0),
            draws,
        }))
    }
}

/// One point of a sweep.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Point {
    /// Swept value (cm, deg or position number).
    pub value: f64,
    /// Model-error draw (its seed); none without a model error.
    pub draw: Option<u64>,
    /// Run summary.
    pub summary: Summary,
}

/// The scenarios of a sweep with their swept values.
pub fn scenarios(sweep: Sweep) -> Vec<(f64, Scenario)> {
    match sweep {
        Sweep::JacobianDepth => (0..=10)
            .map(|k| 50.0 + 10.0 * k as f64)
            .map(|z| (z, jacobian_depth(z)))
            .collect(),
        Sweep::InitialDepth => (1..=7)
            .map(|k| 7.5 * k as f64)
            .map(|d| (d, initial_depth(d)))
            .collect(),
        Sweep::InitialRotation => (1..=9)
            .map(|k| 7.5 * k as f64)
            .map(|d| (d, initial_rotation(d)))
            .collect(),
        Sweep::TargetPosition => (1..=6).map(|k| (k as f64, target_position(k))).collect(),
        Sweep::Ablation => crate::sim::ablation::rows()
            .into_iter()
            .enumerate()
            .map(|(i, s)| ((i + 1) as f64, s))
            .collect(),
        Sweep::RobotRows => ["planar-translation", "planar-rotation", "scene-3d"]
            .iter()
            .enumerate()
            .map(|(i, n)| {
                (
                    (i + 1) as f64,
                    builtin(n).expect("the robot rows are built in"),
                )
            })
            .collect(),
    }
}

/// Runs a sweep (in parallel) with an optional joint-speed cap and model error, calling `tick`
/// after each run.
pub fn run_sweep(
    sweep: Sweep,
    kinds: &[Kind],
    max_joint_speed: Option<f64>,
    model_error: Option<ModelError>,
    opts: &RunOptions,
    tick: &(dyn Fn() + Sync),
) -> anyhow::Result<Vec<Point>> {
    let mut points = scenarios(sweep);
    for (_, s) in &mut points {
        super::sim::cap_joint_speed(s, max_joint_speed)?;
    }
    let mut jobs: Vec<(f64, Option<u64>, Scenario, Kind)> = Vec::new();
    for (v, s) in points {
        let draws: Vec<(Option<u64>, Scenario)> = match model_error {
            None => vec![(None, s)],
            Some(m) => (1..=m.draws)
                .map(|d| {
                    let s = s.clone().with_model_error(m.jacobian, m.hand_eye_deg, d)?;
                    Ok((Some(d), s))
                })
                .collect::<Result<_, crate::sim::scenario::ScenarioError>>()
                .context("--model-error or --hand-eye-error")?,
        };
        for (d, s) in draws {
            jobs.extend(kinds.iter().map(|k| (v, d, s.clone(), *k)));
        }
    }
    jobs.into_par_iter()
        .map(|(value, draw, s, k)| {
            let r = crate::sim::run(&s, k, opts).with_context(|| format!("sweep point {value}"));
            tick();
            r.map(|r| Point {
                value,
                draw,
                summary: r.summary,
            })
        })
        .collect()
}

/// Runs `vservo sweep`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.sweep == Sweep::Ablation {
        return run_ablation(&args);
    }
    let kinds: Vec<Kind> = match args.controllers {
        Controllers::All => Kind::ALL.to_vec(),
        Controllers::Robust => vec![Kind::Robust],
        Controllers::Proportional => vec![Kind::Proportional],
        Controllers::QuasiNewton => vec![Kind::QuasiNewton],
    };
    let model_error = ModelError::from_flags(args.model_error, args.hand_eye_error, args.draws)?;
    let draws = model_error.map_or(1, |m| m.draws) as usize;
    let n = scenarios(args.sweep).len() * kinds.len() * draws;
    let bar = indicatif::ProgressBar::new(n as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} runs  {elapsed} elapsed, eta {eta}",
        )
        .expect("valid template"),
    );
    let opts = RunOptions {
        duration_s: args.duration,
        trace_every_frames: 0,
        ..Default::default()
    };
    let points = run_sweep(
        args.sweep,
        &kinds,
        args.max_joint_speed,
        model_error,
        &opts,
        &|| bar.inc(1),
    )?;
    bar.finish_and_clear();
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "sweep": args.sweep,
        "max_joint_speed_rad_s": args.max_joint_speed,
        "model_error": model_error,
        "success": success_rates(&points, &kinds),
        "points": points,
    }))?;
    if let Some(p) = &args.out {
        std::fs::write(p, &json).with_context(|| format!("cannot write {}", p.display()))?;
    }
    if args.json {
        println!("{json}");
    } else {
        print_table(&points, &kinds);
    }
    plot_sweep(args.sweep, &points, &kinds, &args.plot)?;
    if !args.json {
        println!("plot: {}", args.plot.display());
    }
    Ok(())
}

/// `vservo sweep ablation`: runs the library's ablation, prints its table and writes the
/// Markdown table, the JSON runs and the plot into `--out` (a directory; default
/// `ablation-out`).
fn run_ablation(args: &Args) -> anyhow::Result<()> {
    use crate::sim::ablation::{self, Law};
    anyhow::ensure!(
        args.model_error.is_none() && args.hand_eye_error.is_none() && args.draws.is_none(),
        "the ablation draws its own arms: use --arms, not --model-error, --hand-eye-error or \
         --draws"
    );
    let rows = ablation::rows();
    let laws = Law::ALL;
    let n = rows.len() * laws.len() * args.arms as usize;
    let bar = indicatif::ProgressBar::new(n as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} runs  {elapsed} elapsed, eta {eta}",
        )
        .expect("valid template"),
    );
    if args.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let opts = RunOptions {
        duration_s: args.duration,
        trace_every_frames: 0,
        ..Default::default()
    };
    let wall = std::time::Instant::now();
    let runs = ablation::run(args.arms, &rows, &laws, &opts, &|| bar.inc(1))?;
    let wall_s = wall.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let cells = ablation::cells(&runs, &rows, &laws);
    let table = ablation::markdown(&cells);
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| std::path::PathBuf::from("ablation-out"));
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))?;
    let write = |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
    };
    let threads = rayon::current_num_threads();
    write(
        "ablation.md",
        &format!(
            "{table}\n{} arms per cell, {} runs in {wall_s:.0} s wall on {threads} threads.\n",
            args.arms, n
        ),
    )?;
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "arms": args.arms,
        "wall_time_s": wall_s,
        "threads": threads,
        "cells": cells,
        "runs": runs,
    }))?;
    write("ablation.json", &json)?;
    ablation::plot(&cells, &dir.join("ablation.svg"))?;
    if args.json {
        println!("{json}");
    } else {
        print!("{table}");
        println!(
            "{n} runs in {wall_s:.0} s wall on {threads} threads; wrote {}",
            dir.display()
        );
    }
    Ok(())
}

/// How often one controller converged at one swept value over the model-error draws.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Success {
    /// Swept value.
    pub value: f64,
    /// Controller.
    pub controller: &'static str,
    /// Runs that converged.
    pub converged: usize,
    /// Runs.
    pub runs: usize,
    /// Median settling time of the runs that converged (s).
    pub median_settling_time_s: Option<f64>,
}

/// The success rate of every controller at every swept value, in sweep order.
pub fn success_rates(points: &[Point], kinds: &[Kind]) -> Vec<Success> {
    let mut values: Vec<f64> = points.iter().map(|p| p.value).collect();
    values.sort_by(f64::total_cmp);
    values.dedup();
    let mut out = Vec::new();
    for v in values {
        for k in kinds {
            let runs: Vec<&Summary> = points
                .iter()
                .filter(|p| p.value == v && p.summary.controller == k.name())
                .map(|p| &p.summary)
                .collect();
            let mut t: Vec<f64> = runs
                .iter()
                .filter(|m| m.converged)
                .filter_map(|m| m.settling_time_s)
                .collect();
            t.sort_by(f64::total_cmp);
            out.push(Success {
                value: v,
                controller: k.name(),
                converged: runs.iter().filter(|m| m.converged).count(),
                runs: runs.len(),
                median_settling_time_s: (!t.is_empty()).then(|| t[t.len() / 2]),
            });
        }
    }
    out
}

fn print_header(kinds: &[Kind]) {
    print!("{:>8}", "value");
    for k in kinds {
        print!(" | {:^30}", k.name());
    }
    println!();
}

fn print_table(points: &[Point], kinds: &[Kind]) {
    if points.iter().any(|p| p.draw.is_some()) {
        return print_success_table(&success_rates(points, kinds), kinds);
    }
    print_header(kinds);
    let mut values: Vec<f64> = points.iter().map(|p| p.value).collect();
    values.dedup();
    for v in values {
        print!("{v:>8.1}");
        for k in kinds {
            let p = points
                .iter()
                .find(|p| p.value == v && p.summary.controller == k.name())
                .expect("every point ran");
            let m = &p.summary;
            let cell = if m.converged {
                format!(
                    "ok {:>6.2} s {:>6.1} px",
                    m.settling_time_s.unwrap_or(f64::NAN),
                    m.mean_feature_error_px
                )
            } else if m.features_lost {
                format!("FAIL lost at {:.1} s", m.lost_at_s.unwrap_or(0.0))
            } else {
                format!("FAIL final {:.1} px", m.final_feature_error_px)
            };
            print!(" | {cell:^30}");
        }
        println!();
    }
}

fn print_success_table(rates: &[Success], kinds: &[Kind]) {
    print_header(kinds);
    for row in rates.chunks(kinds.len()) {
        print!("{:>8.1}", row[0].value);
        for r in row {
            let cell = match r.median_settling_time_s {
                Some(t) => format!("{}/{} ok, median {t:.2} s", r.converged, r.runs),
                None => format!("{}/{} ok", r.converged, r.runs),
            };
            print!(" | {cell:^30}");
        }
        println!();
    }
}

/// One controller's curve on a sweep plot: the points drawn and joined, and the swept values
/// at which it failed (crosses on the axis).
struct Curve {
    points: Vec<(f64, f64)>,
    failed: Vec<f64>,
}

/// Plot of a sweep: settling time per value and controller, failures drawn on the axis as
/// crosses; with model-error draws, the share of draws that converged.
pub fn plot_sweep(
    sweep: Sweep,
    points: &[Point],
    kinds: &[Kind],
    path: &std::path::Path,
) -> anyhow::Result<()> {
    let xmax = points.iter().map(|p| p.value).fold(0.0, f64::max) * 1.05 + 1.0;
    if points.iter().any(|p| p.draw.is_some()) {
        let rates = success_rates(points, kinds);
        let curves = kinds.iter().map(|k| Curve {
            points: rates
                .iter()
                .filter(|r| r.controller == k.name() && r.runs > 0)
                .map(|r| (r.value, r.converged as f64 / r.runs as f64))
                .collect(),
            failed: vec![],
        });
        return draw_curves(
            path,
            &format!("{sweep:?}: share of model-error draws that converged"),
            "converged (share of draws)",
            (xmax, 1.05),
            kinds.iter().zip(curves),
        );
    }
    let ymax = points
        .iter()
        .filter_map(|p| p.summary.settling_time_s)
        .fold(1.0, f64::max)
        * 1.1;
    let curves = kinds.iter().map(|k| {
        let mine = || points.iter().filter(|p| p.summary.controller == k.name());
        Curve {
            points: mine()
                .filter(|p| p.summary.converged)
                .filter_map(|p| p.summary.settling_time_s.map(|t| (p.value, t)))
                .collect(),
            failed: mine()
                .filter(|p| !p.summary.converged)
                .map(|p| p.value)
                .collect(),
        }
    });
    draw_curves(
        path,
        &format!("{sweep:?}: settling time (x on the axis: failed)"),
        "settling time (s)",
        (xmax, ymax),
        kinds.iter().zip(curves),
    )
}

/// Draws one curve per controller on axes from 0 to `max` (x: swept value).
fn draw_curves<'k>(
    path: &std::path::Path,
    caption: &str,
    y_desc: &str,
    (xmax, ymax): (f64, f64),
    curves: impl Iterator<Item = (&'k Kind, Curve)>,
) -> anyhow::Result<()> {
    register_font()?;
    let root = SVGBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(caption, ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..xmax, 0.0..ymax)
        .map_err(plot_err)?;
    chart
        .configure_mesh()
        .x_desc("swept value")
        .y_desc(y_desc)
        .draw()
        .map_err(plot_err)?;
    for (i, (k, curve)) in curves.enumerate() {
        let c = COLOURS[i % 3];
        chart
            .draw_series(LineSeries::new(curve.points.clone(), c.stroke_width(2)))
            .map_err(plot_err)?
            .label(k.name())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c));
        chart
            .draw_series(
                curve
                    .points
                    .iter()
                    .map(|&(x, y)| Circle::new((x, y), 4, c.filled())),
            )
            .map_err(plot_err)?;
        chart
            .draw_series(
                curve
                    .failed
                    .iter()
                    .map(|&x| Cross::new((x, ymax * 0.02 * (i + 1) as f64), 6, c.stroke_width(2))),
            )
            .map_err(plot_err)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}
