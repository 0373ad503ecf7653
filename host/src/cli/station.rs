//! `vservo station`: the operator's station, a web page for the arm ([`crate::station`]).

use crate::servo::arm::Arm;
use crate::station::{self, control::new_session_id, Options};
use std::net::SocketAddr;
use std::path::PathBuf;

/// Arguments of `vservo station`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The arm configuration.
    #[arg(long)]
    pub config: PathBuf,
    /// Where the page is served. Loopback by default; any other address needs the access
    /// token printed at start on every request.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: SocketAddr,
    /// Where a goal taught on the page is written (its image beside it).
    #[arg(long, default_value = "station-goal.toml")]
    pub goal: PathBuf,
    /// Where the last motion's run log is written (the page's download).
    #[arg(long, default_value = "station-run.csv")]
    pub log: PathBuf,
}

/// Runs `vservo station` until the process is stopped.
pub fn run(args: Args) -> anyhow::Result<()> {
    let arm = Arm::load(&args.config)?;
    let token = (!args.bind.ip().is_loopback()).then(new_session_id);
    let h = station::start(
        arm,
        Options {
            bind: args.bind,
            token: token.clone(),
            goal: args.goal,
            log: args.log,
        },
    )?;
    match &token {
        Some(t) => {
            println!("station on http://{}/?token={t}", h.addr);
            println!("access token: {t} (every request without it is refused)");
        }
        None => println!("station on http://{}/", h.addr),
    }
    println!("Ctrl-C stops the arm and the station");
    // Installed before any run's own handler (which then cannot install, and leaves this one):
    // a moving arm stops at the loop's next tick, then the process ends.
    let shared = h.station.shared.clone();
    let (tx, rx) = std::sync::mpsc::channel();
    ctrlc::set_handler(move || {
        shared.stop.ask("Ctrl-C at the station");
        let _ = tx.send(());
    })?;
    let _ = rx.recv();
    drop(h);
    Ok(())
}
