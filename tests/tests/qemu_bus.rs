//! Six joint boards (addresses 1–6) running the real firmware under QEMU behind the
//! multi-drop hub, driven from the host side with protocol v2 frames.
//!
//! One set of six QEMU boards is shared by all the checks of one test function (starting QEMU
//! is cheap, but each check needs the joints in a known state and the run should take seconds,
//! not minutes). At the end, the hub's wire log is replayed to check that no board ever
//! transmitted outside its slot or to a frame not addressed to it, and that nothing collided.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use joint_fw::{MotorParams, Settings, SimJoint};
use protocol::v2::{
    decode_frame, encode_frame, Address, Config, Decoder, Faults, Frame, NackReason, Request,
    Response, SyncState,
};
use system_tests::hub::{Hub, Source};
use system_tests::qemu::QemuBus;
use system_tests::v2_host::{Host, REPLY_TIMEOUT};

const N: usize = 6;
/// Sync slot for QEMU: the hub forwards replies through TCP and six emulators share two cores,
/// so the time-slot fallback must be far longer than that latency. Chaining (each board
/// answers on hearing the previous one) makes the cycle as fast as the forwarding anyway.
const QEMU_SLOT_US: u16 = 65_000;

/// Request tag 9 (unknown to this protocol) to board 2, and broadcast: COBS, header, tag,
/// CRC-16/IBM-3740, end marker.
const UNKNOWN_TO_BOARD_2: [u8; 6] = [0x05, 0x42, 0x09, 0x88, 0xE7, 0x00];
const UNKNOWN_BROADCAST: [u8; 6] = [0x05, 0x40, 0x09, 0xEA, 0x81, 0x00];

fn sync_ok(host: &mut Host, duties: &[i16]) -> Vec<SyncState> {
    let r = host.sync(duties);
    let order: Vec<u8> = r.iter().map(|x| x.0).collect();
    assert_eq!(
        order,
        (1..=N as u8).collect::<Vec<_>>(),
        "sync reply order (duties {duties:?}; replies {r:?})"
    );
    r.into_iter().map(|x| x.1).collect()
}

fn config(watchdog_ms: u16) -> Config {
    Config {
        watchdog_ms,
        sync_slot_us: QEMU_SLOT_US,
        ..Config::default()
    }
}

fn configure_all(host: &mut Host, cfg: Config) {
    for a in 1..=N as u8 {
        let r = host.ask(a, Request::Configure(cfg));
        assert!(
            matches!(r, Response::Ack { .. }),
            "board {a}: Configure answered {r:?}"
        );
    }
}

/// Current fault bits of a board (via GetState).
fn host_faults(host: &mut Host, a: u8) -> Faults {
    host.state(a).faults
}

fn clear_all(host: &mut Host) {
    for a in 1..=N as u8 {
        let r = host.ask(a, Request::ClearFaults);
        assert!(
            matches!(r, Response::Ack { faults } if !faults.latched()),
            "board {a}: ClearFaults answered {r:?}"
        );
    }
}

/// Counts the simulated rotor coasts after its duty drops to 0 at full speed (the bridge then
/// shorts the motor, so back-EMF brakes it).
fn coast_counts() -> i64 {
    use joint_fw::{HBridge, JointHardware};
    let mut j = SimJoint::new(MotorParams::default(), 0);
    j.set_duty(1000);
    j.advance_to(3_000_000);
    let c0 = j.counts();
    j.set_duty(0);
    j.advance_to(5_000_000);
    j.counts() - c0
}

