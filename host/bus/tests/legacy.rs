//! The legacy client against simulated PIC boards on the mock bus.

use std::time::Duration;

use vservo_bus::mock::MockBus;
use vservo_bus::{BusError, LegacyClient, Transport};

/// Lets `ms` of virtual time pass without traffic.
fn settle<T: Transport>(c: &mut LegacyClient<T>, ms: u64) {
    let t = c.transport().now() + Duration::from_millis(ms);
    c.transport_mut().wait_until(t);
}

#[test]
fn reads_unwrap_and_pwm_moves_the_joint_in_the_commanded_direction() {
    let bus = MockBus::legacy(6, 115_200);
    let mut c = LegacyClient::new(bus.port());
    let r0 = c.read_encoder(3).unwrap();
    assert_eq!(r0.raw, 0x8000);
    assert_eq!(r0.position, 0);
    c.write_pwm(3, -500).unwrap();
    c.write_pwm(5, 400).unwrap();
    // Less than the board core's 100 ms watchdog (it stops a joint nobody talks to).
    settle(&mut c, 60);
    let r3 = c.read_encoder(3).unwrap();
    let r5 = c.read_encoder(5).unwrap();
    assert!(r3.position < -100, "{r3:?}");
    assert!(r5.position > 100, "{r5:?}");
    assert_eq!(bus.joint(3).unwrap().duty(), -625); // 500 of 800 counts
    assert_eq!(c.stats().timeouts, 0);
}

#[test]
fn position_stays_continuous_across_16_bit_wraps() {
    let bus = MockBus::legacy(1, 115_200);
    let mut c = LegacyClient::new(bus.port());
    c.read_encoder(1).unwrap();
    c.write_pwm(1, 900).unwrap();
    let mut last = 0;
    let mut wraps = 0;
    let mut last_raw = 0x8000u16;
    for _ in 0..800 {
        let t = c.transport().now() + Duration::from_millis(10);
        c.transport_mut().wait_until(t);
        // Refreshed as a host's cycle does: reads alone do not feed the board's watchdog.
        c.write_pwm(1, 900).unwrap();
        let r = c.read_encoder(1).unwrap();
        assert!(r.position >= last);
        if r.raw < last_raw {
            wraps += 1;
        }
        last_raw = r.raw;
        last = r.position;
    }
    let truth = bus.joint(1).unwrap().counts();
    assert!(wraps >= 2, "only {wraps} wraps in {last} counts");
    assert!((last - truth).abs() <= 2000, "{last} vs {truth}");
    assert!(last > 0x10000);
}

fn silent_board_is_reported_within_one_timeout_and_stopped(bus: MockBus) {
    let mut c = LegacyClient::new(bus.port());
    let links: Vec<(u8, i32)> = (1..=6).map(|l| (l, 300)).collect();
    let healthy = c.cycle(&links).unwrap();
    assert!(healthy.readings.iter().all(|(_, r)| r.is_ok()));
    assert_eq!(bus.joint(4).unwrap().duty(), 375);
    bus.set_silent(4, true);
    let cycle = c.cycle(&links).unwrap();
    for (link, r) in &cycle.readings {
        match (link, r) {
            (4, Err(BusError::Timeout { link: 4, port, .. })) => assert_eq!(port, "mock"),
            (4, other) => panic!("link 4: {other:?}"),
            (_, r) => assert!(r.is_ok(), "link {link}: {r:?}"),
        }
    }
    // Recovery stopped the silent board (it still hears the host); the others drive on.
    assert_eq!(bus.joint(4).unwrap().duty(), 0);
    assert_eq!(bus.joint(5).unwrap().duty(), 375);
    // One timeout plus the recovery's quiet time over a healthy cycle, no more.
    let budget = healthy.duration + 3 * c.read_timeout();
    assert!(
        cycle.duration < budget,
        "{:?} vs {budget:?}",
        cycle.duration
    );
    assert_eq!(c.stats().resyncs, 1);
    assert_eq!(c.stats().timeouts, 1);
    // The board answers again once it talks again.
    bus.set_silent(4, false);
    let again = c.cycle(&links).unwrap();
    assert!(again.readings.iter().all(|(_, r)| r.is_ok()));
}

#[test]
fn a_silent_board_core_in_legacy_mode_is_reported_and_stopped() {
    silent_board_is_reported_within_one_timeout_and_stopped(MockBus::legacy(6, 115_200));
}

#[test]
fn a_silent_original_pic_board_is_reported_and_stopped() {
    silent_board_is_reported_within_one_timeout_and_stopped(MockBus::pic(6, 115_200));
}

