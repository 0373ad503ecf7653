//! The legacy PIC18F1220 firmware (legacy-pic-asm/joint.asm) on six boards simulated by
//! gpsim, one bus behind a hub, driven byte for byte with `protocol::legacy`.
//!
//! Each test starts its own bus (six gpsim processes, about 40 ms each), paced to real time.

use std::time::Duration;

use protocol::legacy::{self, Op};
use system_tests::gpsim::{LegacyBus, PwmOutput, RawHost};

/// A reply from a board takes about 0.4 ms; this allows for a heavily loaded machine.
const REPLY: Duration = Duration::from_millis(1000);
/// How long "no reply" is waited for.
const SILENCE: Duration = Duration::from_millis(60);

const ALL: [u8; 6] = [1, 2, 3, 4, 5, 6];

fn read_encoder(host: &mut RawHost, link: u8) -> u16 {
    let [hi_cmd, lo_cmd] = legacy::encode_read_encoder(link);
    let hi = host.transact(&[hi_cmd], 1, REPLY).unwrap();
    assert_eq!(hi.len(), 1, "link {link}: no reply to op 0");
    let lo = host.transact(&[lo_cmd], 1, REPLY).unwrap();
    assert_eq!(lo.len(), 1, "link {link}: no reply to op 1");
    u16::from_be_bytes([hi[0], lo[0]])
}

fn read_adc(host: &mut RawHost, link: u8) -> u8 {
    let r = host
        .transact(&[legacy::encode_read_adc(link)], 1, REPLY)
        .unwrap();
    assert_eq!(r.len(), 1, "link {link}: no reply to op 4");
    r[0]
}

/// Sends a write (no reply), then a read to the same board: the read's reply proves the
/// write's bytes were all received and handled (the board handles bytes in order).
fn write_then_sync(host: &mut RawHost, link: u8, bytes: &[u8]) {
    host.send(bytes).unwrap();
    read_adc(host, link);
}

#[test]
fn encoders_count_injected_edges_both_ways_per_board() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&ALL).unwrap();
    let mut host = bus.raw_host().unwrap();
    for link in ALL {
        assert_eq!(
            read_encoder(&mut host, link),
            legacy::ENCODER_RESET,
            "link {link} at reset"
        );
    }
    // Different motion on every board: 10*L counts up, then 3*L down.
    for link in ALL {
        let b = bus.board(link);
        b.inject_edges(10 * link as u32, true).unwrap();
        b.inject_edges(3 * link as u32, false).unwrap();
    }
    for link in ALL {
        assert_eq!(
            read_encoder(&mut host, link),
            legacy::ENCODER_RESET + 7 * link as u16,
            "link {link}"
        );
    }
}

#[test]
fn encoder_wraps_modulo_65536_both_ways() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[1, 2]).unwrap();
    let mut host = bus.raw_host().unwrap();
    write_then_sync(&mut host, 1, &legacy::encode_preset(1, 0xFFF0));
    write_then_sync(&mut host, 2, &legacy::encode_preset(2, 0x0008));
    bus.board(1).inject_edges(0x28, true).unwrap();
    bus.board(2).inject_edges(0x10, false).unwrap();
    assert_eq!(read_encoder(&mut host, 1), 0x0018, "0xFFF0 + 40 wraps up");
    assert_eq!(read_encoder(&mut host, 2), 0xFFF8, "0x0008 - 16 wraps down");
}

#[test]
fn encoder_preset_per_board() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&ALL).unwrap();
    let mut host = bus.raw_host().unwrap();
    let presets = [0x0000u16, 0x1234, 0x8000, 0xABCD, 0xFFFF, 0x6451];
    for (link, &v) in ALL.iter().zip(&presets) {
        write_then_sync(&mut host, *link, &legacy::encode_preset(*link, v));
    }
    for (link, &v) in ALL.iter().zip(&presets) {
        assert_eq!(read_encoder(&mut host, *link), v, "link {link}");
    }
    // Counting continues from the preset.
    bus.board(5).inject_edges(1, true).unwrap();
    assert_eq!(read_encoder(&mut host, 5), 0x0000, "0xFFFF + 1");
}

