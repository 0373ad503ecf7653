//! The whole chain in simulation: rendered frames, the AIS tracker, the servo loop,
//! six simulated boards running the firmware's board core on the mock bus. Faults end in a
//! controlled stop with every board's duty at zero, and the summary says what happened.

use nalgebra::Vector2;
use vservo::control::Kind;
use vservo::scenario::Scenario;
use vservo::servo::EndReason;
use vservo::sim::chain::{run_chain, BusKind, ChainOptions, ChainResult, Fault, FeatureMode};
use vservo::sim::RunOptions;
use vservo::vision::calib::{intrinsics, Distortion, Lens};

fn scenario(name: &str) -> Scenario {
    Scenario::load(name).expect("built-in scenario")
}

fn chain(name: &str, opts: ChainOptions) -> ChainResult {
    run_chain(&scenario(name), Kind::Robust, &opts, None, None).expect("chain runs")
}

fn exact() -> ChainOptions {
    ChainOptions {
        features: FeatureMode::Exact,
        ..ChainOptions::default()
    }
}

#[test]
fn tracked_features_through_the_bus_converge_to_the_taught_pose() {
    let r = chain("planar-rotation", ChainOptions::default());
    let m = &r.sim.summary;
    assert_eq!(r.report.end, EndReason::Finished, "{:?}", r.report);
    assert!(m.converged && !m.features_lost, "{m:?}");
    assert!(m.final_feature_error_px < 2.0, "{m:?}");
    assert!(m.initial_feature_error_px > 100.0, "{m:?}");
    // The taught pose, to about 2 % of the 1 m viewing distance.
    assert!(m.final_pose_error_cm < 2.0, "{m:?}");
    assert!(m.final_rotation_error_deg < 1.5, "{m:?}");
    // Every frame at 30 Hz was tracked, every tick was one sync cycle on the bus.
    assert!(
        r.report.frames as f64 >= 29.0 * m.sim_time_s,
        "{:?}",
        r.report
    );
    assert_eq!(r.bus.timeouts, 0);
    assert!(
        r.bus.cycles as f64 >= 0.99 * 1000.0 * m.sim_time_s,
        "{:?}",
        r.bus
    );
    assert!(r.report.joints_stopped && r.boards_stopped);
}

#[test]
fn exact_features_through_the_bus_behave_like_the_direct_model() {
    let s = scenario("planar-rotation");
    let direct = vservo::sim::run(&s, Kind::Robust, &RunOptions::default()).unwrap();
    let bus = chain("planar-rotation", exact());
    let (a, b) = (&direct.summary, &bus.sim.summary);
    assert!(a.converged && b.converged, "{a:?}\n{b:?}");
    let (ta, tb) = (a.settling_time_s.unwrap(), b.settling_time_s.unwrap());
    assert!(
        (ta - tb).abs() < 0.3 * ta,
        "settling {ta} s direct vs {tb} s over the bus"
    );
    assert!(b.final_pose_error_cm < 0.5, "{b:?}");
}

/// The initial-depth row's hardest step through the whole chain: the camera starts 52.5 cm
/// farther than the 100 cm taught pose (docs/readings.md), so the markers grow 1.5x on the way.
/// The tracker follows them and reaches the goal without flagging any of them lost (a looser
/// drift-correction fit once lost one there, at 1.9 px from the goal).
#[test]
fn the_initial_depth_rows_farthest_start_is_tracked_to_the_goal() {
    let s = scenario("initial-depth-52.5");
    assert_eq!(s.camera_offset.translation_cm, [0.0, 0.0, -52.5], "{s:?}");
    let r = run_chain(&s, Kind::Robust, &ChainOptions::default(), None, None).expect("chain runs");
    assert_tracked_to_the_goal(&r);
}

/// Converged with no feature flagged lost, under 2 px at the end, every board stopped.
fn assert_tracked_to_the_goal(r: &ChainResult) {
    let m = &r.sim.summary;
    assert!(m.converged && !m.features_lost, "{m:?}");
    assert!(m.final_feature_error_px < 2.0, "{m:?}");
    assert!(r.boards_stopped);
}

