//! Launches legacy PIC18F1220 boards under gpsim.
//!
//! Each board is one `gpsim` process (gpsim runs one PIC per process) running the real
//! firmware image `legacy-pic-asm/build/joint-link<N>.hex` (via its `.cod`), with the
//! `gpsim-bridge` module (legacy-pic-asm/gpsim-bridge/) attached to its pins: a pin-level
//! UART bridged to TCP, and a control port that injects encoder edges, sets the AN0 voltage
//! and reads registers. [`LegacyBus`] starts several boards and a hub that plays the shared
//! wire: what the host sends reaches every board, what any board sends reaches the host. The
//! host connects to [`LegacyBus::host_addr`] over TCP.
//!
//! The simulation is paced to real time by the bridge (free-running gpsim would run about
//! 30x faster than the wire it models), so wall-clock latencies measured through the hub are
//! those of a 115200 baud bus.
//!
//! Nothing here waits forever: every read has a timeout, and every process is killed when
//! its handle drops (the bridge also exits on its own if this process dies).

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStderr, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// PIC18F1220 register addresses read back by the tests.
pub mod reg {
    /// PWM duty bits 9..2.
    pub const CCPR1L: u16 = 0xFBE;
    /// CCP1 mode; bits 5..4 are PWM duty bits 1..0.
    pub const CCP1CON: u16 = 0xFBD;
    /// Port B pin levels (RB2 = direction, RB3 = PWM).
    pub const PORTB: u16 = 0xF81;
    /// Port B output latch.
    pub const LATB: u16 = 0xF8A;
}

/// The H-bridge direction pin: RB2 (legacy-pic-asm/joint.asm).
pub const DIR_PIN_BIT: u8 = 2;

/// Instruction cycles per millisecond of a board (Fosc/4 = 2 MHz).
pub const CYCLES_PER_MS: u64 = 2_000;

/// The command watchdog period the images are built with (joint.asm's default
/// `CMD_WATCHDOG_MS`, which `make` and legacy-pic-asm/build.sh use).
pub const CMD_WATCHDOG_MS: u64 = 100;

/// How long a board may take to start (gpsim loads in well under a second).
const START_TIMEOUT: Duration = Duration::from_secs(20);
/// How long a control command may take (edge bursts are delivered in simulated time).
const CONTROL_TIMEOUT: Duration = Duration::from_secs(20);

/// Everything that can go wrong launching or driving a simulated board.
#[derive(Debug)]
pub struct GpsimError(pub String);

impl std::fmt::Display for GpsimError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for GpsimError {}

/// Results of this module.
pub type Result<T> = std::result::Result<T, GpsimError>;

fn err<T>(msg: impl Into<String>) -> Result<T> {
    Err(GpsimError(msg.into()))
}

/// What the harness needs, built once per test process.
#[derive(Debug, Clone)]
pub struct Artifacts {
    /// `legacy-pic-asm/build/`.
    pub build_dir: PathBuf,
    /// The bridge module, `libgpsim-bridge.so`.
    pub bridge: PathBuf,
}

impl Artifacts {
    /// The firmware image (`.cod`, which gpsim loads with symbols) for `link`.
    pub fn firmware(&self, link: u8) -> PathBuf {
        self.build_dir.join(format!("joint-link{link}.cod"))
    }
}

/// The tools the harness needs, with the apt package that provides each.
const TOOLS: &[(&str, &[&str], &str)] = &[
    ("gpasm", &["-v"], "gputils"),
    ("gpsim", &["--version"], "gpsim"),
    ("g++", &["--version"], "g++"),
    ("make", &["--version"], "make"),
    ("pkg-config", &["--version"], "pkg-config"),
];

const INSTALL_HINT: &str = "the gpsim tests need the apt packages gputils gpsim gpsim-dev \
    libglib2.0-dev g++ make pkg-config (scripts/test.sh installs them)";

/// The legacy-pic-asm directory of this repository.
pub fn legacy_pic_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("legacy-pic-asm")
}

/// The six images and the bridge: prebuilt in `$LEGACY_PIC_BUILD_DIR` when that is set (as
/// `eval "$(legacy-pic-asm/build.sh --print-env)"` does), otherwise built here: the tools
/// are checked and `make hex bridge` runs in legacy-pic-asm/ (incremental: a no-op when up
/// to date). Done once per process; every later call returns the first outcome.
pub fn ensure_built() -> Result<Artifacts> {
    static BUILT: OnceLock<std::result::Result<Artifacts, String>> = OnceLock::new();
    BUILT
        .get_or_init(|| build().map_err(|e| e.0))
        .clone()
        .map_err(GpsimError)
}

