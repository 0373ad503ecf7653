//! `vservo bus`: talk to joint boards on a bus (scan, read, duty, zero, estop, watch).
//!
//! Safety: every command that drives a joint first arms the boards' watchdogs (v2), keeps
//! refreshing the command while it runs, and sets the duty back to 0 when it ends or on
//! Ctrl-C; if this process dies instead, the watchdog stops the joint within its period.
//! Legacy PIC boards' command watchdog (100 ms unless assembled out) is not configurable:
//! Ctrl-C still sets their PWM to 0.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use protocol::v2::{DEFAULT_WATCHDOG_MS, DUTY_FULL_SCALE};
use serde_json::json;

use crate::bus::{open_port, LegacyClient, MockProtocol, OpenOptions, Transport, V2Client};
use crate::servo::faults::{
    findings, latched_names, names as fault_names, BoardStatus, StopLedger,
};

/// Which protocol the boards speak.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProtocolArg {
    /// Bus protocol v2 (the new boards).
    V2,
    /// The PIC byte protocol (the original boards).
    Legacy,
}

impl From<ProtocolArg> for MockProtocol {
    fn from(p: ProtocolArg) -> Self {
        match p {
            ProtocolArg::V2 => MockProtocol::V2,
            ProtocolArg::Legacy => MockProtocol::Legacy,
        }
    }
}

/// Arguments of `vservo bus`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Serial device, tcp://HOST:PORT (QEMU, `vservo mock-bus`), or `mock` (six simulated
    /// boards in this process).
    #[arg(long)]
    pub port: String,
    /// Baud rate of the bus.
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// Protocol of the boards.
    #[arg(long, value_enum, default_value = "v2")]
    pub protocol: ProtocolArg,
    /// Reply timeout allowance, ms. Legacy: the timeout of each one-byte read. v2: added to
    /// each frame's wire time at --baud. Default: derived from the baud rate and the port
    /// (20 ms of USB/TCP latency on serial and TCP ports, none on `mock`).
    #[arg(long)]
    pub timeout_ms: Option<f64>,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// `vservo bus` subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// List the boards that answer (v2: Identify at addresses 1..=15; legacy: an encoder
    /// read at links 1..=15).
    Scan {
        /// Print JSON.
        #[arg(long)]
        json: bool,
        /// Highest address or link to try.
        #[arg(long, default_value_t = 15)]
        max: u8,
    },
    /// Read the position of each link.
    Read {
        /// Links to read, e.g. 1,2,3 (default 1..=6).
        #[arg(long, value_delimiter = ',')]
        links: Vec<u8>,
        /// Print JSON (legacy: `link`, `raw`, `position` per link).
        #[arg(long)]
        json: bool,
    },
    /// Drive one joint at a duty for a while, then stop it.
    Duty {
        /// Link (board address).
        #[arg(long)]
        link: u8,
        /// Duty in the protocol's native units: ±1000 (v2), PWM ±900 (legacy).
        #[arg(long, allow_negative_numbers = true)]
        value: i32,
        /// Seconds to hold it (refreshed so the watchdog stays fed), then duty 0.
        #[arg(long, default_value_t = 1.0)]
        hold: f64,
    },
    /// Zero one link's encoder (v2: position 0; legacy: preset to 0x8000).
    Zero {
        /// Link (board address).
        #[arg(long)]
        link: u8,
    },
    /// Stop every joint (v2: broadcast emergency stop, latched; legacy: PWM 0 on every link).
    Estop,
    /// Clear the latched faults of one board, or of every board that answers (v2); prints
    /// what each board had latched.
    Clear {
        /// Board address.
        #[arg(long, required_unless_present = "all", conflicts_with = "all")]
        link: Option<u8>,
        /// Every board that answers at addresses 1..=15.
        #[arg(long)]
        all: bool,
    },
    /// Live view of all joints until Ctrl-C, which stops the joints.
    Watch {
        /// Links to show (default 1..=6).
        #[arg(long, value_delimiter = ',')]
        links: Vec<u8>,
        /// Refresh rate, Hz.
        #[arg(long, default_value_t = 10.0)]
        hz: f64,
    },
}