#[test]
fn the_legacy_boards_run_the_same_loop() {
    let r = chain(
        "planar-rotation",
        ChainOptions {
            bus: BusKind::Legacy,
            baud: 115_200,
            rate_hz: 200.0,
            ..exact()
        },
    );
    let m = &r.sim.summary;
    // 200 Hz over the 115200-baud PIC protocol, the reference's bus: it settles (with the
    // reference's damping at 200 Hz it did not, 12 px after 30 s: `Drives::sampled_damping`).
    assert!(m.converged && m.final_feature_error_px < 2.0, "{m:?}");
    assert_eq!(r.bus.timeouts, 0, "{:?}", r.bus);
    assert!(r.boards_stopped);
}

/// The shipped v2 configuration's 200 Hz: every controller settles on the PUMA (before the
/// damping was bounded for the rate, none of them settled on planar-translation and the
/// robust law's wrists chattered on planar-rotation); and 100 Hz, where before the stiffness
/// was bounded none did.
#[test]
fn every_controller_settles_at_the_shipped_200_and_100_hz() {
    for (scenario, kind, rate_hz) in [
        ("planar-rotation", Kind::Robust, 200.0),
        ("planar-translation", Kind::Proportional, 200.0),
        ("planar-translation", Kind::QuasiNewton, 200.0),
        // and the legacy configuration's 100 Hz (`Drives::sampled_stiffness`)
        ("planar-rotation", Kind::Robust, 100.0),
        ("planar-rotation", Kind::QuasiNewton, 100.0),
    ] {
        let opts = ChainOptions { rate_hz, ..exact() };
        let r = run_chain(&self::scenario(scenario), kind, &opts, None, None).unwrap();
        let m = &r.sim.summary;
        assert!(
            m.converged && !m.features_lost && m.final_feature_error_px < 2.0,
            "{scenario} {kind:?} {rate_hz} Hz: {m:?}"
        );
        assert!(r.boards_stopped);
    }
}

#[test]
fn a_board_falling_silent_stops_every_joint() {
    let r = chain(
        "planar-rotation",
        ChainOptions {
            faults: vec![Fault::SilentBoard {
                joint: 3,
                at_s: 1.0,
            }],
            ..exact()
        },
    );
    assert_eq!(r.report.end, EndReason::BoardSilent { joint: 3 });
    // Within the silence allowance (20 ms) plus a cycle of the fault.
    assert!(
        r.report.t_end > 1.0 && r.report.t_end < 1.05,
        "{:?}",
        r.report
    );
    assert!(!r.sim.summary.converged);
    assert!(r.report.joints_stopped && r.boards_stopped);
}

/// A board that resets in the middle of a run (its configuration, limits and watchdog period
/// lost) ends the run naming the board and the cause; every joint is stopped, and the reset
/// board never drove meanwhile.
#[test]
fn a_board_resetting_mid_run_ends_the_run_and_stops_every_joint() {
    let r = chain(
        "planar-rotation",
        ChainOptions {
            faults: vec![Fault::BoardReset {
                joint: 2,
                at_s: 1.0,
            }],
            ..exact()
        },
    );
    assert_eq!(
        r.report.end,
        EndReason::BoardReset {
            joint: 2,
            cause: "power-on".into()
        }
    );
    // Seen at the next sync cycle.
    assert!(
        r.report.t_end > 1.0 && r.report.t_end < 1.02,
        "{:?}",
        r.report
    );
    assert!(r.report.joints_stopped && r.boards_stopped);
    let json = serde_json::to_value(&r.report.end).unwrap();
    assert_eq!(json["kind"], "board-reset");
    assert_eq!(json["joint"], 2);
}

#[test]
fn light_bit_errors_are_survived_and_counted() {
    let r = chain(
        "planar-rotation",
        ChainOptions {
            faults: vec![Fault::BitErrors {
                ber: 1e-5,
                at_s: 0.0,
            }],
            ..exact()
        },
    );
    let m = &r.sim.summary;
    assert!(m.converged, "{m:?} {:?}", r.report.end);
    assert!(r.report.bus_errors + r.bus.timeouts > 0, "{:?}", r.bus);
}

