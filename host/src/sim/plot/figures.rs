//! The run's figures: the features' image paths, the feature error, the joint errors and the
//! camera's path, each drawn on any plotters backend.

use super::*;

/// Runs of consecutive points for which `keep` holds: a path breaks where a feature was behind
/// the camera or outside the image rather than being joined across the gap.
pub(super) fn segments(
    points: impl Iterator<Item = (f64, f64)>,
    keep: impl Fn(&(f64, f64)) -> bool,
) -> Vec<Vec<(f64, f64)>> {
    let mut out: Vec<Vec<(f64, f64)>> = vec![Vec::new()];
    for p in points {
        if keep(&p) {
            out.last_mut().expect("never empty").push(p);
        } else if !out.last().expect("never empty").is_empty() {
            out.push(Vec::new());
        }
    }
    out.retain(|s| !s.is_empty());
    out
}
pub(super) fn in_image(p: &(f64, f64)) -> bool {
    p.0.is_finite()
        && p.1.is_finite()
        && (0.0..=IMAGE_SIZE.0).contains(&p.0)
        && (0.0..=IMAGE_SIZE.1).contains(&p.1)
}
pub(super) fn draw_image_paths<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &SimResult,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    let mut c = ChartBuilder::on(root)
        .caption(
            title(r, "feature paths (square start, circle desired)"),
            ("sans-serif", 20),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        // v grows downwards, as in the image.
        .build_cartesian_2d(0.0..IMAGE_SIZE.0, IMAGE_SIZE.1..0.0)
        .map_err(plot_err)?;
    c.configure_mesh()
        .x_desc("u (px)")
        .y_desc("v (px)")
        .draw()
        .map_err(plot_err)?;
    let nf = r
        .trace
        .iter()
        .map(|s| s.features.len())
        .min()
        .unwrap_or(0)
        .max(r.desired_px.len());
    for k in 0..nf {
        let col = Palette99::pick(k).to_rgba();
        let pts = r
            .trace
            .iter()
            .filter_map(|s| s.features.get(k).map(|p| (p[0], p[1])));
        let segs = segments(pts, in_image);
        for seg in &segs {
            c.draw_series(LineSeries::new(seg.iter().copied(), col.stroke_width(2)))
                .map_err(plot_err)?;
        }
        if let Some(&p) = segs.first().and_then(|s| s.first()) {
            c.draw_series(std::iter::once(
                EmptyElement::at(p) + Rectangle::new([(-4, -4), (4, 4)], col.filled()),
            ))
            .map_err(plot_err)?;
        }
        if let Some(d) = r.desired_px.get(k) {
            c.draw_series(std::iter::once(Circle::new(
                (d.x, d.y),
                7,
                col.stroke_width(2),
            )))
            .map_err(plot_err)?;
        }
    }
    root.present().map_err(plot_err)?;
    Ok(())
}
/// Smallest error shown on the log axis (px): a converged run's error falls far below a pixel,
/// and the interesting range is the approach down to the convergence band.
const ERROR_FLOOR_PX: f64 = 0.01;
pub(super) fn draw_feature_error<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &SimResult,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    let tmax = t_max(r);
    let errs: Vec<(f64, f64)> = r
        .trace
        .iter()
        .filter(|s| s.error_px.is_finite())
        .map(|s| (s.t, s.error_px.max(ERROR_FLOOR_PX)))
        .collect();
    let ymax = errs.iter().map(|p| p.1).fold(10.0, f64::max) * 1.5;
    let ymin = errs
        .iter()
        .map(|p| p.1)
        .fold(1.0, f64::min)
        .max(ERROR_FLOOR_PX)
        * 0.7;
    let mut c = ChartBuilder::on(root)
        .caption(title(r, "mean feature error"), ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..tmax, (ymin..ymax).log_scale())
        .map_err(plot_err)?;
    c.configure_mesh()
        .x_desc("time (s)")
        .y_desc("error (px, log)")
        .draw()
        .map_err(plot_err)?;
    let blue = COLOURS[1];
    c.draw_series(LineSeries::new(errs, blue.stroke_width(2)))
        .map_err(plot_err)?
        .label("mean |s - s*|")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    let band = crate::sim::runner::CONVERGED_PX;
    let grey = RGBColor(120, 120, 120);
    c.draw_series(LineSeries::new(
        [(0.0, band), (tmax, band)],
        grey.stroke_width(1),
    ))
    .map_err(plot_err)?
    .label(format!("converged ({band} px)"))
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], grey));
    if let Some(ts) = r.summary.settling_time_s {
        let green = COLOURS[2];
        c.draw_series(LineSeries::new(
            [(ts, ymin), (ts, ymax)],
            green.stroke_width(1),
        ))
        .map_err(plot_err)?
        .label(format!("settled at {ts:.2} s"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], green));
    }
    if let Some(ts) = stop_time(r) {
        let red = COLOURS[0];
        c.draw_series(LineSeries::new(
            [(ts, ymin), (ts, ymax)],
            red.stroke_width(2),
        ))
        .map_err(plot_err)?
        .label(format!("controlled stop at {ts:.2} s"))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], red.stroke_width(2)));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}
