//! docs/reference.md §7 in simulation: the rows whose qualitative outcome the simulation reproduces,
//! asserted; the README's table lists every row with the numbers beside the reference's.
//! Each run goes through the servo loop (`vservo::servo::run`, the live arm's) at 1 kHz with the
//! exact-feature simulator as its backend, simulates at most the scenario's duration and stops
//! 3 s after settling.

use vservo::control::Kind;
use vservo::scenario::Scenario;
use vservo::scenario::{initial_depth, initial_rotation, jacobian_depth, target_position};
use vservo::sim::{run, RunOptions, Summary};

fn go(s: &Scenario, k: Kind) -> Summary {
    let opts = RunOptions {
        trace_every_frames: 0,
        ..Default::default()
    };
    let m = run(s, k, &opts)
        .unwrap_or_else(|e| panic!("{}: {e}", s.name))
        .summary;
    // Every row runs through the live arm's servo loop, with the simulator as its backend.
    assert_eq!(m.backend, vservo::sim::exact_backend::BACKEND, "{m:?}");
    assert!(m.loop_ticks > 0 && !m.loop_end.is_empty(), "{m:?}");
    m
}

fn named(n: &str) -> Scenario {
    Scenario::load(n).unwrap()
}

#[test]
fn planar_translation_all_converge_and_robust_settles_first() {
    let s = named("planar-translation");
    let [p, q, r] = Kind::ALL.map(|k| go(&s, k));
    for m in [&p, &q, &r] {
        assert!(m.converged && !m.features_lost, "{}: {m:?}", m.controller);
        assert!(
            m.final_pose_error_cm < 1.0,
            "{}: pose {}",
            m.controller,
            m.final_pose_error_cm
        );
    }
    println!("planar translation: P {p:?}\nQN {q:?}\nrobust {r:?}");
    let (tp, tq, tr) = (
        p.settling_time_s.unwrap(),
        q.settling_time_s.unwrap(),
        r.settling_time_s.unwrap(),
    );
    // Measured through the servo loop: robust settles in 0.38 of P's time and 0.37 of
    // quasi-Newton's (4.0 s against 10.3 s and 10.8 s), far shorter than the reference's
    // 10 % and 16 % (`reference_settling_ratios_on_planar_translation`, ignored). Asserted as
    // measured, 0.05 either way.
    let (rp, rq) = (tr / tp, tr / tq);
    assert!(
        (rp - 0.38).abs() < 0.05 && (rq - 0.37).abs() < 0.05,
        "settling P {tp}, QN {tq}, robust {tr}: ratios {rp:.3}, {rq:.3}"
    );
}

/// The reference's ratios on planar translation: robust settles 10 % sooner than P and 16 %
/// sooner than quasi-Newton (ratios 0.90 and 0.84, within 0.05 either way). Does not reproduce
/// (docs/reproduction.md): the robust law settles in about 0.38 of their time.
#[test]
#[ignore = "does not reproduce: robust/P 0.38 against the reference's 0.90 (docs/reproduction.md)"]
fn reference_settling_ratios_on_planar_translation() {
    let s = named("planar-translation");
    let [p, q, r] = Kind::ALL.map(|k| go(&s, k).settling_time_s.unwrap());
    assert!(
        (r / p - 0.90).abs() < 0.05 && (r / q - 0.84).abs() < 0.05,
        "settling P {p}, QN {q}, robust {r}"
    );
}

#[test]
fn planar_translation_and_rotation_quasi_newton_and_robust_converge() {
    let s = named("planar-rotation");
    let q = go(&s, Kind::QuasiNewton);
    let r = go(&s, Kind::Robust);
    assert!(q.converged && r.converged, "{q:?}\n{r:?}");
    assert!(r.final_feature_error_px < q.final_feature_error_px);
    assert!(
        r.mean_feature_error_px <= q.mean_feature_error_px + 0.5,
        "robust mean {} vs QN {}",
        r.mean_feature_error_px,
        q.mean_feature_error_px
    );
}

/// Table 4.1 with its 25 % error in every entry of J drawn once per run (the reading of
/// docs/readings.md), on ten draws (seeds 1..=10): how many runs of each law converge within
/// the reference's 30 s. The reference: "converges within about 30 s".
fn table_4_1_rates() -> [(Kind, usize); 3] {
    Kind::ALL.map(|k| {
        let ok = (1..=10u64)
            .filter(|&seed| {
                let mut s = named("table-4-1");
                s.seed = seed;
                let m = go(&s, k);
                println!("{k} seed {seed}: {m:?}");
                m.converged && !m.features_lost && m.settling_time_s.is_some_and(|t| t < 30.0)
            })
            .count();
        (k, ok)
    })
}

