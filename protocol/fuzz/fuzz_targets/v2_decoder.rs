//! Fuzzes the v2 streaming decoder: any byte stream must be consumed without a panic, yield at
//! most one result per end marker, and every frame it accepts must re-encode to bytes that
//! decode to the same frame.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::v2::{decode_frame, encode_frame, Decoder};

fuzz_target!(|data: &[u8]| {
    let mut d = Decoder::new();
    let mut results = 0usize;
    for &b in data {
        if let Some(r) = d.feed(b) {
            results += 1;
            if let Ok(frame) = r {
                let wire = encode_frame(&frame).expect("an accepted frame re-encodes");
                assert_eq!(decode_frame(&wire), Ok(frame));
            }
        }
    }
    assert!(results <= data.iter().filter(|&&b| b == 0).count());
});