#[test]
fn heavy_bit_errors_end_in_a_stop() {
    let r = chain(
        "planar-rotation",
        ChainOptions {
            faults: vec![Fault::BitErrors {
                ber: 1e-2,
                at_s: 0.5,
            }],
            ..exact()
        },
    );
    assert!(
        matches!(
            r.report.end,
            EndReason::BoardSilent { .. } | EndReason::BusErrors { .. }
        ),
        "{:?}",
        r.report.end
    );
    assert!(r.report.t_end < 1.0, "{:?}", r.report);
    assert!(r.boards_stopped);
}

#[test]
fn occluded_features_are_seen_by_the_tracker_and_end_in_a_hold_then_a_stop() {
    let r = chain(
        "planar-rotation",
        ChainOptions {
            faults: vec![Fault::Occlusion {
                feature: Some(0),
                at_s: 1.0,
                for_s: 10.0,
            }],
            ..ChainOptions::default()
        },
    );
    let m = &r.sim.summary;
    assert_eq!(r.report.end, EndReason::FeaturesLost, "{:?}", r.report);
    let lost = m.lost_at_s.expect("the loss is reported");
    // Seen within a few frames of the occlusion (30 Hz, one frame of latency).
    assert!((1.0..1.2).contains(&lost), "lost at {lost}");
    // The hold is bounded: no runaway torque, and the camera stayed put meanwhile.
    let moved: f64 = r
        .sim
        .trace
        .iter()
        .filter(|s| s.t > lost + 0.3)
        .map(|s| s.error_px)
        .fold(f64::NAN, |a, e| if a.is_nan() { e } else { a.max(e) })
        - r.sim
            .trace
            .iter()
            .filter(|s| s.t > lost + 0.3)
            .map(|s| s.error_px)
            .fold(f64::INFINITY, f64::min);
    assert!(
        moved < 5.0,
        "the image kept moving by {moved} px during the hold"
    );
    assert!(r.report.joints_stopped && r.boards_stopped);
}

#[test]
fn fault_specs_parse_and_bad_ones_say_why() {
    assert_eq!(
        Fault::parse("silent:3@2.5"),
        Ok(Fault::SilentBoard {
            joint: 3,
            at_s: 2.5
        })
    );
    assert_eq!(
        Fault::parse("occlude@1+0.5"),
        Ok(Fault::Occlusion {
            feature: None,
            at_s: 1.0,
            for_s: 0.5
        })
    );
    assert_eq!(
        Fault::parse("occlude:2@teach"),
        Ok(Fault::TeachOcclusion { feature: Some(2) })
    );
    assert_eq!(
        Fault::parse("occlude@teach"),
        Ok(Fault::TeachOcclusion { feature: None })
    );
    assert_eq!(
        Fault::parse("reset:2@1.5"),
        Ok(Fault::BoardReset {
            joint: 2,
            at_s: 1.5
        })
    );
    assert_eq!(
        Fault::parse("ber:1e-4@0"),
        Ok(Fault::BitErrors {
            ber: 1e-4,
            at_s: 0.0
        })
    );
    for bad in [
        "silent:9@1",
        "reset:0@1",
        "ber:2@1",
        "flood@1",
        "silent:1",
        "occlude@-1",
        "silent:1@teach",
        "occlude:x@teach",
    ] {
        let e = Fault::parse(bad).unwrap_err();
        assert!(e.contains(bad), "{e}");
    }
}