#[test]
fn pwm_across_the_range_with_clamping() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&ALL).unwrap();
    let mut host = bus.raw_host().unwrap();
    let values = [
        -5000, -901, -900, -899, -404, -403, -400, -256, -1, 0, 1, 2, 3, 4, 255, 399, 400, 403,
        799, 800, 801, 899, 900, 901, 32767,
    ];
    for (i, &v) in values.iter().enumerate() {
        let link = ALL[i % 6];
        write_then_sync(&mut host, link, &legacy::encode_pwm(link, v));
        let pwm = bus.board(link).pwm_after_last_byte().unwrap();
        let expect = v.clamp(-900, 900);
        assert_eq!(pwm.ccp1con & 0x0F, 0x0C, "CCP1 stays in PWM mode");
        assert_eq!(
            pwm.duty() as i32,
            expect.abs(),
            "value {v} on link {link}: duty"
        );
        assert_eq!(
            pwm.dir_high,
            expect > 0,
            "value {v} on link {link}: direction"
        );
        assert_eq!(pwm.signed(), expect.max(-900));
        assert_eq!(pwm.ccpr1l as i32, expect.abs() >> 2, "CCPR1L = mag >> 2");
    }
    // Six distinct values at once: each board holds its own.
    let per_board = [-900, -333, 0, 1, 402, 900];
    for (link, &v) in ALL.iter().zip(&per_board) {
        host.send(&legacy::encode_pwm(*link, v)).unwrap();
    }
    // Each board is its own process, running at its own pace: one read proves board 6 had
    // all the bytes; every other board is then waited for until it has as many, and checked
    // as those bytes left it (on a loaded machine, 100 ms can pass before the last check,
    // and the command watchdog would have stopped the PWM by then).
    read_adc(&mut host, 6);
    let bytes = bus.board(6).uart_stats().unwrap().1;
    for (link, &v) in ALL.iter().zip(&per_board) {
        let board = bus.board(*link);
        board.wait_bytes_to_pic(bytes).unwrap();
        assert_eq!(
            board.pwm_after_last_byte().unwrap().signed(),
            v,
            "link {link}"
        );
    }
}

/// The PWM pin itself: 10 kHz (200 instruction cycles at Fosc/4 = 2 MHz, PR2 = 0xC7), high
/// for duty/4 cycles (the 10-bit duty counts Fosc periods, 4 per cycle), full on from 800
/// (4 x (PR2 + 1) = 100 %) up to the clamp of 900.
#[test]
fn pwm_pin_runs_at_10_khz_with_the_commanded_duty() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[5]).unwrap();
    let mut host = bus.raw_host().unwrap();
    for v in [
        0, 4, 8, 200, -400, 599, -600, 796, 799, 800, -900, 1000, 0, 900, 100,
    ] {
        write_then_sync(&mut host, 5, &legacy::encode_pwm(5, v));
        // The new duty takes effect at the next period; let a few periods pass.
        bus.board(5).wait_cycles(2000).unwrap();
        let mag = v.clamp(-900, 900).unsigned_abs() as u64;
        let got = bus.board(5).pwm_output().unwrap();
        let expect = match mag {
            0 => PwmOutput::Steady(false),
            800.. => PwmOutput::Steady(true),
            m => PwmOutput::Toggling {
                period: 200,
                high: m / 4,
            },
        };
        assert_eq!(got, expect, "PWM {v}");
    }
}

#[test]
fn adc_reads_an0_left_justified() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[2, 4]).unwrap();
    let mut host = bus.raw_host().unwrap();
    for volts in [0.0, 0.5, 1.25, 2.5, 3.3, 4.0, 5.0] {
        bus.board(2).set_an0(volts).unwrap();
        bus.board(4).set_an0(5.0 - volts).unwrap();
        // The firmware converts continuously (~60 us per conversion); let one finish.
        bus.board(2).wait_cycles(1000).unwrap();
        bus.board(4).wait_cycles(1000).unwrap();
        for (link, v) in [(2u8, volts), (4, 5.0 - volts)] {
            // 10-bit result against Vdd = 5 V, top 8 bits (ADRESH): v / 5 * 1023 >> 2.
            let expect = ((v / 5.0 * 1023.0) as i32) >> 2;
            let got = read_adc(&mut host, link) as i32;
            assert!(
                (got - expect).abs() <= 1,
                "link {link} at {v} V: ADRESH {got:#04x}, expected {expect:#04x} +- 1 LSB"
            );
        }
    }
}

