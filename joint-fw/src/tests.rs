//! Board-level tests: a board on a simulated joint, driven with real wire frames.

mod brake;
mod faults;
mod reply_delay;
mod unconfigured;
mod unsupported;
mod watchdog_feed;

use heapless::Vec;
use protocol::legacy;
use protocol::v2::{
    decode_frame, encode_frame, Address, Config, Faults, Frame, NackReason, Request, ResetCause,
    Response, Sync, SyncState,
};

use crate::board::{legacy_pwm_to_duty, BoardInfo};
use crate::hw::Brake;
use crate::sim::{MotorParams, SimJoint};
use crate::tx::Release;
use crate::{Board, Settings};

const INFO: BoardInfo = BoardInfo {
    board_id: 0xC0FFEE,
    reset_cause: ResetCause::Unknown,
};

/// A v2 board as at power-up: [`Faults::UNCONFIGURED`] latched.
fn fresh_board(addr: u8) -> Board<SimJoint> {
    Board::new(
        SimJoint::new(MotorParams::default(), 12_345),
        Settings::v2(addr),
        INFO,
        0,
    )
}

/// A v2 board a host has configured (default [`Config`]) at time 0, as every host does first.
fn board(addr: u8) -> Board<SimJoint> {
    let mut b = fresh_board(addr);
    let r = reply(
        &mut b,
        Address::Board(addr),
        Request::Configure(Config::default()),
        0,
    );
    assert_eq!(
        r,
        Some(Response::Ack {
            faults: Faults::NONE
        })
    );
    b
}

fn wire(to: Address, msg: Request) -> protocol::v2::WireFrame {
    encode_frame(&Frame::Request { to, msg }).unwrap()
}

fn send(b: &mut Board<SimJoint>, bytes: &[u8], now: u64) {
    for &x in bytes {
        b.on_rx_byte(x, now);
    }
}

/// Everything the board transmits by `now` plus its reply delay (all bytes it releases then):
/// the reply to a request that ended at `now`.
fn drain(b: &mut Board<SimJoint>, now: u64) -> std::vec::Vec<u8> {
    let at = now + b.reply_delay_us();
    let mut out = std::vec::Vec::new();
    while let Some(x) = b.poll_tx(at) {
        out.push(x);
    }
    out
}

fn reply(b: &mut Board<SimJoint>, to: Address, msg: Request, now: u64) -> Option<Response> {
    send(b, &wire(to, msg), now);
    let bytes = drain(b, now);
    if bytes.is_empty() {
        return None;
    }
    match decode_frame(&bytes).expect("board sent a malformed frame") {
        Frame::Response { from, msg } => {
            assert_eq!(from, b.settings().address);
            Some(msg)
        }
        f => panic!("board sent a request {f:?}"),
    }
}

fn sync(duties: &[i16]) -> Request {
    Request::Sync(Sync {
        duties: Vec::from_slice(duties).unwrap(),
    })
}

/// Runs ticks at 1 kHz from `from` for `ms` milliseconds; returns the end time.
fn run(b: &mut Board<SimJoint>, from: u64, ms: u64) -> u64 {
    let mut t = from;
    for _ in 0..ms {
        t += 1000;
        b.tick(t);
    }
    t
}

#[test]
fn identify_answers_with_address_and_uptime() {
    let mut b = board(3);
    let r = reply(&mut b, Address::Board(3), Request::Identify, 2_500_000).unwrap();
    let Response::Identity(id) = r else {
        panic!("{r:?}")
    };
    assert_eq!(id.address, 3);
    assert_eq!(id.protocol, 2);
    assert_eq!(id.board_id, 0xC0FFEE);
    assert_eq!(id.uptime_ms, 2500);
}

