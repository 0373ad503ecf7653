//! Transaction latency and the 6-joint read+write cycle rate of the legacy bus at 115200
//! baud, measured against six gpsim boards paced to real time. Prints the numbers
//! (`cargo test -p system-tests --test gpsim_timing -- --nocapture`); asserts only what
//! must hold whatever the machine: every reply correct, and no transaction faster than the
//! wire allows (which is what shows the simulation really is paced to real time).

use std::time::{Duration, Instant};

use protocol::legacy;
use system_tests::gpsim::LegacyBus;

const REPLY: Duration = Duration::from_millis(1000);

/// The shortest round trip real-time pacing allows: the wire time of a one-byte
/// transaction, 10 bits to the PIC at 125000 baud (the bridge's rate, see
/// legacy-pic-asm/README.md) plus 10 bits back at 117647 baud, less how far simulated time
/// may run ahead of the wall clock: the bridge's 20 us slack plus one 50 us poll period
/// run at full speed between two checks. (Free-running, the round trip takes ~10 us.)
const MIN_TRANSACTION: Duration = Duration::from_micros(80 + 85 - 20 - 50);

#[test]
fn latency_and_six_joint_cycle_rate_at_115200_baud() {
    let _turn = system_tests::one_at_a_time();
    let links = [1u8, 2, 3, 4, 5, 6];
    let mut bus = LegacyBus::start(&links).unwrap();
    let mut host = bus.raw_host().unwrap();

    // Single-byte transactions (op 0): send, wait for the reply.
    let mut lat = Vec::new();
    for i in 0..300 {
        let link = links[i % 6];
        let t = Instant::now();
        let r = host
            .transact(
                &[legacy::command(link, legacy::Op::ReadEncoderHigh)],
                1,
                REPLY,
            )
            .unwrap();
        lat.push(t.elapsed());
        if r != [0x80] {
            panic!(
                "transaction {i}, link {link}: got {r:02x?} after {:?}\n{}",
                t.elapsed(),
                bus.diagnostics()
            );
        }
    }
    lat.sort();
    let pct = |p: usize| lat[(lat.len() - 1) * p / 100];
    assert!(
        pct(0) >= MIN_TRANSACTION,
        "a transaction took {:?}, less than the wire time {MIN_TRANSACTION:?}: not real time",
        pct(0)
    );

    // The control cycle: for each joint, write PWM (3 bytes, no reply) then read the
    // position (op 0, op 1), one transaction at a time as the reference PC does.
    let run = Duration::from_secs(2);
    let t0 = Instant::now();
    let mut cycles = 0u32;
    while t0.elapsed() < run {
        for &link in &links {
            host.send(&legacy::encode_pwm(link, 100 * link as i32))
                .unwrap();
            let [hi, lo] = legacy::encode_read_encoder(link);
            let h = host.transact(&[hi], 1, REPLY).unwrap();
            let l = host.transact(&[lo], 1, REPLY).unwrap();
            assert_eq!((h.len(), l.len()), (1, 1), "link {link} answered");
            assert_eq!(u16::from_be_bytes([h[0], l[0]]), legacy::ENCODER_RESET);
        }
        cycles += 1;
    }
    let secs = t0.elapsed().as_secs_f64();
    let rate = cycles as f64 / secs;
    // 7 bytes per joint per cycle (protocol::legacy::CYCLE_BYTES_PER_JOINT) at 10 bits.
    let wire_rate = 115_200.0 / (10.0 * 6.0 * legacy::CYCLE_BYTES_PER_JOINT as f64);
    println!(
        "legacy bus, 6 gpsim PIC18F1220 boards paced to real time, 115200 baud:\n  \
         transaction latency (op 0 -> reply, {} samples): min {:?}, median {:?}, p90 {:?}, \
         p99 {:?}, max {:?}\n  \
         6-joint cycle (PWM write + 16-bit read per joint): {rate:.1} cycles/s \
         ({:.2} ms per cycle, {cycles} cycles in {secs:.2} s); bytes alone would allow \
         {wire_rate:.1} cycles/s",
        lat.len(),
        pct(0),
        pct(50),
        pct(90),
        pct(99),
        lat[lat.len() - 1],
        1000.0 / rate,
    );
    assert!(
        rate < wire_rate,
        "{rate:.1} cycles/s is faster than the wire allows ({wire_rate:.1}): not real time"
    );
    for &link in &links {
        assert_eq!(bus.board(link).pwm().unwrap().signed(), 100 * link as i32);
    }
}
