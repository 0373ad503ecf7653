//! The host's compatibility mode (`host::bus::LegacyClient` over a TCP transport) against
//! six PIC18F1220 boards simulated by gpsim, running the real legacy firmware
//! (legacy-pic-asm/joint.asm), paced to real time behind a hub that plays the shared wire.

use std::time::{Duration, Instant};

use protocol::legacy;
use system_tests::gpsim::LegacyBus;
use vservo::bus::transport::TcpTransport;
use vservo::bus::{BusError, LegacyClient, Transport};

const ALL: [u8; 6] = [1, 2, 3, 4, 5, 6];

fn client(bus: &LegacyBus) -> LegacyClient<TcpTransport> {
    let t = TcpTransport::connect(&bus.host_addr().to_string(), legacy::BAUD).unwrap();
    // The hub and six paced simulators add scheduling delay on a loaded machine.
    LegacyClient::new(t).with_read_timeout(Duration::from_millis(1000))
}

/// A read of the same board after a write proves the write's bytes were handled (each
/// board is its own process and handles its bytes in order).
fn sync(c: &mut LegacyClient<TcpTransport>, link: u8) {
    c.read_adc(link).unwrap();
}

/// Waits until `link`'s board has every byte the client sent (it handles each within
/// microseconds), without a transaction: a PWM written by a cycle is then checked at once,
/// before the board's 100 ms command watchdog stops it, even on a loaded machine.
fn handled(bus: &mut LegacyBus, c: &LegacyClient<TcpTransport>, link: u8) {
    bus.board(link)
        .wait_bytes_to_pic(c.stats().bytes_out)
        .unwrap();
}

#[test]
fn encoders_after_injected_edges_both_ways_and_across_the_wrap() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&ALL).unwrap();
    let mut c = client(&bus);
    for link in ALL {
        let r = c.read_encoder(link).unwrap();
        assert_eq!(
            (r.raw, r.position),
            (legacy::ENCODER_RESET, 0),
            "link {link}"
        );
    }
    for link in ALL {
        bus.board(link)
            .inject_edges(10 * link as u32, true)
            .unwrap();
        bus.board(link)
            .inject_edges(3 * link as u32, false)
            .unwrap();
    }
    for link in ALL {
        let r = c.read_encoder(link).unwrap();
        assert_eq!(r.position, 7 * link as i64, "link {link}: +10L -3L");
    }

    // Across the 16-bit wrap, both ways: the board wraps, the host unwraps.
    c.preset_encoder(1, 0xFFF0).unwrap();
    c.preset_encoder(2, 0x0008).unwrap();
    sync(&mut c, 1);
    sync(&mut c, 2);
    bus.board(1).inject_edges(0x28, true).unwrap();
    bus.board(2).inject_edges(0x10, false).unwrap();
    let up = c.read_encoder(1).unwrap();
    assert_eq!(up.raw, 0x0018);
    assert_eq!(up.position, 0xFFF0 - 0x8000 + 0x28, "unwrapped upwards");
    let down = c.read_encoder(2).unwrap();
    assert_eq!(down.raw, 0xFFF8);
    assert_eq!(down.position, 0x0008 - 0x8000 - 0x10, "unwrapped downwards");

    // A long motion read twice: 40000 counts, more than the counter holds.
    c.zero(3).unwrap();
    sync(&mut c, 3);
    bus.board(3).inject_edges(20_000, true).unwrap();
    assert_eq!(c.read_encoder(3).unwrap().position, 20_000);
    bus.board(3).inject_edges(20_000, true).unwrap();
    let r = c.read_encoder(3).unwrap();
    assert_eq!(
        (r.raw, r.position),
        (0x8000u16.wrapping_add(40_000), 40_000)
    );
    assert_eq!(c.stats().timeouts + c.stats().unexpected, 0);
}

#[test]
fn pwm_written_across_the_range_with_clamping() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&ALL).unwrap();
    let mut c = client(&bus);
    let mut values: Vec<i32> = (-900..=900).step_by(75).collect();
    values.extend([
        -5000, -901, -403, -400, -1, 0, 1, 3, 400, 403, 799, 800, 901, 5000,
    ]);
    for (i, &v) in values.iter().enumerate() {
        let link = ALL[i % 6];
        c.write_pwm(link, v).unwrap();
        handled(&mut bus, &c, link);
        let pwm = bus.board(link).pwm_after_last_byte().unwrap();
        let expect = v.clamp(-900, 900);
        assert_eq!(pwm.ccp1con & 0x0F, 0x0C, "CCP1 in PWM mode");
        assert_eq!(pwm.ccpr1l as i32, expect.abs() >> 2, "{v}: CCPR1L");
        assert_eq!(pwm.duty() as i32, expect.abs(), "{v}: 10-bit duty");
        assert_eq!(pwm.dir_high, expect > 0, "{v}: direction pin");
    }
    c.stop(&ALL).unwrap();
    for link in ALL {
        sync(&mut c, link);
        assert_eq!(
            bus.board(link).pwm().unwrap().duty(),
            0,
            "link {link} stopped"
        );
    }
}

#[test]
fn adc_at_known_voltages() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[3, 6]).unwrap();
    let mut c = client(&bus);
    for volts in [0.0, 0.7, 1.65, 2.5, 3.3, 4.2, 5.0] {
        bus.board(3).set_an0(volts).unwrap();
        bus.board(6).set_an0(5.0 - volts).unwrap();
        // The firmware converts continuously (~60 us per conversion); let one finish.
        bus.board(3).wait_cycles(1000).unwrap();
        bus.board(6).wait_cycles(1000).unwrap();
        for (link, v) in [(3u8, volts), (6, 5.0 - volts)] {
            let expect = ((v / 5.0 * 1023.0) as i32) >> 2; // ADRESH, Vref = Vdd = 5 V
            let got = c.read_adc(link).unwrap() as i32;
            assert!(
                (got - expect).abs() <= 1,
                "link {link} at {v} V: ADRESH {got}, expected {expect} +- 1"
            );
        }
    }
}

