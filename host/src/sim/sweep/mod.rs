//! The reference's parameter sweeps (docs/reference.md §7): every scenario of a sweep run with
//! each controller, in parallel, optionally on arms with a model error, and the success rate
//! of each controller at each swept value. `vservo sweep` prints, writes and plots them.

pub mod plot;

pub use plot::plot_sweep;

use crate::control::Kind;
use crate::scenario::{
    builtin, initial_depth, initial_rotation, jacobian_depth, target_position, Scenario,
};
use crate::sim::{RunOptions, Summary};
use anyhow::Context;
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
    /// The §7 rows through the whole chain (rendered camera, tracker, boards on the bus) with
    /// each law over `--camera-seeds` realisations of the camera's noise, as rates; `--out
    /// DIR` gets chain-rows.md and chain-rows.json.
    ChainRows,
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
        Sweep::ChainRows => crate::sim::chain_rates::rows()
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
        s.cap_joint_speed(max_joint_speed)
            .context("the joint-speed cap")?;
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
                .collect::<Result<_, crate::scenario::ScenarioError>>()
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