#[test]
fn never_answers_other_addresses_or_broadcasts() {
    let mut b = board(3);
    for to in [Address::Board(2), Address::Board(4), Address::Broadcast] {
        for msg in [Request::Identify, Request::GetState, Request::ClearFaults] {
            assert_eq!(reply(&mut b, to, msg, 1000), None);
        }
    }
    // A broadcast is still carried out: emergency stop latches without a reply.
    assert_eq!(
        reply(&mut b, Address::Broadcast, Request::EmergencyStop, 2000),
        None
    );
    assert!(b.faults().contains(Faults::ESTOP));
}

#[test]
fn set_duty_moves_the_joint_and_the_state_reports_it() {
    let mut b = board(1);
    let r = reply(&mut b, Address::Board(1), Request::SetDuty { duty: 600 }, 0);
    assert_eq!(
        r,
        Some(Response::Ack {
            faults: Faults::NONE
        })
    );
    let mut t = 0;
    for _ in 0..5 {
        t = run(&mut b, t, 50);
        reply(&mut b, Address::Board(1), Request::SetDuty { duty: 600 }, t);
    }
    let Some(Response::State(s)) = reply(&mut b, Address::Board(1), Request::GetState, t) else {
        panic!()
    };
    assert!(s.position > 5_000, "{s:?}");
    assert!(s.velocity > 10_000, "{s:?}");
    assert_eq!(s.duty, 600);
    // Position is the simulated rotor's count, exactly.
    assert_eq!(s.position as i64, b.hardware().counts());
}

#[test]
fn watchdog_stops_within_period_plus_one_tick_and_latches() {
    let mut b = board(2);
    reply(&mut b, Address::Board(2), Request::SetDuty { duty: 800 }, 0);
    // Ticks at 1 kHz; the last command was at t = 0 and the period is 100 ms.
    let mut t = 0;
    let mut stopped_at = None;
    for _ in 0..300 {
        t += 1000;
        b.tick(t);
        if stopped_at.is_none() && b.hardware().duty() == 0 {
            stopped_at = Some(t);
        }
    }
    let s = stopped_at.expect("watchdog never stopped the joint");
    assert!((100_000..=101_000).contains(&s), "stopped at {s} µs");
    assert!(b.faults().contains(Faults::WATCHDOG));
    assert_eq!(b.errors().watchdog_trips, 1);
    // Latched: a new duty is refused until ClearFaults.
    let r = reply(&mut b, Address::Board(2), Request::SetDuty { duty: 500 }, t);
    assert_eq!(
        r,
        Some(Response::Nack {
            reason: NackReason::FaultLatched,
            faults: Faults::WATCHDOG
        })
    );
    t = run(&mut b, t, 50);
    assert_eq!(b.hardware().duty(), 0);
    reply(&mut b, Address::Board(2), Request::ClearFaults, t);
    assert_eq!(b.faults(), Faults::NONE);
    // The stale command does not resume by itself.
    t = run(&mut b, t, 5);
    assert_eq!(b.hardware().duty(), 0);
    reply(&mut b, Address::Board(2), Request::SetDuty { duty: 500 }, t);
    assert_eq!(b.hardware().duty(), 500);
}

#[test]
fn watchdog_period_is_configurable_and_fed_by_sync() {
    let mut b = board(2);
    let cfg = Config {
        watchdog_ms: 20,
        ..Config::default()
    };
    reply(&mut b, Address::Board(2), Request::Configure(cfg), 0);
    let mut t = 0;
    for _ in 0..50 {
        send(&mut b, &wire(Address::Broadcast, sync(&[0, 300])), t);
        drain(&mut b, t + 10_000);
        t = run(&mut b, t, 10);
    }
    assert_eq!(b.faults().0 & Faults::LATCHED.0, 0);
    assert_eq!(b.hardware().duty(), 300);
    // A sync that does not name board 2 does not feed it.
    for _ in 0..3 {
        send(&mut b, &wire(Address::Broadcast, sync(&[0])), t);
        t = run(&mut b, t, 10);
    }
    assert!(b.faults().contains(Faults::WATCHDOG));
    assert_eq!(b.hardware().duty(), 0);
}

