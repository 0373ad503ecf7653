//! The v2 client against the firmware's board core on the mock bus.

use std::collections::HashSet;
use std::time::Duration;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vservo_bus::mock::{FwBoard, JointHandle, LineFaults, MockBus, MockProtocol, SimBoard};
use vservo_bus::{BusError, Transport, V2Client};

fn settle<T: Transport>(c: &mut V2Client<T>, ms: u64) {
    let t = c.transport().now() + Duration::from_millis(ms);
    c.transport_mut().wait_until(t);
}

/// What every host does first: configure each board (default configuration), which clears the
/// unconfigured latch a board starts with and lets it drive.
fn configure_all<T: Transport>(c: &mut V2Client<T>, n: u8) {
    for a in 1..=n {
        c.configure(a, protocol::v2::Config::default()).unwrap();
    }
}

#[test]
fn scan_identifies_every_board_and_sync_moves_each_joint_its_way() {
    let bus = MockBus::v2(6, 1_000_000);
    let mut c = V2Client::new(bus.port());
    let ids = c.scan(15).unwrap();
    assert_eq!(
        ids.iter().map(|i| i.address).collect::<Vec<_>>(),
        vec![1, 2, 3, 4, 5, 6]
    );
    assert!(ids.iter().all(|i| i.protocol == 2));
    // Nine empty addresses, each asked three times (two retries).
    assert_eq!(c.stats().timeouts, 27);
    configure_all(&mut c, 6);
    let duties = [400, -400, 300, -300, 1000, 0];
    let mut last = None;
    for _ in 0..200 {
        let r = c.sync(&duties).unwrap();
        assert!(r.complete(), "{r:?}");
        last = Some(r);
        settle(&mut c, 1);
    }
    let last = last.unwrap();
    for (i, &d) in duties.iter().enumerate() {
        let p = last.replies[i].unwrap().position;
        match d.signum() {
            1 => assert!(p > 50, "joint {}: {p}", i + 1),
            -1 => assert!(p < -50, "joint {}: {p}", i + 1),
            _ => assert!(p.abs() < 5, "joint {}: {p}", i + 1),
        }
        assert_eq!(bus.joint(i as u8 + 1).unwrap().duty(), d);
    }
    let s = c.state(5).unwrap();
    assert_eq!(s.duty, 1000);
    assert!(s.velocity > 0);
    assert_eq!(c.stats().timeouts, 27);
    assert_eq!(c.stats().collisions, 0);
}

/// At a bit-error rate of 1e-3 (about 1 % of bytes hit), the CRC keeps every corrupted
/// command from being executed: every duty a board ever applied is one the host sent it.
/// A cycle moves about 70 bytes, so about half the cycles lose a frame (0.99^70); each
/// board still gets about 80 % of its commands through and the loop never stops.
#[test]
fn bit_errors_never_execute_a_corrupted_command_and_the_loop_goes_on() {
    let bus = MockBus::v2(6, 1_000_000).with_seed(7);
    let mut c = V2Client::new(bus.port());
    configure_all(&mut c, 6);
    bus.set_line_faults(LineFaults {
        bit_error_rate: 1e-3,
        drop_rate: 0.0,
    });
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut sent: Vec<HashSet<i16>> = vec![HashSet::from([0]); 6];
    let cycles = 3000;
    let mut complete = 0;
    for _ in 0..cycles {
        let duties: Vec<i16> = (0..6).map(|_| rng.random_range(-1000..=1000)).collect();
        for (s, &d) in sent.iter_mut().zip(&duties) {
            s.insert(d);
        }
        let r = c.sync(&duties).unwrap();
        complete += r.complete() as u32;
    }
    let counters = bus.counters();
    assert!(counters.corrupted > 100, "{counters:?}");
    for a in 1..=6u8 {
        let applied = bus.joint(a).unwrap().lock().applied.clone();
        assert!(
            applied.len() > cycles * 6 / 10,
            "board {a} applied {}",
            applied.len()
        );
        for d in applied {
            assert!(
                sent[a as usize - 1].contains(&d),
                "board {a} applied {d}, never sent"
            );
        }
    }
    let s = c.stats();
    assert_eq!(s.cycles, cycles as u64);
    assert!(
        complete > cycles as u32 * 4 / 10,
        "{complete} complete cycles"
    );
    assert!(complete < cycles as u32, "the errors must show");
    assert!(s.crc_errors + s.framing_errors + s.timeouts > 50, "{s}");
    // The boards counted what they dropped too.
    let st = c.state(1);
    if let Ok(st) = st {
        assert!(st.errors.dropped() > 0, "{:?}", st.errors);
    }
}

