//! Sync-cycle time on the mock bus against the wire minimum (bytes × 10 / baud).
//!
//! The mock bus runs in virtual time, so two numbers come out per baud rate:
//! - the simulated cycle time (what the cycle would take on a real wire with these boards:
//!   request, turnarounds, slots) over the wire minimum of the bytes moved, printed once;
//! - the host CPU cost of one simulated cycle (client, six board cores, wire), measured by
//!   criterion: how fast the closed-loop simulator can run the bus.

use std::hint::black_box;
use std::time::Duration;

use criterion::{criterion_group, criterion_main, Criterion};
use vservo_bus::mock::MockBus;
use vservo_bus::timing::wire_time;
use vservo_bus::{LegacyClient, V2Client};

const BAUDS: [u32; 3] = [115_200, 1_000_000, 3_000_000];

/// Six configured boards (a board drives nothing until a host has configured it).
fn configured(bus: &MockBus) -> V2Client<vservo_bus::transport::MockPort> {
    let mut c = V2Client::new(bus.port());
    for a in 1..=6 {
        c.configure(a, protocol::v2::Config::default())
            .expect("configure");
    }
    c
}

fn report_v2(baud: u32) {
    let bus = MockBus::v2(6, baud);
    let mut c = configured(&bus);
    let duties = [300, -300, 200, -200, 100, -100];
    let n = 2000;
    let (mut sim, mut bytes) = (Duration::ZERO, 0usize);
    for _ in 0..n {
        let r = c.sync(&duties).expect("sync");
        assert!(r.complete(), "incomplete cycle at {baud} baud");
        sim += r.duration;
        bytes += r.bytes;
    }
    let sim = sim / n;
    let min = wire_time(bytes / n as usize, baud);
    println!(
        "v2 sync, 6 boards, {baud} baud: {} bytes/cycle, simulated cycle {:.1} µs, wire minimum {:.1} µs, ratio {:.2}, {:.0} Hz",
        bytes / n as usize,
        sim.as_secs_f64() * 1e6,
        min.as_secs_f64() * 1e6,
        sim.as_secs_f64() / min.as_secs_f64(),
        1.0 / sim.as_secs_f64()
    );
}

fn report_legacy() {
    let bus = MockBus::legacy(6, 115_200);
    let mut c = LegacyClient::new(bus.port());
    let cmds: Vec<(u8, i32)> = (1..=6).map(|l| (l, 200)).collect();
    let n = 500;
    let mut sim = Duration::ZERO;
    for _ in 0..n {
        let r = c.cycle(&cmds).expect("cycle");
        assert!(r.readings.iter().all(|(_, r)| r.is_ok()));
        sim += r.duration;
    }
    let sim = sim / n;
    let bytes = 6 * protocol::legacy::CYCLE_BYTES_PER_JOINT;
    let min = wire_time(bytes, 115_200);
    println!(
        "legacy cycle, 6 boards, 115200 baud: {bytes} bytes/cycle, simulated cycle {:.1} µs, wire minimum {:.1} µs, ratio {:.2}",
        sim.as_secs_f64() * 1e6,
        min.as_secs_f64() * 1e6,
        sim.as_secs_f64() / min.as_secs_f64()
    );
}

fn bench(c: &mut Criterion) {
    for baud in BAUDS {
        report_v2(baud);
    }
    report_legacy();
    let mut g = c.benchmark_group("bus_sync_cpu");
    for baud in BAUDS {
        let bus = MockBus::v2(6, baud);
        let mut client = configured(&bus);
        let duties = [300, -300, 200, -200, 100, -100];
        g.bench_function(format!("v2_6_boards_{baud}"), |b| {
            b.iter(|| black_box(client.sync(black_box(&duties)).expect("sync")))
        });
    }
    let bus = MockBus::legacy(6, 115_200);
    let mut client = LegacyClient::new(bus.port());
    let cmds: Vec<(u8, i32)> = (1..=6).map(|l| (l, 200)).collect();
    g.bench_function("legacy_6_boards_115200", |b| {
        b.iter(|| black_box(client.cycle(black_box(&cmds)).expect("cycle")))
    });
    g.finish();
}

// No criterion plots. Built alone, this crate's criterion has none; in a workspace-wide build it
// shares the host's plotters, whose `ab_glyph` text (for `vservo sim`'s figures) needs a
// registered font that criterion does not register. The numbers are what count.
criterion_group! {
    name = benches;
    config = Criterion::default().without_plots();
    targets = bench
}
criterion_main!(benches);