#[test]
fn duty_limit_clamps_and_reports() {
    let mut b = board(1);
    let cfg = Config {
        duty_limit: 250,
        ..Config::default()
    };
    assert_eq!(
        reply(&mut b, Address::Board(1), Request::Configure(cfg), 0),
        Some(Response::Ack {
            faults: Faults::NONE
        })
    );
    let r = reply(
        &mut b,
        Address::Board(1),
        Request::SetDuty { duty: -900 },
        0,
    );
    assert_eq!(
        r,
        Some(Response::Ack {
            faults: Faults::DUTY_CLAMPED
        })
    );
    assert_eq!(b.hardware().duty(), -250);
    assert_eq!(b.applied_duty(), -250);
}

#[test]
fn invalid_config_is_refused_whole() {
    let mut b = board(1);
    let bad = Config {
        watchdog_ms: 0,
        duty_limit: 10,
        ..Config::default()
    };
    let r = reply(&mut b, Address::Board(1), Request::Configure(bad), 0);
    assert!(matches!(
        r,
        Some(Response::Nack {
            reason: NackReason::InvalidConfig,
            ..
        })
    ));
    assert_eq!(*b.config(), Config::default());
}

#[test]
fn soft_limits_never_drive_further_in_but_allow_backing_out() {
    let mut b = board(1);
    let cfg = Config {
        position_min: -2_000,
        position_max: 3_000,
        limits_enabled: true,
        watchdog_ms: 10_000,
        ..Config::default()
    };
    reply(&mut b, Address::Board(1), Request::Configure(cfg), 0);
    reply(&mut b, Address::Board(1), Request::SetDuty { duty: 700 }, 0);
    let mut t = 0;
    let mut max_seen = i32::MIN;
    for _ in 0..1500 {
        t += 1000;
        b.tick(t);
        max_seen = max_seen.max(b.position());
        if b.position() >= 3_000 {
            assert!(b.hardware().duty() <= 0, "drove past the upper limit");
        }
    }
    assert!(b.faults().contains(Faults::AT_MAX_LIMIT));
    // It coasts a little past the limit (inertia), and stays there without drive.
    assert!((3_000..6_000).contains(&max_seen), "{max_seen}");
    let parked = b.position();
    t = run(&mut b, t, 200);
    assert_eq!(b.position(), parked);
    // Driving back out works.
    reply(
        &mut b,
        Address::Board(1),
        Request::SetDuty { duty: -700 },
        t,
    );
    assert_eq!(b.hardware().duty(), -700);
    for _ in 0..2000 {
        t += 1000;
        b.tick(t);
        if b.position() <= -2_000 {
            assert!(b.hardware().duty() >= 0, "drove past the lower limit");
        }
    }
    assert!(b.faults().contains(Faults::AT_MIN_LIMIT));
}

#[test]
fn invert_flips_duty_and_encoder_but_keeps_position_continuous() {
    let mut b = board(1);
    reply(
        &mut b,
        Address::Board(1),
        Request::SetPosition { counts: 1234 },
        0,
    );
    let cfg = Config {
        invert: true,
        watchdog_ms: 10_000,
        ..Config::default()
    };
    reply(&mut b, Address::Board(1), Request::Configure(cfg), 0);
    assert_eq!(b.position(), 1234);
    reply(&mut b, Address::Board(1), Request::SetDuty { duty: 600 }, 0);
    assert_eq!(b.hardware().duty(), -600);
    run(&mut b, 0, 300);
    assert!(b.position() > 1234 + 1000, "{}", b.position());
    assert!(b.hardware().counts() < -1000);
}

#[test]
fn emergency_stop_stops_at_once_and_latches() {
    let mut b = board(4);
    reply(&mut b, Address::Board(4), Request::SetDuty { duty: 900 }, 0);
    run(&mut b, 0, 20);
    send(
        &mut b,
        &wire(Address::Broadcast, Request::EmergencyStop),
        20_000,
    );
    // At once: before the next tick.
    assert_eq!(b.hardware().duty(), 0);
    assert!(drain(&mut b, 20_000).is_empty());
    let r = reply(
        &mut b,
        Address::Board(4),
        Request::SetDuty { duty: 100 },
        21_000,
    );
    assert!(matches!(r, Some(Response::Nack { .. })));
    assert_eq!(
        reply(&mut b, Address::Board(4), Request::ClearFaults, 21_000),
        Some(Response::Ack {
            faults: Faults::NONE
        })
    );
}