/// Nothing arrives on the wire for 30 ms (a board answering a data byte would reply within
/// half a millisecond).
fn assert_silent(c: &mut LegacyClient<TcpTransport>, after: &str) {
    let t = c.transport_mut();
    let deadline = t.now() + Duration::from_millis(30);
    let mut buf = [0u8; 16];
    let n = t.recv(&mut buf, deadline).unwrap();
    assert_eq!(n, 0, "after {after}: stray reply {:02x?}", &buf[..n]);
}

#[test]
fn no_cross_talk_from_data_bytes_that_look_like_commands() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&ALL).unwrap();
    let mut c = client(&bus);
    // PWM 400..=403 to link 1: hi = 0x64 reads as "link 6, op 4"; -256: hi = 0x40 reads as
    // "link 4, op 0"; a preset of 0x5051 has data bytes reading as link 5 ops 0 and 1.
    for v in [400, 401, 402, 403, -256, 64 * 4] {
        c.write_pwm(1, v).unwrap();
        assert_silent(&mut c, &format!("PWM {v} to link 1"));
        // As the command left it: the board's command watchdog stops it 100 ms later.
        handled(&mut bus, &c, 1);
        assert_eq!(
            bus.board(1).pwm_after_last_byte().unwrap().signed(),
            v,
            "link 1 got {v}"
        );
        for link in [6, 4, 1] {
            c.read_encoder(link).unwrap();
        }
    }
    c.preset_encoder(2, 0x5051).unwrap();
    assert_silent(&mut c, "preset 0x5051 to link 2");
    for link in [5, 2] {
        let r = c.read_encoder(link).unwrap();
        let expect = if link == 2 { 0x5051 } else { 0x8000 };
        assert_eq!(r.raw, expect, "link {link}");
    }
    assert_eq!(c.stats().unexpected, 0, "no stray bytes");
    for link in 2..=6 {
        assert_eq!(
            bus.board(link).pwm().unwrap().duty(),
            0,
            "link {link} untouched"
        );
    }
}

#[test]
fn missing_board_reported_and_the_others_unaffected() {
    let _turn = system_tests::one_at_a_time();
    let present = [1u8, 2, 3, 5, 6];
    let mut bus = LegacyBus::start(&present).unwrap();
    let mut c = client(&bus);
    let commands: Vec<(u8, i32)> = ALL.iter().map(|&l| (l, 100 * l as i32)).collect();
    for _ in 0..3 {
        let cycle = c.cycle(&commands).unwrap();
        for (link, result) in &cycle.readings {
            match (link, result) {
                (4, Err(BusError::Timeout { link: 4, .. })) => {
                    let msg = result.as_ref().unwrap_err().to_string();
                    assert!(msg.contains("link 4"), "error names the link: {msg}");
                }
                (4, other) => panic!("link 4 is missing, got {other:?}"),
                (l, Ok(r)) => assert_eq!(r.position, 0, "link {l}"),
                (l, Err(e)) => panic!("link {l} is present, got {e}"),
            }
        }
    }
    // What each board last drove with: link 4's timeout and recovery (a second each here,
    // for a loaded machine) outlast the boards' 100 ms command watchdog, which has stopped
    // the links written before them since.
    for link in present {
        handled(&mut bus, &c, link);
        let pwm = bus.board(link).last_driven_pwm().unwrap();
        assert_eq!(
            pwm.map(|p| p.signed()),
            Some(100 * link as i32),
            "link {link} got its PWM"
        );
    }
    assert_eq!(
        c.stats().timeouts,
        3,
        "one timeout per cycle, for link 4 only"
    );
}

/// Transaction latency and the 6-joint read+write cycle rate through the host client at
/// 115200 baud, the simulation paced to real time. Prints the numbers (`-- --nocapture`).
#[test]
fn cycle_rate_through_the_host_client() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&ALL).unwrap();
    let mut c = client(&bus);
    let mut lat = Vec::new();
    for i in 0..120 {
        let t = Instant::now();
        c.read_adc(ALL[i % 6]).unwrap();
        lat.push(t.elapsed());
    }
    lat.sort();
    let commands: Vec<(u8, i32)> = ALL.iter().map(|&l| (l, -50 * l as i32)).collect();
    let t0 = Instant::now();
    let mut n = 0u32;
    while t0.elapsed() < Duration::from_secs(2) {
        let cycle = c.cycle(&commands).unwrap();
        assert!(cycle.readings.iter().all(|(_, r)| r.is_ok()));
        n += 1;
    }
    let rate = n as f64 / t0.elapsed().as_secs_f64();
    println!(
        "host LegacyClient over TCP, 6 gpsim boards, real time, 115200 baud: one-byte \
         transaction median {:?} (p90 {:?}); 6-joint read+write cycle {rate:.1} /s \
         ({:.2} ms), max cycle {:?}",
        lat[lat.len() / 2],
        lat[lat.len() * 9 / 10],
        1000.0 / rate,
        c.stats().max_cycle
    );
    // What each board last drove with (the boards' 100 ms command watchdog may have stopped
    // a link since, if the last cycle was slower than that on a loaded machine).
    for link in ALL {
        handled(&mut bus, &c, link);
        let pwm = bus.board(link).last_driven_pwm().unwrap();
        assert_eq!(
            pwm.map(|p| p.signed()),
            Some(-50 * link as i32),
            "link {link}"
        );
    }
}
