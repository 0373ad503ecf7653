//! Worked example frames of PROTOCOL.md, checked byte for byte so the document stays true.

use protocol::v2::*;

fn hex(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02X}"))
        .collect::<Vec<_>>()
        .join(" ")
}

fn check(f: Frame, expect: &str) {
    let w = encode_frame(&f).unwrap();
    println!("{f:?}\n  {}", hex(&w));
    assert_eq!(hex(&w), expect, "{f:?}");
    assert_eq!(decode_frame(&w), Ok(f));
}

#[test]
fn worked_examples() {
    check(
        Frame::Request {
            to: Address::Board(3),
            msg: Request::Identify,
        },
        "02 43 03 90 45 00",
    );
    check(
        Frame::Request {
            to: Address::Board(1),
            msg: Request::SetDuty { duty: -500 },
        },
        "07 41 02 E7 07 4A 0B 00",
    );
    check(
        Frame::Request {
            to: Address::Broadcast,
            msg: Request::EmergencyStop,
        },
        "05 40 07 24 60 00",
    );
    check(
        Frame::Request {
            to: Address::Broadcast,
            msg: Request::Sync(Sync {
                duties: heapless::Vec::from_slice(&[100, -100, 0, 1000, -1000, 5]).unwrap(),
            }),
        },
        "08 40 08 06 C8 01 C7 01 08 D0 0F CF 0F 0A 50 83 00",
    );
    check(
        Frame::Response {
            from: 2,
            msg: Response::Sync(SyncState {
                position: -70_000,
                faults: Faults::NONE,
            }),
        },
        "06 52 05 DF C5 08 03 D0 EE 00",
    );
    check(
        Frame::Response {
            from: 1,
            msg: Response::Ack {
                faults: Faults::WATCHDOG,
            },
        },
        "06 51 02 01 21 D3 00",
    );
}

/// The unsupported reply of PROTOCOL.md: a request with tag 9 (unknown to this protocol) to
/// board 3, and board 3's answer.
#[test]
fn unsupported_request_example() {
    let crc = |d: &[u8]| crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740).checksum(d);
    let mut body = vec![0x43, REQUEST_TAGS as u8];
    body.extend_from_slice(&crc(&body).to_le_bytes());
    let mut w = cobs::encode_vec(&body);
    w.push(0);
    println!("unknown request: body {}  wire {}", hex(&body), hex(&w));
    assert_eq!(hex(&w), "05 43 09 B9 D4 00");
    assert_eq!(
        decode_frame(&w),
        Err(FrameError::UnknownRequest {
            to: Address::Board(3),
            tag: 9
        })
    );
    check(
        Frame::Response {
            from: 3,
            msg: Response::Nack {
                reason: NackReason::Unsupported,
                faults: Faults::NONE,
            },
        },
        "04 53 03 03 03 24 66 00",
    );
}

/// `REQUEST_TAGS` is the number of request variants: the last one's tag is one below it.
#[test]
fn request_tags_counts_the_variants() {
    let sync = Request::Sync(Sync {
        duties: heapless::Vec::new(),
    });
    let mut buf = [0u8; 8];
    let tag = postcard::to_slice(&sync, &mut buf).unwrap()[0];
    assert_eq!(tag as u32 + 1, REQUEST_TAGS);
}

/// The encoding details PROTOCOL.md spells out ("Encoding in detail"): a `u8` is one raw byte
/// (0x80 and up too), a fixed array has no length prefix, a fieldless enum is the varint of its
/// variant index, and the defaults of `Config`.
#[test]
fn encoding_details_examples() {
    check(
        Frame::Response {
            from: 3,
            msg: Response::Identity(Identity {
                firmware: [1, 2, 200],
                protocol: 2,
                board_id: 0x1234_5678,
                address: 3,
                uptime_ms: 1000,
                reset_cause: ResetCause::Watchdog,
            }),
        },
        "02 53 10 01 02 C8 02 F8 AC D1 91 01 03 E8 07 02 9C 62 00",
    );
    check(
        Frame::Response {
            from: 1,
            msg: Response::Ack {
                faults: Faults(0x82),
            },
        },
        "06 51 02 82 CA 72 00",
    );
    check(
        Frame::Response {
            from: 1,
            msg: Response::Config(Config::default()),
        },
        "10 51 04 64 D0 0F FF FF FF FF 0F FE FF FF FF 0F 01 01 01 01 01 03 16 1D 00",
    );
    check(
        Frame::Request {
            to: Address::Board(1),
            msg: Request::Configure(Config::default()),
        },
        "10 41 04 64 D0 0F FF FF FF FF 0F FE FF FF FF 0F 01 01 01 01 01 03 DB 93 00",
    );
}
