//! A request of a newer protocol gets an explicit `Unsupported` answer, not silence.

use super::*;

/// A wire frame of `data` (header and message) with its CRC.
fn framed(data: &[u8]) -> std::vec::Vec<u8> {
    let mut body = data.to_vec();
    let crc = crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740).checksum(&body);
    body.extend_from_slice(&crc.to_le_bytes());
    let mut w = std::vec![0u8; body.len() + 2];
    let n = cobs::encode(&body, &mut w);
    w.truncate(n);
    w.push(0);
    w
}

/// A frame to `header`'s address whose message is just `tag` (a varint below 128).
fn unknown(header: u8, tag: u8) -> std::vec::Vec<u8> {
    framed(&[header, tag])
}

fn answer(b: &mut Board<SimJoint>, bytes: &[u8], now: u64) -> Option<Response> {
    send(b, bytes, now);
    let out = drain(b, now);
    if out.is_empty() {
        return None;
    }
    match decode_frame(&out) {
        Ok(Frame::Response { from, msg }) if from == b.settings().address => Some(msg),
        other => panic!("{other:?}"),
    }
}

#[test]
fn an_unknown_request_to_the_board_is_answered_unsupported() {
    let mut b = board(3);
    let tag = protocol::v2::REQUEST_TAGS as u8;
    assert_eq!(
        answer(&mut b, &unknown(0x43, tag), 1000),
        Some(Response::Nack {
            reason: NackReason::Unsupported,
            faults: Faults::NONE
        })
    );
    // Counted as a message the board could not decode; nothing else changed.
    assert_eq!(b.errors().message, 1);
    assert_eq!(b.applied_duty(), 0);
    // The next request is answered normally.
    assert!(matches!(
        reply(&mut b, Address::Board(3), Request::GetState, 2000),
        Some(Response::State(_))
    ));
}

#[test]
fn unknown_broadcasts_and_requests_to_others_stay_unanswered() {
    let mut b = board(3);
    for (header, tag) in [(0x40, 9), (0x40, 100), (0x42, 9), (0x44, 127)] {
        assert_eq!(answer(&mut b, &unknown(header, tag), 1000), None);
    }
    assert_eq!(b.errors().message, 4);
}

#[test]
fn an_unknown_request_cancels_a_pending_slot_reply() {
    let mut b = board(6);
    send(&mut b, &wire(Address::Broadcast, sync(&[0; 6])), 0);
    assert!(b.tx_ready_at().is_some());
    send(&mut b, &unknown(0x42, 9), 50);
    assert_eq!(b.tx_ready_at(), None);
}

#[test]
fn a_malformed_known_request_is_still_dropped_silently() {
    let mut b = board(3);
    // SetDuty whose duty varint is cut short: not a newer protocol, just broken.
    assert_eq!(answer(&mut b, &framed(&[0x43, 0x02, 0x80]), 1000), None);
    assert_eq!(b.errors().message, 1);
}
