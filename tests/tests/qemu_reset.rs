//! Board resets in the middle of a run, on six QEMU boards behind the multi-drop hub: a
//! firmware panic on one board and a HardFault on another (the `qemu` build's test-only
//! trigger sequences, `joint-fw/stm32f405/src/qemu_panic.rs`), and resets of a board's MCU
//! from QEMU's monitor (`system_reset`, as a brown-out or the reset pin would), all while sync
//! cycles drive all six joints.
//!
//! Each time the host must see the reset (the board's reset cause in `Identity`, and the
//! unconfigured latch in its sync replies), the reset board must not drive again until it is
//! configured, and the other five must carry on undisturbed in their slots.

use std::time::{Duration, Instant};

use joint_fw::Settings;
use protocol::v2::{Config, Faults, Request, ResetCause, Response, SyncState};
use system_tests::qemu::QemuBus;
use system_tests::v2_host::Host;

const N: u8 = 6;
/// As in qemu_bus.rs: far above the hub's forwarding latency on a loaded machine.
const QEMU_SLOT_US: u16 = 65_000;
const DUTIES: [i16; N as usize] = [400, -400, 1000, -1000, 700, -700];
/// A rebooting QEMU board needs well under a second; on a loaded 2-core machine much more.
const REBOOT_LIMIT: Duration = Duration::from_secs(20);

/// Long enough that the boards still running keep theirs fed through cycles that wait out a
/// rebooting board's slot.
const WATCHDOG_MS: u16 = 5000;

fn config() -> Config {
    Config {
        watchdog_ms: WATCHDOG_MS,
        sync_slot_us: QEMU_SLOT_US,
        ..Config::default()
    }
}

/// The `qemu` build's failure trigger for board `a`: `00`, the text, the address, `00`.
fn trigger(text: &[u8], a: u8) -> Vec<u8> {
    let mut t = vec![0u8];
    t.extend_from_slice(text);
    t.extend_from_slice(&[a, 0]);
    t
}

fn unconfigured(f: Faults) -> bool {
    f.contains(Faults::UNCONFIGURED)
}

fn configure(host: &mut Host, a: u8) {
    let r = host.ask(a, Request::Configure(config()));
    assert!(
        matches!(r, Response::Ack { faults } if !unconfigured(faults)),
        "board {a}: Configure answered {r:?}"
    );
    let r = host.ask(a, Request::ClearFaults);
    assert!(
        matches!(r, Response::Ack { faults } if !faults.latched()),
        "board {a}: ClearFaults answered {r:?}"
    );
}

fn reset_cause(host: &mut Host, a: u8) -> ResetCause {
    match host.ask(a, Request::Identify) {
        Response::Identity(id) => id.reset_cause,
        r => panic!("board {a}: Identify answered {r:?}"),
    }
}

/// Sync cycles for `period`; the replies of each cycle (boards missing from a cycle are
/// simply absent: a rebooting board misses its slots).
fn run(host: &mut Host, period: Duration) -> Vec<Vec<(u8, SyncState)>> {
    let t0 = Instant::now();
    let mut cycles = Vec::new();
    while t0.elapsed() < period {
        cycles.push(host.sync_within(&DUTIES, Duration::from_millis(1500)));
        std::thread::sleep(Duration::from_millis(5));
    }
    cycles
}

