//! proptest strategies for every v2 message (shared by the property tests).
#![allow(dead_code)]

use proptest::prelude::*;
use protocol::v2::*;

pub fn faults() -> impl Strategy<Value = Faults> {
    any::<u8>().prop_map(Faults)
}

pub fn config() -> impl Strategy<Value = Config> {
    (
        any::<u16>(),
        any::<i16>(),
        any::<i32>(),
        any::<i32>(),
        any::<bool>(),
        any::<bool>(),
        any::<u16>(),
        any::<u16>(),
        any::<bool>(),
    )
        .prop_map(|(w, d, lo, hi, le, inv, slot, trip, brake)| Config {
            watchdog_ms: w,
            duty_limit: d,
            position_min: lo,
            position_max: hi,
            limits_enabled: le,
            invert: inv,
            sync_slot_us: slot,
            adc_trip: trip,
            brake,
        })
}

pub fn counters() -> impl Strategy<Value = ErrorCounters> {
    prop::array::uniform6(any::<u32>()).prop_map(|c| ErrorCounters {
        cobs: c[0],
        length: c[1],
        crc: c[2],
        header: c[3],
        message: c[4],
        watchdog_trips: c[5],
    })
}

pub fn request() -> impl Strategy<Value = Request> {
    prop_oneof![
        Just(Request::Identify),
        Just(Request::GetState),
        any::<i16>().prop_map(|duty| Request::SetDuty { duty }),
        any::<i32>().prop_map(|counts| Request::SetPosition { counts }),
        config().prop_map(Request::Configure),
        Just(Request::GetConfig),
        Just(Request::ClearFaults),
        Just(Request::EmergencyStop),
        prop::collection::vec(any::<i16>(), 0..=MAX_BOARDS).prop_map(|d| Request::Sync(Sync {
            duties: heapless::Vec::from_slice(&d).unwrap()
        })),
    ]
}

pub fn response() -> impl Strategy<Value = Response> {
    let reset = prop_oneof![
        Just(ResetCause::PowerOn),
        Just(ResetCause::Pin),
        Just(ResetCause::Watchdog),
        Just(ResetCause::Software),
        Just(ResetCause::Unknown),
    ];
    let reason = prop_oneof![
        Just(NackReason::FaultLatched),
        Just(NackReason::InvalidConfig),
        Just(NackReason::WrongMode),
        Just(NackReason::Unsupported),
    ];
    prop_oneof![
        (
            any::<[u8; 3]>(),
            any::<u8>(),
            any::<u32>(),
            1u8..=15,
            any::<u32>(),
            reset
        )
            .prop_map(
                |(firmware, protocol, board_id, address, uptime_ms, reset_cause)| {
                    Response::Identity(Identity {
                        firmware,
                        protocol,
                        board_id,
                        address,
                        uptime_ms,
                        reset_cause,
                    })
                }
            ),
        (
            any::<i32>(),
            any::<i32>(),
            any::<i16>(),
            any::<u16>(),
            faults(),
            counters()
        )
            .prop_map(
                |(position, velocity, duty, adc, faults, errors)| Response::State(State {
                    position,
                    velocity,
                    duty,
                    adc,
                    faults,
                    errors
                })
            ),
        faults().prop_map(|faults| Response::Ack { faults }),
        (reason, faults()).prop_map(|(reason, faults)| Response::Nack { reason, faults }),
        config().prop_map(Response::Config),
        (any::<i32>(), faults())
            .prop_map(|(position, faults)| Response::Sync(SyncState { position, faults })),
    ]
}

pub fn address() -> impl Strategy<Value = Address> {
    prop_oneof![
        Just(Address::Broadcast),
        (1u8..=15).prop_map(Address::Board)
    ]
}

pub fn frame() -> impl Strategy<Value = Frame> {
    prop_oneof![
        (address(), request()).prop_map(|(to, msg)| Frame::Request { to, msg }),
        (1u8..=15, response()).prop_map(|(from, msg)| Frame::Response { from, msg }),
    ]
}

/// Feeds bytes to a decoder and collects every result.
pub fn feed_all(d: &mut Decoder, bytes: &[u8]) -> Vec<Result<Frame, FrameError>> {
    bytes.iter().filter_map(|&b| d.feed(b)).collect()
}