/// Runs `vservo bus`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let opts = OpenOptions {
        baud: args.baud,
        protocol: args.protocol.into(),
        mock_boards: 6,
        latency: None,
    };
    let t = open_port(&args.port, &opts)?;
    let timeout = args
        .timeout_ms
        .map(|ms| Duration::from_secs_f64(ms / 1000.0));
    match args.protocol {
        ProtocolArg::V2 => {
            let mut c = V2Client::new(t);
            if let Some(d) = timeout {
                let mut timing = *c.timing();
                timing.latency = d;
                c = c.with_timing(timing);
            }
            v2(&mut c, args.command)
        }
        ProtocolArg::Legacy => {
            let mut c = LegacyClient::new(t);
            if let Some(d) = timeout {
                c = c.with_read_timeout(d);
            }
            legacy(&mut c, args.command)
        }
    }
}

fn default_links(links: Vec<u8>) -> Vec<u8> {
    if links.is_empty() {
        (1..=6).collect()
    } else {
        links
    }
}

/// A flag set by Ctrl-C (the handler can be installed once per process).
fn ctrl_c_flag() -> anyhow::Result<Arc<AtomicBool>> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst))
        .context("cannot install the Ctrl-C handler")?;
    Ok(stop)
}

fn v2<T: Transport>(c: &mut V2Client<T>, cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Scan { json, max } => {
            let ids = c.scan(max)?;
            // The reads arm the boards' watchdogs; the latch their pause leaves is expected.
            record_clean_stop(c, &ids.iter().map(|i| i.address).collect::<Vec<_>>());
            if json {
                let v: Vec<_> = ids
                    .iter()
                    .map(|i| {
                        json!({"address": i.address, "board_id": i.board_id,
                        "firmware": format!("{}.{}.{}", i.firmware[0], i.firmware[1], i.firmware[2]),
                        "protocol": i.protocol, "uptime_ms": i.uptime_ms,
                        "reset_cause": format!("{:?}", i.reset_cause)})
                    })
                    .collect();
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                println!("{} board(s) on {}", ids.len(), c.transport().port());
                for i in &ids {
                    println!(
                        "  address {:2}  id {:#010x}  firmware {}.{}.{}  up {:.1} s  reset {:?}",
                        i.address,
                        i.board_id,
                        i.firmware[0],
                        i.firmware[1],
                        i.firmware[2],
                        i.uptime_ms as f64 / 1000.0,
                        i.reset_cause
                    );
                }
            }
        }
        Command::Read { links, json } => {
            let mut out = Vec::new();
            for l in default_links(links) {
                out.push((l, c.state(l)?));
            }
            record_clean_stop(c, &out.iter().map(|(l, _)| *l).collect::<Vec<_>>());
            if json {
                let v: Vec<_> = out
                    .iter()
                    .map(|(l, s)| {
                        json!({"link": l, "position": s.position, "velocity": s.velocity,
                        "duty": s.duty, "adc": s.adc, "faults": s.faults.0})
                    })
                    .collect();
                println!("{}", serde_json::to_string_pretty(&v)?);
            } else {
                for (l, s) in &out {
                    println!(
                        "link {l}: position {} counts  velocity {} counts/s  duty {}  adc {}  faults {}",
                        s.position, s.velocity, s.duty, s.adc, fault_names(s.faults)
                    );
                }
            }
        }
        Command::Duty { link, value, hold } => {
            let limit = DUTY_FULL_SCALE as i32;
            if !(-limit..=limit).contains(&value) {
                bail!("--value {value}: v2 duties are -{limit}..={limit} (0.1 % units)");
            }
            let stop = ctrl_c_flag()?;
            prepare_v2(c, link)?;
            let start = c.transport().now();
            let end = start + Duration::from_secs_f64(hold.max(0.0));
            let period = Duration::from_millis(DEFAULT_WATCHDOG_MS as u64 / 5);
            let mut result = Ok(());
            while c.transport().now() < end && !stop.load(Ordering::SeqCst) {
                if let Err(e) = c.set_duty(link, value as i16) {
                    result = Err(e);
                    break;
                }
                let next = c.transport().now() + period;
                c.transport_mut().wait_until(next.min(end));
            }
            let stopped = c.set_duty(link, 0);
            result?;
            stopped?;
            record_clean_stop(c, &[link]);
            let held = (c.transport().now() - start).as_secs_f64();
            println!("link {link}: drove at {value} for {held:.2} s, duty now 0");
        }
        Command::Zero { link } => {
            c.set_position(link, 0)?;
            println!("link {link}: position zeroed");
        }
        Command::Estop => {
            c.estop()?;
            println!("emergency stop sent (latched on every board until `clear`)");
        }
        Command::Clear { link, all } => {
            let links = match link {
                Some(l) if !all => vec![l],
                _ => c
                    .scan(protocol::v2::MAX_ADDRESS)?
                    .iter()
                    .map(|i| i.address)
                    .collect(),
            };
            if links.is_empty() {
                bail!("port {}: no board answered", c.transport().port());
            }
            for l in links {
                let had = c.state(l)?.faults;
                let now = c.clear_faults(l)?;
                let what = if had.latched() {
                    format!("cleared {}", latched_names(had))
                } else {
                    "no latched fault".into()
                };
                println!("link {l}: {what}; faults now {}", fault_names(now));
            }
        }
        Command::Watch { links, hz } => {
            let links = default_links(links);
            let stop = ctrl_c_flag()?;
            let period = Duration::from_secs_f64(1.0 / hz.clamp(0.1, 1000.0));
            // Reads neither feed nor arm a board's watchdog (only motion commands do), so
            // watching leaves the boards' configuration alone and cannot keep a joint driven
            // by another tool alive.
            let t0 = c.transport().now();
            while !stop.load(Ordering::SeqCst) {
                let mut line = format!("{:8.2} s ", (c.transport().now() - t0).as_secs_f64());
                for &l in &links {
                    match c.state(l) {
                        Ok(s) => {
                            line += &format!(
                                " | {l}: {:>8} {:>5}‰ {}",
                                s.position,
                                s.duty,
                                fault_names(s.faults)
                            )
                        }
                        Err(_) => line += &format!(" | {l}: (no reply)"),
                    }
                }
                println!("{line}");
                let next = c.transport().now() + period;
                c.transport_mut().wait_until(next);
            }
            let zeros = vec![0i16; links.iter().copied().max().unwrap_or(0) as usize];
            c.sync(&zeros)?;
            c.sync(&zeros)?;
            record_clean_stop(c, &links);
            eprintln!("stopped: duty 0 on links {links:?}; {}", c.stats());
        }
    }
    Ok(())
}