pub(super) fn draw_joint_errors<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &SimResult,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    let tmax = t_max(r);
    let err = |q: &[f64; 6], j: usize| (q[j] - r.q_desired[j]).to_degrees();
    let (lo, hi) = r
        .trace
        .iter()
        .flat_map(|s| (0..6).map(move |j| err(&s.q, j)))
        .filter(|e| e.is_finite())
        .fold((-1.0f64, 1.0f64), |(a, b), x| (a.min(x), b.max(x)));
    let pad = 0.05 * (hi - lo);
    let mut c = ChartBuilder::on(root)
        .caption(title(r, "joint errors q - q*"), ("sans-serif", 20))
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..tmax, (lo - pad)..(hi + pad))
        .map_err(plot_err)?;
    c.configure_mesh()
        .x_desc("time (s)")
        .y_desc("joint error (deg)")
        .draw()
        .map_err(plot_err)?;
    for j in 0..6 {
        let col = Palette99::pick(j).to_rgba();
        c.draw_series(LineSeries::new(
            r.trace.iter().map(|s| (s.t, err(&s.q, j))),
            col.stroke_width(2),
        ))
        .map_err(plot_err)?
        .label(format!("q{}", j + 1))
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], col.stroke_width(2)));
    }
    if let Some(ts) = stop_time(r) {
        let red = COLOURS[0];
        c.draw_series(LineSeries::new([(ts, lo), (ts, hi)], red.stroke_width(1)))
            .map_err(plot_err)?
            .label("controlled stop")
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], red));
    }
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}
/// The camera path in 3D. Plotters' vertical axis is its y, so the base frame's z (up) is drawn
/// on it; all three axes span the same length so the path's shape is not distorted.
pub(super) fn draw_camera_path<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    r: &SimResult,
) -> anyhow::Result<()> {
    root.fill(&WHITE).map_err(plot_err)?;
    // Plot coordinates (x, z, y) of a base-frame point.
    let to_plot = |p: &[f64; 3]| (p[0], p[2], p[1]);
    let path: Vec<(f64, f64, f64)> = r
        .trace
        .iter()
        .map(|s| to_plot(&s.camera_xyz))
        .filter(|p| p.0.is_finite() && p.1.is_finite() && p.2.is_finite())
        .collect();
    let desired = to_plot(&r.desired_camera_xyz);
    let all = path.iter().chain(std::iter::once(&desired));
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for p in all {
        for (i, v) in [p.0, p.1, p.2].into_iter().enumerate() {
            if v.is_finite() {
                lo[i] = lo[i].min(v);
                hi[i] = hi[i].max(v);
            }
        }
    }
    let span = (0..3).map(|i| hi[i] - lo[i]).fold(0.02, f64::max) * 1.15;
    let range = |i: usize| {
        let mid = 0.5 * (lo[i] + hi[i]);
        (mid - 0.5 * span)..(mid + 0.5 * span)
    };
    let mut c = ChartBuilder::on(root)
        .caption(title(r, "camera path (base frame, m)"), ("sans-serif", 20))
        .margin(20)
        .build_cartesian_3d(range(0), range(1), range(2))
        .map_err(plot_err)?;
    c.with_projection(|mut p| {
        p.yaw = 0.6;
        p.pitch = 0.35;
        p.scale = 0.85;
        p.into_matrix()
    });
    // No axis titles in plotters' 3D axes: the tick labels name their axis instead.
    let fx = |v: &f64| format!("x {v:.2}");
    let fy = |v: &f64| format!("z {v:.2}");
    let fz = |v: &f64| format!("y {v:.2}");
    c.configure_axes()
        .light_grid_style(BLACK.mix(0.1))
        .max_light_lines(3)
        .x_labels(5)
        .y_labels(6)
        .z_labels(5)
        .x_formatter(&fx)
        .y_formatter(&fy)
        .z_formatter(&fz)
        .draw()
        .map_err(plot_err)?;
    let blue = COLOURS[1];
    c.draw_series(LineSeries::new(path.iter().copied(), blue.stroke_width(2)))
        .map_err(plot_err)?
        .label("camera")
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], blue.stroke_width(2)));
    // The desired position is a ring so that the end point shows inside it on convergence.
    let (green, red) = (COLOURS[2], COLOURS[0]);
    for (p, name, col) in [(path.first(), "start", green), (path.last(), "end", red)] {
        if let Some(&p) = p {
            c.draw_series(std::iter::once(Circle::new(p, 5, col.filled())))
                .map_err(plot_err)?
                .label(name)
                .legend(move |(x, y)| Circle::new((x + 10, y), 5, col.filled()));
        }
    }
    c.draw_series(std::iter::once(Circle::new(
        desired,
        9,
        BLACK.stroke_width(2),
    )))
    .map_err(plot_err)?
    .label("desired")
    .legend(|(x, y)| Circle::new((x + 10, y), 6, BLACK.stroke_width(2)));
    c.configure_series_labels()
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .position(SeriesLabelPosition::UpperRight)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}
