//! The plot of a sweep: settling time per swept value and controller, or the share of
//! model-error draws that converged.

use super::{success_rates, Point, Sweep};
use crate::control::Kind;
use crate::sim::plot::{plot_err, register_font, COLOURS};
use plotters::prelude::*;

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