/// A board's faults and identity, for the start-up check and the clean-stop record.
fn board_status<T: Transport>(c: &mut V2Client<T>, link: u8) -> anyhow::Result<BoardStatus> {
    let id = c.identify(link)?;
    let s = c.state(link)?;
    Ok(BoardStatus {
        joint: link as usize,
        address: link,
        faults: s.faults,
        board_id: id.board_id,
        uptime_ms: id.uptime_ms,
        watchdog_trips: s.errors.watchdog_trips,
    })
}

/// Records that `links` were left cleanly, so that the watchdog latch the pause leaves does not
/// block the next start ([`crate::servo::faults`]); a failure only warns.
fn record_clean_stop<T: Transport>(c: &mut V2Client<T>, links: &[u8]) {
    let Some(ledger) = StopLedger::default_location() else {
        return;
    };
    let port = c.transport().port().to_string();
    let status: anyhow::Result<Vec<BoardStatus>> =
        links.iter().map(|&l| board_status(c, l)).collect();
    if let Err(e) = status.and_then(|s| ledger.record(&port, &s)) {
        eprintln!("warning: the clean stop was not recorded ({e})");
    }
}

/// Before driving: a latched fault stops the command (the operator clears it with `clear`),
/// except the watchdog latch the last clean stop left, which is cleared and said so; then
/// the watchdog is armed.
fn prepare_v2<T: Transport>(c: &mut V2Client<T>, link: u8) -> anyhow::Result<()> {
    let port = c.transport().port().to_string();
    let status = board_status(c, link)?;
    let last = StopLedger::default_location()
        .map(|l| l.last(&port))
        .unwrap_or_default();
    if let Some(f) = findings(&[status], &last).first() {
        if !f.expected {
            bail!(
                "port {port}: link {link}: {} latched; check the joint, then clear it with \
                 `vservo bus --port {port} clear --link {link}`",
                latched_names(status.faults)
            );
        }
        c.clear_faults(link)?;
        println!("link {link}: cleared the watchdog latch left by the last clean stop");
    }
    c.arm_watchdog(link, DEFAULT_WATCHDOG_MS)?;
    Ok(())
}

