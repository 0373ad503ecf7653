//! The ablation of the robust law: what each of its terms buys on arms that are not the model.
//!
//! Six laws (the robust law [4.31]/[4.32] in full, without its robust term rho ||s~|| q_u, without
//! its adaptation (Lambda^-1 = 0, theta_hat stays at the nominal model), without both, and the
//! proportional and quasi-Newton laws) run on the same perturbed arms, for four rows of §7 with
//! exact features: planar translation, rotation about the optical axis, translation + rotation,
//! and the 3D scene. Each arm carries a payload drawn uniformly in 0..2.5 kg at the flange and has
//! every link's mass off by up to 30 % and every joint's friction by up to 50 %, all drawn from
//! the arm's own seed, so arm k is the same arm for every law and row.
//!
//! Runs are independent and seeded, so the table does not depend on how many threads ran them.

use super::runner::{
    build_controller, controller_model, model_robot, robust_gains, run_controller, RunOptions,
    Summary,
};
use crate::control::{robust, Controller, Kind};
use crate::robot::perturbed::{PlantError, SimArm, RATED_PAYLOAD_KG};
use crate::scenario::world::World;
use crate::scenario::{builtin, initial_rotation, Scenario};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;

/// Largest relative error of each link's mass (and first moments and inertia) of the arms.
pub const MASS_ERROR: f64 = 0.3;
/// Largest relative error of each joint's friction of the arms.
pub const FRICTION_ERROR: f64 = 0.5;

/// One law of the ablation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Law {
    /// The robust law with its default gains.
    RobustFull,
    /// rho = 0: no robust term.
    RobustNoRho,
    /// Lambda^-1 = 0: theta_hat stays at the nominal model.
    RobustNoAdaptation,
    /// Neither.
    RobustNeither,
    /// Proportional IBVS with the joint PID.
    Proportional,
    /// Quasi-Newton.
    QuasiNewton,
}

impl Law {
    /// All six, in the table's order.
    pub const ALL: [Law; 6] = [
        Law::RobustFull,
        Law::RobustNoRho,
        Law::RobustNoAdaptation,
        Law::RobustNeither,
        Law::Proportional,
        Law::QuasiNewton,
    ];

    /// The table's name.
    pub fn name(self) -> &'static str {
        match self {
            Law::RobustFull => "robust",
            Law::RobustNoRho => "robust, rho = 0",
            Law::RobustNoAdaptation => "robust, Lambda^-1 = 0",
            Law::RobustNeither => "robust, neither",
            Law::Proportional => "proportional",
            Law::QuasiNewton => "quasi-newton",
        }
    }

    /// The law for scenario `s` on the nominal model.
    pub fn build(self, s: &Scenario, world: &World) -> Box<dyn Controller> {
        let robust_with = |rho: bool, adapt: bool| -> Box<dyn Controller> {
            let g = robust_gains(s);
            let gains = robust::Gains {
                rho: if rho { g.rho } else { 0.0 },
                lambda_inv: if adapt { g.lambda_inv } else { 0.0 },
                ..g
            };
            let model = controller_model(s, world, &model_robot(s));
            Box::new(robust::Robust::new(model, gains))
        };
        match self {
            Law::RobustFull => robust_with(true, true),
            Law::RobustNoRho => robust_with(false, true),
            Law::RobustNoAdaptation => robust_with(true, false),
            Law::RobustNeither => robust_with(false, false),
            Law::Proportional => build_controller(Kind::Proportional, s, world),
            Law::QuasiNewton => build_controller(Kind::QuasiNewton, s, world),
        }
    }
}

/// The rows: §7's planar translation, rotation about the optical axis (30 deg, where the
/// reference's P law failed), translation + rotation, and the 3D scene.
pub fn rows() -> Vec<Scenario> {
    let named = |n: &str| builtin(n).expect("the ablation's rows are built in");
    vec![
        named("planar-translation"),
        initial_rotation(30.0),
        named("planar-rotation"),
        named("scene-3d"),
    ]
}

/// Arm `k`'s plant: a payload uniform in 0..2.5 kg at the flange (drawn from the seed's own
/// stream), masses within +-30 % and friction within +-50 % (drawn by the plant from seed k).
pub fn arm(k: u64) -> PlantError {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(k);
    rng.set_stream(0x0070_6179_6c6f_6164); // "payload" in ASCII
    PlantError {
        payload_kg: rng.random_range(0.0..=RATED_PAYLOAD_KG),
        payload_offset_cm: [0.0; 3],
        mass_error: MASS_ERROR,
        friction_error: FRICTION_ERROR,
        motor_error: 0.0,
        seed: k,
    }
}

