//! `vservo mock-bus`: serve simulated joint boards to other programs, over TCP or a pty,
//! paced to the wall clock.

use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context};
use serialport::SerialPort;

use super::bus::ProtocolArg;
use crate::bus::mock::{serve_stream, LineFaults, MockBus};

/// Arguments of `vservo mock-bus`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Number of boards (addresses / links 1..=N).
    #[arg(long, default_value_t = 6)]
    pub boards: u8,
    /// Protocol of the boards.
    #[arg(long, value_enum, default_value = "v2")]
    pub protocol: ProtocolArg,
    /// Legacy boards: the original PIC model (no watchdog, no gap resynchronisation)
    /// instead of the new firmware in legacy mode.
    #[arg(long)]
    pub pic: bool,
    /// Baud rate of the simulated wire (sets byte timing).
    #[arg(long, default_value_t = 115_200)]
    pub baud: u32,
    /// Listen on tcp://HOST:PORT (one client at a time).
    #[arg(long, conflicts_with = "pty")]
    pub listen: Option<String>,
    /// Serve on a new pseudo-terminal; its path is printed on the first line of stdout.
    #[arg(long)]
    pub pty: bool,
    /// Line noise: probability of each bit flipping.
    #[arg(long, default_value_t = 0.0)]
    pub bit_error_rate: f64,
    /// Line noise: probability of a byte being lost.
    #[arg(long, default_value_t = 0.0)]
    pub drop_rate: f64,
    /// Boards that never answer, e.g. 3,5.
    #[arg(long, value_delimiter = ',')]
    pub silent: Vec<u8>,
    /// Seed of the line noise.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

/// Runs `vservo mock-bus`.
pub fn run(args: Args) -> anyhow::Result<()> {
    crate::bus::transport::check_baud("mock-bus", args.baud)?;
    if !(1..=15).contains(&args.boards) {
        bail!("--boards {}: 1..=15 boards fit on one bus", args.boards);
    }
    for p in [args.bit_error_rate, args.drop_rate] {
        if !(0.0..=1.0).contains(&p) {
            bail!("--bit-error-rate and --drop-rate are probabilities (0..=1), got {p}");
        }
    }
    let bus = match (args.protocol, args.pic) {
        (ProtocolArg::V2, false) => MockBus::v2(args.boards, args.baud),
        (ProtocolArg::V2, true) => bail!("--pic needs --protocol legacy"),
        (ProtocolArg::Legacy, false) => MockBus::legacy(args.boards, args.baud),
        (ProtocolArg::Legacy, true) => MockBus::pic(args.boards, args.baud),
    }
    .with_seed(args.seed);
    bus.set_line_faults(LineFaults {
        bit_error_rate: args.bit_error_rate,
        drop_rate: args.drop_rate,
    });
    for &s in &args.silent {
        bus.set_silent(s, true);
    }
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    ctrlc::set_handler(move || s.store(true, Ordering::SeqCst))
        .context("cannot install the Ctrl-C handler")?;
    let what = format!(
        "{} {:?} board(s) at {} baud",
        args.boards, args.protocol, args.baud
    );
    if args.pty {
        let (mut master, slave) =
            serialport::TTYPort::pair().context("cannot open a pseudo-terminal")?;
        let path = slave.name().context("the pseudo-terminal has no name")?;
        println!("{path}");
        eprintln!("serving {what} on {path} (Ctrl-C to stop)");
        // `slave` stays open so the pty lives while clients come and go.
        let stats =
            serve_stream(&bus, &mut master, &stop).with_context(|| format!("pty {path}"))?;
        drop(slave);
        eprintln!(
            "stopped: {} bytes in, {} bytes out",
            stats.bytes_in, stats.bytes_out
        );
        return Ok(());
    }
    let Some(listen) = args.listen else {
        bail!("give --listen tcp://HOST:PORT or --pty");
    };
    let addr = listen
        .strip_prefix("tcp://")
        .with_context(|| format!("--listen {listen}: expected tcp://HOST:PORT"))?;
    let listener = TcpListener::bind(addr).with_context(|| format!("cannot listen on {listen}"))?;
    listener.set_nonblocking(true)?;
    let local = listener.local_addr()?;
    println!("tcp://{local}");
    eprintln!("serving {what} on tcp://{local} (Ctrl-C to stop)");
    while !stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((mut stream, peer)) => {
                stream.set_nonblocking(false)?;
                stream.set_nodelay(true)?;
                eprintln!("client {peer} connected");
                match serve_stream(&bus, &mut stream, &stop) {
                    Ok(s) => eprintln!(
                        "client {peer} left: {} bytes in, {} bytes out",
                        s.bytes_in, s.bytes_out
                    ),
                    Err(e) => eprintln!("client {peer}: {e}"),
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                // No client: the boards run on (their watchdogs stop the joints).
                std::thread::sleep(Duration::from_millis(5));
                bus.advance_to(bus.now() + Duration::from_millis(5));
            }
            Err(e) => return Err(e).context(format!("accept on {listen}")),
        }
    }
    Ok(())
}
