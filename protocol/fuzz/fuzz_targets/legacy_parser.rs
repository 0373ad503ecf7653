//! Fuzzes the legacy board-side parser: any byte stream, on either wiring, never panics, and
//! after `resync` the parser answers the next command for its link.
#![no_main]

use libfuzzer_sys::fuzz_target;
use protocol::legacy::{encode_read_adc, BoardEvent, BoardParser};

fuzz_target!(|data: &[u8]| {
    let link = data.first().map_or(1, |b| b & 0x0F);
    for mut p in [
        BoardParser::new(link),
        BoardParser::new(link).hearing_replies(),
    ] {
        for &b in data {
            let _ = p.feed(b);
        }
        p.resync();
        assert_eq!(p.feed(encode_read_adc(link)), Some(BoardEvent::ReadAdc));
    }
});
