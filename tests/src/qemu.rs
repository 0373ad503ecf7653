//! Launches joint firmware under `qemu-system-arm -machine netduinoplus2`.
//!
//! One QEMU process per board, all running the same ELF (built once per test run, see
//! [`firmware_elf`]); each board's address and mode come from its configuration word, which
//! QEMU's `-device loader` places in flash at `0x080E0000` exactly where a real board keeps it.
//! USART1 is the first `-serial` of netduinoplus2; it is a pair of FIFOs (`-serial pipe:`,
//! `<base>.in` to the guest, `<base>.out` from it) rather than a TCP socket, which loses bytes
//! (see [`crate::hub`]). Bytes sent before the guest has enabled its UART are dropped, as on a
//! real board that is still booting, so tests first poll each board until it answers. Every
//! process is killed when its [`QemuBoard`] drops, and every wait here is bounded.
//!
//! Each QEMU also has its human monitor on a Unix socket, so a test can reset one board in
//! the middle of a run ([`QemuBoard::system_reset`]), as a brown-out or a reset pin would.

use std::fs;
use std::io::{self, Read, Write};
use std::os::unix::fs::OpenOptionsExt;
use std::os::unix::net::UnixStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use joint_fw::Settings;

use crate::hub::{BoardPort, Framing, Hub, Wiring};

/// Linux `O_NONBLOCK` (the reader polls; a blocking FIFO read could not be stopped).
const O_NONBLOCK: i32 = 0o4000;

/// Environment variable naming a prebuilt `--features qemu` ELF (skips the build).
pub const ELF_ENV: &str = "JOINT_FW_QEMU_ELF";

/// How long the firmware build may take (first build downloads and compiles the PAC).
const BUILD_TIMEOUT: Duration = Duration::from_secs(20 * 60);

/// The firmware directory (`joint-fw/stm32f405`).
pub fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("joint-fw")
        .join("stm32f405")
}

/// The qemu-feature firmware ELF: `$JOINT_FW_QEMU_ELF` if set, else built once per test
/// process with `cargo build --release --features qemu` in `joint-fw/stm32f405` (target dir
/// `target/qemu`, so the real-board build next to it is not overwritten). Panics with the
/// compiler's output if the build fails.
pub fn firmware_elf() -> &'static Path {
    static ELF: OnceLock<PathBuf> = OnceLock::new();
    ELF.get_or_init(|| {
        if let Some(p) = std::env::var_os(ELF_ENV) {
            let p = PathBuf::from(p);
            assert!(
                p.is_file(),
                "{ELF_ENV}={} does not name a file",
                p.display()
            );
            return p;
        }
        build_firmware().unwrap_or_else(|e| panic!("{e}"))
    })
}

