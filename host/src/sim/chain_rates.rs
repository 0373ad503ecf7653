//! The §7 rows through the whole chain, over many realisations of the camera's noise.
//!
//! A whole-chain run renders its frames with read and shot noise drawn from the camera's seed
//! (docs/vision.md, "The simulated camera"). Another camera seed is another realisation of
//! the same noise, on the same arm and scene. Where a law's outcome depends on that
//! realisation (P and quasi-Newton hunt a few pixels around the goal and settle, or not,
//! near the end of the run: docs/simulation.md), one run says little. This runs each row
//! with each law over `n` camera seeds, from the scenario's own (so the first run of a cell
//! is `vservo sim`'s), and states each cell as a rate with its 95 % Wilson interval.
//!
//! Runs are independent and seeded, so the table does not depend on the thread count.

use super::ablation::{median, wilson_95};
use super::chain::{run_chain, ChainOptions};
use super::Summary;
use crate::control::Kind;
use crate::scenario::{builtin, Scenario};
use rayon::prelude::*;

/// The rows: reproduction.md's whole-chain table but Table 4.1, whose features start outside
/// the first frame (the chain cannot start it: there is nothing for the tracker to start on).
pub const ROWS: [&str; 10] = [
    "planar-translation",
    "planar-rotation",
    "scene-3d",
    "jacobian-depth-80",
    "jacobian-depth-120",
    "initial-depth-52.5",
    "initial-rotation-52.5",
    "target-position-2",
    "moving-rectangle",
    "moving-ellipse",
];

/// The rows' scenarios, as built in.
pub fn rows() -> Vec<Scenario> {
    ROWS.iter()
        .map(|n| builtin(n).expect("the chain rows are built in"))
        .collect()
}

/// Largest number of camera seeds per cell.
pub const MAX_SEEDS: u64 = 1000;

/// One run: a row, a law and a camera seed.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Run {
    /// Row (scenario name).
    pub row: String,
    /// Controller.
    pub controller: &'static str,
    /// The camera's seed (the scenario's own first).
    pub camera_seed: u64,
    /// The run's summary; none when the chain could not start (then `error` says why).
    pub summary: Option<Summary>,
    /// Why the chain could not start (the teach failed on this realisation, say).
    pub error: Option<String>,
}

/// Runs every law on every row over `seeds` camera seeds (the scenario's own and the next
/// ones), in parallel on rayon's pool, calling `tick` after each run. The runs come back in
/// (row, seed, law) order whatever the thread count. A run that cannot start is kept, with
/// its reason, and counts as not converged. A seed count out of 1..=[`MAX_SEEDS`] or a
/// duration that is not a positive number of seconds is refused before anything runs.
pub fn run(
    rows: &[Scenario],
    kinds: &[Kind],
    seeds: u64,
    opts: &ChainOptions,
    tick: &(dyn Fn() + Sync),
) -> anyhow::Result<Vec<Run>> {
    anyhow::ensure!(
        (1..=MAX_SEEDS).contains(&seeds),
        "--camera-seeds must be in 1..={MAX_SEEDS}, got {seeds}"
    );
    if let Some(d) = opts.duration_s {
        anyhow::ensure!(
            d.is_finite() && d > 0.0,
            "--duration must be a positive number of seconds, got {d}"
        );
    }
    let mut jobs = Vec::new();
    for s in rows {
        let first = s.camera_seed();
        for k in 0..seeds {
            let mut s = s.clone();
            s.camera_model.seed = Some(first.wrapping_add(k));
            for kind in kinds {
                jobs.push((s.clone(), *kind));
            }
        }
    }
    Ok(jobs
        .into_par_iter()
        .map(|(s, kind)| {
            let r = run_chain(&s, kind, opts, None, None);
            tick();
            let (summary, error) = match r {
                Ok(r) => (Some(r.sim.summary), None),
                Err(e) => (None, Some(e.to_string())),
            };
            Run {
                row: s.name.clone(),
                controller: kind.name(),
                camera_seed: s.camera_seed(),
                summary,
                error,
            }
        })
        .collect())
}

/// One cell of the table: one law on one row over every camera seed.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Cell {
    /// Row (scenario name).
    pub row: String,
    /// Controller.
    pub controller: &'static str,
    /// Runs that converged.
    pub converged: usize,
    /// Runs.
    pub runs: usize,
    /// 95 % Wilson score interval of the rate of convergence.
    pub wilson_95: (f64, f64),
    /// Runs whose features were lost.
    pub lost: usize,
    /// Runs that could not start.
    pub not_started: usize,
    /// Median settling time of the runs that converged and settled (s).
    pub median_settling_s: Option<f64>,
    /// Median of the runs' mean true feature errors over the run (px).
    pub median_mean_error_px: Option<f64>,
    /// Whether the scenario's own realisation (the first seed) converged: `vservo sim`'s
    /// single run.
    pub own_converged: Option<bool>,
}

