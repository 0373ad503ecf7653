//! The ablation on a few arms: every law runs on every row for every arm, the table has the six
//! laws by the four rows, the robust variants really differ, and the results do not depend on
//! the number of threads.

use vservo::sim::ablation::{self, Law, Run};
use vservo::sim::RunOptions;

fn opts() -> RunOptions {
    RunOptions {
        duration_s: Some(1.5),
        trace_every_frames: 0,
        ..Default::default()
    }
}

/// The summary's numbers, without the wall time.
fn numbers(r: &Run) -> (String, Law, u64, bool, f64, f64, u64) {
    let m = &r.summary;
    (
        r.row.clone(),
        r.law,
        r.arm,
        m.converged,
        m.final_feature_error_px,
        m.max_torque_nm,
        m.sim_time_s.to_bits(),
    )
}

#[test]
fn a_three_arm_ablation_tabulates_six_laws_by_four_rows() {
    let rows = ablation::rows();
    assert_eq!(rows.len(), 4);
    let runs = ablation::run(3, &rows, &Law::ALL, &opts(), &|| {}).unwrap();
    assert_eq!(runs.len(), 4 * 6 * 3);
    // Arm k is the same arm for every law and row.
    for k in 1..=3 {
        let p: Vec<f64> = runs
            .iter()
            .filter(|r| r.arm == k)
            .map(|r| r.payload_kg)
            .collect();
        assert!(p.iter().all(|x| *x == p[0]) && p[0] > 0.0, "arm {k}: {p:?}");
    }
    let cells = ablation::cells(&runs, &rows, &Law::ALL);
    assert_eq!(cells.len(), 24);
    assert!(cells
        .iter()
        .all(|c| c.arms == 3 && c.wilson_95.0 <= c.wilson_95.1));
    let md = ablation::markdown(&cells);
    for s in &rows {
        for law in Law::ALL {
            let line = format!("| {} | {} | ", s.name, law.name());
            assert_eq!(md.matches(&line).count(), 1, "{line}\n{md}");
        }
    }
    assert_eq!(md.lines().count(), 2 + 24);
    // The switches reach the law: without the adaptation or rho the torques differ.
    let torques = |law: Law| -> Vec<f64> {
        runs.iter()
            .filter(|r| r.law == law)
            .map(|r| r.summary.max_torque_nm)
            .collect()
    };
    let full = torques(Law::RobustFull);
    for law in [
        Law::RobustNoRho,
        Law::RobustNoAdaptation,
        Law::RobustNeither,
    ] {
        assert_ne!(torques(law), full, "{law:?}");
    }
    let dir = std::env::temp_dir().join(format!("vservo-ablation-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let svg = dir.join("ablation.svg");
    ablation::plot(&cells, &svg).unwrap();
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_ablation_gives_the_same_runs_on_one_thread_as_on_many() {
    let rows = vec![ablation::rows().remove(2)];
    let laws = [Law::RobustFull, Law::Proportional];
    let many = ablation::run(2, &rows, &laws, &opts(), &|| {}).unwrap();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap()
        .install(|| ablation::run(2, &rows, &laws, &opts(), &|| {}).unwrap());
    let a: Vec<_> = many.iter().map(numbers).collect();
    let b: Vec<_> = one.iter().map(numbers).collect();
    assert_eq!(a, b);
}

#[test]
fn bad_arm_counts_are_refused() {
    let rows = ablation::rows();
    let e = ablation::run(0, &rows, &Law::ALL, &opts(), &|| {})
        .unwrap_err()
        .to_string();
    assert!(e.contains("--arms"), "{e}");
}