/// Every board but `except` answered every cycle, unfaulted and (over two cycles or more)
/// moving in its commanded direction, in slot order if `ordered`. (While the reset board is unconfigured its sync
/// slot is the default one, the wire time of a reply at the real baud rate, far shorter than
/// the slot configured for QEMU: it answers at once, and the boards after it, which chain on
/// hearing it, may answer before the ones before it. The set of replies stays complete.)
fn others_undisturbed(cycles: &[Vec<(u8, SyncState)>], except: u8, ordered: bool, what: &str) {
    let others: Vec<u8> = (1..=N).filter(|&a| a != except).collect();
    let mut first: Option<Vec<i32>> = None;
    let mut last = Vec::new();
    for c in cycles {
        let mut got: Vec<(u8, SyncState)> =
            c.iter().filter(|(a, _)| *a != except).cloned().collect();
        if !ordered {
            got.sort_by_key(|x| x.0);
        }
        let order: Vec<u8> = got.iter().map(|x| x.0).collect();
        assert_eq!(order, others, "{what}: the other boards' replies {c:?}");
        for (a, s) in &got {
            assert!(
                !s.faults.latched(),
                "{what}: board {a} faulted: {:?}",
                s.faults
            );
        }
        last = got.iter().map(|x| x.1.position).collect();
        first.get_or_insert_with(|| last.clone());
    }
    let first = first.expect("no cycles");
    if cycles.len() < 2 {
        return; // one cycle shows no motion
    }
    for (i, &a) in others.iter().enumerate() {
        let moved = last[i].wrapping_sub(first[i]);
        assert_eq!(
            moved.signum(),
            DUTIES[a as usize - 1].signum() as i32,
            "{what}: board {a} moved {moved}"
        );
    }
}

/// After a reset of board `a` (triggered at `t0`): waits until it answers, checks it reports
/// `cause` and the unconfigured latch, and that sync cycles commanding it to drive leave its
/// joint standing until it is configured; then configures it and checks it drives again.
/// Returns the time it was configured again.
fn check_reset_board(
    host: &mut Host,
    a: u8,
    t0: Instant,
    cause: ResetCause,
    what: &str,
) -> Instant {
    // While it reboots the other boards keep their slots (the time-slot fallback covers
    // the silent one).
    let mut during = Vec::new();
    loop {
        let c = host.sync_within(&DUTIES, Duration::from_millis(1000));
        let back = c.iter().any(|(b, _)| *b == a);
        let complete = c.len() == DUTIES.len();
        during.push(c);
        if back {
            break;
        }
        if !complete {
            // A reply later than the wait must not be taken for one of the next cycle.
            host.settle(Duration::from_millis(200));
        }
        assert!(
            t0.elapsed() < REBOOT_LIMIT,
            "{what}: board {a} did not come back within {REBOOT_LIMIT:?}"
        );
    }
    let rebooted = t0.elapsed();
    others_undisturbed(&during, a, false, what);
    host.settle(Duration::from_millis(200));
    assert_eq!(
        reset_cause(host, a),
        cause,
        "{what}: board {a}'s reset cause"
    );

    // Commanded to drive, unconfigured: the latch shows in every reply, nothing moves.
    let cycles = run(host, Duration::from_millis(600));
    let mut positions = Vec::new();
    for c in &cycles {
        let (_, s) = c
            .iter()
            .find(|(b, _)| *b == a)
            .unwrap_or_else(|| panic!("{what}: board {a} missing from a sync cycle: {c:?}"));
        assert!(
            unconfigured(s.faults),
            "{what}: board {a} is not latched unconfigured: {:?}",
            s.faults
        );
        positions.push(s.position);
    }
    others_undisturbed(&cycles, a, false, what);
    let st = host.state(a);
    assert_eq!(st.duty, 0, "{what}: board {a} drives unconfigured");
    assert_eq!(st.velocity, 0, "{what}: board {a} turns unconfigured");
    assert!(
        positions.iter().all(|&p| p == st.position),
        "{what}: board {a} moved while unconfigured: {positions:?} then {}",
        st.position
    );
    // A duty request is refused too.
    let r = host.ask(a, Request::SetDuty { duty: 500 });
    assert!(
        matches!(r, Response::Nack { faults, .. } if unconfigured(faults)),
        "{what}: board {a}: SetDuty answered {r:?}"
    );

    // Configured again, it drives.
    configure(host, a);
    let configured = Instant::now();
    let cycles = run(host, Duration::from_millis(600));
    others_undisturbed(&cycles, 0, true, what);
    let pos = |c: &Vec<(u8, SyncState)>| c.iter().find(|(b, _)| *b == a).map(|x| x.1.position);
    let (p0, p1) = (
        cycles.first().and_then(pos).expect("first cycle"),
        cycles.last().and_then(pos).expect("last cycle"),
    );
    assert_eq!(
        p1.wrapping_sub(p0).signum(),
        DUTIES[a as usize - 1].signum() as i32,
        "{what}: board {a} did not drive once configured ({p0} → {p1})"
    );
    eprintln!(
        "{what}: board {a} back in a sync cycle {:.2} s after the reset (a cycle missing a board waits 1 s for it)",
        rebooted.as_secs_f64()
    );
    configured
}