/// One run of the ablation.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Run {
    /// Row (scenario name).
    pub row: String,
    /// Law.
    pub law: Law,
    /// Arm number (its seed).
    pub arm: u64,
    /// Payload of the arm (kg).
    pub payload_kg: f64,
    /// The run's summary.
    pub summary: Summary,
}

/// One cell of the table: one law on one row over every arm.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Cell {
    /// Row (scenario name).
    pub row: String,
    /// Law.
    pub law: Law,
    /// Arms that converged.
    pub converged: usize,
    /// Arms.
    pub arms: usize,
    /// 95 % Wilson score interval of the success rate.
    pub wilson_95: (f64, f64),
    /// Median settling time of the arms that converged (s).
    pub median_settling_s: Option<f64>,
    /// Median final mean feature error over every arm (px).
    pub median_final_error_px: f64,
    /// Median of the largest commanded joint torque (N m).
    pub median_peak_torque_nm: f64,
    /// Largest commanded joint torque on any arm (N m).
    pub max_peak_torque_nm: f64,
}

/// The 95 % Wilson score interval of `k` successes in `n` trials (Wilson 1927): unlike the
/// normal interval it stays inside [0, 1] and is not empty at 0 or n successes, which is where
/// a law that always (or never) converges sits.
pub fn wilson_95(k: usize, n: usize) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (n as f64, k as f64 / n as f64);
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z / denom * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt();
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// The median of `v` (the mean of the middle two of an even count); none when empty.
pub(crate) fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// Runs every law on every row for arms 1..=`arms`, in parallel on rayon's pool, calling `tick`
/// after each run; the runs come back in (row, arm, law) order whatever the thread count.
pub fn run(
    arms: u64,
    rows: &[Scenario],
    laws: &[Law],
    opts: &RunOptions,
    tick: &(dyn Fn() + Sync),
) -> anyhow::Result<Vec<Run>> {
    anyhow::ensure!(
        (1..=10_000).contains(&arms),
        "--arms must be in 1..=10000, got {arms}"
    );
    let mut jobs = Vec::new();
    for s in rows {
        for k in 1..=arms {
            let mut s = s.clone();
            s.plant = arm(k);
            s.validate()?;
            for law in laws {
                jobs.push((s.clone(), k, *law));
            }
        }
    }
    jobs.into_par_iter()
        .map(|(s, k, law)| {
            let plant = SimArm::new(model_robot(&s), &s.plant);
            let world = World::new(&s, &plant.model)
                .map_err(|e| anyhow::anyhow!("ablation row {}: {e}", s.name))?;
            let mut ctrl = law.build(&s, &world);
            let r = run_controller(&s, &world, &plant, ctrl.as_mut(), opts);
            tick();
            Ok(Run {
                row: s.name.clone(),
                law,
                arm: k,
                payload_kg: s.plant.payload_kg,
                summary: r.summary,
            })
        })
        .collect()
}

/// The table's cells, in row then law order.
pub fn cells(runs: &[Run], rows: &[Scenario], laws: &[Law]) -> Vec<Cell> {
    let mut out = Vec::new();
    for s in rows {
        for law in laws {
            let mine: Vec<&Summary> = runs
                .iter()
                .filter(|r| r.row == s.name && r.law == *law)
                .map(|r| &r.summary)
                .collect();
            let converged = mine.iter().filter(|m| m.converged).count();
            let peaks: Vec<f64> = mine.iter().map(|m| m.max_torque_nm).collect();
            out.push(Cell {
                row: s.name.clone(),
                law: *law,
                converged,
                arms: mine.len(),
                wilson_95: wilson_95(converged, mine.len()),
                median_settling_s: median(
                    mine.iter()
                        .filter(|m| m.converged)
                        .filter_map(|m| m.settling_time_s)
                        .collect(),
                ),
                median_final_error_px: median(
                    mine.iter().map(|m| m.final_feature_error_px).collect(),
                )
                .unwrap_or(f64::NAN),
                median_peak_torque_nm: median(peaks.clone()).unwrap_or(f64::NAN),
                max_peak_torque_nm: peaks.iter().copied().fold(f64::NAN, f64::max),
            });
        }
    }
    out
}