/// Measured: P 5, quasi-Newton 9, robust 6 of 10 (95 % Wilson intervals 24–76 %, 60–98 %,
/// 31–83 %). The reference's one run converged; with a fixed error the robust law does so on
/// six draws of ten, so the row reproduces only in part (docs/reproduction.md). Asserted
/// within one draw either way.
#[test]
fn table_4_1_with_a_fixed_25_percent_error_in_j_rates_over_ten_draws() {
    let rates = table_4_1_rates();
    println!("{rates:?}");
    let [(_, p), (_, q), (_, r)] = rates;
    assert!((4..=6).contains(&p), "P {p} of 10");
    assert!((8..=10).contains(&q), "quasi-Newton {q} of 10");
    assert!((5..=7).contains(&r), "robust {r} of 10");
}

/// The 3D scene with one depth for every point, the taught 100 cm, as the live arm has it:
/// IBVS on one depth has a spurious equilibrium about 70 cm from the goal in this scene. P
/// settles there (it ends 70 cm from the pose, features kept); the robust law heads there too
/// and loses a feature on the way; quasi-Newton, whose Broyden update learns the Jacobian from
/// the measured motion instead, converges. The reference's outcome (P fails, robust converges)
/// does not reproduce for the robust law (`reference_scene_3d_robust_converges`, ignored;
/// docs/reproduction.md).
#[test]
fn scene_3d_with_one_taught_depth_p_stops_at_the_spurious_equilibrium_robust_loses_the_view() {
    let s = named("scene-3d");
    let p = go(&s, Kind::Proportional);
    assert!(!p.converged && !p.features_lost, "{p:?}");
    assert!((p.final_pose_error_cm - 70.0).abs() < 5.0, "{p:?}");
    let r = go(&s, Kind::Robust);
    assert!(!r.converged && r.features_lost, "{r:?}");
    // The controlled stop: bounded torque (the drives' stall torque is at most 224 N m).
    assert!(r.max_torque_nm <= 225.0, "{r:?}");
    let q = go(&s, Kind::QuasiNewton);
    assert!(q.converged && q.final_pose_error_cm < 1.0, "{q:?}");
}

/// The reference's 3D scene: the robust law converges (and P fails). With one taught depth it
/// does not (above).
#[test]
#[ignore = "does not reproduce with one taught depth: robust loses the view (docs/reproduction.md)"]
fn reference_scene_3d_robust_converges() {
    let s = named("scene-3d");
    let p = go(&s, Kind::Proportional);
    assert!(!p.converged, "{p:?}");
    let r = go(&s, Kind::Robust);
    assert!(r.converged && r.final_pose_error_cm < 1.0, "{r:?}");
}

#[test]
fn depth_in_the_jacobian_off_by_fifty_percent_robust_still_converges() {
    // Reference: robust to 80..120 cm against a true 100 cm; beyond it: 50 and 150.
    for z in [50.0, 80.0, 120.0, 150.0] {
        let r = go(&jacobian_depth(z), Kind::Robust);
        assert!(r.converged, "depth {z}: {r:?}");
    }
}

#[test]
fn initial_rotation_robust_converges_from_65_degrees_where_the_others_lose_the_view() {
    let s = initial_rotation(65.0);
    let r = go(&s, Kind::Robust);
    assert!(r.converged && r.final_rotation_error_deg < 1.0, "{r:?}");
    for k in [Kind::Proportional, Kind::QuasiNewton] {
        let m = go(&s, k);
        assert!(!m.converged && m.features_lost, "{k}: {m:?}");
    }
}

/// The initial-depth row, the camera starting 7.5..52.5 cm farther than taught (the reading of
/// docs/readings.md). With the default 1 rad/s cap every law converges from every step and the
/// robust law settles first at every step: "robust better above 28 cm" holds, "P fails at
/// 52.5" and "quasi-Newton better below 28 cm" do not reproduce. Measured: P 4.5-5.7 s,
/// quasi-Newton 4.8-10.6 s, robust 1.8-3.7 s.
#[test]
fn initial_depth_farther_every_law_converges_capped_and_robust_settles_first() {
    let step = |k: u32| initial_depth(7.5 * k as f64);
    for k in 1..=7 {
        let runs = Kind::ALL.map(|kind| go(&step(k), kind));
        for m in &runs {
            assert!(
                m.converged && !m.features_lost,
                "{} cm {}: {m:?}",
                7.5 * k as f64,
                m.controller
            );
        }
        let [p, q, r] = runs.map(|m| m.settling_time_s.unwrap());
        assert!(
            r < p && r < q,
            "{} cm: P {p}, QN {q}, robust {r}",
            7.5 * k as f64
        );
    }
}

