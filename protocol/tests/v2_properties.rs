//! Property tests of the v2 frame layer: round trips, resynchronisation, error detection, and
//! that no input makes the decoder panic.

mod strategies;

use proptest::prelude::*;
use protocol::v2::*;
use strategies::*;

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2000))]

    /// Every message, from and to every address, survives encode → stream decode unchanged,
    /// and its wire form has exactly one 0x00 (the end marker) and fits MAX_FRAME_LEN.
    #[test]
    fn every_frame_round_trips(f in frame()) {
        let wire = encode_frame(&f).unwrap();
        prop_assert!(wire.len() <= MAX_FRAME_LEN);
        prop_assert_eq!(wire.iter().filter(|&&b| b == 0).count(), 1);
        prop_assert_eq!(*wire.last().unwrap(), 0);
        let mut d = Decoder::new();
        let got = feed_all(&mut d, &wire);
        prop_assert_eq!(got, vec![Ok(f.clone())]);
        prop_assert_eq!(decode_frame(&wire), Ok(f));
    }

    /// Garbage before a frame costs at most one dropped frame; the good frame then decodes.
    #[test]
    fn resynchronises_after_garbage(garbage in prop::collection::vec(any::<u8>(), 0..300), f in frame()) {
        let wire = encode_frame(&f).unwrap();
        let mut d = Decoder::new();
        let mut results = feed_all(&mut d, &garbage);
        // The garbage may end mid-"frame"; a marker closes it (a real link idles with markers
        // too: senders start every frame with nothing pending).
        results.extend(d.feed(0));
        results.retain(|r| r.is_ok());
        // Garbage may by chance contain valid frames, never more than its own length allows.
        prop_assert!(results.len() <= garbage.len() / 4);
        prop_assert_eq!(feed_all(&mut d, &wire), vec![Ok(f)]);
    }

    /// A frame cut short and followed directly by a whole frame: the stump is dropped with an
    /// error, the next frame is decoded.
    #[test]
    fn truncated_frame_then_good_frame(a in frame(), b in frame(), cut in 0usize..100) {
        let wa = encode_frame(&a).unwrap();
        let wb = encode_frame(&b).unwrap();
        let cut = cut % (wa.len() - 1);
        let mut stream = wa[..cut].to_vec();
        stream.push(0);
        stream.extend_from_slice(&wb);
        let mut d = Decoder::new();
        let got = feed_all(&mut d, &stream);
        prop_assert_eq!(got.last(), Some(&Ok(b)));
        if cut > 0 {
            prop_assert!(got.len() == 2 && got[0].is_err(), "{:?}", got);
        }
    }

    /// Back-to-back frames with no idle bytes between them all decode, in order.
    #[test]
    fn back_to_back_frames(fs in prop::collection::vec(frame(), 1..20)) {
        let mut stream = Vec::new();
        for f in &fs {
            stream.extend_from_slice(&encode_frame(f).unwrap());
        }
        let mut d = Decoder::new();
        let got: Vec<_> = feed_all(&mut d, &stream).into_iter().map(|r| r.unwrap()).collect();
        prop_assert_eq!(got, fs);
    }

    /// Every 1-bit and 2-bit error in the body (header, message, CRC) is rejected: a CRC of
    /// Hamming distance 4 detects them all, whatever the message.
    #[test]
    fn body_bit_errors_are_rejected(f in frame(), i in any::<prop::sample::Index>(), j in any::<prop::sample::Index>()) {
        let wire = encode_frame(&f).unwrap();
        let mut body = [0u8; MAX_BODY_LEN];
        let n = cobs::decode(&wire[..wire.len() - 1], &mut body).unwrap().frame_size();
        let bits = n * 8;
        let (a, b) = (i.index(bits), j.index(bits));
        for flips in [vec![a], vec![a, b]] {
            let mut corrupt = body[..n].to_vec();
            for &k in &flips {
                corrupt[k / 8] ^= 1 << (k % 8);
            }
            if corrupt == body[..n] { continue; } // a == b cancels out
            let mut w = cobs::encode_vec(&corrupt);
            w.push(0);
            prop_assert!(decode_frame(&w).is_err(), "accepted {:?} flipped at {:?}", f, flips);
        }
    }

    /// The decoder never panics and never yields more frames than end markers, whatever it is fed.
    #[test]
    fn arbitrary_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..2000)) {
        let mut d = Decoder::new();
        let results = feed_all(&mut d, &bytes);
        prop_assert!(results.len() <= bytes.iter().filter(|&&b| b == 0).count());
        let _ = decode_frame(&bytes);
    }

    /// Every bounded counter kind counts: dropped frames are exactly the errors yielded.
    #[test]
    fn counters_count_every_drop(bytes in prop::collection::vec(any::<u8>(), 0..500)) {
        let mut d = Decoder::new();
        let mut c = ErrorCounters::default();
        let mut errors = 0;
        for r in feed_all(&mut d, &bytes) {
            if let Err(e) = r { c.record(&e); errors += 1; }
        }
        prop_assert_eq!(c.dropped(), errors);
    }
}