fn legacy<T: Transport>(c: &mut LegacyClient<T>, cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Scan { json, max } => {
            let found = c.scan(max)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&found)?);
            } else {
                println!(
                    "{} legacy board(s) on {}",
                    found.len(),
                    c.transport().port()
                );
                for r in &found {
                    println!("  link {:2}  encoder {:#06x}", r.link, r.raw);
                }
            }
        }
        Command::Read { links, json } => {
            let mut out = Vec::new();
            for l in default_links(links) {
                out.push(c.read_encoder(l)?);
            }
            if json {
                println!("{}", serde_json::to_string_pretty(&out)?);
            } else {
                for r in &out {
                    println!(
                        "link {}: raw {:#06x}  position {}",
                        r.link, r.raw, r.position
                    );
                }
            }
        }
        Command::Duty { link, value, hold } => {
            let limit = protocol::legacy::PWM_CLAMP as i32;
            if !(-limit..=limit).contains(&value) {
                bail!("--value {value}: legacy PWM values are -{limit}..={limit}");
            }
            let stop = ctrl_c_flag()?;
            let start = c.transport().now();
            let end = start + Duration::from_secs_f64(hold.max(0.0));
            let mut result = Ok(());
            while c.transport().now() < end && !stop.load(Ordering::SeqCst) {
                if let Err(e) = c.write_pwm(link, value) {
                    result = Err(e);
                    break;
                }
                let next = c.transport().now() + Duration::from_millis(20);
                c.transport_mut().wait_until(next.min(end));
            }
            let stopped = c.stop(&[link]);
            result?;
            stopped?;
            let held = (c.transport().now() - start).as_secs_f64();
            println!("link {link}: drove at PWM {value} for {held:.2} s, PWM now 0");
        }
        Command::Zero { link } => {
            c.zero(link)?;
            println!("link {link}: encoder preset to 0x8000 (position 0)");
        }
        Command::Estop => {
            let all: Vec<u8> = (1..=protocol::legacy::MAX_LINK).collect();
            c.stop(&all)?;
            println!("PWM 0 sent to links 1..=15");
        }
        Command::Clear { .. } => bail!("legacy boards have no latched faults to clear"),
        Command::Watch { links, hz } => {
            let links = default_links(links);
            let stop = ctrl_c_flag()?;
            let period = Duration::from_secs_f64(1.0 / hz.clamp(0.1, 1000.0));
            let t0 = c.transport().now();
            while !stop.load(Ordering::SeqCst) {
                let mut line = format!("{:8.2} s ", (c.transport().now() - t0).as_secs_f64());
                for &l in &links {
                    match c.read_encoder(l) {
                        Ok(r) => line += &format!(" | {l}: {:>8}", r.position),
                        Err(_) => {
                            c.recover(l)?;
                            line += &format!(" | {l}: (no reply)");
                        }
                    }
                }
                println!("{line}");
                let next = c.transport().now() + period;
                c.transport_mut().wait_until(next);
            }
            c.stop(&links)?;
            eprintln!("stopped: PWM 0 on links {links:?}; {}", c.stats());
        }
    }
    Ok(())
}