#[test]
fn a_silent_board_costs_one_slot_and_is_reported_in_that_cycle() {
    let bus = MockBus::v2(6, 1_000_000);
    let mut c = V2Client::new(bus.port());
    configure_all(&mut c, 6);
    let duties = [100; 6];
    let healthy = c.sync(&duties).unwrap();
    assert!(healthy.complete());
    bus.set_silent(3, true);
    let r = c.sync(&duties).unwrap();
    assert_eq!(r.missing(), vec![3]);
    assert!(r.replies[3..].iter().all(Option::is_some));
    let slot = c.timing().sync_slot();
    // Board 4 answers at its slot deadline (3 slots after the request) instead of right
    // after board 3: the cycle is never longer than one with every slot full.
    let request = vservo_bus::timing::wire_time(healthy.request_bytes, 1_000_000);
    let full = request + slot * 6;
    assert!(r.duration > healthy.duration);
    assert!(r.duration <= full, "{:?} vs {full:?}", r.duration);
    assert_eq!(c.stats().timeouts, 1);
    // Its own requests time out with an error naming port and board.
    let e = c.state(3).unwrap_err();
    assert!(matches!(e, BusError::Timeout { link: 3, .. }), "{e}");
    assert!(e.to_string().contains("port mock: link 3"), "{e}");
}

#[test]
fn a_late_board_talking_over_the_next_slot_is_a_collision() {
    let bus = MockBus::v2(6, 1_000_000);
    let mut c = V2Client::new(bus.port());
    configure_all(&mut c, 6);
    // Late by more than its slot's spare time (a slot is 150 µs at 1 Mbaud and a zero-duty
    // reply takes about 90 of it with the reply delay): board 3's deadline cuts into it.
    bus.set_reply_delay(2, Duration::from_micros(170));
    let mut collisions = 0;
    for _ in 0..20 {
        collisions += c.sync(&[0; 6]).unwrap().collisions;
    }
    assert!(bus.counters().collisions > 0);
    assert!(collisions > 0, "{}", c.stats());
}

#[test]
fn two_boards_on_one_address_collide_and_the_error_names_the_address() {
    let boards: Vec<Box<dyn SimBoard>> = [1u8, 2, 2]
        .iter()
        .map(|&a| {
            let s = joint_fw::Settings {
                baud: 1_000_000,
                ..joint_fw::Settings::v2(a)
            };
            Box::new(FwBoard::new(s, JointHandle::default(), 0)) as _
        })
        .collect();
    let bus = MockBus::new(MockProtocol::V2, 1_000_000, boards, 1);
    let mut c = V2Client::new(bus.port());
    assert!(c.identify(1).is_ok());
    let e = c.identify(2).unwrap_err();
    assert!(matches!(e, BusError::Garbled { link: 2, .. }), "{e}");
    assert!(e.to_string().contains("link 2"), "{e}");
    assert!(c.stats().collisions > 0, "{}", c.stats());
    let r = c.sync(&[0, 0]).unwrap();
    assert!(r.collisions > 0 || r.replies[1].is_none(), "{r:?}");
}