/// A fixed corpus of one frame per message kind, with exhaustive wire-level 1-bit and 2-bit
/// flips (COBS code bytes and the end marker included): none may decode to a frame other than
/// the one sent. Deterministic, so it cannot flake.
#[test]
fn wire_bit_errors_are_rejected_exhaustively() {
    let corpus = [
        Frame::Request {
            to: Address::Board(3),
            msg: Request::Identify,
        },
        Frame::Request {
            to: Address::Board(1),
            msg: Request::SetDuty { duty: -500 },
        },
        Frame::Request {
            to: Address::Board(2),
            msg: Request::SetPosition { counts: 0 },
        },
        Frame::Request {
            to: Address::Broadcast,
            msg: Request::EmergencyStop,
        },
        Frame::Request {
            to: Address::Broadcast,
            msg: Request::Sync(Sync {
                duties: heapless::Vec::from_slice(&[0, 100, -100, 1000, -1000, 7]).unwrap(),
            }),
        },
        Frame::Request {
            to: Address::Board(6),
            msg: Request::Configure(Config::default()),
        },
        Frame::Response {
            from: 4,
            msg: Response::Sync(SyncState {
                position: 123_456,
                faults: Faults::NONE,
            }),
        },
        Frame::Response {
            from: 5,
            msg: Response::Ack {
                faults: Faults::WATCHDOG,
            },
        },
        Frame::Response {
            from: 1,
            msg: Response::State(State {
                position: -70_000,
                velocity: 1234,
                duty: -300,
                adc: 2048,
                faults: Faults::AT_MAX_LIMIT,
                errors: ErrorCounters {
                    crc: 3,
                    ..Default::default()
                },
            }),
        },
    ];
    let mut checked = 0u64;
    for f in &corpus {
        let wire = encode_frame(f).unwrap();
        let bits = wire.len() * 8;
        for a in 0..bits {
            for b in a..bits {
                let mut w = wire.to_vec();
                w[a / 8] ^= 1 << (a % 8);
                if b != a {
                    w[b / 8] ^= 1 << (b % 8);
                }
                // A flip may split the frame in two at a new 0x00: every piece must be rejected.
                let mut d = Decoder::new();
                w.push(0);
                for r in feed_all(&mut d, &w) {
                    assert!(r.is_err(), "flips {a},{b} of {f:?} decoded as {r:?}");
                }
                checked += 1;
            }
        }
    }
    assert!(checked > 50_000);
}