#[test]
fn data_bytes_that_look_like_commands_get_no_reply() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&ALL).unwrap();
    let mut host = bus.raw_host().unwrap();
    // PWM +400 for link 1: hi = 0x64 looks like "link 6, op 4" (read ADC).
    let pwm = legacy::encode_pwm(1, 400);
    assert_eq!(pwm, [0x12, 0x64, 0x04]);
    let stray = host.transact(&pwm, 1, SILENCE).unwrap();
    assert!(stray.is_empty(), "a data byte was answered: {stray:02x?}");
    // As the command left it: the command watchdog stops it 100 ms later.
    bus.board(1).wait_bytes_to_pic(3).unwrap();
    assert_eq!(bus.board(1).pwm_after_last_byte().unwrap().signed(), 400);
    // A preset whose data bytes read as "link 5, op 0" and "link 5, op 1".
    let preset = legacy::encode_preset(2, 0x5051);
    let stray = host.transact(&preset, 1, SILENCE).unwrap();
    assert!(stray.is_empty(), "a data byte was answered: {stray:02x?}");
    // Data bytes that read as PWM commands (0x32 = link 3 op 2, 0x42 = link 4 op 2): a
    // board that took them for commands would swallow the next transaction.
    let preset = legacy::encode_preset(6, 0x3242);
    let stray = host.transact(&preset, 1, SILENCE).unwrap();
    assert!(stray.is_empty(), "a data byte was answered: {stray:02x?}");
    for link in ALL {
        let expect = match link {
            2 => 0x5051,
            6 => 0x3242,
            _ => legacy::ENCODER_RESET,
        };
        assert_eq!(
            read_encoder(&mut host, link),
            expect,
            "link {link} kept framing"
        );
    }
    for link in 2..=6 {
        assert_eq!(
            bus.board(link).pwm().unwrap().duty(),
            0,
            "link {link} untouched"
        );
    }
    // Ops 5..15 carry no data: the next command is still a command.
    let r = host.transact(&[0x35, 0x3F, 0x30], 1, REPLY).unwrap();
    assert_eq!(r, [0x80], "op 0 after ignored ops 5 and 15");
    host.transact(&[0x31], 1, REPLY).unwrap();
}

#[test]
fn missing_board_is_silent_and_the_others_unaffected() {
    let _turn = system_tests::one_at_a_time();
    let links = [1u8, 2, 3, 5, 6];
    let mut bus = LegacyBus::start(&links).unwrap();
    let mut host = bus.raw_host().unwrap();
    let none = host
        .transact(&[legacy::command(4, Op::ReadEncoderHigh)], 1, SILENCE)
        .unwrap();
    assert!(
        none.is_empty(),
        "nobody is at link 4, yet {none:02x?} came back"
    );
    host.send(&legacy::encode_pwm(4, 500)).unwrap();
    for link in links {
        assert_eq!(
            read_encoder(&mut host, link),
            legacy::ENCODER_RESET,
            "link {link}"
        );
        write_then_sync(
            &mut host,
            link,
            &legacy::encode_pwm(link, -(link as i32) * 100),
        );
        assert_eq!(
            bus.board(link).pwm_after_last_byte().unwrap().signed(),
            -(link as i32) * 100
        );
    }
}

/// The firmware's wire-compatible improvement: an idle gap of ~1 ms in the middle of a
/// transaction drops the partial transaction, so a lost byte costs one transaction.
#[test]
fn partial_transaction_is_dropped_after_an_idle_gap() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[1]).unwrap();
    let mut host = bus.raw_host().unwrap();
    host.send(&[legacy::command(1, Op::WritePwm), 0x20])
        .unwrap(); // second byte lost
                   // Once both bytes are in, 4 ms of silence in simulated time (the board's clock,
                   // whatever the machine's load).
    bus.board(1).wait_bytes_to_pic(2).unwrap();
    bus.board(1).wait_cycles(8000).unwrap();
    let r = host
        .transact(&[legacy::command(1, Op::ReadEncoderHigh)], 1, REPLY)
        .unwrap();
    assert_eq!(r, [0x80], "the read after the gap is a command again");
    host.transact(&[legacy::command(1, Op::ReadEncoderLow)], 1, REPLY)
        .unwrap();
    assert_eq!(
        bus.board(1).pwm().unwrap().duty(),
        0,
        "the partial PWM was not applied"
    );
    assert_eq!(bus.board(1).framing_errors().unwrap(), 0);
}
