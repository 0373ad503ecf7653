//! The RS-485 reply delay through the firmware's transmit path, on two QEMU boards: with a
//! 30 ms reply delay configured, no reply byte leaves a board sooner than that after the
//! request's last byte (addressed requests) or after the previous board's sync reply
//! (chained sync replies). The delay is far above QEMU's latencies, so an early start of the
//! UART (a transmit path that ignored the core's release time) shows.
//!
//! The times are the hub's. A board hears the host, and the board before it, only through the
//! hub, after the hub has stamped those bytes, so a late stamp can only make a measured gap
//! longer than the board's own. One release does not wait for the board before: a chained
//! reply also goes at its slot's deadline (`reply delay + slot x sync_slot_us` after the
//! request) when the board before is still silent, as it is when that board's emulator has
//! been starved of the CPU. Such a reply may start sooner than the delay after a late reply of
//! the board before, and is right to: it is checked against its deadline instead, measured
//! from the host's own stamp of the request, which is earlier than any board hears it.

use std::time::{Duration, Instant};

use joint_fw::Settings;
use protocol::v2::{Config, Request, Response};
use system_tests::hub::Source;
use system_tests::qemu::QemuBus;
use system_tests::v2_host::Host;

const DELAY_US: u16 = 30_000;

#[test]
fn no_reply_byte_before_the_reply_delay() {
    let _turn = system_tests::one_at_a_time();
    let settings: Vec<Settings> = (1..=2).map(Settings::v2).collect();
    let bus = QemuBus::start(&settings).expect("start two QEMU boards");
    let mut host = Host::new(&bus.hub);
    host.wait_ready(2);
    let cfg = Config {
        watchdog_ms: 5000,
        sync_slot_us: 65_000,
        reply_delay_us: DELAY_US,
        ..Config::default()
    };
    for a in 1..=2 {
        let r = host.ask(a, Request::Configure(cfg));
        assert!(matches!(r, Response::Ack { .. }), "board {a}: {r:?}");
    }
    host.settle(Duration::from_millis(200));
    let t_checks = Instant::now();
    for _ in 0..10 {
        for a in 1..=2 {
            host.state(a);
        }
        assert_eq!(host.sync(&[0, 0]).len(), 2, "a sync reply is missing");
        std::thread::sleep(Duration::from_millis(5));
    }

    // Replay the wire: gaps from the end of a host frame (or a board frame, for the next
    // board's chained reply) to the first byte of the next board frame.
    let delay = Duration::from_micros(DELAY_US as u64);
    let slot = Duration::from_micros(cfg.sync_slot_us as u64);
    let mut last_end: Option<(Source, Instant)> = None;
    let mut request_end: Option<Instant> = None;
    let mut in_frame = [false; 2];
    let (mut addressed, mut chained, mut at_deadline) = (Vec::new(), Vec::new(), 0);
    for ev in bus.hub.log().into_iter().filter(|e| e.at >= t_checks) {
        match ev.from {
            Source::Host => {
                last_end = ev.bytes.last().map(|_| (Source::Host, ev.at));
                request_end = Some(ev.at);
            }
            Source::Board(p) => {
                if !in_frame[p] {
                    if let Some((src, end)) = last_end {
                        let gap = ev.at - end;
                        match src {
                            Source::Host => addressed.push(gap),
                            Source::Board(_) => {
                                // board port p answers in sync slot p (addresses 1, 2)
                                let deadline = delay + slot * p as u32;
                                let since_request = request_end.map(|r| ev.at - r);
                                if gap < delay && since_request.is_some_and(|s| s >= deadline) {
                                    at_deadline += 1;
                                } else {
                                    chained.push(gap);
                                }
                            }
                        }
                    }
                }
                in_frame[p] = ev.bytes.last() != Some(&0);
                if !in_frame[p] {
                    last_end = Some((Source::Board(p), ev.at));
                }
            }
        }
    }
    eprintln!(
        "reply delay {DELAY_US} µs: shortest gap after a request {:?}, after a board's reply {:?} \
         ({at_deadline} more chained replies went at their slot's deadline)",
        addressed.iter().min(),
        chained.iter().min()
    );
    assert!(
        addressed.len() >= 30,
        "only {} replies seen",
        addressed.len()
    );
    assert!(
        chained.len() + at_deadline >= 10,
        "only {} chained replies seen",
        chained.len() + at_deadline
    );
    assert!(
        chained.len() >= 5,
        "only {} of {} chained replies waited for the board before (the others went at their \
         slot's deadline): too few to check the delay",
        chained.len(),
        chained.len() + at_deadline
    );
    for g in addressed.iter().chain(&chained) {
        assert!(
            *g >= delay,
            "a reply started {g:?} after the frame before it"
        );
    }
}