/// Every kind of malformed frame yields its own error kind.
#[test]
fn malformed_frames_have_typed_errors() {
    let good = encode_frame(&Frame::Request {
        to: Address::Board(1),
        msg: Request::GetState,
    })
    .unwrap();
    let body = {
        let mut b = [0u8; MAX_BODY_LEN];
        let n = cobs::decode(&good[..good.len() - 1], &mut b)
            .unwrap()
            .frame_size();
        b[..n].to_vec()
    };
    let wire = |body: &[u8]| {
        let mut w = cobs::encode_vec(body);
        w.push(0);
        w
    };
    let with_crc = |data: &[u8]| {
        let crc = crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740).checksum(data);
        let mut v = data.to_vec();
        v.extend_from_slice(&crc.to_le_bytes());
        v
    };
    // CRC
    let mut b = body.clone();
    b[1] ^= 0x40;
    assert_eq!(decode_frame(&wire(&b)), Err(FrameError::Crc));
    // version 3 in the header, CRC valid
    assert_eq!(
        decode_frame(&wire(&with_crc(&[0x61, 1]))),
        Err(FrameError::Version(3))
    );
    // a board sending from address 0
    assert_eq!(
        decode_frame(&wire(&with_crc(&[0x50, 1]))),
        Err(FrameError::Header(0x50))
    );
    // unknown request tag 200 (varint C8 01), to board 1: answerable
    assert_eq!(
        decode_frame(&wire(&with_crc(&[0x41, 0xC8, 1]))),
        Err(FrameError::UnknownRequest {
            to: Address::Board(1),
            tag: 200
        })
    );
    // the first unknown tag, broadcast
    assert_eq!(
        decode_frame(&wire(&with_crc(&[0x40, REQUEST_TAGS as u8]))),
        Err(FrameError::UnknownRequest {
            to: Address::Broadcast,
            tag: REQUEST_TAGS
        })
    );
    // a known tag with a malformed body is not "unknown": SetDuty with a cut varint
    assert_eq!(
        decode_frame(&wire(&with_crc(&[0x41, 2, 0x80]))),
        Err(FrameError::Message)
    );
    // an unknown response tag (from a newer board) is a message error
    assert_eq!(
        decode_frame(&wire(&with_crc(&[0x51, 6, 0]))),
        Err(FrameError::Message)
    );
    // trailing byte after a valid message
    assert_eq!(
        decode_frame(&wire(&with_crc(&[0x41, 1, 0]))),
        Err(FrameError::Message)
    );
    // too short
    assert_eq!(decode_frame(&wire(&[0x41, 1])), Err(FrameError::TooShort));
    // COBS: a code byte promising more bytes than arrive
    assert_eq!(
        decode_frame(&[0x09, 0x41, 0x01, 0x00]),
        Err(FrameError::Cobs)
    );
    // too long: then the next frame still decodes
    let mut d = Decoder::new();
    let long = vec![0x55u8; MAX_FRAME_LEN + 10];
    assert_eq!(feed_all(&mut d, &long), vec![]);
    assert_eq!(d.feed(0), Some(Err(FrameError::TooLong)));
    assert_eq!(feed_all(&mut d, &good).len(), 1);
}

/// Bad addresses cannot be encoded.
#[test]
fn bad_addresses_are_encode_errors() {
    assert_eq!(
        encode_frame(&Frame::Request {
            to: Address::Board(16),
            msg: Request::Identify
        }),
        Err(EncodeError::BadAddress(16))
    );
    assert_eq!(
        encode_frame(&Frame::Response {
            from: 0,
            msg: Response::Ack {
                faults: Faults::NONE
            }
        }),
        Err(EncodeError::BadAddress(0))
    );
}

/// The largest instance of every variant fits MAX_MESSAGE_LEN.
#[test]
fn largest_messages_fit() {
    let big = ErrorCounters {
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
        errors: big,
    });
    let sync = Request::Sync(Sync {
        duties: heapless::Vec::from_slice(&[i16::MIN; MAX_BOARDS]).unwrap(),
    });
    let cfg = Config {
        watchdog_ms: u16::MAX,
        duty_limit: i16::MIN,
        position_min: i32::MIN,
        position_max: i32::MIN,
        limits_enabled: true,
        invert: true,
        sync_slot_us: u16::MAX,
        adc_trip: u16::MAX,
        brake: true,
    };
    for f in [
        Frame::Response {
            from: 15,
            msg: state,
        },
        Frame::Request {
            to: Address::Broadcast,
            msg: sync,
        },
        Frame::Request {
            to: Address::Board(15),
            msg: Request::Configure(cfg),
        },
        Frame::Response {
            from: 15,
            msg: Response::Config(cfg),
        },
    ] {
        let w = encode_frame(&f).expect("largest message must encode");
        assert!(w.len() <= MAX_FRAME_LEN);
    }
}