#[test]
fn set_position_presets_the_32_bit_count() {
    let mut b = board(1);
    reply(
        &mut b,
        Address::Board(1),
        Request::SetPosition { counts: -70_000 },
        0,
    );
    assert_eq!(b.position(), -70_000);
    reply(
        &mut b,
        Address::Board(1),
        Request::SetDuty { duty: -1000 },
        0,
    );
    let mut t = 0;
    for _ in 0..20 {
        t = run(&mut b, t, 50);
        reply(
            &mut b,
            Address::Board(1),
            Request::SetDuty { duty: -1000 },
            t,
        );
    }
    // About 1.7 wraps of the 16-bit counter per second at full speed; exact count kept.
    assert_eq!(b.position() as i64, -70_000 + b.hardware().counts());
    assert!(b.hardware().counts() < -65_536);
}

#[test]
fn malformed_frames_are_counted_and_never_answered() {
    let mut b = board(1);
    let crc16 = |b: &[u8]| crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740).checksum(b);
    let framed = |body: &[u8]| {
        let mut out = std::vec![0u8; body.len() + 3];
        let n = cobs::encode(body, &mut out);
        out.truncate(n);
        out.push(0);
        out
    };
    let with_crc = |b: &[u8]| {
        let mut v = b.to_vec();
        v.extend_from_slice(&crc16(b).to_le_bytes());
        v
    };
    let good = with_crc(&[0x41, 0x01]); // board 1: GetState
    let mut bad_crc = good.clone();
    bad_crc[1] ^= 0x04;
    let crc = framed(&bad_crc);
    // Too short: header and tag without a CRC.
    let trunc = framed(&[0x41, 0x01]);
    // COBS: a code byte promising more bytes than arrive before the end marker.
    let cobs = [0x09, 0x41, 0x01, 0];
    // Version: a header of protocol 1.
    let version = framed(&with_crc(&[0x21, 0x01]));
    // A known tag (SetDuty) whose varint is cut short. (An unknown tag is answered: see
    // `unsupported`.)
    let tag = framed(&with_crc(&[0x41, 0x02, 0x80]));
    // Too long: 100 non-zero bytes.
    let long = [0x55u8; 100];

    let mut t = 0;
    for bad in [
        &crc[..],
        &trunc[..],
        &cobs[..],
        &version[..],
        &tag[..],
        &long[..],
        &[0][..],
    ] {
        send(&mut b, bad, t);
        t += 1000;
        assert!(drain(&mut b, t).is_empty(), "answered {bad:02x?}");
    }
    let e = *b.errors();
    assert_eq!(
        (e.crc, e.length, e.cobs, e.header, e.message),
        (1, 2, 1, 1, 1),
        "{e:?}"
    );
    // The next good frame is answered.
    let Some(Response::State(s)) = reply(&mut b, Address::Board(1), Request::GetState, t) else {
        panic!("no reply after garbage")
    };
    assert_eq!(s.errors.dropped(), 6);
}

/// Six boards on one simulated wire: every byte a board sends is heard by the others.
struct Bus {
    boards: std::vec::Vec<Board<SimJoint>>,
}

