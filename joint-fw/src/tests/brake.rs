//! The brake output: released only while the board drives the joint, engaged on every stop.

use super::*;

fn braked_board(addr: u8) -> Board<SimJoint> {
    let mut b = board(addr);
    let cfg = Config {
        brake: true,
        ..Config::default()
    };
    assert!(matches!(
        reply(&mut b, Address::Board(addr), Request::Configure(cfg), 0),
        Some(Response::Ack { .. })
    ));
    b
}

/// The board's view and the pin's (the simulated hardware) always agree.
fn released(b: &Board<SimJoint>) -> bool {
    assert_eq!(b.brake_released(), b.hardware().brake_released());
    b.brake_released()
}

#[test]
fn power_up_engages_the_brake_even_if_the_coil_was_left_on() {
    let mut hw = SimJoint::new(MotorParams::default(), 0);
    hw.set_brake_released(true); // firmware that reset while driving
    let b = Board::new(hw, Settings::v2(1), INFO, 0);
    assert!(!released(&b));
}

#[test]
fn released_only_while_a_duty_is_applied() {
    let mut b = braked_board(1);
    assert!(!released(&b));
    reply(&mut b, Address::Board(1), Request::SetDuty { duty: 300 }, 0);
    assert!(released(&b));
    let t = run(&mut b, 0, 20);
    assert!(released(&b));
    reply(&mut b, Address::Board(1), Request::SetDuty { duty: 0 }, t);
    assert!(!released(&b));
    // A sync drives it too.
    send(&mut b, &wire(Address::Broadcast, sync(&[-200])), t);
    assert!(released(&b));
    send(&mut b, &wire(Address::Broadcast, sync(&[0])), t);
    assert!(!released(&b));
}

#[test]
fn the_watchdog_and_an_emergency_stop_engage_it() {
    let mut b = braked_board(2);
    reply(&mut b, Address::Board(2), Request::SetDuty { duty: 400 }, 0);
    assert!(released(&b));
    let t = run(&mut b, 0, 150);
    assert!(b.faults().contains(Faults::WATCHDOG));
    assert!(!released(&b));
    reply(&mut b, Address::Board(2), Request::ClearFaults, t);
    // ClearFaults zeroes the command: still braked until a new duty.
    assert!(!released(&b));
    reply(&mut b, Address::Board(2), Request::SetDuty { duty: 400 }, t);
    assert!(released(&b));
    send(&mut b, &wire(Address::Broadcast, Request::EmergencyStop), t);
    assert!(!released(&b));
    // A refused duty (fault latched) does not release it.
    reply(&mut b, Address::Board(2), Request::SetDuty { duty: 400 }, t);
    assert!(!released(&b));
}

#[test]
fn a_soft_limit_holding_the_duty_at_zero_engages_it() {
    let mut b = board(1);
    let cfg = Config {
        brake: true,
        limits_enabled: true,
        position_min: -100,
        position_max: 0,
        ..Config::default()
    };
    reply(&mut b, Address::Board(1), Request::Configure(cfg), 0);
    reply(&mut b, Address::Board(1), Request::SetDuty { duty: 500 }, 0);
    assert!(b.faults().contains(Faults::AT_MAX_LIMIT));
    assert!(!released(&b));
    reply(
        &mut b,
        Address::Board(1),
        Request::SetDuty { duty: -500 },
        0,
    );
    assert!(released(&b));
}

#[test]
fn without_a_brake_configured_the_output_stays_off() {
    let mut b = board(1);
    reply(&mut b, Address::Board(1), Request::SetDuty { duty: 500 }, 0);
    assert_eq!(b.applied_duty(), 500);
    assert!(!released(&b));
}

#[test]
fn a_braked_simulated_joint_holds_its_shaft_after_the_watchdog() {
    let p = MotorParams {
        brake_torque: 5.0,
        ..MotorParams::default()
    };
    let mut hw = SimJoint::new(p, 0);
    hw.load_torque = -0.6; // more than friction: without the brake it would fall
    let mut b = Board::new(hw, Settings::v2(1), INFO, 0);
    let cfg = Config {
        brake: true,
        ..Config::default()
    };
    reply(&mut b, Address::Board(1), Request::Configure(cfg), 0);
    // Held at power-up against the load.
    let mut t = run(&mut b, 0, 50);
    assert_eq!(b.hardware().counts(), 0);
    for _ in 0..4 {
        reply(&mut b, Address::Board(1), Request::SetDuty { duty: 900 }, t);
        t = run(&mut b, t, 50);
    }
    assert!(b.hardware().counts() > 1000, "{}", b.hardware().counts());
    // The host goes quiet: the watchdog stops the motor and the brake catches the load.
    t = run(&mut b, t, 150);
    assert!(b.faults().contains(Faults::WATCHDOG));
    let held = b.hardware().counts();
    run(&mut b, t, 500);
    assert_eq!(b.hardware().counts(), held);
}
