//! One PIC board: a gpsim process with the bridge attached, its UART, control port and log.

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream};
use std::path::PathBuf;
use std::process::{Child, ChildStderr, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use super::build::INSTALL_HINT;
use super::*;

/// How a board's simulation runs.
#[derive(Debug, Clone, Copy)]
pub struct BoardOptions {
    /// Pace the simulation to wall-clock time (the default). Free-running gpsim is about
    /// 30x faster than the wire it models, which makes wall-clock timing meaningless.
    pub realtime: bool,
    /// Instruction cycles per bit from the bridge to the PIC. 16 (125000 baud) by default:
    /// gpsim's EUSART receiver samples early and misreads the nominal 17 (SPBRG = 0x10).
    pub tx_cycles_per_bit: u32,
}

impl Default for BoardOptions {
    fn default() -> Self {
        BoardOptions {
            realtime: true,
            tx_cycles_per_bit: 16,
        }
    }
}

/// The last lines a child printed, for error messages.
#[derive(Clone, Default)]
struct Log(Arc<Mutex<Vec<String>>>);

impl Log {
    fn push(&self, line: String) {
        let mut v = self.0.lock().unwrap();
        if v.len() >= 40 {
            v.remove(0);
        }
        v.push(line);
    }
    fn tail(&self) -> String {
        self.0.lock().unwrap().join("\n")
    }
}

fn drain_stderr(stderr: ChildStderr, log: Log) {
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(|l| l.ok()) {
            log.push(line);
        }
    });
}

/// Reads gpsim's stdout, reporting the bridge's ready line (the ports) on `ready`.
fn drain_stdout(stdout: ChildStdout, log: Log, ready: mpsc::Sender<(u16, u16)>) {
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(|l| l.ok()) {
            if let Some(ports) = parse_ready(&line) {
                let _ = ready.send(ports);
            }
            log.push(line);
        }
    });
}

fn parse_ready(line: &str) -> Option<(u16, u16)> {
    let rest = line.trim().strip_prefix("BRIDGE-READY ")?;
    let mut uart = None;
    let mut ctrl = None;
    for word in rest.split_whitespace() {
        if let Some(p) = word.strip_prefix("uart=") {
            uart = p.parse().ok();
        } else if let Some(p) = word.strip_prefix("ctrl=") {
            ctrl = p.parse().ok();
        }
    }
    Some((uart?, ctrl?))
}

/// The gpsim command script of one board: load the firmware, load the bridge, wire the
/// bridge's pins to the PIC's, run.
fn board_script(artifacts: &Artifacts, link: u8) -> String {
    format!(
        "load {cod}\n\
         module library {so}\n\
         module load gpsim_bridge br\n\
         node n_rx\nattach n_rx br.tx portb4\n\
         node n_tx\nattach n_tx br.rx portb1\n\
         node n_enc_a\nattach n_enc_a br.enc_a portb0\n\
         node n_enc_b\nattach n_enc_b br.enc_b porta3\n\
         node n_an0\nattach n_an0 br.an0 porta0\n\
         node n_pwm\nattach n_pwm br.pwm portb3\n\
         run\n",
        cod = artifacts.firmware(link).display(),
        so = artifacts.bridge.display(),
    )
}

/// PWM state read back from a board's registers and pins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PwmReadback {
    /// CCPR1L: duty bits 9..2.
    pub ccpr1l: u8,
    /// CCP1CON: mode in bits 3..0 (0x0C = PWM), duty bits 1..0 in bits 5..4.
    pub ccp1con: u8,
    /// The direction pin (RB2) level.
    pub dir_high: bool,
}

impl PwmReadback {
    /// The 10-bit duty in Timer2 quarter cycles (800 = 100 % at PR2 = 0xC7).
    pub fn duty(&self) -> u16 {
        ((self.ccpr1l as u16) << 2) | ((self.ccp1con as u16 >> 4) & 3)
    }
    /// The signed command this state stands for (direction high = positive).
    pub fn signed(&self) -> i32 {
        let d = self.duty() as i32;
        if self.dir_high {
            d
        } else {
            -d
        }
    }
}

/// The PWM output pin (RB3/CCP1) as timed by the bridge from its edges.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PwmOutput {
    /// Toggling: period and high time in instruction cycles (0.5 us each).
    Toggling {
        /// Rising edge to rising edge.
        period: u64,
        /// Rising edge to falling edge.
        high: u64,
    },
    /// No complete period in the last 1000 cycles: 0 % (low) or 100 % (high).
    Steady(bool),
}