/// The table's cells, in row then law order.
pub fn cells(runs: &[Run], rows: &[Scenario], kinds: &[Kind]) -> Vec<Cell> {
    let mut out = Vec::new();
    for s in rows {
        for kind in kinds {
            let mine: Vec<&Run> = runs
                .iter()
                .filter(|r| r.row == s.name && r.controller == kind.name())
                .collect();
            let ran: Vec<&Summary> = mine.iter().filter_map(|r| r.summary.as_ref()).collect();
            let converged = ran.iter().filter(|m| m.converged).count();
            out.push(Cell {
                row: s.name.clone(),
                controller: kind.name(),
                converged,
                runs: mine.len(),
                wilson_95: wilson_95(converged, mine.len()),
                lost: ran.iter().filter(|m| m.features_lost).count(),
                not_started: mine.len() - ran.len(),
                median_settling_s: median(
                    ran.iter()
                        .filter(|m| m.converged)
                        .filter_map(|m| m.settling_time_s)
                        .collect(),
                ),
                median_mean_error_px: median(ran.iter().map(|m| m.mean_feature_error_px).collect()),
                own_converged: mine
                    .iter()
                    .find(|r| r.camera_seed == s.camera_seed())
                    .map(|r| r.summary.as_ref().is_some_and(|m| m.converged)),
            });
        }
    }
    out
}

/// The cells as a Markdown table.
pub fn markdown(cells: &[Cell]) -> String {
    let mut t = String::from(
        "| row | law | converged | 95 % Wilson | median settling (s) | median mean error (px) \
         | lost | could not start | own realisation |\n\
         |---|---|---|---|---|---|---|---|---|\n",
    );
    let opt = |x: Option<f64>| x.map_or("–".to_string(), |x| format!("{x:.2}"));
    for c in cells {
        t += &format!(
            "| {} | {} | {}/{} | {:.0}–{:.0} % | {} | {} | {} | {} | {} |\n",
            c.row,
            c.controller,
            c.converged,
            c.runs,
            100.0 * c.wilson_95.0,
            100.0 * c.wilson_95.1,
            opt(c.median_settling_s),
            opt(c.median_mean_error_px),
            c.lost,
            c.not_started,
            match c.own_converged {
                Some(true) => "✓",
                Some(false) => "✗",
                None => "–",
            }
        );
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(converged: bool, settled: Option<f64>, mean: f64, lost: bool) -> Summary {
        Summary {
            converged,
            settling_time_s: settled,
            mean_feature_error_px: mean,
            features_lost: lost,
            ..Summary::default()
        }
    }

    #[test]
    fn a_cell_counts_its_runs_and_names_the_scenarios_own_realisation() {
        let s = builtin("planar-rotation").unwrap();
        let own = s.camera_seed();
        let run = |seed: u64, m: Option<Summary>| Run {
            row: s.name.clone(),
            controller: Kind::Proportional.name(),
            camera_seed: seed,
            error: m.is_none().then(|| "the teach failed".to_string()),
            summary: m,
        };
        let runs = vec![
            run(own, Some(summary(false, None, 6.0, false))),
            run(own + 1, Some(summary(true, Some(29.0), 5.0, false))),
            run(own + 2, Some(summary(true, Some(27.0), 4.0, false))),
            run(own + 3, Some(summary(false, None, 100.0, true))),
            run(own + 4, None),
        ];
        let c = cells(&runs, &[s], &[Kind::Proportional, Kind::Robust]);
        assert_eq!(c.len(), 2);
        let p = &c[0];
        assert_eq!((p.converged, p.runs, p.lost, p.not_started), (2, 5, 1, 1));
        assert_eq!(p.wilson_95, wilson_95(2, 5));
        assert_eq!(p.median_settling_s, Some(28.0));
        assert_eq!(p.median_mean_error_px, Some(5.5));
        assert_eq!(p.own_converged, Some(false));
        // no runs of the robust law: an empty cell, said as such
        assert_eq!((c[1].runs, c[1].own_converged), (0, None));
        let t = markdown(&c);
        assert!(
            t.contains(
                "| planar-rotation | proportional | 2/5 | 12–77 % | 28.00 | 5.50 | 1 | 1 | ✗ |"
            ),
            "{t}"
        );
    }

    #[test]
    fn the_seed_count_and_the_duration_are_checked_before_anything_runs() {
        let opts = ChainOptions::default();
        for bad in [0, MAX_SEEDS + 1] {
            let e = run(&rows(), &[Kind::Robust], bad, &opts, &|| {}).unwrap_err();
            assert!(e.to_string().contains("--camera-seeds must be in"), "{e}");
        }
        for bad in [0.0, -1.0, f64::NAN] {
            let opts = ChainOptions {
                duration_s: Some(bad),
                ..ChainOptions::default()
            };
            let e = run(&rows(), &[Kind::Robust], 1, &opts, &|| {}).unwrap_err();
            assert!(
                e.to_string().contains("--duration must be a positive"),
                "{e}"
            );
        }
    }
}
