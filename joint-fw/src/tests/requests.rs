//! Each request's effect on one board: identify, duty, the watchdog, limits, inversion, the
//! emergency stop, presets, and malformed frames.

use super::*;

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