/// A stop holds the arm: with every joint braked, no joint moves 0.1 deg in the 5 s after the
/// loop's stop at the goal (the arm at rest, the shoulder carrying 30 N m and more of gravity);
/// without brakes, the shoulder sags under its load, and the result says by how much.
#[test]
fn after_a_stop_braked_joints_hold_and_unbraked_ones_sag() {
    let s = scenario("planar-rotation");
    let robot = vservo::robot::Robot::puma560();
    let world = vservo::scenario::world::World::new(&s, &robot).unwrap();
    let g = vservo::robot::gravload(&robot, &world.q_desired);
    println!("gravity load at the goal: {g:?} N m");
    assert!(
        g[1].abs() > 10.0,
        "the pose barely loads the shoulder: {g:?}"
    );
    let opts = |brakes| ChainOptions {
        after_stop_s: 5.0,
        brakes,
        ..exact()
    };
    let held = chain("planar-rotation", opts([true; 6]));
    assert_eq!(held.report.end, EndReason::Finished, "{:?}", held.report);
    assert!(held.boards_stopped, "{:?}", held.report);
    let sag = held.sag_deg.unwrap();
    println!("braked: moved {sag:?} deg in 5 s after the stop");
    assert!(
        sag.iter().all(|d| *d < 0.1),
        "braked joints moved {sag:?} deg"
    );
    let free = chain("planar-rotation", opts([false; 6]));
    let sag = free.sag_deg.unwrap();
    println!("unbraked: sagged {sag:?} deg in 5 s after the stop");
    assert!(
        sag[1] > 1.0,
        "the unbraked shoulder sagged only {sag:?} deg"
    );
}

/// The first frame the chain's camera delivers (the arm still at the start pose).
fn first_frame(s: &Scenario) -> vservo::vision::GreyImage {
    let mut first = None;
    let mut hook = |_t: f64, img: &vservo::vision::GreyImage, _f: &[vservo::control::Feature]| {
        first.get_or_insert_with(|| img.clone());
    };
    let opts = ChainOptions {
        duration_s: Some(0.05),
        ..ChainOptions::default()
    };
    run_chain(s, Kind::Robust, &opts, None, Some(&mut hook)).expect("chain runs");
    first.expect("a frame")
}

/// The chain renders through the realistic camera unless the scenario asks for an ideal one:
/// the default's first frame differs from the ideal one by the camera's noise (1-2 grey levels
/// around mid-grey, plus the defocus at edges), and the ideal one is the clean render.
#[test]
fn the_chain_camera_is_realistic_by_default_and_ideal_on_request() {
    let real = scenario("planar-rotation");
    let mut ideal = real.clone();
    ideal.camera_model.ideal = true;
    let (a, b) = (first_frame(&real), first_frame(&ideal));
    let n = a.data().len() as f64;
    let d: Vec<f64> = a
        .data()
        .iter()
        .zip(b.data())
        .map(|(x, y)| f64::from(x - y))
        .collect();
    let mean = d.iter().sum::<f64>() / n;
    let sd = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!((1.0..4.0).contains(&sd), "realistic - ideal: sd {sd:.2}");
    // The ideal camera is the clean, deterministic render.
    assert_eq!(b.data(), first_frame(&ideal).data());
}

/// Teach never falls back to the exact projection: a feature covered in the desired image is
/// an error that names it (1-based), as in the live teach, and no run starts. The same teach
/// without the cover starts.
#[test]
fn a_feature_hidden_in_the_desired_image_fails_the_teach_naming_it() {
    for name in ["planar-translation", "planar-rotation"] {
        let opts = ChainOptions {
            faults: vec![Fault::parse("occlude:2@teach").unwrap()],
            duration_s: Some(0.05),
            ..ChainOptions::default()
        };
        let e = run_chain(&scenario(name), Kind::Robust, &opts, None, None)
            .err()
            .unwrap_or_else(|| panic!("{name}: the teach must fail"))
            .to_string();
        assert!(
            e.contains("feature 3") && e.contains("desired image"),
            "{name}: {e}"
        );
        let clean = ChainOptions {
            duration_s: Some(0.05),
            ..ChainOptions::default()
        };
        run_chain(&scenario(name), Kind::Robust, &clean, None, None).expect("uncovered teach");
    }
}

