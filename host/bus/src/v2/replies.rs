//! How long each reply can be on the wire, for the deadlines.

use protocol::v2::{NackReason, Request, Response};

/// Whether `resp` is the kind of reply `req` asks for. Anything else from the right address
/// is a stale reply (to an earlier request whose answer came late) and is skipped. An
/// `Unsupported` refusal answers any request (the board could not tell what it was).
pub fn reply_matches(req: &Request, resp: &Response) -> bool {
    if let Response::Nack {
        reason: NackReason::Unsupported,
        ..
    } = resp
    {
        return true;
    }
    match req {
        Request::Identify => matches!(resp, Response::Identity(_)),
        Request::GetState => matches!(resp, Response::State(_)),
        Request::GetConfig => matches!(resp, Response::Config(_)),
        Request::Sync(_) => matches!(resp, Response::Sync(_)),
        _ => matches!(resp, Response::Ack { .. } | Response::Nack { .. }),
    }
}

/// Longest wire frame (COBS, end marker included) a board can send in answer to `req`
/// (per board for a sync). Varints make lengths value-dependent; these are the worst cases
/// (every integer at its widest), checked against the encoder by a test.
pub fn max_reply_len(req: &Request) -> usize {
    // header 1 + tag 1 + CRC 2 + COBS code 1 + end marker 1
    const FRAME: usize = 6;
    FRAME
        + match req {
            // firmware 3 + protocol 1 (0..127) + board_id 5 + address 1 + uptime 5 + cause 1
            Request::Identify => 16,
            // position 5 + velocity 5 + duty 3 + adc 3 + faults 1 + 6 counters × 5
            Request::GetState => 47,
            // watchdog 3 + limit 3 + min 5 + max 5 + 2 bools + slot 3 + trip 3 + brake 1
            // + reply delay 3
            Request::GetConfig => 28,
            // position 5 + faults 1
            Request::Sync(_) => 6,
            // Ack: faults 1; Nack: reason 1 + faults 1
            _ => 2,
        }
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::v2::*;

    fn len(msg: Response) -> usize {
        encode_frame(&Frame::Response { from: 15, msg })
            .unwrap()
            .len()
    }

    #[test]
    fn bounds_hold_for_the_widest_values() {
        let e = ErrorCounters {
            cobs: u32::MAX,
            length: u32::MAX,
            crc: u32::MAX,
            header: u32::MAX,
            message: u32::MAX,
            watchdog_trips: u32::MAX,
        };
        let state = Response::State(State {
            position: i32::MIN,
            velocity: i32::MIN,
            duty: i16::MIN,
            adc: u16::MAX,
            faults: Faults(0xFF),
            errors: e,
        });
        assert!(len(state) <= max_reply_len(&Request::GetState));
        let id = Response::Identity(Identity {
            firmware: [255; 3],
            protocol: 2,
            board_id: u32::MAX,
            address: 15,
            uptime_ms: u32::MAX,
            reset_cause: ResetCause::Unknown,
        });
        assert!(len(id) <= max_reply_len(&Request::Identify));
        let cfg = Response::Config(Config {
            watchdog_ms: u16::MAX,
            duty_limit: i16::MIN,
            position_min: i32::MIN,
            position_max: i32::MIN,
            limits_enabled: true,
            invert: true,
            sync_slot_us: u16::MAX,
            adc_trip: u16::MAX,
            brake: true,
            reply_delay_us: u16::MAX,
        });
        assert!(len(cfg) <= max_reply_len(&Request::GetConfig));
        let s = Response::Sync(SyncState {
            position: i32::MIN,
            faults: Faults(0xFF),
        });
        let sync = Request::Sync(Sync {
            duties: heapless::Vec::new(),
        });
        assert!(len(s) <= max_reply_len(&sync));
        let nack = Response::Nack {
            reason: NackReason::WrongMode,
            faults: Faults(0xFF),
        };
        assert!(len(nack) <= max_reply_len(&Request::ClearFaults));
        // The protocol's own bound on a sync reply slot is a 12-byte reply.
        assert!(max_reply_len(&sync) <= 12);
    }
}