/// Without the cap on joint reference speeds (which the reference does not give), the row
/// comes out as the reference's: P converges up to 45 cm and loses the view at 52.5 cm, the
/// robust law converges from every step. Quasi-Newton loses it from 37.5 cm.
#[test]
fn initial_depth_uncapped_proportional_loses_the_view_at_52_5_cm_only() {
    let uncapped = |dz: f64| {
        let mut s = initial_depth(dz);
        s.max_joint_speed_rad_s = Some(10.0);
        s
    };
    let p45 = go(&uncapped(45.0), Kind::Proportional);
    assert!(p45.converged && !p45.features_lost, "45 cm: {p45:?}");
    let p = go(&uncapped(52.5), Kind::Proportional);
    assert!(!p.converged && p.features_lost, "52.5 cm: {p:?}");
    let q = go(&uncapped(37.5), Kind::QuasiNewton);
    assert!(!q.converged && q.features_lost, "37.5 cm: {q:?}");
    let r = go(&uncapped(52.5), Kind::Robust);
    assert!(r.converged && !r.features_lost, "52.5 cm: {r:?}");
}

#[test]
fn target_positions_robust_settles_before_quasi_newton_everywhere() {
    for k in 1..=6 {
        let s = target_position(k);
        let q = go(&s, Kind::QuasiNewton);
        let r = go(&s, Kind::Robust);
        assert!(r.converged, "position {k}: {r:?}");
        if q.converged {
            assert!(
                r.settling_time_s.unwrap() < q.settling_time_s.unwrap(),
                "position {k}"
            );
        }
    }
}

/// The moving rows: 30 x 20 cm at 80 cm is about 490 x 330 px of target motion. The robust
/// law, with its target-velocity estimate (on by default for a moving target), follows at a
/// mean error of a few pixels: measured 3.4 px (rectangle) and 4.4 px (ellipse), against
/// 35.2 and 54.3 px without the estimate. It does not stay inside the 5 px tracking band, chosen
/// before these runs: the error leaves it at the rectangle's corners and along the ellipse
/// (7-11 px at worst), so neither row counts as converged and neither has a settling time
/// (docs/reproduction.md). Asserted as measured, 1 px either way with the estimate, 5 px
/// without.
#[test]
fn moving_rectangle_and_ellipse_are_followed_with_the_velocity_estimate_but_not_inside_5_px() {
    for (n, with_px, without_px) in [
        ("moving-rectangle", 3.38, 35.15),
        ("moving-ellipse", 4.37, 54.25),
    ] {
        let s = named(n);
        assert!(s.uses_target_velocity_estimate());
        let r = go(&s, Kind::Robust);
        let mut off = s.clone();
        off.target_velocity_estimate = Some(false);
        let o = go(&off, Kind::Robust);
        println!("{n}: with the estimate {r:?}\n{n}: without {o:?}");
        assert_eq!(r.band_px, vservo::sim::runner::TRACKING_BAND_PX);
        assert!(!r.features_lost && !o.features_lost, "{n}: {r:?}\n{o:?}");
        assert!(
            (r.mean_feature_error_px - with_px).abs() < 1.0,
            "{n}: {r:?}"
        );
        assert!(
            (o.mean_feature_error_px - without_px).abs() < 5.0,
            "{n}: {o:?}"
        );
        assert!(!r.converged && r.settling_time_s.is_none(), "{n}: {r:?}");
        let lag = r.lag_s.expect("a moving target's lag");
        assert!((0.0..0.5).contains(&lag), "{n}: {r:?}");
    }
}

/// On the reference's arm the model was wrong by some fixed, unknown amount. Ten arms here: each
/// has its image Jacobian off by up to 25 % in every entry (the reference's own error level) and
/// its camera mounting off by up to 10 deg about each axis, drawn once per arm.
fn arms_with_a_model_error() -> vservo::sim::sweep::ModelError {
    vservo::sim::sweep::ModelError {
        jacobian: 0.25,
        hand_eye_deg: 0.0,
        draws: 10,
    }
}

/// On how many of those arms controller `k` converges in scenario `s`.
fn arms_converged(s: &Scenario, k: Kind) -> usize {
    let m = arms_with_a_model_error();
    (1..=m.draws)
        .filter(|&d| {
            let s = s
                .clone()
                .with_model_error(m.jacobian, m.hand_eye_deg, d)
                .unwrap();
            go(&s, k).converged
        })
        .count()
}