/// A lens with the distortion of a 12 mm lens on a small CCD (k1 = -0.12, k2 = 0.05, small
/// tangential terms): the tracker works on the raw frames, where the lens has moved the
/// features, and the lens model takes them back to their pinhole positions for the
/// controller. Through it the chain converges as through a pinhole lens. On this row the
/// features lie within 180 px of the image centre, where the lens moves them by only about
/// 0.4 px, so the raw pixels, taught and measured alike, serve as well (measured: every run
/// settles at 3.97 s, 0.05-0.09 cm from the taught pose).
#[test]
fn a_distorting_lens_is_undistorted_for_the_controller() {
    let coefficients = [-0.12, 0.05, 0.001, -0.0008, 0.0];
    let run = |distortion: [f64; 5], raw: bool| {
        let mut s = scenario("planar-translation");
        s.camera_model.distortion = Distortion::from_array(distortion);
        let opts = ChainOptions {
            raw_features: raw,
            ..ChainOptions::default()
        };
        // the tracker's raw features in the last frame
        let mut last: Vec<Vector2<f64>> = Vec::new();
        let mut hook = |_: f64, _: &vservo::vision::GreyImage, f: &[vservo::control::Feature]| {
            last = f.iter().map(|f| f.px).collect();
        };
        let r = run_chain(&s, Kind::Robust, &opts, None, Some(&mut hook)).expect("chain runs");
        (r, last)
    };
    let (pinhole, _) = run([0.0; 5], false);
    let (undistorted, tracked) = run(coefficients, false);
    let (raw, _) = run(coefficients, true);
    for (name, r) in [
        ("pinhole", &pinhole),
        ("undistorted", &undistorted),
        ("raw", &raw),
    ] {
        let m = &r.sim.summary;
        println!(
            "{name}: converged {} settling {:?} final {:.3} px pose {:.3} cm {:.3} deg",
            m.converged,
            m.settling_time_s,
            m.final_feature_error_px,
            m.final_pose_error_cm,
            m.final_rotation_error_deg
        );
    }
    // The frames are distorted, and the lens model undoes it: at the end the tracked features
    // sit where the lens puts the true points, and their ideal pixels where the pinhole does.
    let s = scenario("planar-translation");
    let world = vservo::scenario::world::World::new(&s, &vservo::robot::Robot::puma560()).unwrap();
    let k = world.camera.intrinsics;
    let lens = Lens::new(
        intrinsics(k.fx, k.fy, 0.0, k.u0, k.v0),
        Distortion::from_array(coefficients),
    );
    let truth = &undistorted.sim.trace.last().unwrap().features;
    let mean = |f: &dyn Fn(Vector2<f64>) -> Vector2<f64>| {
        tracked
            .iter()
            .zip(truth)
            .map(|(p, t)| (f(*p) - Vector2::new(t[0], t[1])).norm())
            .sum::<f64>()
            / tracked.len() as f64
    };
    let (raw_off, ideal_off) = (mean(&|p| p), mean(&|p| lens.ideal(p).unwrap()));
    println!(
        "tracked against the true pinhole pixels: raw {raw_off:.3} px, ideal {ideal_off:.3} px"
    );
    assert!(
        raw_off > 0.25 && ideal_off < 0.15,
        "raw {raw_off} px, ideal {ideal_off} px"
    );
    let (p, u, r) = (
        &pinhole.sim.summary,
        &undistorted.sim.summary,
        &raw.sim.summary,
    );
    assert!(
        p.converged && u.converged && r.converged,
        "{p:?}\n{u:?}\n{r:?}"
    );
    let tp = p.settling_time_s.unwrap();
    for m in [u, r] {
        let t = m.settling_time_s.unwrap();
        assert!(
            (t - tp).abs() < 0.1 * tp,
            "settling {t} s, {tp} s through a pinhole"
        );
        assert!(
            m.final_feature_error_px < 0.5 && m.final_pose_error_cm < 0.3,
            "{m:?}"
        );
    }
}

/// Mean true feature error (px) of a trace from `t0` s to its end.
fn mean_error_after(r: &ChainResult, t0: f64) -> f64 {
    let late: Vec<f64> = r
        .sim
        .trace
        .iter()
        .filter(|t| t.t >= t0)
        .map(|t| t.error_px)
        .collect();
    late.iter().sum::<f64>() / late.len().max(1) as f64
}

