//! Bytes on the wire of one 6-joint sync cycle (broadcast request plus six replies), against
//! the legacy protocol's 42 bytes per cycle (6 × (2 read commands + 2 replies + 3 PWM bytes)).
//! The README quotes the figures this prints.

use protocol::{legacy, v2::*};

/// Framing per v2 frame: header, message tag, CRC (2), COBS code byte, end marker.
const FRAMING_PER_FRAME: usize = 6;

fn cycle_bytes(duties: [i16; 6], positions: [i32; 6]) -> usize {
    let req = encode_frame(&Frame::Request {
        to: Address::Broadcast,
        msg: Request::Sync(Sync {
            duties: heapless::Vec::from_slice(&duties).unwrap(),
        }),
    })
    .unwrap();
    let replies: usize = positions
        .iter()
        .enumerate()
        .map(|(i, &position)| {
            encode_frame(&Frame::Response {
                from: i as u8 + 1,
                msg: Response::Sync(SyncState {
                    position,
                    faults: Faults::NONE,
                }),
            })
            .unwrap()
            .len()
        })
        .sum();
    req.len() + replies
}

#[test]
fn sync_cycle_fits_the_legacy_budget_plus_framing() {
    let legacy_bytes = 6 * legacy::CYCLE_BYTES_PER_JOINT;
    assert_eq!(legacy_bytes, 42);
    // Worst case the budget is stated for: full-scale duties and positions up to ±2^20 counts
    // (a PUMA joint's whole range at 248 k counts per joint turn).
    let worst = cycle_bytes([-1000, 1000, -1000, 1000, -1000, 1000], [-(1 << 20) + 1; 6]);
    let typical = cycle_bytes(
        [120, -340, 15, 0, 800, -60],
        [1234, -56_789, 100_000, -3, 0, 42],
    );
    let budget = legacy_bytes + 7 * FRAMING_PER_FRAME;
    println!(
        "6-joint sync cycle: {typical} bytes typical, {worst} worst case; legacy {legacy_bytes} \
         bytes; budget {legacy_bytes} + 7 frames x {FRAMING_PER_FRAME} framing = {budget}"
    );
    for baud in [115_200u64, 1_000_000, 3_000_000] {
        let us = worst as u64 * 10 * 1_000_000 / baud;
        // Each of the six replies waits the boards' default reply delay first: one character
        // time, rounded up to the µs (PROTOCOL.md "Reply delay").
        let delay_us = 6 * (10 * 1_000_000u64).div_ceil(baud);
        println!(
            "  at {baud} baud: wire time {us} us (worst case), with the six reply delays {} us \
             -> {} Hz max",
            us + delay_us,
            1_000_000 / (us + delay_us)
        );
    }
    assert!(worst <= budget, "{worst} > {budget}");
    // The budget holds for |position| < 2^20: zig-zag(2^20) = 2^21 needs a fourth varint byte,
    // and a full-range i32 a fifth (PROTOCOL.md, "Budget").
    let full = [-1000, 1000, -1000, 1000, -1000, 1000];
    let at_2_20 = cycle_bytes(full, [1 << 20; 6]);
    let at_i32 = cycle_bytes(full, [i32::MIN; 6]);
    println!("  positions at 2^20: {at_2_20} bytes; at i32::MIN: {at_i32} bytes");
    assert_eq!(at_2_20, worst + 6);
    assert_eq!(at_i32, worst + 12);
    assert!(at_2_20 > budget);
    // At 1 Mbaud the worst-case cycle, reply delays included, fits in 1 ms.
    assert!(worst * 10 + 6 * 10 <= 1000);
}