fn build_firmware() -> Result<PathBuf, String> {
    let dir = firmware_dir();
    let mut cmd = Command::new(std::env::var("CARGO").unwrap_or_else(|_| "cargo".into()));
    cmd.current_dir(&dir)
        .args([
            "build",
            "--release",
            "--features",
            "qemu",
            "--target-dir",
            "target/qemu",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    // The outer `cargo test` environment must not leak into the firmware build.
    for v in [
        "CARGO_TARGET_DIR",
        "RUSTFLAGS",
        "CARGO_BUILD_RUSTFLAGS",
        "CARGO_ENCODED_RUSTFLAGS",
        "CARGO_BUILD_TARGET",
        "RUSTC_WRAPPER",
    ] {
        cmd.env_remove(v);
    }
    let child = cmd.spawn().map_err(|e| {
        format!(
            "cannot run cargo to build the firmware in {}: {e}",
            dir.display()
        )
    })?;
    let out = wait_output(child, BUILD_TIMEOUT)
        .map_err(|e| format!("firmware build in {}: {e}", dir.display()))?;
    if !out.status.success() {
        return Err(format!(
            "firmware build failed in {} (`cargo build --release --features qemu --target-dir target/qemu`; \
             is the target installed? `rustup target add thumbv7em-none-eabihf`):\n{}",
            dir.display(),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let elf = dir.join("target/qemu/thumbv7em-none-eabihf/release/joint-fw");
    if !elf.is_file() {
        return Err(format!("firmware build produced no {}", elf.display()));
    }
    Ok(elf)
}

fn wait_output(mut child: Child, timeout: Duration) -> io::Result<std::process::Output> {
    use std::io::Read;
    let mut stderr = child.stderr.take();
    let reader = std::thread::spawn(move || {
        let mut s = Vec::new();
        if let Some(e) = stderr.as_mut() {
            let _ = e.read_to_end(&mut s);
        }
        s
    });
    let end = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait()? {
            let stderr = reader.join().unwrap_or_default();
            return Ok(std::process::Output {
                status,
                stdout: Vec::new(),
                stderr,
            });
        }
        if Instant::now() > end {
            let _ = child.kill();
            let _ = child.wait();
            return Err(io::Error::new(
                io::ErrorKind::TimedOut,
                format!("did not finish within {timeout:?}"),
            ));
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

/// Fails loudly when `qemu-system-arm` is not installed.
pub fn require_qemu() {
    match Command::new("qemu-system-arm")
        .arg("--version")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
    {
        Ok(s) if s.success() => {}
        Ok(s) => panic!(
            "qemu-system-arm --version failed ({s}); the QEMU tests need Debian's qemu-system-arm"
        ),
        Err(e) => panic!(
            "qemu-system-arm not found ({e}): the QEMU firmware tests need it \
             (`apt-get install qemu-system-arm`)"
        ),
    }
}

/// One board running in QEMU.
pub struct QemuBoard {
    child: Child,
    /// Its settings.
    pub settings: Settings,
    /// QEMU's stdout: QEMU's messages and the firmware's defmt frames (decode with
    /// `defmt-print -e <elf> < log`).
    pub log: PathBuf,
    /// QEMU's monitor socket.
    monitor: PathBuf,
}

/// How long the monitor may take to answer (QEMU is one of six busy processes).
const MONITOR_TIMEOUT: Duration = Duration::from_secs(10);

impl QemuBoard {
    /// Starts QEMU for a board and returns it with its serial port.
    pub fn start(
        elf: &Path,
        settings: Settings,
        work: &Path,
    ) -> io::Result<(QemuBoard, BoardPort)> {
        let word = settings
            .to_word()
            .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
        let tag = format!("addr{}", settings.address);
        let cfg = work.join(format!("config-{tag}.bin"));
        fs::write(&cfg, word.to_le_bytes())?;
        let log = work.join(format!("qemu-{tag}.log"));
        let monitor = work.join(format!("monitor-{tag}.sock"));
        let _ = fs::remove_file(&monitor);
        let base = work.join(format!("serial-{tag}"));
        let (fifo_in, fifo_out) = (base.with_extension("in"), base.with_extension("out"));
        for f in [&fifo_in, &fifo_out] {
            let _ = fs::remove_file(f);
            let st = Command::new("mkfifo")
                .arg(f)
                .status()
                .map_err(|e| io::Error::new(e.kind(), format!("mkfifo {}: {e}", f.display())))?;
            if !st.success() {
                return Err(io::Error::other(format!(
                    "mkfifo {} failed ({st})",
                    f.display()
                )));
            }
        }
        // Both ends opened read-write: opening never blocks, whichever side comes first.
        let to_board = fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&fifo_in)?;
        let from_board = fs::OpenOptions::new()
            .read(true)
            .write(true)
            .custom_flags(O_NONBLOCK)
            .open(&fifo_out)?;
        let child = Command::new("qemu-system-arm")
            .args(["-machine", "netduinoplus2", "-nographic", "-monitor"])
            .arg(format!("unix:{},server=on,wait=off", monitor.display()))
            .args(["-semihosting-config", "enable=on,target=native"])
            .arg("-kernel")
            .arg(elf)
            .arg("-serial")
            .arg(format!("pipe:{}", base.display()))
            .arg("-device")
            .arg(format!(
                "loader,file={},addr={:#x},force-raw=on",
                cfg.display(),
                joint_fw::settings::CONFIG_WORD_FLASH_ADDR
            ))
            .stdin(Stdio::null())
            .stdout(fs::File::create(&log)?)
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| io::Error::new(e.kind(), format!("cannot start qemu-system-arm: {e}")))?;
        Ok((
            QemuBoard {
                child,
                settings,
                log,
                monitor,
            },
            BoardPort {
                rx: Box::new(from_board),
                tx: Box::new(to_board),
            },
        ))
    }

    /// `None` while running; the exit status once QEMU has ended (a bad configuration word
    /// exits with a failure code; a firmware panic resets the board instead).
    pub fn exited(&mut self) -> Option<std::process::ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Resets the board's MCU through QEMU's monitor (`system_reset`): the whole chip restarts
    /// from its reset vector, as after a brown-out or a pulse on the reset pin, while its
    /// serial port stays connected. Returns once the monitor has taken the command.
    pub fn system_reset(&self) -> io::Result<()> {
        self.monitor_command("system_reset")
    }

    /// Sends one command to the monitor and waits for its next prompt (bounded).
    fn monitor_command(&self, cmd: &str) -> io::Result<()> {
        let end = Instant::now() + MONITOR_TIMEOUT;
        // The socket exists once QEMU has set up its monitor, shortly after the start.
        let mut s = loop {
            match UnixStream::connect(&self.monitor) {
                Ok(s) => break s,
                Err(e) if Instant::now() > end => {
                    return Err(io::Error::new(
                        e.kind(),
                        format!("QEMU monitor {}: {e}", self.monitor.display()),
                    ))
                }
                Err(_) => std::thread::sleep(Duration::from_millis(50)),
            }
        };
        s.set_read_timeout(Some(Duration::from_millis(200)))?;
        let mut seen = Vec::new();
        let wait_prompt = |s: &mut UnixStream, seen: &mut Vec<u8>| -> io::Result<()> {
            let mut buf = [0u8; 256];
            loop {
                if seen.windows(7).any(|w| w == b"(qemu) ") {
                    seen.clear();
                    return Ok(());
                }
                if Instant::now() > end {
                    return Err(io::Error::new(
                        io::ErrorKind::TimedOut,
                        format!(
                            "QEMU monitor gave no prompt within {MONITOR_TIMEOUT:?}: {:?}",
                            String::from_utf8_lossy(seen)
                        ),
                    ));
                }
                match s.read(&mut buf) {
                    Ok(0) => {
                        return Err(io::Error::new(
                            io::ErrorKind::UnexpectedEof,
                            "QEMU monitor closed",
                        ))
                    }
                    Ok(n) => seen.extend_from_slice(&buf[..n]),
                    Err(e)
                        if matches!(
                            e.kind(),
                            io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                        ) => {}
                    Err(e) => return Err(e),
                }
            }
        };
        wait_prompt(&mut s, &mut seen)?;
        s.write_all(format!("{cmd}\n").as_bytes())?;
        wait_prompt(&mut s, &mut seen)
    }
}

impl Drop for QemuBoard {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Several QEMU boards behind one [`Hub`]. Dropping it kills the boards, then stops the hub.
pub struct QemuBus {
    /// The wire.
    pub hub: Hub,
    /// The boards, in hub port order.
    pub boards: Vec<QemuBoard>,
    /// Where the configuration files and logs are.
    pub work: PathBuf,
}

impl QemuBus {
    /// Starts one board per entry of `settings` (all in the same mode) and the hub.
    pub fn start(settings: &[Settings]) -> io::Result<QemuBus> {
        require_qemu();
        let elf = firmware_elf();
        static RUN: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let work = std::env::temp_dir().join(format!(
            "joint-fw-qemu-{}-{}",
            std::process::id(),
            RUN.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        fs::create_dir_all(&work)?;
        let mut boards = Vec::new();
        let mut ports = Vec::new();
        for &s in settings {
            let (b, port) = QemuBoard::start(elf, s, &work)?;
            boards.push(b);
            ports.push(port);
        }
        let (framing, wiring) = match settings.first().map(|s| s.mode) {
            Some(joint_fw::Mode::Legacy { shared_pair: false }) => {
                (Framing::Bytes, Wiring::HostOnly)
            }
            Some(joint_fw::Mode::Legacy { shared_pair: true }) => {
                (Framing::Bytes, Wiring::SharedPair)
            }
            _ => (Framing::Cobs, Wiring::SharedPair),
        };
        let hub = Hub::new(ports, framing, wiring)?;
        Ok(QemuBus { hub, boards, work })
    }
}

impl Drop for QemuBus {
    fn drop(&mut self) {
        // Kill QEMU first so the hub's readers see the end of their ports.
        self.boards.clear();
    }
}

/// Panics naming every board whose QEMU has exited, with its log path.
pub fn assert_running(boards: &mut [QemuBoard]) {
    let dead: Vec<String> = boards
        .iter_mut()
        .filter_map(|b| {
            b.exited().map(|s| {
                format!(
                    "board {} exited ({s}), log {}",
                    b.settings.address,
                    b.log.display()
                )
            })
        })
        .collect();
    assert!(dead.is_empty(), "{}", dead.join("; "));
}