/// Why the P and quasi-Newton laws hunt through the chain (docs/simulation.md): the joints'
/// Coulomb friction against the PID [5.2], excited by measurements that move by a tenth of a
/// pixel. With exact features and 0.07 px of white noise (the size of the tracker's
/// pose-dependent variation), the P law on planar-rotation wanders around the goal (measured:
/// 2.20 px mean true error after 8 s; it enters the 2 px band for good only at 29.7 s). Fed
/// forward at the joint reference's velocity, the nominal model's friction (what the robust
/// law's model term carries) ends it: settled in 1.3 s.
///
/// Through the whole chain (tracked features, the loaded and perturbed arm: 1 kg, friction
/// +-30 %) the outcome depends on the camera's noise realisation, so it is a rate. Measured
/// over camera seeds 12..=31 (12 is the scenario's own): with the feed-forward, P settled
/// within 5 s in 15 of 20 runs and quasi-Newton in 16 (pooled 31 of 40, 95 % Wilson
/// 62-88 %; the others settled later, the last at 22.5 s); with the PID alone in 0 of 40
/// (0-9 %; the earliest at 5.6 s, 21 of 40 not within 30 s). The test runs the first 8
/// seeds of each law and asks for at least 8 of 16 (12 measured): at the measured rate a
/// smaller count has a chance of 0.4 %, and at the PID alone's upper bound (9 %) a count this
/// large 2e-5.
#[test]
fn p_and_quasi_newton_hunt_on_the_joints_friction_and_settle_with_its_feedforward() {
    let mut s = scenario("planar-rotation");
    s.pixel_noise_px = 0.07;
    let run = |s: &Scenario, kind: Kind, opts: &ChainOptions| {
        run_chain(s, kind, opts, None, None).expect("chain runs")
    };
    let pid_alone = run(&s, Kind::Proportional, &exact());
    let wander = mean_error_after(&pid_alone, 8.0);
    assert!(
        pid_alone
            .sim
            .summary
            .settling_time_s
            .is_none_or(|t| t > 20.0)
            && (wander - 2.20).abs() < 0.8,
        "{wander} px: {:?}",
        pid_alone.sim.summary
    );
    s.joint_friction_feedforward = true;
    let fed = run(&s, Kind::Proportional, &exact());
    let settled = fed.sim.summary.settling_time_s;
    assert!(
        settled.is_some_and(|t| (t - 1.3).abs() < 0.5),
        "{:?}",
        fed.sim.summary
    );
    let mut loaded = scenario("planar-rotation-loaded");
    loaded.joint_friction_feedforward = true;
    // A run that settles within 5 s ends 3 s later; the cap only shortens the others.
    let capped = ChainOptions {
        duration_s: Some(8.0),
        ..ChainOptions::default()
    };
    let mut settled_early = 0;
    let mut seen = Vec::new();
    for kind in [Kind::Proportional, Kind::QuasiNewton] {
        for seed in 12..20 {
            loaded.camera_model.seed = Some(seed);
            let m = run(&loaded, kind, &capped).sim.summary;
            let t = m.settling_time_s.filter(|_| m.converged);
            settled_early += usize::from(t.is_some_and(|t| t < 5.0));
            seen.push(format!(
                "{kind:?} camera seed {seed}: {t:?} s, {:.2} px",
                m.final_feature_error_px
            ));
        }
    }
    println!("{}", seen.join("\n"));
    assert!(
        settled_early >= 8,
        "{settled_early} of 16 settled within 5 s:\n{}",
        seen.join("\n")
    );
}

/// `vservo sweep chain-rows` runs a cell over camera seeds from the scenario's own: its first
/// run is the scenario's single run (`vservo sim`), the next one another realisation of the
/// camera's noise on the same arm and scene.
#[test]
fn chain_rows_start_from_the_scenarios_own_camera_realisation() {
    use vservo::sim::chain_rates;
    let s = scenario("planar-rotation");
    let short = ChainOptions {
        duration_s: Some(1.0),
        trace_every_frames: 0,
        ..ChainOptions::default()
    };
    let runs =
        chain_rates::run(std::slice::from_ref(&s), &[Kind::Robust], 2, &short, &|| {}).unwrap();
    let seeds: Vec<u64> = runs.iter().map(|r| r.camera_seed).collect();
    assert_eq!(seeds, [s.camera_seed(), s.camera_seed() + 1]);
    let single = run_chain(&s, Kind::Robust, &short, None, None)
        .unwrap()
        .sim
        .summary;
    let first = runs[0].summary.clone().unwrap();
    let second = runs[1].summary.clone().unwrap();
    let same = |a: &vservo::sim::Summary, b: &vservo::sim::Summary| {
        (
            a.mean_feature_error_px,
            a.final_feature_error_px,
            a.max_torque_nm,
        ) == (
            b.mean_feature_error_px,
            b.final_feature_error_px,
            b.max_torque_nm,
        )
    };
    assert!(same(&first, &single), "{first:?}\n{single:?}");
    assert!(
        !same(&second, &single),
        "another camera seed, the same run: {second:?}"
    );
}

