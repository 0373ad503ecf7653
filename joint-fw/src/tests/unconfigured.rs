//! After a reset a v2 board reports why, and drives nothing until a host configures it.

use super::*;

#[test]
fn a_fresh_board_reports_its_reset_cause_and_the_unconfigured_latch() {
    let info = BoardInfo {
        board_id: 7,
        reset_cause: ResetCause::Watchdog,
    };
    let mut b = Board::new(
        SimJoint::new(MotorParams::default(), 0),
        Settings::v2(2),
        info,
        5_000_000,
    );
    let Some(Response::Identity(id)) =
        reply(&mut b, Address::Board(2), Request::Identify, 5_250_000)
    else {
        panic!()
    };
    assert_eq!(id.reset_cause, ResetCause::Watchdog);
    // Uptime counts from the reset, not from the clock's origin.
    assert_eq!(id.uptime_ms, 250);
    let Some(Response::State(s)) = reply(&mut b, Address::Board(2), Request::GetState, 5_250_000)
    else {
        panic!()
    };
    assert_eq!(s.faults, Faults::UNCONFIGURED);
    assert!(s.faults.latched());
}

#[test]
fn an_unconfigured_board_refuses_duties_and_ignores_sync_duties() {
    let mut b = fresh_board(1);
    assert_eq!(
        reply(&mut b, Address::Board(1), Request::SetDuty { duty: 600 }, 0),
        Some(Response::Nack {
            reason: NackReason::FaultLatched,
            faults: Faults::UNCONFIGURED
        })
    );
    send(&mut b, &wire(Address::Broadcast, sync(&[600])), 1000);
    let r = drain(&mut b, 1000);
    assert!(matches!(
        decode_frame(&r),
        Ok(Frame::Response {
            msg: Response::Sync(SyncState {
                faults: Faults::UNCONFIGURED,
                ..
            }),
            ..
        })
    ));
    let t = run(&mut b, 1000, 50);
    assert_eq!(b.hardware().duty(), 0);
    assert_eq!(b.hardware().counts(), 0);
    // Reads and presets still work (a host homes the joint before configuring it).
    reply(
        &mut b,
        Address::Board(1),
        Request::SetPosition { counts: 42 },
        t,
    );
    assert_eq!(b.position(), 42);
}

#[test]
fn clear_faults_does_not_clear_it_and_only_a_valid_configure_does() {
    let mut b = fresh_board(1);
    assert_eq!(
        reply(&mut b, Address::Board(1), Request::ClearFaults, 0),
        Some(Response::Ack {
            faults: Faults::UNCONFIGURED
        })
    );
    let bad = Config {
        watchdog_ms: 0,
        ..Config::default()
    };
    assert!(matches!(
        reply(&mut b, Address::Board(1), Request::Configure(bad), 0),
        Some(Response::Nack {
            reason: NackReason::InvalidConfig,
            faults: Faults::UNCONFIGURED
        })
    ));
    assert_eq!(
        reply(
            &mut b,
            Address::Board(1),
            Request::Configure(Config::default()),
            0
        ),
        Some(Response::Ack {
            faults: Faults::NONE
        })
    );
    reply(&mut b, Address::Board(1), Request::SetDuty { duty: 600 }, 0);
    assert_eq!(b.hardware().duty(), 600);
}

#[test]
fn legacy_boards_have_no_latch() {
    let b = legacy_board(1, false);
    assert_eq!(b.faults(), Faults::NONE);
}