fn build() -> Result<Artifacts> {
    if let Some(dir) = std::env::var_os("LEGACY_PIC_BUILD_DIR") {
        let build_dir = PathBuf::from(dir);
        let artifacts = Artifacts {
            bridge: build_dir.join("libgpsim-bridge.so"),
            build_dir,
        };
        return check_artifacts(artifacts, "LEGACY_PIC_BUILD_DIR is set but");
    }
    for (tool, args, package) in TOOLS {
        match Command::new(tool).args(*args).output() {
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return err(format!(
                    "`{tool}` not found (apt package {package}): {INSTALL_HINT}"
                ))
            }
            Err(e) => return err(format!("cannot run `{tool}`: {e}")),
        }
    }
    if !Path::new("/usr/include/gpsim/modules.h").exists() {
        return err(format!(
            "gpsim headers missing (/usr/include/gpsim/modules.h, apt package gpsim-dev): \
             {INSTALL_HINT}"
        ));
    }
    let dir = legacy_pic_dir();
    let out = Command::new("make")
        .arg("-C")
        .arg(&dir)
        .args(["hex", "bridge"])
        .output()
        .map_err(|e| GpsimError(format!("cannot run make in {}: {e}", dir.display())))?;
    if !out.status.success() {
        return err(format!(
            "building the legacy firmware and gpsim bridge failed (make -C {} hex bridge):\n{}{}",
            dir.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let build_dir = dir.join("build");
    let artifacts = Artifacts {
        bridge: build_dir.join("libgpsim-bridge.so"),
        build_dir,
    };
    check_artifacts(artifacts, "make succeeded but")
}

fn check_artifacts(artifacts: Artifacts, context: &str) -> Result<Artifacts> {
    let mut files: Vec<PathBuf> = (1..=6).map(|l| artifacts.firmware(l)).collect();
    files.push(artifacts.bridge.clone());
    for f in files {
        if !f.exists() {
            return err(format!(
                "{context} {} is missing (legacy-pic-asm/build.sh builds it)",
                f.display()
            ));
        }
    }
    Ok(artifacts)
}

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
    link: u8,
    child: Child,
    uart_port: u16,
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

fn connect(port: u16) -> std::io::Result<TcpStream> {
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let s = TcpStream::connect_timeout(&addr, Duration::from_secs(5))?;
    s.set_nodelay(true)?;
    s.set_read_timeout(Some(CONTROL_TIMEOUT))?;
    s.set_write_timeout(Some(CONTROL_TIMEOUT))?;
    Ok(s)
}

/// The shared wire: the host's bytes reach every board, every board's bytes reach the host.
/// (On the reference wiring the boards do not hear one another's replies.)
///
/// Not [`crate::hub::Hub`]: that one serves in-process hosts and spaces its writes to a board
/// by a millisecond (for QEMU's serial FIFO), which would swamp the sub-millisecond latencies
/// measured here; this one is a TCP endpoint for the host's own transports and forwards
/// every byte at once.
struct Hub {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    streams: Arc<Mutex<Vec<TcpStream>>>,
    threads: Vec<JoinHandle<()>>,
}

impl Hub {
    fn start(board_ports: &[u16]) -> Result<Hub> {
        let listener = TcpListener::bind("127.0.0.1:0")
            .map_err(|e| GpsimError(format!("hub: cannot listen: {e}")))?;
        let addr = listener.local_addr().unwrap();
        listener.set_nonblocking(true).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let streams: Arc<Mutex<Vec<TcpStream>>> = Arc::default();
        let host: Arc<Mutex<Option<TcpStream>>> = Arc::default();
        let mut boards = Vec::new();
        for &port in board_ports {
            let s = connect(port)
                .map_err(|e| GpsimError(format!("hub: board UART port {port}: {e}")))?;
            s.set_read_timeout(None).unwrap();
            streams.lock().unwrap().push(s.try_clone().unwrap());
            boards.push(s);
        }
        let mut threads = Vec::new();

        // Board -> host: each board's replies go to the current host connection.
        for mut b in boards.iter().map(|b| b.try_clone().unwrap()) {
            let host = host.clone();
            threads.push(std::thread::spawn(move || {
                let mut buf = [0u8; 64];
                while let Ok(n) = b.read(&mut buf) {
                    if n == 0 {
                        break;
                    }
                    if let Some(h) = host.lock().unwrap().as_mut() {
                        let _ = h.write_all(&buf[..n]);
                    }
                }
            }));
        }

        // Host connections: accept, then copy the host's bytes to every board.
        let (stop2, streams2, host2) = (stop.clone(), streams.clone(), host.clone());
        threads.push(std::thread::spawn(move || {
            let mut reader: Option<TcpStream> = None;
            while !stop2.load(Ordering::Relaxed) {
                if let Ok((s, _)) = listener.accept() {
                    s.set_nonblocking(false).unwrap();
                    s.set_nodelay(true).unwrap();
                    s.set_read_timeout(Some(Duration::from_millis(20))).unwrap();
                    streams2.lock().unwrap().push(s.try_clone().unwrap());
                    *host2.lock().unwrap() = Some(s.try_clone().unwrap());
                    reader = Some(s);
                }
                let Some(r) = reader.as_mut() else {
                    std::thread::sleep(Duration::from_millis(5));
                    continue;
                };
                let mut buf = [0u8; 256];
                match r.read(&mut buf) {
                    Ok(0) => reader = None,
                    Ok(n) => {
                        for b in boards.iter_mut() {
                            let _ = b.write_all(&buf[..n]);
                        }
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) => {}
                    Err(_) => reader = None,
                }
            }
        }));
        Ok(Hub {
            addr,
            stop,
            streams,
            threads,
        })
    }
}

impl Drop for Hub {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for s in self.streams.lock().unwrap().iter() {
            let _ = s.shutdown(Shutdown::Both);
        }
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// Several simulated boards on one bus behind a hub.
pub struct LegacyBus {
    // The hub drops first (its threads hold the boards' UART sockets), then the boards.
    hub: Hub,
    boards: Vec<GpsimBoard>,
}

impl LegacyBus {
    /// Starts the boards for `links` (each 1..=6) in real-time mode and the hub.
    pub fn start(links: &[u8]) -> Result<LegacyBus> {
        Self::start_with(links, BoardOptions::default())
    }

    /// The same with explicit options.
    pub fn start_with(links: &[u8], options: BoardOptions) -> Result<LegacyBus> {
        let boards = links
            .iter()
            .map(|&l| GpsimBoard::start(l, options))
            .collect::<Result<Vec<_>>>()?;
        let ports: Vec<u16> = boards.iter().map(|b| b.uart_port).collect();
        let hub = Hub::start(&ports)?;
        Ok(LegacyBus { hub, boards })
    }

    /// The address the host connects to (`TcpTransport::connect(&addr.to_string(), ...)`).
    pub fn host_addr(&self) -> SocketAddr {
        self.hub.addr
    }

    /// The board for `link`; panics if the bus has none (a test bug, not a bus fault).
    pub fn board(&mut self, link: u8) -> &mut GpsimBoard {
        self.boards
            .iter_mut()
            .find(|b| b.link == link)
            .unwrap_or_else(|| panic!("no simulated board for link {link} on this bus"))
    }

    /// All boards.
    pub fn boards(&mut self) -> &mut [GpsimBoard] {
        &mut self.boards
    }

    /// One line per board: simulated cycles and UART counters, for failure messages.
    pub fn diagnostics(&mut self) -> String {
        let mut out = String::new();
        for b in &mut self.boards {
            let cycles = b.cycles().map(|c| c.to_string()).unwrap_or_else(|e| e.0);
            let stats = b
                .uart_stats()
                .map(|(f, t, r)| format!("framing_errors={f} to_pic={t} from_pic={r}"))
                .unwrap_or_else(|e| e.0);
            out.push_str(&format!("board {}: cycles={cycles} {stats}\n", b.link));
        }
        out
    }

    /// A raw byte connection to the bus as the host sees it.
    pub fn raw_host(&self) -> Result<RawHost> {
        let s = connect(self.hub.addr.port())
            .map_err(|e| GpsimError(format!("hub {}: {e}", self.hub.addr)))?;
        Ok(RawHost { stream: s })
    }
}

/// The wire as the host sees it, byte for byte: for checks below any client (that a byte
/// is NOT answered, that a partial transaction is dropped after a gap).
pub struct RawHost {
    stream: TcpStream,
}

impl RawHost {
    /// Sends bytes as they are.
    pub fn send(&mut self, bytes: &[u8]) -> Result<()> {
        self.stream
            .write_all(bytes)
            .map_err(|e| GpsimError(format!("raw host: send: {e}")))
    }

    /// Collects what arrives until `n` bytes are in or `within` has passed.
    pub fn recv(&mut self, n: usize, within: Duration) -> Result<Vec<u8>> {
        let deadline = Instant::now() + within;
        let mut got = Vec::new();
        let mut buf = [0u8; 64];
        while got.len() < n {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            self.stream.set_read_timeout(Some(left)).unwrap();
            match self.stream.read(&mut buf) {
                Ok(0) => return err("raw host: hub closed the connection"),
                Ok(k) => got.extend_from_slice(&buf[..k]),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    break
                }
                Err(e) => return err(format!("raw host: recv: {e}")),
            }
        }
        Ok(got)
    }

    /// One transaction: send `bytes`, wait up to `within` for `reply_len` bytes.
    pub fn transact(
        &mut self,
        bytes: &[u8],
        reply_len: usize,
        within: Duration,
    ) -> Result<Vec<u8>> {
        self.send(bytes)?;
        self.recv(reply_len, within)
    }
}