impl Bus {
    fn new(n: u8) -> Self {
        Bus {
            boards: (1..=n).map(board).collect(),
        }
    }
    /// Host sends `bytes` at `t0`; then runs the wire in 1 µs steps with `byte_us` per byte,
    /// returning (time, sender, byte) of every board byte until `t_end`.
    fn exchange(
        &mut self,
        bytes: &[u8],
        t0: u64,
        byte_us: u64,
        t_end: u64,
        skip: Option<u8>,
    ) -> std::vec::Vec<(u64, u8, u8)> {
        for b in &mut self.boards {
            send(b, bytes, t0);
        }
        let mut out = std::vec::Vec::new();
        let mut t = t0;
        let mut busy_until = t0;
        while t < t_end {
            if t >= busy_until {
                let mut talkers = std::vec::Vec::new();
                for (i, b) in self.boards.iter_mut().enumerate() {
                    let addr = b.settings().address;
                    if Some(addr) == skip {
                        // A dead board: whatever it would say never reaches the wire.
                        while b.poll_tx(t).is_some() {}
                        continue;
                    }
                    if let Some(x) = b.poll_tx(t) {
                        talkers.push((i, x));
                    }
                }
                assert!(talkers.len() <= 1, "collision at {t} µs: {talkers:?}");
                if let Some(&(i, x)) = talkers.first() {
                    let from = self.boards[i].settings().address;
                    out.push((t, from, x));
                    busy_until = t + byte_us;
                    // The byte is heard when its stop bit ends.
                    for (j, b) in self.boards.iter_mut().enumerate() {
                        if j != i {
                            b.on_rx_byte(x, t + byte_us);
                        }
                    }
                }
            }
            t += 1;
        }
        out
    }
}

fn frames_by_sender(bytes: &[(u64, u8, u8)]) -> std::vec::Vec<(u8, u64, u64, Response)> {
    let mut out = std::vec::Vec::new();
    let mut cur: std::vec::Vec<u8> = std::vec::Vec::new();
    let mut start = 0;
    for &(t, from, x) in bytes {
        if cur.is_empty() {
            start = t;
        }
        cur.push(x);
        if x == 0 {
            let Frame::Response { from: f, msg } = decode_frame(&cur).unwrap() else {
                panic!()
            };
            assert_eq!(f, from);
            out.push((from, start, t, msg));
            cur.clear();
        }
    }
    assert!(cur.is_empty(), "unterminated reply");
    out
}

#[test]
fn sync_replies_chain_in_address_order_without_collisions() {
    let mut bus = Bus::new(6);
    let req = wire(Address::Broadcast, sync(&[100, -100, 0, 1000, -1000, 5]));
    // 1 Mbaud: 10 µs per byte.
    let bytes = bus.exchange(&req, 1000, 10, 3000, None);
    let frames = frames_by_sender(&bytes);
    let order: std::vec::Vec<u8> = frames.iter().map(|f| f.0).collect();
    assert_eq!(order, [1, 2, 3, 4, 5, 6]);
    // Chained: each reply starts one reply delay (a character time, 10 µs) after the previous
    // one ended (its last byte, sent at w[0].2, is heard 10 µs later).
    for w in frames.windows(2) {
        assert_eq!(w[1].1, w[0].2 + 10 + 10, "gap between slots");
    }
    let total: usize = req.len() + bytes.len();
    assert!(total <= 84, "sync cycle is {total} bytes");
    for (i, b) in bus.boards.iter().enumerate() {
        assert_eq!(b.hardware().duty(), [100, -100, 0, 1000, -1000, 5][i]);
    }
}

#[test]
fn a_missing_board_costs_one_slot_not_a_collision() {
    let mut bus = Bus::new(6);
    let slot = bus.boards[0].slot_us();
    assert_eq!(slot, 120 + 10 + 20); // 12 bytes at 1 Mbaud + reply delay + 20 µs
    let req = wire(Address::Broadcast, sync(&[1, 2, 3, 4, 5, 6]));
    let bytes = bus.exchange(&req, 1000, 10, 5000, Some(3));
    let frames = frames_by_sender(&bytes);
    let order: std::vec::Vec<u8> = frames.iter().map(|f| f.0).collect();
    assert_eq!(order, [1, 2, 4, 5, 6]);
    // Board 4 waited for its time slot: its reply delay and 3 slots after the request.
    let b4 = frames.iter().find(|f| f.0 == 4).unwrap();
    assert_eq!(b4.1, 1000 + 10 + 3 * slot);
    // Nobody ever talks before the slot of the board before it has ended.
    assert!(frames.windows(2).all(|w| w[1].1 > w[0].2));
}

