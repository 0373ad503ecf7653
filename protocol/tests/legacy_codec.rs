//! The legacy PIC byte codec: golden vectors from docs/reference.md §2 and properties of
//! the board-side parser.

use proptest::prelude::*;
use protocol::legacy::*;

#[test]
fn golden_vectors() {
    assert_eq!(encode_pwm(3, -500), [0x32, 0x7D, 0x00]);
    assert_eq!(encode_pwm(3, 500), [0x32, 0x7D, 0x04]);
    // 1000 is clamped to 900 before encoding.
    assert_eq!(encode_pwm(1, 1000), [0x12, 0xE1, 0x04]);
    assert_eq!(encode_pwm(1, -1000), [0x12, 0xE1, 0x00]);
    assert_eq!(encode_pwm(4, 0), [0x42, 0x00, 0x00]);
    assert_eq!(encode_read_encoder(5), [0x50, 0x51]);
    assert_eq!(encode_preset(2, 0x8000), [0x23, 0x80, 0x00]);
    assert_eq!(encode_preset(2, ENCODER_RESET), [0x23, 0x80, 0x00]);
    assert_eq!(encode_read_adc(6), 0x64);
    // 0x64 is also the PWM `hi` of |value| 400..=403: the reason boards follow all framing.
    assert_eq!(encode_pwm(1, 401)[1], 0x64);
}

#[test]
fn pwm_decodes_to_the_clamped_value() {
    for v in -2000..=2000 {
        let [_, hi, lo] = encode_pwm(2, v);
        let expect = v.clamp(-900, 900) as i16;
        assert_eq!(
            decode_pwm(hi, lo),
            if expect == 0 { 0 } else { expect },
            "value {v}"
        );
        assert!(hi <= 0xE1);
    }
}

/// The full byte stream a host sends in one reference cycle for six links, with each
/// addressed board's reply bytes interleaved (what every board hears on the shared wire).
/// With `replies`, the stream of a shared half-duplex pair; without, what boards hear on the
/// reference wiring (the host's transmit pair only).
fn cycle_stream(pwm: &[i32; 6], positions: &[u16; 6], adc: bool, replies: bool) -> Vec<u8> {
    let mut s = Vec::new();
    for link in 1..=6u8 {
        let p = positions[link as usize - 1];
        let [h, l] = encode_read_encoder(link);
        s.push(h);
        if replies {
            s.push((p >> 8) as u8);
        }
        s.push(l);
        if replies {
            s.push((p & 0xFF) as u8);
        }
        s.extend(encode_pwm(link, pwm[link as usize - 1]));
        if adc {
            s.push(encode_read_adc(link));
            if replies {
                s.push(0x64);
            }
        }
    }
    s
}

proptest! {
    /// On a bus of six boards, each parser sees exactly its own commands, in order, whatever
    /// the data bytes look like (replies and PWM bytes that mimic other commands included).
    #[test]
    fn every_board_follows_the_framing_of_the_whole_bus(
        pwm in prop::array::uniform6(-1000i32..=1000),
        pos in prop::array::uniform6(any::<u16>()),
        preset in any::<u16>(),
        adc in any::<bool>(),
        shared_pair in any::<bool>(),
    ) {
        let mut stream = cycle_stream(&pwm, &pos, adc, shared_pair);
        stream.extend(encode_preset(3, preset));
        stream.extend(cycle_stream(&pwm, &pos, adc, shared_pair));
        for link in 1..=6u8 {
            let mut p = if shared_pair { BoardParser::new(link).hearing_replies() } else { BoardParser::new(link) };
            let events: Vec<_> = stream.iter().filter_map(|&b| p.feed(b)).collect();
            let v = clamp_pwm(pwm[link as usize - 1]);
            let mut one = vec![BoardEvent::ReadEncoderHigh, BoardEvent::ReadEncoderLow, BoardEvent::SetPwm(v)];
            if adc { one.push(BoardEvent::ReadAdc); }
            let mut expect = one.clone();
            if link == 3 { expect.push(BoardEvent::PresetEncoder(preset)); }
            expect.extend(one);
            prop_assert_eq!(events, expect, "link {}", link);
            prop_assert!(p.at_command());
        }
    }

    /// Garbage never panics the parser, and after `resync` (an inter-byte gap) it answers the
    /// next command addressed to it.
    #[test]
    fn parser_resyncs_after_garbage(garbage in prop::collection::vec(any::<u8>(), 0..200), link in 1u8..=6) {
        let mut p = BoardParser::new(link);
        for &b in &garbage { let _ = p.feed(b); }
        p.resync();
        let [cmd, hi, lo] = encode_pwm(link, -321);
        prop_assert_eq!(p.feed(cmd), None);
        prop_assert_eq!(p.feed(hi), None);
        prop_assert_eq!(p.feed(lo), Some(BoardEvent::SetPwm(-321)));
    }

    /// Whatever the bus carried before, `RESYNC` leaves a board's parser at a command boundary
    /// on either wiring, with no gap needed, and asks for no reply (it may complete a half-received
    /// PWM or preset with data `00 00`).
    #[test]
    fn the_resync_bytes_reach_a_command_boundary_on_either_wiring(
        garbage in prop::collection::vec(any::<u8>(), 0..200),
        link in 1u8..=15,
        shared in any::<bool>(),
    ) {
        let p0 = BoardParser::new(link);
        let mut p = if shared { p0.hearing_replies() } else { p0 };
        for &b in &garbage { let _ = p.feed(b); }
        for b in RESYNC {
            let ev = p.feed(b);
            prop_assert!(
                !matches!(
                    ev,
                    Some(BoardEvent::ReadEncoderHigh | BoardEvent::ReadEncoderLow | BoardEvent::ReadAdc)
                ),
                "{:?}",
                ev
            );
        }
        prop_assert!(p.at_command());
    }
}

#[test]
fn a_pwm_byte_that_looks_like_a_command_gets_no_reply() {
    // Link 1, value 401: `hi` = 0x64 = "link 6, op 4". Board 6 must not answer it.
    let mut six = BoardParser::new(6);
    let events: Vec<_> = encode_pwm(1, 401)
        .iter()
        .filter_map(|&b| six.feed(b))
        .collect();
    assert!(events.is_empty());
    assert_eq!(six.feed(encode_read_adc(6)), Some(BoardEvent::ReadAdc));
}
