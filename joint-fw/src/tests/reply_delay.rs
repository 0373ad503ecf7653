//! The RS-485 reply delay: a board never starts to talk sooner than its reply delay after the
//! request (or the previous board's sync reply) ended.

use super::*;

/// The first time at or after `from` at which the board releases a byte.
fn first_byte_at(b: &mut Board<SimJoint>, from: u64) -> u64 {
    (from..from + 100_000)
        .find(|&t| b.poll_tx(t).is_some())
        .expect("no reply")
}

fn on_baud(addr: u8, baud: u32) -> Board<SimJoint> {
    let mut b = Board::new(
        SimJoint::new(MotorParams::default(), 0),
        Settings {
            baud,
            ..Settings::v2(addr)
        },
        INFO,
        0,
    );
    send(
        &mut b,
        &wire(Address::Board(addr), Request::Configure(Config::default())),
        0,
    );
    drain(&mut b, 0);
    b
}

#[test]
fn the_default_is_one_character_time_at_the_baud_rate() {
    for (baud, char_us) in [(115_200, 87), (1_000_000, 10), (3_000_000, 4)] {
        let mut b = on_baud(1, baud);
        assert_eq!(b.reply_delay_us(), char_us, "{baud} baud");
        send(&mut b, &wire(Address::Board(1), Request::GetState), 5_000);
        assert_eq!(first_byte_at(&mut b, 5_000), 5_000 + char_us, "{baud} baud");
    }
}

#[test]
fn a_configured_delay_holds_every_kind_of_reply_and_never_goes_below_a_character() {
    let mut b = board(1);
    let cfg = Config {
        reply_delay_us: 300,
        ..Config::default()
    };
    send(&mut b, &wire(Address::Board(1), Request::Configure(cfg)), 0);
    assert_eq!(
        first_byte_at(&mut b, 0),
        300,
        "the Ack of the Configure itself"
    );
    drain(&mut b, 1_000);
    for (t, req) in [
        (10_000, wire(Address::Board(1), Request::Identify)),
        (
            20_000,
            wire(Address::Board(1), Request::SetDuty { duty: 10 }),
        ),
        (30_000, wire(Address::Broadcast, sync(&[0]))),
    ] {
        send(&mut b, &req, t);
        assert_eq!(first_byte_at(&mut b, t), t + 300);
        drain(&mut b, t + 1000);
    }
    let short = Config {
        reply_delay_us: 3,
        ..Config::default()
    };
    reply(&mut b, Address::Board(1), Request::Configure(short), 40_000);
    assert_eq!(b.reply_delay_us(), 10, "one character at 1 Mbaud at least");
}

#[test]
fn chained_sync_replies_leave_the_delay_after_each_other_and_never_collide() {
    let mut bus = Bus::new(6);
    let cfg = Config {
        reply_delay_us: 50,
        ..Config::default()
    };
    for b in &mut bus.boards {
        let a = b.settings().address;
        reply(b, Address::Board(a), Request::Configure(cfg), 0);
    }
    let slot = bus.boards[0].slot_us();
    assert_eq!(slot, 120 + 50 + 20);
    for skip in [None, Some(3)] {
        let req = wire(Address::Broadcast, sync(&[1, 2, 3, 4, 5, 6]));
        let bytes = bus.exchange(&req, 10_000, 10, 14_000, skip);
        let frames = frames_by_sender(&bytes);
        assert_eq!(frames.len(), if skip.is_some() { 5 } else { 6 });
        // The request ended at 10 ms: nobody talks before 10.05 ms.
        assert!(frames[0].1 >= 10_050, "{}", frames[0].1);
        for w in frames.windows(2) {
            // w[0].2 is when its last byte went out; it ends 10 µs later.
            assert!(
                w[1].1 >= w[0].2 + 10 + 50,
                "{skip:?}: {} after {}",
                w[1].1,
                w[0].2
            );
        }
    }
}