/// The table in Markdown: one line per row and law.
pub fn markdown(cells: &[Cell]) -> String {
    let mut t = String::from(
        "| row | law | converged | 95 % Wilson | median settling (s) | median final error (px) \
         | median peak torque (N m) | max peak torque (N m) |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for c in cells {
        t += &format!(
            "| {} | {} | {}/{} | {:.2}–{:.2} | {} | {:.2} | {:.1} | {:.1} |\n",
            c.row,
            c.law.name(),
            c.converged,
            c.arms,
            c.wilson_95.0,
            c.wilson_95.1,
            c.median_settling_s
                .map_or("–".to_string(), |t| format!("{t:.2}")),
            c.median_final_error_px,
            c.median_peak_torque_nm,
            c.max_peak_torque_nm
        );
    }
    t
}

/// Colours of the six laws.
const LAW_COLOURS: [plotters::style::RGBColor; 6] = [
    plotters::style::RGBColor(200, 60, 40),
    plotters::style::RGBColor(230, 140, 60),
    plotters::style::RGBColor(120, 60, 170),
    plotters::style::RGBColor(150, 150, 150),
    plotters::style::RGBColor(40, 110, 200),
    plotters::style::RGBColor(30, 150, 60),
];

/// The success rate of every law on every row with its 95 % Wilson interval, as an SVG.
pub fn plot(cells: &[Cell], path: &std::path::Path) -> anyhow::Result<()> {
    use super::plot::{plot_err, register_font};
    use plotters::prelude::*;
    register_font()?;
    let mut row_names: Vec<&str> = cells.iter().map(|c| c.row.as_str()).collect();
    row_names.dedup();
    let root = SVGBackend::new(path, (900, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_err)?;
    let nrows = row_names.len().max(1) as f64;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "ablation: share of perturbed arms that converged (95 % Wilson interval)",
            ("sans-serif", 18),
        )
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(-0.5..nrows - 0.5, 0.0..1.05)
        .map_err(plot_err)?;
    let names = row_names.clone();
    chart
        .configure_mesh()
        .x_labels(row_names.len())
        .x_label_formatter(&move |x| {
            let i = x.round();
            if (x - i).abs() < 1e-6 && i >= 0.0 {
                names
                    .get(i as usize)
                    .map_or(String::new(), |s| s.to_string())
            } else {
                String::new()
            }
        })
        .y_desc("converged (share of arms)")
        .draw()
        .map_err(plot_err)?;
    for (li, law) in Law::ALL.iter().enumerate() {
        let col = LAW_COLOURS[li];
        let dx = (li as f64 - 2.5) * 0.12;
        let mine: Vec<(f64, &Cell)> = cells
            .iter()
            .filter(|c| c.law == *law)
            .filter_map(|c| {
                let r = row_names.iter().position(|n| *n == c.row)?;
                Some((r as f64 + dx, c))
            })
            .collect();
        chart
            .draw_series(mine.iter().map(|(x, c)| {
                PathElement::new(vec![(*x, c.wilson_95.0), (*x, c.wilson_95.1)], col)
            }))
            .map_err(plot_err)?;
        chart
            .draw_series(mine.iter().map(|(x, c)| {
                Circle::new(
                    (*x, c.converged as f64 / c.arms.max(1) as f64),
                    4,
                    col.filled(),
                )
            }))
            .map_err(plot_err)?
            .label(law.name())
            .legend(move |(x, y)| Circle::new((x, y), 4, col.filled()));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(plot_err)?;
    root.present().map_err(plot_err)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_intervals_match_the_formula_and_stay_in_the_unit_interval() {
        // 50 of 50: the interval's lower end is n / (n + z^2).
        let (lo, hi) = wilson_95(50, 50);
        let z2 = 1.959_963_984_540_054_f64.powi(2);
        assert!(
            (lo - 50.0 / (50.0 + z2)).abs() < 1e-12 && hi == 1.0,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_95(0, 50);
        assert!(lo == 0.0 && (hi - z2 / (50.0 + z2)).abs() < 1e-12);
        // 25 of 50: centred on one half, about +-0.134.
        let (lo, hi) = wilson_95(25, 50);
        assert!((lo + hi - 1.0).abs() < 1e-12 && (hi - lo - 0.2680).abs() < 1e-3);
    }

    #[test]
    fn each_arm_is_its_own_draw_within_the_ranges() {
        let a: Vec<PlantError> = (1..=20).map(arm).collect();
        assert!(a
            .iter()
            .all(|p| (0.0..=2.5).contains(&p.payload_kg) && p.validate().is_ok()));
        assert!(a.windows(2).all(|w| w[0].payload_kg != w[1].payload_kg));
        assert_eq!(arm(3), arm(3));
    }
}
