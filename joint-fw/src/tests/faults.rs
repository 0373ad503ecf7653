//! Over-current and gate-driver faults: each stops the joint within one tick, latches, engages
//! the brake, refuses duties while latched, and is cleared only by ClearFaults.

use super::*;

/// Board 1 configured with an over-current trip at `amps` (the simulated sense amplifier's
/// scale) and its brake fitted.
fn board_tripping_at(amps: f32) -> Board<SimJoint> {
    let mut b = fresh_board(1);
    let trip = (amps * MotorParams::default().adc_per_amp) as u16;
    let cfg = Config {
        adc_trip: trip,
        brake: true,
        ..Config::default()
    };
    assert_eq!(
        reply(&mut b, Address::Board(1), Request::Configure(cfg), 0),
        Some(Response::Ack {
            faults: Faults::NONE
        })
    );
    b
}

fn set_duty(b: &mut Board<SimJoint>, duty: i16, t: u64) -> Option<Response> {
    reply(b, Address::Board(1), Request::SetDuty { duty }, t)
}

/// Ticks at 1 kHz from `t` until the joint's applied duty is 0 (at most `ms` ticks); the time.
fn ticks_until_stopped(b: &mut Board<SimJoint>, mut t: u64, ms: u64) -> Option<u64> {
    for _ in 0..ms {
        t += 1000;
        b.tick(t);
        if b.hardware().duty() == 0 {
            return Some(t);
        }
    }
    None
}

#[test]
fn over_current_stops_the_joint_latches_and_brakes() {
    // Full duty from rest draws the stall current (tens of amps) before the back-EMF builds:
    // a 5 A trip must stop it at the first tick that samples it.
    let mut b = board_tripping_at(5.0);
    set_duty(&mut b, 1000, 0);
    let stopped = ticks_until_stopped(&mut b, 0, 50).expect("over-current never stopped it");
    assert!(stopped <= 2_000, "stopped at {stopped} µs");
    assert!(b.faults().contains(Faults::OVERCURRENT), "{:?}", b.faults());
    assert!(!b.brake_released());
    // Latched: a new duty is refused and the joint stays still, however long it waits.
    assert!(matches!(
        set_duty(&mut b, 300, stopped),
        Some(Response::Nack {
            reason: NackReason::FaultLatched,
            ..
        })
    ));
    let t = run(&mut b, stopped, 200);
    assert_eq!(b.hardware().duty(), 0);
    assert!(b.faults().contains(Faults::OVERCURRENT));
    // Only the operator's ClearFaults clears it; then the joint drives again.
    reply(&mut b, Address::Board(1), Request::ClearFaults, t);
    assert!(!b.faults().contains(Faults::OVERCURRENT));
    set_duty(&mut b, 100, t);
    b.tick(t + 1000);
    assert_eq!(b.hardware().duty(), 100);
}

#[test]
fn without_a_trip_configured_the_stall_current_does_not_latch() {
    let mut b = board_tripping_at(0.0);
    set_duty(&mut b, 1000, 0);
    b.tick(1000);
    assert_eq!(b.hardware().duty(), 1000);
    assert!(!b.faults().contains(Faults::OVERCURRENT));
}

#[test]
fn a_driver_fault_stops_the_joint_and_stays_latched_after_the_line_clears() {
    let mut b = board_tripping_at(0.0);
    set_duty(&mut b, 600, 0);
    let t = run(&mut b, 0, 10);
    assert_eq!(b.hardware().duty(), 600);
    assert!(b.brake_released());
    b.hardware_mut().driver_fault = true;
    let stopped = ticks_until_stopped(&mut b, t, 5).expect("a driver fault never stopped it");
    assert_eq!(stopped, t + 1000, "within one tick");
    assert!(b.faults().contains(Faults::DRIVER));
    assert!(!b.brake_released());
    // The fault line clears (the driver cooled down): the latch stays until ClearFaults.
    b.hardware_mut().driver_fault = false;
    let t = run(&mut b, stopped, 100);
    assert!(b.faults().contains(Faults::DRIVER));
    assert_eq!(b.hardware().duty(), 0);
    reply(&mut b, Address::Board(1), Request::ClearFaults, t);
    assert!(!b.faults().contains(Faults::DRIVER));
}
