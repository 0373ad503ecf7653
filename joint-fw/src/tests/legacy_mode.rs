//! The board in legacy (PIC protocol) mode: encoder reads in two halves, PWM framing, the shared
//! pair, its watchdog and resynchronisation.

use super::*;

#[test]
fn legacy_encoder_starts_at_0x8000_and_reads_in_two_halves() {
    let mut b = legacy_board(3, false);
    let [hi, lo] = legacy::encode_read_encoder(3);
    send(&mut b, &[hi], 0);
    assert_eq!(drain(&mut b, 0), [0x80]);
    send(&mut b, &[lo], 0);
    assert_eq!(drain(&mut b, 0), [0x00]);
    // Preset and read back.
    send(&mut b, &legacy::encode_preset(3, 0x1234), 0);
    send(&mut b, &[hi], 0);
    assert_eq!(drain(&mut b, 0), [0x12]);
    send(&mut b, &[lo], 0);
    assert_eq!(drain(&mut b, 0), [0x34]);
}

#[test]
fn legacy_pwm_drives_and_data_bytes_that_look_like_commands_are_skipped() {
    let mut b = legacy_board(6, false);
    // PWM link 2 value 400: hi = 0x64 looks like "link 6, op 4" and must not be answered.
    send(&mut b, &legacy::encode_pwm(2, 400), 0);
    assert!(drain(&mut b, 0).is_empty());
    send(&mut b, &legacy::encode_pwm(6, -500), 0);
    assert_eq!(b.hardware().duty(), legacy_pwm_to_duty(-500));
    assert_eq!(b.hardware().duty(), -625);
    // 900 (the host's clamp) saturates at 100 % like the PIC's 800-count period.
    send(&mut b, &legacy::encode_pwm(6, 900), 0);
    assert_eq!(b.hardware().duty(), 1000);
    let t = run(&mut b, 0, 90);
    let [hi, lo] = legacy::encode_read_encoder(6);
    send(&mut b, &[hi], t);
    let h = drain(&mut b, t);
    send(&mut b, &[lo], t);
    let l = drain(&mut b, t);
    let v = u16::from_be_bytes([h[0], l[0]]);
    assert_eq!(v, (0x8000i64 + b.hardware().counts()) as u16);
    assert!(v > 0x8000 + 1000);
    // ADC: the top 8 of 12 bits.
    send(&mut b, &[legacy::encode_read_adc(6)], t);
    let a = drain(&mut b, t);
    assert_eq!(a.len(), 1);
}

#[test]
fn legacy_shared_pair_skips_every_reply_including_its_own() {
    let mut b3 = legacy_board(3, true);
    let mut b4 = legacy_board(4, true);
    // Board 3 answers a read; the reply byte (0x80) reaches board 4 and is skipped, and board
    // 3's own reply is accounted for although it does not hear it.
    let [hi, _] = legacy::encode_read_encoder(3);
    send(&mut b3, &[hi], 0);
    send(&mut b4, &[hi], 0);
    let r = drain(&mut b3, 0);
    assert_eq!(r, [0x80]);
    send(&mut b4, &r, 0);
    // Next: a read of board 4 (0x40), answered by 4 and not by 3.
    let [hi4, _] = legacy::encode_read_encoder(4);
    send(&mut b3, &[hi4], 1);
    send(&mut b4, &[hi4], 1);
    assert!(drain(&mut b3, 1).is_empty());
    assert_eq!(drain(&mut b4, 1), [0x80]);
}

#[test]
fn legacy_watchdog_stops_without_latching() {
    let mut b = legacy_board(1, false);
    send(&mut b, &legacy::encode_pwm(1, 400), 0);
    assert_eq!(b.hardware().duty(), 500);
    let t = run(&mut b, 0, 150);
    assert_eq!(b.hardware().duty(), 0);
    assert_eq!(b.errors().watchdog_trips, 1);
    send(&mut b, &legacy::encode_pwm(1, 400), t);
    assert_eq!(b.hardware().duty(), 500);
}

#[test]
fn legacy_resyncs_after_a_gap_mid_transaction() {
    let mut b = legacy_board(1, false);
    // A PWM command loses its last byte; 5 ms later a read arrives and is answered.
    let pwm = legacy::encode_pwm(1, 100);
    send(&mut b, &pwm[..2], 0);
    send(&mut b, &[legacy::encode_read_adc(1)], 5_000);
    assert_eq!(drain(&mut b, 5_000).len(), 1);
}

#[test]
fn legacy_shared_pair_waits_the_set_gap_for_a_slow_reply() {
    // Under QEMU (gap 200 ms) another board's reply may come 10 ms after the read. The board
    // must still skip it: taken for a command, the reply 0x21 ("link 2, op 1") would put the
    // parser out of step and a later data byte 0x64 would be answered as "link 6, op 4".
    let mut b6 = legacy_board(6, true);
    b6.set_rx_resync_gap_us(200_000);
    send(&mut b6, &[legacy::encode_read_adc(1)], 0);
    send(&mut b6, &[0x21], 10_000);
    send(&mut b6, &legacy::encode_pwm(2, 400), 10_100);
    assert!(drain(&mut b6, 10_200).is_empty());
    // And the board is in step: its own read is answered.
    send(&mut b6, &[legacy::encode_read_adc(6)], 10_300);
    assert_eq!(drain(&mut b6, 10_300).len(), 1);
}