/// If the host stops talking (crash, Ctrl-C, cable), the board's watchdog stops the joint
/// within its period plus one tick and latches the fault until it is cleared.
#[test]
fn watchdog_stops_the_joints_when_the_host_goes_silent() {
    let bus = MockBus::v2(2, 1_000_000);
    let mut c = V2Client::new(bus.port());
    c.arm_watchdog(1, 20).unwrap();
    c.arm_watchdog(2, 20).unwrap();
    c.sync(&[800, -800]).unwrap();
    settle(&mut c, 10);
    assert_eq!(bus.joint(1).unwrap().duty(), 800);
    settle(&mut c, 12);
    assert_eq!(bus.joint(1).unwrap().duty(), 0);
    assert_eq!(bus.joint(2).unwrap().duty(), 0);
    let r = c.sync(&[800, -800]).unwrap();
    assert!(r.replies[0]
        .unwrap()
        .faults
        .contains(protocol::v2::Faults::WATCHDOG));
    assert_eq!(bus.joint(1).unwrap().duty(), 0, "latched until cleared");
    c.clear_faults(1).unwrap();
    c.sync(&[800, -800]).unwrap();
    settle(&mut c, 1);
    assert_eq!(bus.joint(1).unwrap().duty(), 800);
}

#[test]
fn emergency_stop_stops_every_joint() {
    let bus = MockBus::v2(6, 1_000_000);
    let mut c = V2Client::new(bus.port());
    configure_all(&mut c, 6);
    c.sync(&[500; 6]).unwrap();
    c.estop().unwrap();
    settle(&mut c, 1);
    for a in 1..=6 {
        assert_eq!(bus.joint(a).unwrap().duty(), 0);
        assert!(c
            .state(a)
            .unwrap()
            .faults
            .contains(protocol::v2::Faults::ESTOP));
    }
    assert!(c.set_duty(1, 100).is_err(), "refused while latched");
}

/// A board that answers every frame it hears with bytes that are not a frame.
struct Babbler(JointHandle, Option<u64>);
impl SimBoard for Babbler {
    fn address(&self) -> u8 {
        1
    }
    fn on_byte(&mut self, t: u64, b: u8, _fe: bool) {
        if b == 0 {
            self.1 = Some(t + 10_000);
        }
    }
    fn next_wake(&self) -> Option<u64> {
        self.1
    }
    fn run_until(&mut self, t: u64, tx: &mut Vec<u8>) {
        if self.1.is_some_and(|w| w <= t) {
            self.1 = None;
            tx.extend_from_slice(&[0x55, 0xAA, 0x13, 0x77, 0x00]);
        }
    }
    fn joint(&self) -> &JointHandle {
        &self.0
    }
    fn reset(&mut self, _t: u64, _cause: protocol::v2::ResetCause) {
        self.1 = None;
    }
}

