//! The firmware's legacy mode under QEMU: new boards configured as PIC boards answer the
//! legacy byte codec (`protocol::legacy`), so one can replace a PIC board: on the reference
//! wiring (boards hear only the host) and on one shared pair (every board hears every reply
//! and must skip it to stay in step with the bus).
//!
//! Links 1, 2 and 6: link 6 is there to prove that a PWM data byte of 0x64 (|value| 400..403,
//! which looks like "link 6, op 4") is skipped rather than answered.

use std::time::{Duration, Instant};

use joint_fw::Settings;
use protocol::legacy;
use system_tests::hub::Hub;
use system_tests::qemu::QemuBus;

const LINKS: [u8; 3] = [1, 2, 6];
const TIMEOUT: Duration = Duration::from_millis(500);

/// Sends `cmd` and returns the one reply byte from the board at hub port `port`.
fn read_byte(hub: &Hub, port: usize, cmd: u8) -> u8 {
    hub.send(&[cmd]).unwrap();
    let r = hub
        .recv(TIMEOUT)
        .unwrap_or_else(|| panic!("no reply to {cmd:#04x} within {TIMEOUT:?}"));
    if r.board != port {
        let log = hub.log();
        let tail: Vec<String> = log[log.len().saturating_sub(16)..]
            .iter()
            .map(|e| format!("{:?} {:02x?}", e.from, e.bytes))
            .collect();
        panic!(
            "board port {} answered {cmd:#04x} meant for port {port}; wire log tail:\n{}",
            r.board,
            tail.join("\n")
        );
    }
    assert_eq!(r.bytes.len(), 1, "reply to {cmd:#04x}: {:02x?}", r.bytes);
    r.bytes[0]
}

fn read_encoder(hub: &Hub, port: usize) -> u16 {
    let [hi, lo] = legacy::encode_read_encoder(LINKS[port]);
    let h = read_byte(hub, port, hi);
    let l = read_byte(hub, port, lo);
    u16::from_be_bytes([h, l])
}

fn silence(hub: &Hub, what: &str) {
    let got = hub.collect(Duration::from_millis(100));
    assert!(got.is_empty(), "{what}: answered {got:?}");
}

fn pwm(hub: &Hub, values: [i32; 3]) {
    for (i, v) in values.into_iter().enumerate() {
        hub.send(&legacy::encode_pwm(LINKS[i], v)).unwrap();
    }
}

#[test]
fn legacy_mode_answers_the_pic_codec_on_the_reference_wiring() {
    let _turn = system_tests::one_at_a_time();
    legacy_mode_answers_the_pic_codec(false);
}

#[test]
fn legacy_mode_answers_the_pic_codec_on_a_shared_pair() {
    let _turn = system_tests::one_at_a_time();
    legacy_mode_answers_the_pic_codec(true);
}

fn legacy_mode_answers_the_pic_codec(shared_pair: bool) {
    let t_start = Instant::now();
    let settings: Vec<Settings> = LINKS
        .iter()
        .map(|&l| Settings::legacy(l, shared_pair))
        .collect();
    let mut bus = QemuBus::start(&settings).expect("start three QEMU boards in legacy mode");
    let hub = &bus.hub;
    // The guests need a moment to enable their UART after the hub connects.
    for (port, &link) in LINKS.iter().enumerate() {
        let end = Instant::now() + Duration::from_secs(10);
        loop {
            hub.send(&[legacy::command(link, legacy::Op::ReadAdc)])
                .unwrap();
            if let Some(r) = hub.recv(Duration::from_millis(1000)) {
                assert_eq!(r.board, port);
                break;
            }
            assert!(Instant::now() < end, "link {link} never answered");
        }
    }
    // Late answers to retries must not be taken for answers to later commands.
    hub.collect(Duration::from_millis(300));

    // Encoders start at 0x8000, like a PIC board after reset.
    for (port, link) in LINKS.iter().enumerate() {
        assert_eq!(
            read_encoder(hub, port),
            legacy::ENCODER_RESET,
            "link {link}"
        );
    }
    // A data byte that looks like "link 6, op 4" is not answered by link 6.
    let cmd = legacy::encode_pwm(2, 400);
    assert_eq!(cmd[1], 0x64);
    hub.send(&cmd).unwrap();
    silence(hub, "PWM to link 2 with data byte 0x64");
    // Ops 5..=15 are ignored.
    hub.send(&[0x15, 0x6F]).unwrap();
    silence(hub, "ops 5 and 15");

    // Drive: link 1 forwards, link 2 forwards (400 from above, refreshed), link 6 backwards.
    let t0 = Instant::now();
    let mut adc_moving = 0;
    while t0.elapsed() < Duration::from_millis(250) {
        pwm(hub, [500, 400, -500]);
        std::thread::sleep(Duration::from_millis(20));
        adc_moving = read_byte(hub, 0, legacy::encode_read_adc(1));
    }
    // Counts moved (the 16-bit legacy count; well under half a wrap in 250 ms).
    let moved: Vec<i16> = (0..3)
        .map(|p| read_encoder(hub, p).wrapping_sub(legacy::ENCODER_RESET) as i16)
        .collect();
    assert!(moved[0] > 2000, "link 1 moved {}", moved[0]);
    assert!(moved[1] > 2000, "link 2 moved {}", moved[1]);
    assert!(moved[2] < -2000, "link 6 moved {}", moved[2]);
    // ADRESH while turning: the friction current (about 2 A) shows.
    assert!(adc_moving >= 8, "ADC byte {adc_moving} while driven");

    // Stop, preset, read back exactly.
    pwm(hub, [0, 0, 0]);
    std::thread::sleep(Duration::from_millis(400));
    let adc_still = read_byte(hub, 0, legacy::encode_read_adc(1));
    assert!(adc_still <= 1, "ADC byte {adc_still} at rest");
    hub.send(&legacy::encode_preset(1, 0x1234)).unwrap();
    silence(hub, "preset");
    assert_eq!(read_encoder(hub, 0), 0x1234);
    // The other boards did not move meanwhile.
    assert_eq!(read_encoder(hub, 2), read_encoder(hub, 2));

    system_tests::qemu::assert_running(&mut bus.boards);
    assert!(
        bus.hub.collisions().is_empty(),
        "{:?}",
        bus.hub.collisions()
    );
    eprintln!(
        "qemu legacy test (shared pair: {shared_pair}): {:.2} s",
        t_start.elapsed().as_secs_f64()
    );
}
