//! The legacy client against simulated PIC boards on the mock bus.

use std::time::Duration;

use vservo::bus::mock::MockBus;
use vservo::bus::{BusError, LegacyClient, Transport};

#[test]
fn reads_unwrap_and_pwm_moves_the_joint_in_the_commanded_direction() {
    let bus = MockBus::legacy(6, 115_200);
    let mut c = LegacyClient::new(bus.port());
    let r0 = c.read_encoder(3).unwrap();
    assert_eq!(r0.raw, 0x8000);
    assert_eq!(r0.position, 0);
    c.write_pwm(3, -500).unwrap();
    c.write_pwm(5, 400).unwrap();
    let t = c.transport().now() + Duration::from_millis(200);
    c.transport_mut().wait_until(t);
    let r3 = c.read_encoder(3).unwrap();
    let r5 = c.read_encoder(5).unwrap();
    assert!(r3.position < -100, "{r3:?}");
    assert!(r5.position > 100, "{r5:?}");
    assert_eq!(bus.joint(3).unwrap().lock().joint.duty(), -625); // 500/800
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
        let r = c.read_encoder(1).unwrap();
        assert!(r.position >= last);
        if r.raw < last_raw {
            wraps += 1;
        }
        last_raw = r.raw;
        last = r.position;
    }
    let truth = bus.joint(1).unwrap().lock().joint.position().floor() as i64;
    assert!(wraps >= 2, "only {wraps} wraps in {last} counts");
    assert!((last - truth).abs() <= 2000, "{last} vs {truth}");
}

#[test]
fn a_silent_board_times_out_within_one_timeout_and_the_others_keep_running() {
    let bus = MockBus::legacy(6, 115_200);
    bus.set_silent(4, true);
    let mut c = LegacyClient::new(bus.port());
    let links: Vec<(u8, i32)> = (1..=6).map(|l| (l, 100)).collect();
    let cycle = c.cycle(&links).unwrap();
    for (link, r) in &cycle.readings {
        match (link, r) {
            (4, Err(BusError::Timeout { link: 4, port, .. })) => assert_eq!(port, "mock"),
            (4, other) => panic!("link 4: {other:?}"),
            (_, r) => assert!(r.is_ok(), "link {link}: {r:?}"),
        }
    }
    // Recovery set link 4's PWM to 0.
    assert_eq!(bus.joint(4).unwrap().lock().applied, vec![0]);
    // One timeout (plus the recovery's quiet time) over a healthy cycle, not more.
    let healthy = {
        bus.set_silent(4, false);
        c.cycle(&links).unwrap().duration
    };
    assert!(cycle.duration < healthy + 3 * c.read_timeout(), "{:?} vs {healthy:?}", cycle.duration);
    assert_eq!(c.stats().resyncs, 1);
}