#[test]
fn six_qemu_boards_on_one_bus() {
    let _turn = system_tests::one_at_a_time();
    let t_start = Instant::now();
    let addresses: Vec<Settings> = (1..=N as u8).map(Settings::v2).collect();
    let mut bus = QemuBus::start(&addresses).expect("start six QEMU boards");
    let t_booted = Instant::now();
    let mut host = Host::new(&bus.hub);
    host.wait_ready(N as u8);
    let t_ready = Instant::now();

    // --- identify all six; nobody else answers -----------------------------------------
    let mut ids = Vec::new();
    for a in 1..=N as u8 {
        let Response::Identity(id) = host.ask(a, Request::Identify) else {
            panic!("board {a}: Identify")
        };
        assert_eq!(id.address, a);
        assert_eq!(id.protocol, protocol::v2::PROTOCOL_VERSION);
        assert_eq!(id.firmware, joint_fw::board::FIRMWARE_VERSION);
        ids.push(id.board_id);
    }
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), N, "board ids are not unique");
    host.silence(Duration::from_millis(100), "after Identify");

    // --- at boot: unconfigured (duties refused) until a Configure; unknown requests -------
    for a in 1..=N as u8 {
        let s = host.state(a);
        assert!(
            s.faults.contains(Faults::UNCONFIGURED),
            "board {a} at boot: {:?}",
            s.faults
        );
    }
    assert!(matches!(
        host.ask(1, Request::SetDuty { duty: 300 }),
        Response::Nack {
            reason: NackReason::FaultLatched,
            faults
        } if faults.contains(Faults::UNCONFIGURED)
    ));
    // Tag 9 (a request of a newer protocol) to board 2, then broadcast (PROTOCOL.md bytes).
    host.hub.send(&UNKNOWN_TO_BOARD_2).expect("hub send");
    let f = host.frames(1, REPLY_TIMEOUT);
    assert!(
        matches!(
            f.as_slice(),
            [(
                1,
                Frame::Response {
                    from: 2,
                    msg: Response::Nack {
                        reason: NackReason::Unsupported,
                        ..
                    }
                }
            )]
        ),
        "unknown request to board 2 answered {f:?}"
    );
    host.hub.send(&UNKNOWN_BROADCAST).expect("hub send");
    host.silence(Duration::from_millis(100), "after an unknown broadcast");

    // --- sync cycles move each joint in its commanded direction, across 16-bit wraps -----
    configure_all(&mut host, config(500));
    clear_all(&mut host);
    let duties: [i16; N] = [400, -400, 1000, -1000, 700, -700];
    let start = sync_ok(&mut host, &[0; N]);
    let mut last: Vec<i32> = start.iter().map(|s| s.position).collect();
    let t0 = Instant::now();
    let mut cycles = 0u32;
    while t0.elapsed() < Duration::from_millis(3000) {
        let r = sync_ok(&mut host, &duties);
        cycles += 1;
        for (i, s) in r.iter().enumerate() {
            assert!(
                !s.faults.latched(),
                "board {}: fault {:?} while driven",
                i + 1,
                s.faults
            );
            let step = s.position.wrapping_sub(last[i]);
            // A lost wrap would show as a jump of ±65536 against the direction of motion.
            assert!(
                step.signum() * duties[i].signum() as i32 >= 0 && step.abs() < 32_768,
                "board {}: position stepped {step} under duty {}",
                i + 1,
                duties[i]
            );
            last[i] = s.position;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let sync_rate = cycles as f64 / t0.elapsed().as_secs_f64();
    for i in 0..N {
        let moved = last[i].wrapping_sub(start[i].position);
        assert_eq!(
            moved.signum(),
            duties[i].signum() as i32,
            "board {} moved {moved} under duty {}",
            i + 1,
            duties[i]
        );
    }
    // The full-duty joints turned through several wraps of the 16-bit counter.
    for i in [2, 3] {
        let moved = last[i].wrapping_sub(start[i].position);
        assert!(
            moved.unsigned_abs() > 3 * 65_536,
            "board {} moved only {moved} counts at full duty",
            i + 1
        );
    }
    eprintln!(
        "sync: {cycles} cycles in {:.2} s ({sync_rate:.0} Hz through QEMU and the hub); \
         moved {:?}",
        t0.elapsed().as_secs_f64(),
        (0..N)
            .map(|i| last[i].wrapping_sub(start[i].position))
            .collect::<Vec<_>>()
    );

    // --- watchdog: default 100 ms, stops within the period plus one tick, stays latched --
    configure_all(&mut host, config(protocol::v2::DEFAULT_WATCHDOG_MS));
    // Run at full speed with syncs well inside 100 ms. On a loaded machine the host itself may
    // be late by more than the period, and then the watchdog rightly trips early: clear and
    // run again (bounded).
    let mut attempt = 0;
    let (v0, p0) = loop {
        attempt += 1;
        assert!(
            attempt <= 5,
            "the host could not keep a 100 ms watchdog fed in 5 attempts"
        );
        clear_all(&mut host);
        let t_run = Instant::now();
        let mut tripped = false;
        while t_run.elapsed() < Duration::from_millis(400) {
            tripped |= sync_ok(&mut host, &duties)
                .iter()
                .any(|s| s.faults.latched());
            std::thread::sleep(Duration::from_millis(5));
        }
        let v0 = host.state(3).velocity as f64;
        let last_sync = sync_ok(&mut host, &duties);
        tripped |= last_sync.iter().any(|s| s.faults.latched());
        if !tripped && v0 > 50_000.0 {
            break (v0, last_sync[2].position as i64);
        }
        eprintln!("watchdog check: host was late (attempt {attempt}), again");
    };
    // The host goes silent.
    host.silence(Duration::from_millis(400), "while the host is silent");
    let s3 = host.state(3);
    assert!(
        s3.faults.contains(Faults::WATCHDOG),
        "board 3 faults {:?}",
        s3.faults
    );
    assert_eq!(s3.duty, 0);
    assert_eq!(s3.velocity, 0, "board 3 still turning after the watchdog");
    // Distance under drive after the last command = total − coast; at the steady speed v0
    // that is the time the joint kept being driven.
    let driven = (s3.position as i64 - p0) - coast_counts();
    let t_driven_ms = driven as f64 / v0 * 1000.0;
    eprintln!(
        "watchdog: board 3 driven {t_driven_ms:.1} ms after the last command \
         (period 100 ms, tick 1 ms; v0 = {v0:.0} counts/s)"
    );
    assert!(
        (95.0..=106.0).contains(&t_driven_ms),
        "watchdog stopped the joint {t_driven_ms:.1} ms after the last command"
    );
    for a in 1..=N as u8 {
        let s = host.state(a);
        assert!(
            s.faults.contains(Faults::WATCHDOG),
            "board {a}: {:?}",
            s.faults
        );
        assert!(s.errors.watchdog_trips >= 1);
        assert_eq!(s.duty, 0);
    }
    // Latched: refused, and still latched later.
    assert_eq!(
        host.ask(2, Request::SetDuty { duty: 300 }),
        Response::Nack {
            reason: NackReason::FaultLatched,
            faults: host_faults(&mut host, 2)
        }
    );
    std::thread::sleep(Duration::from_millis(300));
    let r = sync_ok(&mut host, &duties);
    assert!(r.iter().all(|s| s.faults.contains(Faults::WATCHDOG)));
    std::thread::sleep(Duration::from_millis(100));
    assert_eq!(host.state(4).duty, 0, "a latched board drove");
    clear_all(&mut host);
    configure_all(&mut host, config(500));

    // --- garbage, truncated, corrupted and wrongly addressed frames ---------------------
    let before: Vec<u32> = (1..=N as u8)
        .map(|a| host.state(a).errors.dropped())
        .collect();
    let good = encode_frame(&Frame::Request {
        to: Address::Board(1),
        msg: Request::GetState,
    })
    .unwrap();
    let mut rng = 0x1234_5678u32;
    let mut garbage = Vec::new();
    for _ in 0..300 {
        rng ^= rng << 13;
        rng ^= rng >> 17;
        rng ^= rng << 5;
        garbage.push(rng as u8);
    }
    garbage.push(0);
    let mut flipped = good.to_vec();
    flipped[2] ^= 0x10;
    let mut cases: Vec<(&str, Vec<u8>)> = vec![
        ("random bytes", garbage),
        ("bit flip", flipped),
        ("truncated", good[..good.len() - 2].to_vec()),
    ];
    for (i, &b) in good.iter().enumerate().take(good.len() - 1) {
        let mut w = good.to_vec();
        w[i] = b.wrapping_add(0x41) | 1;
        cases.push(("corrupted byte", w));
    }
    for to in [7u8, 9, 15] {
        for msg in [
            Request::GetState,
            Request::Identify,
            Request::SetDuty { duty: 500 },
        ] {
            cases.push((
                "wrong address",
                encode_frame(&Frame::Request {
                    to: Address::Board(to),
                    msg,
                })
                .unwrap()
                .to_vec(),
            ));
        }
    }
    // A forged board frame (direction bit set) asking nothing.
    cases.push((
        "a board's frame",
        encode_frame(&Frame::Response {
            from: 3,
            msg: Response::Ack {
                faults: Faults::NONE,
            },
        })
        .unwrap()
        .to_vec(),
    ));
    // Broadcasts that must not be answered.
    for msg in [Request::Identify, Request::GetState, Request::GetConfig] {
        cases.push((
            "broadcast",
            encode_frame(&Frame::Request {
                to: Address::Broadcast,
                msg,
            })
            .unwrap()
            .to_vec(),
        ));
    }
    let mut dropped_sent = 0;
    for (what, bytes) in &cases {
        bus.hub.send(bytes).unwrap();
        // A truncated frame ends after the firmware's QEMU resync gap (200 ms of silence).
        let quiet = if *what == "truncated" { 300 } else { 40 };
        host.silence(Duration::from_millis(quiet), what);
        if matches!(
            *what,
            "random bytes" | "bit flip" | "corrupted byte" | "truncated"
        ) {
            dropped_sent += 1;
        }
        // The next good frame is answered.
        let a = (cases.len() % N) as u8 + 1;
        let Response::Identity(id) = host.ask(a, Request::Identify) else {
            panic!("no Identity after {what}")
        };
        assert_eq!(id.address, a);
    }
    system_tests::qemu::assert_running(&mut bus.boards);
    let after: Vec<u32> = (1..=N as u8)
        .map(|a| host.state(a).errors.dropped())
        .collect();
    for i in 0..N {
        assert!(
            after[i] - before[i] >= dropped_sent,
            "board {}: {} frames counted as dropped, {dropped_sent} sent",
            i + 1,
            after[i] - before[i]
        );
    }

    // --- emergency stop stops all six -------------------------------------------------
    clear_all(&mut host);
    let t_run = Instant::now();
    while t_run.elapsed() < Duration::from_millis(300) {
        sync_ok(&mut host, &duties);
        std::thread::sleep(Duration::from_millis(5));
    }
    host.send(Address::Broadcast, Request::EmergencyStop);
    host.silence(
        Duration::from_millis(300),
        "after a broadcast emergency stop",
    );
    let stopped = sync_ok(&mut host, &duties);
    std::thread::sleep(Duration::from_millis(200));
    let later = sync_ok(&mut host, &duties);
    for i in 0..N {
        assert!(stopped[i].faults.contains(Faults::ESTOP), "board {}", i + 1);
        assert_eq!(
            stopped[i].position,
            later[i].position,
            "board {} still moving",
            i + 1
        );
        assert_eq!(host.state(i as u8 + 1).duty, 0);
    }
    clear_all(&mut host);

    // --- the wire log: slots and addressing ---------------------------------------------
    system_tests::qemu::assert_running(&mut bus.boards);
    let collisions = bus.hub.collisions();
    assert!(
        collisions.is_empty(),
        "collisions on the bus: {collisions:?}"
    );
    check_wire_discipline(&bus.hub);
    eprintln!(
        "qemu bus test: start {:.2} s, ready {:.2} s, checks {:.2} s",
        (t_booted - t_start).as_secs_f64(),
        (t_ready - t_booted).as_secs_f64(),
        t_ready.elapsed().as_secs_f64()
    );
}

/// Replays the hub's log: every board frame answers the latest host request, which addressed
/// that board (one reply) or was a sync naming it, answered in slot order (each board after
/// the one before it).
fn check_wire_discipline(hub: &Hub) {
    let mut dec = Decoder::new();
    let mut current: Option<Frame> = None;
    // A request of a newer protocol to this board: it may answer it (`Unsupported`), once.
    let mut unknown_to: Option<u8> = None;
    let mut replied: Vec<u8> = Vec::new();
    let mut partial: HashMap<usize, Vec<u8>> = HashMap::new();
    let mut last_host: Option<Instant> = None;
    let mut frames = 0;
    for ev in hub.log() {
        match ev.from {
            Source::Host => {
                if last_host.is_some_and(|t| ev.at - t > Duration::from_millis(5)) {
                    dec.reset();
                }
                last_host = Some(ev.at);
                for b in ev.bytes {
                    if let Some(r) = dec.feed(b) {
                        unknown_to = match r {
                            Err(protocol::v2::FrameError::UnknownRequest {
                                to: Address::Board(a),
                                ..
                            }) => Some(a),
                            _ => None,
                        };
                        current = r.ok();
                        replied.clear();
                    }
                }
            }
            Source::Board(port) => {
                let acc = partial.entry(port).or_default();
                for b in ev.bytes {
                    acc.push(b);
                    if b != 0 {
                        continue;
                    }
                    let Ok(Frame::Response { from, .. }) = decode_frame(acc) else {
                        panic!("board port {port} sent {acc:02x?}")
                    };
                    acc.clear();
                    frames += 1;
                    let allowed = match &current {
                        Some(Frame::Request {
                            to: Address::Board(a),
                            msg,
                        }) => *a == from && !matches!(msg, Request::Sync(_)) && replied.is_empty(),
                        Some(Frame::Request {
                            to: Address::Broadcast,
                            msg: Request::Sync(s),
                        }) => {
                            (from as usize) <= s.duties.len()
                                && !replied.contains(&from)
                                && (from == 1 || replied.last() == Some(&(from - 1)))
                        }
                        _ => unknown_to == Some(from) && replied.is_empty(),
                    };
                    assert!(
                        allowed,
                        "board {from} transmitted outside its slot or unaddressed: after {current:?}, \
                         replies so far {replied:?}"
                    );
                    replied.push(from);
                }
            }
        }
    }
    assert!(frames > 100, "only {frames} board frames in the log");
}
