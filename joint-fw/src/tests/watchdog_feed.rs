//! Only motion commands feed the watchdog; ClearFaults, which zeroes the duty, restarts an
//! armed one's period but never arms it; reads, scans and configuration do nothing to it.

use super::*;

/// Ticks at 1 kHz from `from` to `until`, sending `poll` every `every_us`; returns the time
/// the bridge first went to duty 0, if it did.
fn poll_until(
    b: &mut Board<SimJoint>,
    from: u64,
    until: u64,
    every_us: u64,
    poll: &Request,
) -> Option<u64> {
    let mut stopped = None;
    let mut t = from;
    let mut next_poll = from + every_us;
    while t < until {
        t += 1000;
        if t >= next_poll {
            let addr = b.settings().address;
            reply(b, Address::Board(addr), poll.clone(), t);
            next_poll += every_us;
        }
        b.tick(t);
        if stopped.is_none() && b.hardware().duty() == 0 {
            stopped = Some(t);
        }
    }
    stopped
}

#[test]
fn a_monitor_polling_get_state_cannot_keep_a_stale_duty_alive() {
    let mut b = board(1);
    reply(&mut b, Address::Board(1), Request::SetDuty { duty: 500 }, 0);
    assert_eq!(b.hardware().duty(), 500);
    let stopped = poll_until(&mut b, 0, 300_000, 33_000, &Request::GetState)
        .expect("GetState every 33 ms kept the duty alive");
    assert!(
        (100_000..=101_000).contains(&stopped),
        "stopped at {stopped} µs"
    );
    assert!(b.faults().contains(Faults::WATCHDOG));
    assert_eq!(b.errors().watchdog_trips, 1);
}

#[test]
fn identify_get_config_and_configure_do_not_feed_it() {
    let cfg = Config::default();
    for poll in [
        Request::Identify,
        Request::GetConfig,
        Request::Configure(cfg),
    ] {
        let mut b = board(2);
        reply(
            &mut b,
            Address::Board(2),
            Request::SetDuty { duty: -400 },
            0,
        );
        let stopped = poll_until(&mut b, 0, 300_000, 20_000, &poll);
        let s = stopped.unwrap_or_else(|| panic!("{poll:?} fed the watchdog"));
        assert!(
            (100_000..=101_000).contains(&s),
            "{poll:?}: stopped at {s} µs"
        );
    }
}

#[test]
fn clear_faults_zeroes_the_duty_and_restarts_the_period_without_disarming() {
    let mut b = board(2);
    reply(
        &mut b,
        Address::Board(2),
        Request::SetDuty { duty: -400 },
        0,
    );
    let mut t = run(&mut b, 0, 50);
    reply(&mut b, Address::Board(2), Request::ClearFaults, t);
    assert_eq!(b.hardware().duty(), 0, "no stale duty survives it");
    t = run(&mut b, t, 99);
    assert_eq!(b.faults(), Faults::NONE);
    run(&mut b, t, 2);
    // Armed from the ClearFaults at 50 ms: it trips at 150 ms.
    assert!(b.faults().contains(Faults::WATCHDOG));
    assert_eq!(b.errors().watchdog_trips, 1);
}

/// An operator clearing a board whose watchdog tripped (or one never armed) does not arm it:
/// the board stays clear until something drives it.
#[test]
fn clear_faults_does_not_arm_a_tripped_or_unarmed_watchdog() {
    let mut b = board(2);
    reply(&mut b, Address::Board(2), Request::SetDuty { duty: 300 }, 0);
    let t = run(&mut b, 0, 120);
    assert!(b.faults().contains(Faults::WATCHDOG));
    reply(&mut b, Address::Board(2), Request::ClearFaults, t);
    run(&mut b, t, 500);
    assert_eq!(b.faults(), Faults::NONE, "the cleared board latched again");
    assert_eq!(b.errors().watchdog_trips, 1);
    // A board nothing ever drove: likewise.
    let mut b = board(3);
    reply(&mut b, Address::Board(3), Request::ClearFaults, 0);
    run(&mut b, 0, 500);
    assert_eq!(b.errors().watchdog_trips, 0);
    // It is still armed by the next motion command.
    let mut b = board(4);
    reply(&mut b, Address::Board(4), Request::ClearFaults, 0);
    reply(
        &mut b,
        Address::Board(4),
        Request::SetDuty { duty: 200 },
        1000,
    );
    run(&mut b, 1000, 150);
    assert!(b.faults().contains(Faults::WATCHDOG));
}

#[test]
fn motion_commands_feed_it() {
    for cmd in [
        Request::SetDuty { duty: 300 },
        Request::SetPosition { counts: 0 },
    ] {
        let mut b = board(3);
        reply(&mut b, Address::Board(3), Request::SetDuty { duty: 300 }, 0);
        assert_eq!(
            poll_until(&mut b, 0, 500_000, 50_000, &cmd),
            None,
            "{cmd:?}"
        );
        assert!(!b.faults().latched());
    }
}

#[test]
fn a_scan_does_not_arm_it() {
    let mut b = board(4);
    let mut t = 0;
    for _ in 0..5 {
        reply(&mut b, Address::Board(4), Request::Identify, t);
        t = run(&mut b, t, 100);
    }
    assert_eq!(b.errors().watchdog_trips, 0);
    assert_eq!(b.faults(), Faults::NONE);
}

#[test]
fn legacy_reads_do_not_feed_it() {
    let mut b = legacy_board(1, false);
    send(&mut b, &legacy::encode_pwm(1, 400), 0);
    let [hi, lo] = legacy::encode_read_encoder(1);
    let mut t = 0;
    let mut stopped = None;
    for ms in 1..=300u64 {
        t = ms * 1000;
        if ms % 30 == 0 {
            send(&mut b, &[hi], t);
            drain(&mut b, t);
            send(&mut b, &[lo], t);
            drain(&mut b, t);
        }
        b.tick(t);
        if stopped.is_none() && b.hardware().duty() == 0 {
            stopped = Some(t);
        }
    }
    assert_eq!(stopped, Some(100_000), "ended at {t}");
}