#[test]
fn a_board_answering_garbage_is_a_clear_error_naming_port_and_link() {
    let bus = MockBus::new(
        MockProtocol::V2,
        115_200,
        vec![Box::new(Babbler(JointHandle::default(), None))],
        1,
    );
    let mut c = V2Client::new(bus.port());
    let e = c.identify(1).unwrap_err();
    assert!(matches!(e, BusError::Garbled { link: 1, .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("port mock: link 1: garbled reply to Identify"),
        "{msg}"
    );
    assert_eq!(c.stats().retries, 2, "bounded retries of a read");
    // Scanning stops at the garbage instead of reporting an empty bus.
    assert!(c.scan(3).is_err());
}

#[test]
fn lost_bytes_cost_replies_not_the_loop() {
    let bus = MockBus::v2(6, 3_000_000).with_seed(5);
    let mut c = V2Client::new(bus.port());
    configure_all(&mut c, 6);
    bus.set_line_faults(LineFaults {
        bit_error_rate: 0.0,
        drop_rate: 0.01,
    });
    let mut missing = 0;
    for _ in 0..1000 {
        missing += c.sync(&[100; 6]).unwrap().missing().len();
    }
    assert!(missing > 100, "{missing}");
    assert_eq!(c.stats().timeouts, missing as u64);
    assert_eq!(c.stats().cycles, 1000);
    for a in 1..=6 {
        assert_eq!(bus.joint(a).unwrap().duty(), 100);
    }
}

/// `--port mock` (the paced mock) keeps the boards on the wall clock: a sync takes its wire
/// time even after the host was busy elsewhere, and a host that stalls past the watchdog
/// period finds its boards stopped, as real boards would be.
#[test]
fn the_paced_mock_keeps_the_boards_on_the_wall_clock() {
    use std::time::Instant;
    let bus = MockBus::v2(6, 1_000_000);
    let mut c = V2Client::new(bus.paced_port());
    for a in 1..=6 {
        c.arm_watchdog(a, 50).unwrap();
    }
    c.sync(&[300; 6]).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let t0 = Instant::now();
    c.sync(&[300; 6]).unwrap();
    // six requests and replies at 1 Mbaud: about 0.8 ms on the wire
    let took = t0.elapsed();
    assert!(took >= Duration::from_micros(500), "sync took {took:?}");
    let st = c.state(1).unwrap();
    assert_eq!(st.duty, 300);
    assert!(!st.faults.contains(protocol::v2::Faults::WATCHDOG));
    std::thread::sleep(Duration::from_millis(120));
    let st = c.state(1).unwrap();
    assert!(st.faults.contains(protocol::v2::Faults::WATCHDOG), "{st:?}");
    assert_eq!(st.duty, 0);
    assert_eq!(bus.joint(6).unwrap().duty(), 0);
}

/// The mock bus shows each board's brake output: released only while that board drives its
/// joint, engaged again when the duty goes to 0 and when the watchdog stops it.
#[test]
fn the_brake_output_follows_the_drive_on_the_mock_bus() {
    let bus = MockBus::v2(2, 1_000_000);
    let mut c = V2Client::new(bus.port());
    configure_all(&mut c, 2);
    let mut cfg = c.config(1).unwrap();
    cfg.brake = true;
    cfg.watchdog_ms = 20;
    c.configure(1, cfg).unwrap();
    let (j1, j2) = (bus.joint(1).unwrap(), bus.joint(2).unwrap());
    assert!(!j1.brake_released(), "braked at power-up");
    c.sync(&[500, 500]).unwrap();
    assert!(j1.brake_released());
    assert!(!j2.brake_released(), "board 2 has no brake configured");
    c.sync(&[0, 500]).unwrap();
    assert!(!j1.brake_released());
    c.sync(&[-500, 500]).unwrap();
    assert!(j1.brake_released());
    settle(&mut c, 30);
    assert_eq!(j1.duty(), 0);
    assert!(!j1.brake_released(), "the watchdog engages the brake");
}

/// Only motion commands feed a board's watchdog: a monitor that keeps reading the state of a
/// joint whose host went quiet does not keep its last duty alive.
#[test]
fn reading_the_state_does_not_keep_a_stale_duty_alive() {
    let bus = MockBus::v2(1, 1_000_000);
    let mut c = V2Client::new(bus.port());
    configure_all(&mut c, 1);
    c.sync(&[600]).unwrap();
    let t0 = c.transport().now();
    let mut stopped = None;
    while stopped.is_none() && c.transport().now() - t0 < Duration::from_millis(400) {
        settle(&mut c, 33);
        let s = c.state(1).unwrap();
        if s.duty == 0 {
            assert!(s.faults.contains(protocol::v2::Faults::WATCHDOG), "{s:?}");
            stopped = Some(c.transport().now() - t0);
        }
    }
    let stopped = stopped.expect("GetState every 33 ms kept the duty alive");
    assert!(stopped <= Duration::from_millis(135), "{stopped:?}");
    assert_eq!(bus.joint(1).unwrap().duty(), 0);
}

/// A board whose firmware predates `GetConfig`: it answers it with `Nack(Unsupported)`, as the
/// board core answers any request tag it does not know.
struct OldFirmware {
    joint: JointHandle,
    decoder: protocol::v2::Decoder,
    reply_at: Option<(u64, protocol::v2::Response)>,
}
impl SimBoard for OldFirmware {
    fn address(&self) -> u8 {
        1
    }
    fn on_byte(&mut self, t: u64, b: u8, _fe: bool) {
        use protocol::v2::{Address, Faults, Frame, NackReason, Request, Response};
        if let Some(Ok(Frame::Request {
            to: Address::Board(1),
            msg,
        })) = self.decoder.feed(b)
        {
            let r = match msg {
                Request::GetConfig => Response::Nack {
                    reason: NackReason::Unsupported,
                    faults: Faults::NONE,
                },
                _ => Response::Ack {
                    faults: Faults::NONE,
                },
            };
            self.reply_at = Some((t + 10_000, r));
        }
    }
    fn next_wake(&self) -> Option<u64> {
        self.reply_at.as_ref().map(|r| r.0)
    }
    fn run_until(&mut self, t: u64, tx: &mut Vec<u8>) {
        if self.reply_at.as_ref().is_some_and(|r| r.0 <= t) {
            let (_, msg) = self.reply_at.take().unwrap();
            let f = protocol::v2::Frame::Response { from: 1, msg };
            tx.extend_from_slice(&protocol::v2::encode_frame(&f).unwrap());
        }
    }
    fn joint(&self) -> &JointHandle {
        &self.joint
    }
    fn reset(&mut self, _t: u64, _cause: protocol::v2::ResetCause) {
        self.decoder.reset();
        self.reply_at = None;
    }
}

#[test]
fn an_unsupported_request_is_a_clear_error_not_a_timeout() {
    let old = OldFirmware {
        joint: JointHandle::default(),
        decoder: protocol::v2::Decoder::new(),
        reply_at: None,
    };
    let bus = MockBus::new(MockProtocol::V2, 1_000_000, vec![Box::new(old)], 1);
    let mut c = V2Client::new(bus.port());
    let e = c.config(1).unwrap_err();
    assert!(matches!(e, BusError::Unsupported { link: 1, .. }), "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("board 1 does not support request GetConfig: protocol version mismatch?"),
        "{msg}"
    );
    let s = c.stats();
    assert_eq!((s.timeouts, s.retries, s.refused), (0, 0, 1), "{s}");
    // What it does know still works.
    assert!(c.set_duty(1, 0).is_ok());
}

/// A board reset on the mock bus comes back as at power-up: it reports the unconfigured latch
/// in its next sync reply and its reset cause, drives nothing until configured again, and its
/// brake is engaged.
#[test]
fn a_reset_board_reports_it_and_drives_nothing_until_configured() {
    use protocol::v2::{Faults, ResetCause};
    let bus = MockBus::v2(3, 1_000_000);
    let mut c = V2Client::new(bus.port());
    configure_all(&mut c, 3);
    for _ in 0..20 {
        let r = c.sync(&[300, 300, 300]).unwrap();
        assert!(r.replies.iter().all(|s| s.unwrap().faults == Faults::NONE));
        settle(&mut c, 1);
    }
    settle(&mut c, 50);
    bus.reset_with_cause(2, ResetCause::Watchdog);
    let r = c.sync(&[300, 300, 300]).unwrap();
    let faults: Vec<Faults> = r.replies.iter().map(|s| s.unwrap().faults).collect();
    assert_eq!(faults, [Faults::NONE, Faults::UNCONFIGURED, Faults::NONE]);
    assert_eq!(bus.joint(2).unwrap().duty(), 0);
    assert_eq!(bus.joint(1).unwrap().duty(), 300);
    let id = c.identify(2).unwrap();
    assert_eq!(id.reset_cause, ResetCause::Watchdog);
    assert!(
        id.uptime_ms < 5,
        "uptime counts from the reset: {}",
        id.uptime_ms
    );
    assert!(c.set_duty(2, 300).is_err(), "refused until configured");
    c.clear_faults(2).unwrap();
    assert!(
        c.set_duty(2, 300).is_err(),
        "ClearFaults does not clear the latch"
    );
    c.configure(2, protocol::v2::Config::default()).unwrap();
    c.set_duty(2, 300).unwrap();
    assert_eq!(bus.joint(2).unwrap().duty(), 300);
}

/// Boards configured with a long reply delay (a slow RS-485 adapter) answer that much later;
/// a client told the delay allows for it in every deadline, one that is not times out.
#[test]
fn a_client_told_the_reply_delay_waits_for_it() {
    let bus = MockBus::v2(3, 1_000_000);
    // Told first: the Ack of the Configure already comes after the new delay.
    let mut c = V2Client::new(bus.port()).with_reply_delay(1000);
    let cfg = protocol::v2::Config {
        reply_delay_us: 1000,
        ..protocol::v2::Config::default()
    };
    for a in 1..=3 {
        c.configure(a, cfg).unwrap();
    }
    assert_eq!(
        c.timing().sync_slot_with(Duration::from_micros(1000)),
        Duration::from_micros(1140)
    );
    let t0 = c.transport().now();
    c.state(2).unwrap();
    assert!(c.transport().now() - t0 > Duration::from_micros(1000));
    let r = c.sync(&[0, 0, 0]).unwrap();
    assert!(r.complete(), "{r:?}");
    // Three replies, each one delay after the one before.
    assert!(r.duration > Duration::from_micros(3000), "{:?}", r.duration);
    assert_eq!(c.stats().timeouts, 0, "{}", c.stats());
    let mut naive = V2Client::new(bus.port());
    assert!(matches!(naive.state(2), Err(BusError::Timeout { .. })));
}

/// A port whose sends are handed over late (a host preempted between reading the clock and
/// writing, a paced mock port running its boards up to the wall clock first): the reply's
/// deadline counts from the hand-over, so the late send costs no timeout.
#[test]
fn a_request_handed_over_late_still_gets_its_reply() {
    struct LateSend<T>(T);
    impl<T: Transport> Transport for LateSend<T> {
        fn port(&self) -> &str {
            self.0.port()
        }
        fn baud(&self) -> u32 {
            self.0.baud()
        }
        fn latency(&self) -> Duration {
            self.0.latency()
        }
        fn now(&self) -> Duration {
            self.0.now()
        }
        fn send(&mut self, bytes: &[u8]) -> vservo_bus::BusResult<()> {
            // far longer than any reply's deadline at 1 Mbaud
            std::thread::sleep(Duration::from_millis(3));
            self.0.send(bytes)
        }
        fn recv(&mut self, buf: &mut [u8], deadline: Duration) -> vservo_bus::BusResult<usize> {
            self.0.recv(buf, deadline)
        }
        fn wait_until(&mut self, t: Duration) {
            self.0.wait_until(t)
        }
        fn discard_input(&mut self) -> vservo_bus::BusResult<()> {
            self.0.discard_input()
        }
        fn take_line_errors(&mut self) -> u64 {
            self.0.take_line_errors()
        }
    }
    let bus = MockBus::v2(2, 1_000_000);
    let mut c = V2Client::new(LateSend(bus.paced_port()));
    for a in 1..=2 {
        let cfg = c.config(a).unwrap();
        c.configure(a, cfg).unwrap();
    }
    let r = c.sync(&[200, 200]).unwrap();
    assert!(r.replies.iter().all(Option::is_some), "{r:?}");
    assert_eq!(c.stats().timeouts, 0);
    assert_eq!(c.stats().retries, 0);
}