/// The three on-robot rows on those arms (a fixed 25 % error in every entry of J; no camera-mount
/// error, docs/readings.md): on translation + rotation the P law fails on half the arms while
/// quasi-Newton and the robust law converge on most or all; on the 3D scene P fails on every
/// arm. Measured: translation P 8, QN 8, robust 10; translation + rotation P 5, QN 8, robust
/// 10; 3D scene P 0, QN 1, robust 4.
#[test]
fn robot_rows_on_arms_with_a_model_error_p_fails_on_translation_and_rotation_qn_and_robust_converge(
) {
    use vservo::sim::sweep::{run_sweep, success_rates, Sweep};
    let opts = RunOptions {
        trace_every_frames: 0,
        ..Default::default()
    };
    let m = arms_with_a_model_error();
    let points = run_sweep(Sweep::RobotRows, &Kind::ALL, None, Some(m), &opts, &|| {}).unwrap();
    let rates = success_rates(&points, &Kind::ALL);
    let ok = |row: f64| {
        Kind::ALL.map(|k| {
            let r = rates
                .iter()
                .find(|r| r.value == row && r.controller == k.name())
                .unwrap();
            assert_eq!(r.runs, 10);
            r.converged
        })
    };
    let [p, q, r] = ok(1.0);
    assert!(
        p >= 6 && q >= 6 && r == 10,
        "translation: P {p}, QN {q}, robust {r} of 10"
    );
    let [p, q, r] = ok(2.0);
    assert!(
        p <= 5 && q >= 8 && r == 10,
        "translation + rotation: P {p}, QN {q}, robust {r}"
    );
    // The 3D scene with one taught depth: asserted as measured, one arm either way.
    let [p, q, r] = ok(3.0);
    assert!(
        p <= 1 && q <= 2 && (3..=5).contains(&r),
        "3D scene: P {p}, QN {q}, robust {r} of 10"
    );
}

/// The initial-rotation row on the same arms: the reference's P failed at 30 deg and its
/// quasi-Newton at 45 deg. Here P converges on every arm at 30 deg and quasi-Newton on 8 of 10
/// at 45 deg, so neither failure reproduces there; both fail on most arms only from 52.5 deg
/// (P 2, QN 5 of 10), where the robust law converges on every arm (docs/reproduction.md).
/// Asserted as measured, one arm either way.
#[test]
fn initial_rotation_on_arms_with_a_model_error_p_and_qn_fail_only_from_52_5_deg() {
    let converged = |deg: f64, k: Kind| arms_converged(&initial_rotation(deg), k);
    let (p30, q45, p52, q52, r52) = std::thread::scope(|t| {
        let p30 = t.spawn(|| converged(30.0, Kind::Proportional));
        let q45 = t.spawn(|| converged(45.0, Kind::QuasiNewton));
        let p52 = t.spawn(|| converged(52.5, Kind::Proportional));
        let q52 = converged(52.5, Kind::QuasiNewton);
        let r52 = converged(52.5, Kind::Robust);
        (
            p30.join().unwrap(),
            q45.join().unwrap(),
            p52.join().unwrap(),
            q52,
            r52,
        )
    });
    println!("30 deg: P {p30}; 45 deg: QN {q45}; 52.5 deg: P {p52}, QN {q52}, robust {r52} of 10");
    assert!(p30 >= 9, "30 deg: P {p30} of 10");
    assert!((7..=9).contains(&q45), "45 deg: QN {q45} of 10");
    assert!(
        p52 <= 3 && (4..=6).contains(&q52) && r52 == 10,
        "52.5 deg: P {p52}, QN {q52}, robust {r52} of 10"
    );
}

/// The initial-depth row on the same arms, the camera starting farther: P converges on 5-7
/// arms of 10 at every step, 7 at 52.5 cm, so "P fails at 52.5" does not reproduce; the robust
/// law converges on every arm at every step. Asserted as measured, one arm either way.
#[test]
fn initial_depth_on_arms_with_a_model_error_p_converges_on_most_arms_at_every_step() {
    let converged = |dz: f64, k: Kind| arms_converged(&initial_depth(dz), k);
    let (p22, p52, r52) = std::thread::scope(|t| {
        let p22 = t.spawn(|| converged(22.5, Kind::Proportional));
        let p52 = converged(52.5, Kind::Proportional);
        let r52 = converged(52.5, Kind::Robust);
        (p22.join().unwrap(), p52, r52)
    });
    assert!((5..=7).contains(&p22), "22.5 cm: P {p22} of 10");
    assert!(
        (6..=8).contains(&p52) && r52 == 10,
        "52.5 cm: P {p52}, robust {r52} of 10"
    );
}