/// A PIC that lost a byte takes the next command for data: the host sees a timeout, stops
/// it and brings its parser back, and the next cycle reads it again.
#[test]
fn a_desynchronised_pic_is_recovered() {
    let bus = MockBus::pic(6, 115_200);
    let mut c = LegacyClient::new(bus.port());
    let links: Vec<(u8, i32)> = (1..=6).map(|l| (l, -200)).collect();
    c.cycle(&links).unwrap();
    // Half a PWM command for link 2 (as if its second data byte had been lost): every
    // parser now waits for one more data byte.
    c.transport_mut().send(&[0x22, 0x10]).unwrap();
    let cycle = c.cycle(&links).unwrap();
    assert!(cycle.readings[0].1.is_err(), "{:?}", cycle.readings[0]);
    assert!(
        cycle.readings[1..].iter().all(|(_, r)| r.is_ok()),
        "{:?}",
        cycle.readings
    );
    assert_eq!(c.stats().resyncs, 1);
    let next = c.cycle(&links).unwrap();
    assert!(
        next.readings.iter().all(|(_, r)| r.is_ok()),
        "{:?}",
        next.readings
    );
    assert_eq!(bus.joint(1).unwrap().duty(), -250);
}

#[test]
fn golden_bytes_reach_the_boards_and_adc_answers() {
    let bus = MockBus::pic(6, 115_200);
    let mut c = LegacyClient::new(bus.port());
    c.write_pwm(3, -500).unwrap();
    c.write_pwm(1, 1000).unwrap(); // clamped to 900: full duty
    settle(&mut c, 1);
    assert_eq!(bus.joint(3).unwrap().duty(), -625);
    assert_eq!(bus.joint(1).unwrap().duty(), 1000);
    c.preset_encoder(2, 0x1234).unwrap();
    assert_eq!(c.read_raw(2).unwrap(), 0x1234);
    c.zero(2).unwrap();
    assert_eq!(c.read_encoder(2).unwrap().position, 0);
    settle(&mut c, 5);
    assert!(c.read_adc(1).unwrap() > 0, "a driven motor draws current");
    assert!(c.read_adc(6).unwrap() < 2, "an idle one does not");
}

/// Lost bytes knock original PIC boards out of step (they have no timeout); the host's
/// recovery keeps the loop going, and every link reads again once the line is clean.
#[test]
fn lost_bytes_desynchronise_pics_and_the_loop_recovers() {
    let bus = MockBus::pic(6, 115_200).with_seed(11);
    bus.set_line_faults(vservo_bus::mock::LineFaults {
        bit_error_rate: 0.0,
        drop_rate: 0.003,
    });
    let mut c = LegacyClient::new(bus.port());
    let links: Vec<(u8, i32)> = (1..=6).map(|l| (l, 150)).collect();
    let (mut ok, mut failed) = (0, 0);
    for _ in 0..500 {
        for (_, r) in c.cycle(&links).unwrap().readings {
            if r.is_ok() {
                ok += 1
            } else {
                failed += 1
            }
        }
    }
    assert!(bus.counters().dropped > 50, "{:?}", bus.counters());
    assert!(failed > 0 && c.stats().resyncs == failed, "{}", c.stats());
    assert!(ok > 9 * (ok + failed) / 10, "{ok} ok, {failed} failed");
    bus.set_line_faults(Default::default());
    let clean = c.cycle(&links).unwrap();
    assert!(
        clean.readings.iter().all(|(_, r)| r.is_ok()),
        "{:?}",
        clean.readings
    );
}

#[test]
fn a_silent_board_core_on_a_shared_pair_is_reported_and_stopped() {
    silent_board_is_reported_within_one_timeout_and_stopped(MockBus::legacy_shared_pair(
        6, 115_200,
    ));
}

/// A stop reaches every link on either wiring, from a bus at rest and from one left
/// mid-command (half a PWM command on the wire).
#[test]
fn stop_stops_every_link_on_either_wiring() {
    let links: Vec<(u8, i32)> = (1..=6).map(|l| (l, 400)).collect();
    let all: Vec<u8> = (1..=6).collect();
    for half in [&[][..], &[0x32, 0x10][..]] {
        for (wiring, bus) in [
            ("reference", MockBus::legacy(6, 115_200)),
            ("shared pair", MockBus::legacy_shared_pair(6, 115_200)),
            ("PIC", MockBus::pic(6, 115_200)),
        ] {
            let mut c = LegacyClient::new(bus.port());
            c.cycle(&links).unwrap();
            assert_eq!(bus.joint(1).unwrap().duty(), 500);
            c.transport_mut().send(half).unwrap();
            c.stop(&all).unwrap();
            // 45 bytes at 115200 baud reach the boards in 3.9 ms
            settle(&mut c, 5);
            for l in 1..=6 {
                assert_eq!(
                    bus.joint(l).unwrap().duty(),
                    0,
                    "{wiring}: link {l} after {half:02x?}"
                );
            }
            // and the bus is in step: every link answers the next cycle
            let next = c.cycle(&links).unwrap();
            assert!(
                next.readings.iter().all(|(_, r)| r.is_ok()),
                "{wiring}: {:?}",
                next.readings
            );
        }
    }
}
