//! The robust law's adaptation [4.32] at work along a run: how far the torque its model predicts,
//! Y_d theta_hat, is from the torque it applied, early and late in the run, and a figure of
//! one against the other.
//!
//! Why this measure: the applied torque is the model's prediction plus the feedback terms of
//! [4.31] (Kp, Kd, J^T s~, rho). Whatever the model gets wrong about the plant (a payload, masses,
//! friction) the feedback has to make up, so the gap between the two is the model's error as the
//! controller itself can see it, on a simulated or a real arm. At rest it is the gravity error
//! the position loop holds against; if theta_hat learns the plant, it shrinks.

use super::plot::{plot_err, write_figure, Target};
use super::runner::TraceSample;
use super::SimResult;
use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// The torque-prediction error of a run over the first and the last `window_s` of the trace:
/// the norm over the six joints of the mean gap tau_applied - Y_d theta_hat (N m), and the root
/// mean square of its norm.
///
/// The mean is the model's error: the applied torque also carries the Kd term on a velocity
/// differenced from quantised encoders, whose noise (about 0.1 rad/s at 1 kHz, times Kd |G| of
/// 320 N m s/rad on the large joints) averages out over a window but dominates the RMS of a
/// resting arm, whatever the model.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct PredictionError {
    /// Window (s).
    pub window_s: f64,
    /// Norm of the mean gap over the first window (N m).
    pub first_nm: f64,
    /// Norm of the mean gap over the last window (N m).
    pub last_nm: f64,
    /// RMS of the gap's norm over the first window (N m).
    pub first_rms_nm: f64,
    /// RMS of the gap's norm over the last window (N m).
    pub last_rms_nm: f64,
    /// ||theta_hat - theta_hat(0)|| at the end (mixed units).
    pub theta_change: f64,
    /// The estimate of link 6's mass at the end (kg).
    pub link6_mass_kg: f64,
}

/// The gap between applied and predicted torque at one sample (N m).
pub fn gap(s: &TraceSample) -> Option<f64> {
    let a = s.adaptation?;
    Some((a.tau_applied - a.tau_model).norm())
}

fn rms(v: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x * x, n + 1));
    (n > 0).then(|| (sum / n as f64).sqrt())
}

/// The norm of the mean of tau_applied - Y_d theta_hat over samples.
fn mean_gap<'a>(v: impl Iterator<Item = &'a TraceSample>) -> Option<f64> {
    let (sum, n) = v
        .filter_map(|s| s.adaptation)
        .fold((nalgebra::Vector6::zeros(), 0usize), |(s, n), a| {
            (s + (a.tau_applied - a.tau_model), n + 1)
        });
    (n > 0).then(|| (sum / n as f64).norm())
}

/// The torque-prediction error over the first and last `window_s` of a trace; None when the law
/// records no adaptation (not the robust law) or a window holds no sample.
pub fn prediction_error(trace: &[TraceSample], window_s: f64) -> Option<PredictionError> {
    let with: Vec<&TraceSample> = trace.iter().filter(|s| s.adaptation.is_some()).collect();
    let (t0, t1) = (with.first()?.t, with.last()?.t);
    let first = || with.iter().copied().filter(|s| s.t <= t0 + window_s);
    let last = || with.iter().copied().filter(|s| s.t >= t1 - window_s);
    let end = with.last()?.adaptation?;
    Some(PredictionError {
        window_s,
        first_nm: mean_gap(first())?,
        last_nm: mean_gap(last())?,
        first_rms_nm: rms(first().filter_map(gap))?,
        last_rms_nm: rms(last().filter_map(gap))?,
        theta_change: end.theta_change,
        link6_mass_kg: end.link6_mass_kg,
    })
}

/// How far an estimate's gravity torque is from the plant's at joint angles `q` (N m):
/// ||Y(q, 0, 0, 0) theta_hat - G_plant(q)||, with the regressor of the model's geometry.
///
/// Why this and not the gap between applied and predicted torque alone: that gap, averaged
/// over the start and the end of a run, is measured at two different poses, where the same
/// wrong masses give different gravity errors. Evaluating theta_hat(0) and theta_hat(T) at the
/// same pose asks only whether the estimate moved towards the plant.
pub fn gravity_error(
    model: &crate::robot::Robot,
    theta_hat: &crate::robot::regressor::Theta,
    plant: &crate::robot::Robot,
    q: &nalgebra::Vector6<f64>,
) -> f64 {
    let z = nalgebra::Vector6::zeros();
    let predicted = crate::robot::regressor::regressor(model, q, &z, &z, &z) * theta_hat;
    (predicted - crate::robot::dynamics::gravload(plant, q)).norm()
}