#[test]
fn a_board_reset_mid_run_is_seen_and_the_board_waits_for_configure() {
    let _turn = system_tests::one_at_a_time();
    let settings: Vec<Settings> = (1..=N).map(Settings::v2).collect();
    let mut bus = QemuBus::start(&settings).expect("start six QEMU boards");
    let mut host = Host::new(&bus.hub);
    host.wait_ready(N);

    // Fresh boards: unconfigured, and QEMU's RCC gives no reset flags.
    for a in 1..=N {
        assert_eq!(
            reset_cause(&mut host, a),
            ResetCause::Unknown,
            "board {a} at start"
        );
        assert!(unconfigured(host.state(a).faults), "board {a} at start");
        configure(&mut host, a);
    }
    others_undisturbed(
        &run(&mut host, Duration::from_millis(500)),
        0,
        true,
        "all six driven",
    );

    // Each reset, from its trigger until the board is configured again.
    let mut windows = Vec::new();

    // --- a firmware panic on board 2, a HardFault on board 4 -------------------------------
    let t = Instant::now();
    bus.hub
        .send(&trigger(b"joint-fw-qemu-test-panic@", 2))
        .unwrap();
    windows.push((
        t,
        check_reset_board(&mut host, 2, t, ResetCause::Software, "panic"),
    ));
    let t = Instant::now();
    bus.hub
        .send(&trigger(b"joint-fw-qemu-test-fault@", 4))
        .unwrap();
    windows.push((
        t,
        check_reset_board(&mut host, 4, t, ResetCause::Software, "HardFault"),
    ));

    // --- board 5's MCU reset from QEMU's monitor --------------------------------------------
    others_undisturbed(
        &run(&mut host, Duration::from_millis(300)),
        0,
        true,
        "before the reset",
    );
    let t = Instant::now();
    bus.boards[4].system_reset().expect("system_reset board 5");
    windows.push((
        t,
        check_reset_board(&mut host, 5, t, ResetCause::Unknown, "system_reset"),
    ));

    // --- board 2 again: the record of its panic was consumed at the boot after it --------
    let t = Instant::now();
    bus.boards[1].system_reset().expect("system_reset board 2");
    let what = "system_reset after a panic";
    windows.push((
        t,
        check_reset_board(&mut host, 2, t, ResetCause::Unknown, what),
    ));

    system_tests::qemu::assert_running(&mut bus.boards);
    // No collision outside the resets' windows. Inside them the reset board, unconfigured,
    // answers syncs in its default slot (the reply's wire time at the real baud rate, not the
    // slot configured for QEMU), and QEMU delivers its reply in a burst that may overlap a
    // neighbour's: counted and shown, not failed.
    let (inside, outside): (Vec<_>, Vec<_>) = bus
        .hub
        .collisions()
        .into_iter()
        .partition(|c| windows.iter().any(|&(from, to)| c.at >= from && c.at <= to));
    assert!(outside.is_empty(), "collisions on the bus: {outside:?}");
    eprintln!(
        "collisions while a reset board was unconfigured: {}",
        inside.len()
    );
}
