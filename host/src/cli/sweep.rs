//! `vservo sweep`: the reference's parameter sweeps (docs/reference.md §7) over the controllers, as a
//! table, JSON and an SVG plot, with a progress bar.

use crate::control::Kind;
use crate::sim::sweep::{
    plot_sweep, run_sweep, scenarios, success_rates, ModelError, Point, Success, Sweep,
};
use crate::sim::RunOptions;
use anyhow::Context;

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
    /// Camera realisations per cell of `chain-rows` (the scenario's own camera seed and the
    /// next ones)
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub camera_seeds: u64,
}

/// The model error of `--model-error`, `--hand-eye-error` and `--draws`: none without the
/// first two;
/// `--draws` alone or out of 1..=1000 is an error.
pub fn model_error_from_flags(
    jacobian: Option<f64>,
    hand_eye_deg: Option<f64>,
    draws: Option<u64>,
) -> anyhow::Result<Option<ModelError>> {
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
    if args.sweep == Sweep::ChainRows {
        return run_chain_rows(&args, &kinds);
    }
    // The flag is checked as the scenarios' own key, and named, before anything runs.
    if let Some((_, mut s)) = scenarios(args.sweep).into_iter().next() {
        s.cap_joint_speed(args.max_joint_speed)
            .context("--max-joint-speed")?;
    }
    let model_error = model_error_from_flags(args.model_error, args.hand_eye_error, args.draws)?;
    let draws = model_error.map_or(1, |m| m.draws) as usize;
    let n = scenarios(args.sweep).len() * kinds.len() * draws;
    let bar = runs_bar(n, false);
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
    let bar = runs_bar(n, args.json);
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
    let write = output_dir(&dir)?;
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

/// `vservo sweep chain-rows`: the §7 rows through the whole chain over `--camera-seeds`
/// realisations of the camera's noise; prints the table of rates and writes it (Markdown) and
/// every run (JSON) into `--out` (a directory; default `chain-rows-out`).
fn run_chain_rows(args: &Args, kinds: &[Kind]) -> anyhow::Result<()> {
    use crate::sim::chain::ChainOptions;
    use crate::sim::chain_rates;
    anyhow::ensure!(
        args.model_error.is_none()
            && args.hand_eye_error.is_none()
            && args.draws.is_none()
            && args.max_joint_speed.is_none(),
        "chain-rows runs the rows as built in, over realisations of the camera: use \
         --camera-seeds, not --model-error, --hand-eye-error, --draws or --max-joint-speed"
    );
    let rows = chain_rates::rows();
    let n = rows.len() * kinds.len() * args.camera_seeds as usize;
    let bar = runs_bar(n, args.json);
    let opts = ChainOptions {
        duration_s: args.duration,
        trace_every_frames: 0,
        ..ChainOptions::default()
    };
    let wall = std::time::Instant::now();
    let runs = chain_rates::run(&rows, kinds, args.camera_seeds, &opts, &|| bar.inc(1))?;
    let wall_s = wall.elapsed().as_secs_f64();
    bar.finish_and_clear();
    let cells = chain_rates::cells(&runs, &rows, kinds);
    let threads = rayon::current_num_threads();
    let table = format!(
        "{}\n{} camera seeds per cell, {n} runs in {wall_s:.0} s wall on {threads} threads.\n",
        chain_rates::markdown(&cells),
        args.camera_seeds
    );
    let dir = args
        .out
        .clone()
        .unwrap_or_else(|| std::path::PathBuf::from("chain-rows-out"));
    let write = output_dir(&dir)?;
    write("chain-rows.md", &table)?;
    let json = serde_json::to_string_pretty(&serde_json::json!({
        "camera_seeds": args.camera_seeds,
        "wall_time_s": wall_s,
        "threads": threads,
        "cells": cells,
        "runs": runs,
    }))?;
    write("chain-rows.json", &json)?;
    if args.json {
        println!("{json}");
    } else {
        print!("{table}");
        println!("wrote {}", dir.display());
    }
    Ok(())
}

/// The progress bar of `n` runs (drawn nowhere when `hidden`: the JSON goes to stdout).
fn runs_bar(n: usize, hidden: bool) -> indicatif::ProgressBar {
    let bar = indicatif::ProgressBar::new(n as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} runs  {elapsed} elapsed, eta {eta}",
        )
        .expect("valid template"),
    );
    if hidden {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar
}

/// Creates the study's output directory `dir`; returns a writer of its files by name.
fn output_dir(
    dir: &std::path::Path,
) -> anyhow::Result<impl Fn(&str, &str) -> anyhow::Result<()> + '_> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create output directory {}", dir.display()))?;
    Ok(move |name: &str, text: &str| {
        let p = dir.join(name);
        std::fs::write(&p, text).with_context(|| format!("cannot write {}", p.display()))
    })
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