/// The trace CSV's adaptation columns (header), after the existing ones.
pub const CSV_HEADER: &str = ",theta_change,link6_mass_hat_kg,tau_gap_nm,\
tau_model_1,tau_model_2,tau_model_3,tau_model_4,tau_model_5,tau_model_6,\
tau_applied_1,tau_applied_2,tau_applied_3,tau_applied_4,tau_applied_5,tau_applied_6";

/// One sample's adaptation columns (empty for a law without a model, or while holding).
pub fn csv_columns(s: &TraceSample) -> String {
    match s.adaptation {
        None => ",".repeat(CSV_HEADER.matches(',').count()),
        Some(a) => {
            let mut out = format!(
                ",{:.6},{:.5},{:.4}",
                a.theta_change,
                a.link6_mass_kg,
                (a.tau_applied - a.tau_model).norm()
            );
            for x in a.tau_model.iter().chain(a.tau_applied.iter()) {
                out += &format!(",{x:.4}");
            }
            out
        }
    }
}

/// Colours of the six joints.
const JOINT_COLOURS: [RGBColor; 6] = [
    RGBColor(200, 60, 40),
    RGBColor(40, 110, 200),
    RGBColor(30, 150, 60),
    RGBColor(200, 140, 0),
    RGBColor(130, 60, 170),
    RGBColor(20, 160, 170),
];

/// Writes `model_torque.svg` and `.png` into `dir`: for the first and the last second of the run,
/// the torque the model predicts (Y_d theta_hat) against the torque applied, per joint, with the
/// diagonal where they agree. Nothing is written (empty list) for a law without a model.
pub fn write_plot(r: &SimResult, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    if !r.trace.iter().any(|s| s.adaptation.is_some()) {
        return Ok(Vec::new());
    }
    write_figure(dir, "model_torque", (1000, 480), &|t| match t {
        Target::Svg(root) => draw(root, r),
        Target::Png(root) => draw(root, r),
    })
}

fn draw<DB: DrawingBackend>(root: &DrawingArea<DB, Shift>, r: &SimResult) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    let with: Vec<&TraceSample> = r.trace.iter().filter(|s| s.adaptation.is_some()).collect();
    let (t0, t1) = (with[0].t, with[with.len() - 1].t);
    let window = 1.0;
    let panels = root.split_evenly((1, 2));
    let lim = with
        .iter()
        .filter_map(|s| s.adaptation)
        .flat_map(|a| {
            a.tau_model
                .iter()
                .chain(a.tau_applied.iter())
                .copied()
                .collect::<Vec<_>>()
        })
        .fold(1.0, |m: f64, x| m.max(x.abs()))
        * 1.05;
    let pe = prediction_error(&r.trace, window);
    for (k, panel) in panels.iter().enumerate() {
        let (from, to, label) = if k == 0 {
            (t0, t0 + window, "first second")
        } else {
            (t1 - window, t1, "last second")
        };
        let (mean, rms) = pe.map_or((f64::NAN, f64::NAN), |p| {
            if k == 0 {
                (p.first_nm, p.first_rms_nm)
            } else {
                (p.last_nm, p.last_rms_nm)
            }
        });
        let caption = format!(
            "{} {label}: mean gap {mean:.2} N m, RMS {rms:.2} N m",
            r.summary.controller
        );
        let mut c = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 15))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(50)
            .build_cartesian_2d(-lim..lim, -lim..lim)
            .map_err(plot_err)?;
        c.configure_mesh()
            .x_desc("torque applied (N m)")
            .y_desc("torque the model predicts, Y_d theta_hat (N m)")
            .draw()
            .map_err(plot_err)?;
        let grey = RGBColor(150, 150, 150);
        c.draw_series(LineSeries::new([(-lim, -lim), (lim, lim)], grey))
            .map_err(plot_err)?;
        for (j, col) in JOINT_COLOURS.iter().enumerate() {
            let pts: Vec<(f64, f64)> = with
                .iter()
                .filter(|s| s.t >= from && s.t <= to)
                .filter_map(|s| s.adaptation)
                .map(|a| (a.tau_applied[j], a.tau_model[j]))
                .collect();
            let col = *col;
            c.draw_series(pts.iter().map(|&p| Circle::new(p, 3, col.filled())))
                .map_err(plot_err)?
                .label(format!("joint {}", j + 1))
                .legend(move |(x, y)| Circle::new((x, y), 3, col.filled()));
        }
        c.configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .draw()
            .map_err(plot_err)?;
    }
    Ok(())
}