/// One simulated board: a gpsim process with the bridge.
pub struct GpsimBoard {
    pub(super) link: u8,
    child: Child,
    pub(super) uart_port: u16,
    ctrl: BufReader<TcpStream>,
    log: Log,
    dir: PathBuf,
}

static INSTANCE: AtomicUsize = AtomicUsize::new(0);

impl GpsimBoard {
    /// Starts the board for `link` (1..=6) and waits until its simulation runs.
    pub fn start(link: u8, options: BoardOptions) -> Result<GpsimBoard> {
        if !(1..=6).contains(&link) {
            return err(format!(
                "link {link}: the legacy images are built for links 1..=6"
            ));
        }
        let artifacts = ensure_built()?;
        let dir = std::env::temp_dir().join(format!(
            "vservo-gpsim-{}-{}",
            std::process::id(),
            INSTANCE.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir)
            .map_err(|e| GpsimError(format!("cannot create {}: {e}", dir.display())))?;
        let script = dir.join(format!("board{link}.stc"));
        std::fs::write(&script, board_script(&artifacts, link))
            .map_err(|e| GpsimError(format!("cannot write {}: {e}", script.display())))?;

        let mut child = Command::new("gpsim")
            .arg("-i")
            .arg("-c")
            .arg(&script)
            .current_dir(&dir)
            .env("BRIDGE_SPEED", if options.realtime { "1" } else { "0" })
            .env("BRIDGE_TX_CYCLES", options.tx_cycles_per_bit.to_string())
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .map_err(|e| GpsimError(format!("cannot start gpsim: {e}; {INSTALL_HINT}")))?;
        let log = Log::default();
        let (tx, rx) = mpsc::channel();
        drain_stdout(child.stdout.take().unwrap(), log.clone(), tx);
        drain_stderr(child.stderr.take().unwrap(), log.clone());

        let fail = |child: &mut Child, what: String| {
            let _ = child.kill();
            let _ = child.wait();
            GpsimError(format!(
                "board {link} ({}): {what}\n--- gpsim output ---\n{}",
                script.display(),
                log.tail()
            ))
        };
        let (uart_port, ctrl_port) = match rx.recv_timeout(START_TIMEOUT) {
            Ok(ports) => ports,
            Err(_) => {
                return Err(fail(
                    &mut child,
                    format!("no BRIDGE-READY line within {START_TIMEOUT:?}"),
                ))
            }
        };
        let ctrl = match connect(ctrl_port) {
            Ok(s) => s,
            Err(e) => return Err(fail(&mut child, format!("control port {ctrl_port}: {e}"))),
        };
        let mut board = GpsimBoard {
            link,
            child,
            uart_port,
            ctrl: BufReader::new(ctrl),
            log,
            dir,
        };
        board.control("ping")?; // answered only once the simulation runs
        Ok(board)
    }

    /// The board's link number.
    pub fn link(&self) -> u8 {
        self.link
    }

    /// Sends one control command and returns the text after "ok".
    pub fn control(&mut self, line: &str) -> Result<String> {
        let stream = self.ctrl.get_mut();
        if let Err(e) = stream.write_all(format!("{line}\n").as_bytes()) {
            return err(self.failure(&format!("control `{line}`: {e}")));
        }
        let mut reply = String::new();
        match self.ctrl.read_line(&mut reply) {
            Ok(n) if n > 0 => {}
            Ok(_) => return err(self.failure(&format!("control `{line}`: connection closed"))),
            Err(e) => return err(self.failure(&format!("control `{line}`: {e}"))),
        }
        let reply = reply.trim();
        match reply.strip_prefix("ok") {
            Some(rest) => Ok(rest.trim().to_string()),
            None => err(self.failure(&format!("control `{line}`: {reply}"))),
        }
    }

    fn failure(&self, what: &str) -> String {
        format!(
            "board {}: {what}\n--- gpsim output ---\n{}",
            self.link,
            self.log.tail()
        )
    }

    /// Delivers `n` falling edges of encoder A with B high (`up`) or low; returns once the
    /// last edge is in (the firmware counts each within microseconds of its edge).
    pub fn inject_edges(&mut self, n: u32, up: bool) -> Result<()> {
        if n == 0 {
            return Ok(());
        }
        self.control(&format!("edges {n} {}", u8::from(up)))?;
        Ok(())
    }

    /// Reads a register (data memory address) without side effects.
    pub fn register(&mut self, addr: u16) -> Result<u8> {
        let v = self.control(&format!("reg {addr:x}"))?;
        u8::from_str_radix(&v, 16)
            .map_err(|_| GpsimError(self.failure(&format!("reg {addr:x}: bad reply {v}"))))
    }

    /// CCPR1L, CCP1CON and the direction pin, read at one simulated instant (so a duty
    /// that changes meanwhile, by a command or the command watchdog, cannot tear it).
    pub fn pwm(&mut self) -> Result<PwmReadback> {
        let v = self.control("pwm_regs")?;
        let bytes: Vec<u8> = v
            .split_whitespace()
            .filter_map(|w| u8::from_str_radix(w, 16).ok())
            .collect();
        match bytes.as_slice() {
            [ccpr1l, ccp1con, portb] => Ok(PwmReadback {
                ccpr1l: *ccpr1l,
                ccp1con: *ccp1con,
                dir_high: portb & (1 << DIR_PIN_BIT) != 0,
            }),
            _ => err(self.failure(&format!("pwm_regs: bad reply {v}"))),
        }
    }

    /// The PWM pin's waveform over its last period. gpsim limitation: after a duty below
    /// one instruction cycle (|PWM| 1..=3, high for under 0.5 us) gpsim's CCP1 output stays
    /// high for good, so tests of the pin keep away from those three values.
    pub fn pwm_output(&mut self) -> Result<PwmOutput> {
        let v = self.control("pwm")?;
        let words: Vec<&str> = v.split_whitespace().collect();
        match words.as_slice() {
            ["level", l] => Ok(PwmOutput::Steady(*l == "1")),
            [p, h] => match (p.parse(), h.parse()) {
                (Ok(period), Ok(high)) => Ok(PwmOutput::Toggling { period, high }),
                _ => err(self.failure(&format!("pwm: bad reply {v}"))),
            },
            _ => err(self.failure(&format!("pwm: bad reply {v}"))),
        }
    }

    /// Sets the voltage on AN0 (0..=5 V; Vdd = 5 V is the ADC reference).
    pub fn set_an0(&mut self, volts: f64) -> Result<()> {
        self.control(&format!("an0 {volts}"))?;
        Ok(())
    }

    /// The simulated instruction cycle count (2 MHz at Fosc = 8 MHz).
    pub fn cycles(&mut self) -> Result<u64> {
        let v = self.control("ping")?;
        v.parse()
            .map_err(|_| GpsimError(self.failure(&format!("ping: bad reply {v}"))))
    }

    /// Waits until the board has simulated `n` more instruction cycles (a board that the
    /// machine's load starves runs behind the wall clock, so waits for simulated effects,
    /// such as a PWM period or an ADC conversion, are counted in its cycles).
    pub fn wait_cycles(&mut self, n: u64) -> Result<()> {
        let target = self.cycles()? + n;
        let deadline = Instant::now() + CONTROL_TIMEOUT;
        while self.cycles()? < target {
            if Instant::now() > deadline {
                return err(self.failure(&format!(
                    "simulated fewer than {n} cycles in {CONTROL_TIMEOUT:?}"
                )));
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        Ok(())
    }

    /// The bridge's counters: (framing errors on the PIC's TX line, bytes put on the PIC's
    /// RX line, bytes decoded from its TX line).
    pub fn uart_stats(&mut self) -> Result<(u64, u64, u64)> {
        let v = self.control("stats")?;
        let field = |name: &str| {
            v.split_whitespace()
                .find_map(|w| w.strip_prefix(name)?.strip_prefix('=')?.parse().ok())
        };
        match (field("framing_errors"), field("to_pic"), field("from_pic")) {
            (Some(f), Some(t), Some(r)) => Ok((f, t, r)),
            _ => err(self.failure(&format!("stats: bad reply {v}"))),
        }
    }

    /// The simulated cycle at which the last byte put on the PIC's RX line ended (0 before
    /// the first): when the board had the last byte it was sent, to time what follows it.
    pub fn last_byte_to_pic_cycle(&mut self) -> Result<u64> {
        let v = self.control("stats")?;
        v.split_whitespace()
            .find_map(|w| w.strip_prefix("last_to_pic=")?.parse().ok())
            .ok_or_else(|| GpsimError(self.failure(&format!("stats: no last_to_pic in {v}"))))
    }

    /// The last 64 changes of the PWM registers (duty and direction), oldest first, each
    /// with the simulated cycle at which the bridge saw it (it samples every 50 us while
    /// there is traffic, every 500 us when idle).
    pub fn pwm_history(&mut self) -> Result<Vec<(u64, PwmReadback)>> {
        let v = self.control("pwm_log")?;
        let parse = |entry: &str| -> Option<(u64, PwmReadback)> {
            let mut f = entry.split(':');
            let cycle = f.next()?.parse().ok()?;
            let mut byte = || u8::from_str_radix(f.next()?, 16).ok();
            let (ccpr1l, ccp1con, dir) = (byte()?, byte()?, byte()?);
            Some((
                cycle,
                PwmReadback {
                    ccpr1l,
                    ccp1con,
                    dir_high: dir != 0,
                },
            ))
        };
        v.split_whitespace()
            .map(|e| parse(e).ok_or(()))
            .collect::<std::result::Result<Vec<_>, ()>>()
            .map_err(|_| GpsimError(self.failure(&format!("pwm_log: bad reply {v}"))))
    }

    /// The last PWM that drove the joint (a nonzero duty), whether or not the command
    /// watchdog has stopped it since: what the last PWM command for this board set, for a
    /// check that comes later than the watchdog's period (a host's slow cycle on a loaded
    /// machine). None if the duty was never nonzero.
    pub fn last_driven_pwm(&mut self) -> Result<Option<PwmReadback>> {
        Ok(self
            .pwm_history()?
            .into_iter()
            .rev()
            .map(|(_, p)| p)
            .find(|p| p.duty() != 0))
    }

    /// The PWM registers and direction pin as the last byte the board received left them
    /// (200 us after it, when the bridge had sampled them), whatever happened since, such
    /// as the command watchdog's trip 100 ms later: a check of what a command set that
    /// does not race the watchdog when the machine's load slows the test down.
    pub fn pwm_after_last_byte(&mut self) -> Result<PwmReadback> {
        let at = self.last_byte_to_pic_cycle()? + 400;
        // The bridge samples every 100 cycles while bytes come in; wait for one past `at`.
        self.wait_until_cycle(at + 200)?;
        let history = self.pwm_history()?;
        match history.iter().rev().find(|(c, _)| *c <= at) {
            Some((_, p)) => Ok(*p),
            None => err(self.failure(&format!(
                "pwm_log has no entry from before cycle {at}: {history:?}"
            ))),
        }
    }

    /// When the PWM pin last changed (simulated cycle; 0 if it never did) and its level
    /// since. Once a PWM has stopped, this is when the drive stopped.
    pub fn pwm_last_edge(&mut self) -> Result<(u64, bool)> {
        let v = self.control("pwm_edge")?;
        let words: Vec<&str> = v.split_whitespace().collect();
        match words.as_slice() {
            [c, l @ ("0" | "1")] => match c.parse() {
                Ok(cycle) => Ok((cycle, *l == "1")),
                Err(_) => err(self.failure(&format!("pwm_edge: bad reply {v}"))),
            },
            _ => err(self.failure(&format!("pwm_edge: bad reply {v}"))),
        }
    }

    /// The longest time (cycles) the PWM pin stayed low since the previous call (or since
    /// the board started), a low stretch still going on included; the next call measures
    /// from now. A PWM that was never interrupted shows its own low time per period.
    pub fn pwm_longest_low(&mut self) -> Result<u64> {
        let v = self.control("pwm_low_max")?;
        v.parse()
            .map_err(|_| GpsimError(self.failure(&format!("pwm_low_max: bad reply {v}"))))
    }

    /// Waits until the board's simulated cycle count reaches `cycle` (see
    /// [`GpsimBoard::wait_cycles`] for why waits count simulated cycles).
    pub fn wait_until_cycle(&mut self, cycle: u64) -> Result<()> {
        let now = self.cycles()?;
        self.wait_cycles(cycle.saturating_sub(now))
    }

    /// UART framing errors the bridge saw on the PIC's TX line (two drivers, bad timing).
    pub fn framing_errors(&mut self) -> Result<u64> {
        Ok(self.uart_stats()?.0)
    }

    /// Waits until the bridge has put `n` bytes in all on the PIC's RX line (bytes from the
    /// host reach each board through the hub with a delay of their own).
    pub fn wait_bytes_to_pic(&mut self, n: u64) -> Result<()> {
        let deadline = Instant::now() + CONTROL_TIMEOUT;
        while self.uart_stats()?.1 < n {
            if Instant::now() > deadline {
                return err(self.failure(&format!(
                    "fewer than {n} bytes reached the PIC in {CONTROL_TIMEOUT:?}"
                )));
            }
            std::thread::sleep(Duration::from_micros(500));
        }
        Ok(())
    }
}

impl Drop for GpsimBoard {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

pub(super) fn connect(port: u16) -> std::io::Result<TcpStream> {
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let s = TcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    s.set_nodelay(true)?;
    s.set_read_timeout(Some(CONTROL_TIMEOUT))?;
    s.set_write_timeout(Some(CONTROL_TIMEOUT))?;
    Ok(s)
}