#[test]
fn board_in_slot_i_waits_for_its_deadline_when_it_hears_nothing() {
    let mut b = board(5);
    let cfg = Config {
        sync_slot_us: 500,
        ..Config::default()
    };
    reply(&mut b, Address::Board(5), Request::Configure(cfg), 0);
    send(&mut b, &wire(Address::Broadcast, sync(&[0; 6])), 10_000);
    // The request ended at 10 ms; one character time (10 µs) of reply delay, then 4 slots.
    assert_eq!(
        b.tx_release(),
        Release::AfterBoard {
            prev: 4,
            deadline_us: 12_010
        }
    );
    assert_eq!(b.poll_tx(12_009), None);
    assert!(b.poll_tx(12_010).is_some());
}

#[test]
fn a_new_request_cancels_a_pending_slot_reply() {
    let mut b = board(6);
    send(&mut b, &wire(Address::Broadcast, sync(&[0; 6])), 0);
    assert!(b.tx_ready_at().is_some());
    send(&mut b, &wire(Address::Board(2), Request::GetState), 50);
    assert_eq!(b.tx_ready_at(), None);
    assert!(drain(&mut b, 10_000).is_empty());
}

#[test]
fn sync_not_naming_the_board_gets_no_reply() {
    let mut b = board(6);
    send(&mut b, &wire(Address::Broadcast, sync(&[0; 5])), 0);
    assert!(drain(&mut b, 1_000_000).is_empty());
    assert_eq!(b.hardware().duty(), 0);
}

// ----- legacy mode ---------------------------------------------------------------------

fn legacy_board(link: u8, shared: bool) -> Board<SimJoint> {
    Board::new(
        SimJoint::new(MotorParams::default(), 999),
        Settings::legacy(link, shared),
        INFO,
        0,
    )
}

#[test]
fn legacy_encoder_starts_at_0x8000_and_reads_in_two_halves() {
    let mut b = legacy_board(3, false);
    let [hi, lo] = legacy::encode_read_encoder(3);
    send(&mut b, &[hi], 0);
    assert_eq!(drain(&mut b, 0), [0x80]);
    send(&mut b, &[lo], 0);
    assert_eq!(drain(&mut b, 0), [0x00]);
    // Preset and read back.
    send(&mut b, &legacy::encode_preset(3, 0x1234), 0);
    send(&mut b, &[hi], 0);
    assert_eq!(drain(&mut b, 0), [0x12]);
    send(&mut b, &[lo], 0);
    assert_eq!(drain(&mut b, 0), [0x34]);
}

#[test]
fn legacy_pwm_drives_and_data_bytes_that_look_like_commands_are_skipped() {
    let mut b = legacy_board(6, false);
    // PWM link 2 value 400: hi = 0x64 looks like "link 6, op 4" and must not be answered.
    send(&mut b, &legacy::encode_pwm(2, 400), 0);
    assert!(drain(&mut b, 0).is_empty());
    send(&mut b, &legacy::encode_pwm(6, -500), 0);
    assert_eq!(b.hardware().duty(), legacy_pwm_to_duty(-500));
    assert_eq!(b.hardware().duty(), -625);
    // 900 (the host's clamp) saturates at 100 % like the PIC's 800-count period.
    send(&mut b, &legacy::encode_pwm(6, 900), 0);
    assert_eq!(b.hardware().duty(), 1000);
    let t = run(&mut b, 0, 90);
    let [hi, lo] = legacy::encode_read_encoder(6);
    send(&mut b, &[hi], t);
    let h = drain(&mut b, t);
    send(&mut b, &[lo], t);
    let l = drain(&mut b, t);
    let v = u16::from_be_bytes([h[0], l[0]]);
    assert_eq!(v, (0x8000i64 + b.hardware().counts()) as u16);
    assert!(v > 0x8000 + 1000);
    // ADC: the top 8 of 12 bits.
    send(&mut b, &[legacy::encode_read_adc(6)], t);
    let a = drain(&mut b, t);
    assert_eq!(a.len(), 1);
}