/// A run's frames rendered beside its loop (a run started on its own) give the run rendered in
/// line (a run on a pool's thread, as a sweep's), to the bit: the default loaded arm and the 3D
/// scene with a feature hidden for 0.6 s, on a pool of two threads and of one.
#[test]
fn frames_beside_the_loop_give_the_run_rendered_in_line() {
    let hide = Fault::parse("occlude:2@0.8+0.6").expect("a fault");
    for (name, faults) in [("planar-rotation-loaded", vec![]), ("scene-3d", vec![hide])] {
        let opts = || ChainOptions {
            duration_s: Some(2.0),
            faults: faults.clone(),
            ..ChainOptions::default()
        };
        let beside = chain(name, opts());
        let key = |r: &ChainResult| {
            let summary = vservo::sim::Summary {
                wall_time_s: 0.0,
                ..r.sim.summary.clone()
            };
            format!("{summary:?} {:?} {}", r.sim.trace, r.report.frames)
        };
        for threads in [2, 1] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("a pool");
            let in_line = pool.install(|| chain(name, opts()));
            assert_eq!(key(&beside), key(&in_line), "{name}, {threads} threads");
        }
    }
    // a frame hook sees every frame, the last one too, with the same pixels and features
    let frames = |in_line: bool| {
        let mut seen = Vec::new();
        let mut hook = |t: f64, img: &vservo::vision::GreyImage, f: &[vservo::control::Feature]| {
            seen.push(format!("{t} {} {f:?}", img.mean()));
        };
        let opts = ChainOptions {
            duration_s: Some(0.5),
            ..ChainOptions::default()
        };
        let s = scenario("planar-rotation-loaded");
        let mut run = || run_chain(&s, Kind::Robust, &opts, None, Some(&mut hook)).expect("runs");
        let r = if in_line {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build();
            pool.expect("a pool").install(run)
        } else {
            run()
        };
        (seen, r.report.frames)
    };
    let ((beside, delivered), (in_line, _)) = (frames(false), frames(true));
    assert_eq!(beside, in_line);
    // 0.5 s at 30 frames a second: 16 shutters (at 0 s to 0.5 s), the last one's features
    // never delivered
    assert_eq!(beside.len(), 16);
    assert_eq!(delivered, 15);
}

/// Frames rendered only where the tracker reads them give the run of whole frames, to the
/// bit: the default loaded arm, the 3D scene with a feature hidden for 0.6 s, and a moving
/// target.
#[test]
fn runs_on_the_trackers_neighbourhoods_are_the_runs_on_whole_frames() {
    let hide = Fault::parse("occlude:2@0.8+0.6").expect("a fault");
    for (name, faults) in [
        ("planar-rotation-loaded", vec![]),
        ("scene-3d", vec![hide]),
        ("moving-rectangle", vec![]),
    ] {
        let opts = |whole_frames| ChainOptions {
            duration_s: Some(2.0),
            faults: faults.clone(),
            whole_frames,
            ..ChainOptions::default()
        };
        let part = chain(name, opts(false));
        let whole = chain(name, opts(true));
        let trace = |r: &ChainResult| format!("{:?}", r.sim.trace);
        // all but the wall time
        let summary = |r: &ChainResult| {
            format!(
                "{:?}",
                vservo::sim::Summary {
                    wall_time_s: 0.0,
                    ..r.sim.summary.clone()
                }
            )
        };
        assert_eq!(summary(&part), summary(&whole), "{name}");
        assert_eq!(trace(&part), trace(&whole), "{name}");
        assert_eq!(part.report.frames, whole.report.frames, "{name}");
    }
}
