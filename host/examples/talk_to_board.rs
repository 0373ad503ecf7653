//! Talk to v2 joint boards with the library alone: scan, configure, drive one joint for half a
//! second through sync cycles, read its state, stop.
//!
//! ```text
//! cargo run -p host --example talk_to_board                       # six simulated boards
//! cargo run -p host --example talk_to_board -- tcp://127.0.0.1:7000  # `vservo mock-bus`, QEMU
//! cargo run -p host --example talk_to_board -- /dev/ttyUSB0       # a real bus (the joint moves!)
//! ```

use std::time::{Duration, Instant};

use protocol::v2::Config;
use vservo::bus::{open_port, MockProtocol, OpenOptions, V2Client};

fn main() -> anyhow::Result<()> {
    let port = std::env::args().nth(1).unwrap_or_else(|| "mock".into());
    let opts = OpenOptions {
        baud: 115_200,
        protocol: MockProtocol::V2,
        mock_boards: 6,
        latency: None,
    };
    let mut bus = V2Client::new(open_port(&port, &opts)?);

    let boards = bus.scan(15)?;
    println!("{port}: {} board(s)", boards.len());
    for id in &boards {
        println!(
            "  address {}: firmware {:?}, id {:08x}, up {} ms, last reset {:?}",
            id.address, id.firmware, id.board_id, id.uptime_ms, id.reset_cause
        );
    }
    let Some(first) = boards.first() else {
        return Ok(());
    };
    // Every board starts unconfigured and refuses to drive until it accepts a configuration.
    for id in &boards {
        bus.configure(id.address, Config::default())?;
    }
    // Drive the first board at 20 % for half a second: a sync every 10 ms feeds its watchdog
    // (100 ms by default); the other boards get duty 0.
    let mut duties = vec![0i16; usize::from(first.address)];
    duties[usize::from(first.address) - 1] = 200;
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_millis(500) {
        bus.sync(&duties)?;
        std::thread::sleep(Duration::from_millis(10));
    }
    let s = bus.state(first.address)?;
    println!(
        "address {} after 0.5 s at duty 200: position {} counts, velocity {} counts/s, faults [{}]",
        first.address,
        s.position,
        s.velocity,
        s.faults.names().collect::<Vec<_>>().join(", ")
    );
    bus.set_duty(first.address, 0)?;
    Ok(())
}