#[test]
fn legacy_shared_pair_skips_every_reply_including_its_own() {
    let mut b3 = legacy_board(3, true);
    let mut b4 = legacy_board(4, true);
    // Board 3 answers a read; the reply byte (0x80) reaches board 4 and is skipped, and board
    // 3's own reply is accounted for although it does not hear it.
    let [hi, _] = legacy::encode_read_encoder(3);
    send(&mut b3, &[hi], 0);
    send(&mut b4, &[hi], 0);
    let r = drain(&mut b3, 0);
    assert_eq!(r, [0x80]);
    send(&mut b4, &r, 0);
    // Next: a read of board 4 (0x40), answered by 4 and not by 3.
    let [hi4, _] = legacy::encode_read_encoder(4);
    send(&mut b3, &[hi4], 1);
    send(&mut b4, &[hi4], 1);
    assert!(drain(&mut b3, 1).is_empty());
    assert_eq!(drain(&mut b4, 1), [0x80]);
}

#[test]
fn legacy_watchdog_stops_without_latching() {
    let mut b = legacy_board(1, false);
    send(&mut b, &legacy::encode_pwm(1, 400), 0);
    assert_eq!(b.hardware().duty(), 500);
    let t = run(&mut b, 0, 150);
    assert_eq!(b.hardware().duty(), 0);
    assert_eq!(b.errors().watchdog_trips, 1);
    send(&mut b, &legacy::encode_pwm(1, 400), t);
    assert_eq!(b.hardware().duty(), 500);
}

#[test]
fn legacy_resyncs_after_a_gap_mid_transaction() {
    let mut b = legacy_board(1, false);
    // A PWM command loses its last byte; 5 ms later a read arrives and is answered.
    let pwm = legacy::encode_pwm(1, 100);
    send(&mut b, &pwm[..2], 0);
    send(&mut b, &[legacy::encode_read_adc(1)], 5_000);
    assert_eq!(drain(&mut b, 5_000).len(), 1);
}

#[test]
fn legacy_shared_pair_waits_the_set_gap_for_a_slow_reply() {
    // Under QEMU (gap 200 ms) another board's reply may come 10 ms after the read. The board
    // must still skip it: taken for a command, the reply 0x21 ("link 2, op 1") would put the
    // parser out of step and a later data byte 0x64 would be answered as "link 6, op 4".
    let mut b6 = legacy_board(6, true);
    b6.set_rx_resync_gap_us(200_000);
    send(&mut b6, &[legacy::encode_read_adc(1)], 0);
    send(&mut b6, &[0x21], 10_000);
    send(&mut b6, &legacy::encode_pwm(2, 400), 10_100);
    assert!(drain(&mut b6, 10_200).is_empty());
    // And the board is in step: its own read is answered.
    send(&mut b6, &[legacy::encode_read_adc(6)], 10_300);
    assert_eq!(drain(&mut b6, 10_300).len(), 1);
}

#[test]
fn a_truncated_frame_is_dropped_after_a_pause_and_the_next_frame_answered() {
    let mut b = board(2);
    let good = wire(Address::Board(2), Request::Identify);
    send(&mut b, &good[..good.len() - 3], 0); // cut short, no end marker
    assert!(drain(&mut b, 1_000).is_empty());
    // 10 ms later a whole frame arrives without a leading 0x00 and is answered.
    send(&mut b, &good, 10_000);
    let bytes = drain(&mut b, 10_000);
    assert!(matches!(
        decode_frame(&bytes),
        Ok(Frame::Response {
            from: 2,
            msg: Response::Identity(_)
        })
    ));
    assert_eq!(b.errors().length, 1);
}
