//! The legacy firmware's command watchdog (legacy-pic-asm/joint.asm): when no complete
//! command for a board's own link has arrived for `CMD_WATCHDOG_MS`, its PWM goes to 0 and
//! its direction pin low, so a host that dies stops the joints instead of leaving them driven.
//!
//! Everything is timed in the board's simulated cycles: the bridge stamps the cycle at which
//! the last byte reached the PIC and the cycle of the PWM pin's last edge (where a stopped
//! drive stopped), so the machine's load can neither pass nor fail these tests. Commands are
//! spaced on the wall clock, which the simulation is paced to.

use std::time::Duration;

use protocol::legacy::{self, Op};
use system_tests::gpsim::{
    GpsimBoard, LegacyBus, PwmOutput, RawHost, CMD_WATCHDOG_MS, CYCLES_PER_MS,
};

/// The watchdog period in cycles.
const PERIOD: u64 = CMD_WATCHDOG_MS * CYCLES_PER_MS;
/// How far from `PERIOD` after the last command the drive may stop. The firmware's own
/// error is far smaller: Timer1 counts 4 us ticks, a zeroed duty takes effect at the end of
/// the running 100 us PWM period (the pin's last edge is up to one period either side of the
/// trip), and the last byte is stamped at the end of its second stop bit, 12 us after the
/// PIC has it. 1 ms is ten PWM periods.
const TOLERANCE: u64 = CYCLES_PER_MS;
/// A reply takes about 0.4 ms; this allows for a heavily loaded machine.
const REPLY: Duration = Duration::from_millis(1000);
/// The spacing of commands that must keep a PWM alive: a fifth of the period, as a host's
/// loop at 50 Hz (the product's runs at 200 Hz).
const STEADY: Duration = Duration::from_millis(20);

/// The host's side of the wire, counting the bytes sent so that a board's arrival of the
/// last one can be awaited and stamped.
struct Wire {
    host: RawHost,
    sent: u64,
}

impl Wire {
    fn new(bus: &LegacyBus) -> Wire {
        Wire {
            host: bus.raw_host().unwrap(),
            sent: 0,
        }
    }

    /// Sends `bytes` (and takes `reply` bytes back), waits until `board` has them all, and
    /// returns the cycle at which the last one reached it.
    fn command(&mut self, board: &mut GpsimBoard, bytes: &[u8], reply: usize) -> u64 {
        let got = self.host.transact(bytes, reply, REPLY).unwrap();
        assert_eq!(got.len(), reply, "reply to {bytes:02x?}");
        self.sent += bytes.len() as u64;
        board.wait_bytes_to_pic(self.sent).unwrap();
        board.last_byte_to_pic_cycle().unwrap()
    }
}

/// Waits until a trip at `last_command + PERIOD` is well past, then checks that the drive
/// stopped there: the PWM pin low since its last edge, that edge within `TOLERANCE` of
/// `last_command + PERIOD`, the duty registers at 0 (CCP1 still in PWM mode) and the
/// direction pin low. Returns when the drive stopped, in cycles after the last command.
fn assert_stopped_by_watchdog(board: &mut GpsimBoard, last_command: u64, what: &str) -> u64 {
    let checked_at = last_command + PERIOD + 3 * TOLERANCE;
    board.wait_until_cycle(checked_at).unwrap();
    let (edge, high) = board.pwm_last_edge().unwrap();
    let ms = |c: u64| c as f64 / CYCLES_PER_MS as f64;
    // A pin high, or one that changed within the last 5 PWM periods, is still being driven.
    let now = board.cycles().unwrap();
    assert!(
        !high && now - edge > 1_000,
        "{what}: the PWM still runs {:.3} ms after the last command (pin {}, last edge \
         {:.3} ms after the command); expected it stopped at {CMD_WATCHDOG_MS} ms",
        ms(now - last_command),
        u8::from(high),
        ms(edge.saturating_sub(last_command)),
    );
    let after = edge.saturating_sub(last_command);
    assert!(
        edge >= last_command + PERIOD - TOLERANCE,
        "{what}: the PWM stopped {:.3} ms after the last command, before {CMD_WATCHDOG_MS} \
         ms - {:.1} ms",
        ms(after),
        ms(TOLERANCE)
    );
    assert!(
        edge <= last_command + PERIOD + TOLERANCE,
        "{what}: the PWM stopped {:.3} ms after the last command, after {CMD_WATCHDOG_MS} \
         ms + {:.1} ms",
        ms(after),
        ms(TOLERANCE)
    );
    let pwm = board.pwm().unwrap();
    assert_eq!(pwm.duty(), 0, "{what}: duty after the trip ({pwm:?})");
    assert_eq!(pwm.ccp1con & 0x0F, 0x0C, "{what}: CCP1 stays in PWM mode");
    assert!(!pwm.dir_high, "{what}: direction pin low after the trip");
    assert_eq!(
        board.pwm_output().unwrap(),
        PwmOutput::Steady(false),
        "{what}"
    );
    after
}

/// The duty and direction a PWM command set, checked right after it arrived.
fn assert_driven(board: &mut GpsimBoard, value: i32, what: &str) {
    assert_eq!(board.pwm().unwrap().signed(), value, "{what}: PWM applied");
}

/// (a) A PWM command, then silence: the drive stops `CMD_WATCHDOG_MS` after the command, not
/// before; the next command drives again (nothing is latched) and is timed out in turn.
#[test]
fn pwm_stops_one_watchdog_period_after_the_last_command() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[3]).unwrap();
    let mut wire = Wire::new(&bus);
    for value in [400, -600, 796] {
        let what = format!("PWM {value}");
        let board = bus.board(3);
        let at = wire.command(board, &legacy::encode_pwm(3, value), 0);
        assert_driven(board, value, &what);
        let stopped = assert_stopped_by_watchdog(board, at, &what);
        println!(
            "{what}: the drive stopped {:.3} ms after the command",
            stopped as f64 / CYCLES_PER_MS as f64
        );
    }
}

/// Every command the board acts on (ops 0..4) restarts the period: a PWM command, then half
/// a period later one other command for the same link, and the drive stops a full period
/// after that one, not after the PWM command.
#[test]
fn every_command_for_the_link_restarts_the_period() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[3]).unwrap();
    let mut wire = Wire::new(&bus);
    let others: [(&str, Vec<u8>, usize); 5] = [
        ("PWM", legacy::encode_pwm(3, 400).to_vec(), 0),
        (
            "read encoder high",
            vec![legacy::command(3, Op::ReadEncoderHigh)],
            1,
        ),
        (
            "read encoder low",
            vec![legacy::command(3, Op::ReadEncoderLow)],
            1,
        ),
        ("read ADC", vec![legacy::encode_read_adc(3)], 1),
        ("preset", legacy::encode_preset(3, 0x1234).to_vec(), 0),
    ];
    for (name, bytes, reply) in others {
        let board = bus.board(3);
        let first = wire.command(board, &legacy::encode_pwm(3, 400), 0);
        board.wait_until_cycle(first + PERIOD / 2).unwrap();
        let at = wire.command(board, &bytes, reply);
        assert_driven(board, 400, name);
        assert_stopped_by_watchdog(board, at, &format!("PWM, then {name} half a period later"));
    }
}

/// (b) Commands every 20 ms keep the PWM going without a break for a second (ten periods);
/// when they stop, the drive stops one period after the last.
#[test]
fn steady_commands_keep_the_pwm_and_silence_stops_it() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[3]).unwrap();
    let mut wire = Wire::new(&bus);
    let board = bus.board(3);
    let mut last = wire.command(board, &legacy::encode_pwm(3, 400), 0);
    // Once the new duty runs (from the next PWM period on), the pin is low for 100 of every
    // 200 cycles; measure its longest low stretch from here.
    board.wait_until_cycle(last + 1_000).unwrap();
    board.pwm_longest_low().unwrap();
    let mut longest_gap = 0;
    for i in 0..50 {
        std::thread::sleep(STEADY);
        // Alternate writes and reads, as a host's read-then-write cycle does.
        let at = if i % 2 == 0 {
            wire.command(board, &legacy::encode_pwm(3, 400), 0)
        } else {
            wire.command(board, &[legacy::encode_read_adc(3)], 1)
        };
        longest_gap = longest_gap.max(at - last);
        last = at;
    }
    let longest_low = board.pwm_longest_low().unwrap();
    assert!(
        longest_gap < PERIOD - TOLERANCE,
        "the commands came {longest_gap} cycles apart at worst: too starved a machine to test"
    );
    assert!(
        longest_low <= 200,
        "the PWM pin stayed low for {longest_low} cycles at once while commands came every \
         {STEADY:?} (at most {longest_gap} cycles apart): the drive was interrupted"
    );
    println!(
        "steady commands: at most {:.3} ms apart, the PWM pin low for at most {longest_low} \
         cycles at once",
        longest_gap as f64 / CYCLES_PER_MS as f64
    );
    assert_driven(board, 400, "after a second of steady commands");
    assert_stopped_by_watchdog(board, last, "after a second of steady commands");
}

/// (c) Commands for another link, even with data bytes that read as this link's commands,
/// do not keep this link's PWM going; that board's own PWM they do.
#[test]
fn commands_for_other_links_do_not_keep_the_pwm() {
    let _turn = system_tests::one_at_a_time();
    let mut bus = LegacyBus::start(&[2, 3]).unwrap();
    let mut wire = Wire::new(&bus);
    let ours = wire.command(bus.board(3), &legacy::encode_pwm(3, 400), 0);
    assert_driven(bus.board(3), 400, "link 3");
    // For link 2: a PWM whose high byte 0x31 reads as "link 3, op 1", a preset whose data
    // 0x30 0x34 read as "link 3, op 0" and "op 4", and link 2's reads.
    assert_eq!(legacy::encode_pwm(2, 196), [0x22, 0x31, 0x04]);
    let for_link_2: [(Vec<u8>, usize); 5] = [
        (legacy::encode_pwm(2, 196).to_vec(), 0),
        (legacy::encode_preset(2, 0x3034).to_vec(), 0),
        (vec![legacy::command(2, Op::ReadEncoderHigh)], 1),
        (vec![legacy::command(2, Op::ReadEncoderLow)], 1),
        (vec![legacy::encode_read_adc(2)], 1),
    ];
    // Two periods of them, every 20 ms: link 2's traffic outlasts link 3's watchdog.
    let mut last_for_2 = 0;
    for i in 0..10 {
        std::thread::sleep(STEADY);
        let (bytes, reply) = &for_link_2[i % for_link_2.len()];
        last_for_2 = wire.command(bus.board(2), bytes, *reply);
    }
    assert_driven(bus.board(2), 196, "link 2, kept by its own commands");
    // Board 3 heard all of them (each board has its own clock: stamp it on board 3's).
    let board3 = bus.board(3);
    board3.wait_bytes_to_pic(wire.sent).unwrap();
    let heard = board3.last_byte_to_pic_cycle().unwrap();
    assert!(
        heard > ours + PERIOD + TOLERANCE,
        "link 2's commands went on for only {} cycles after link 3's PWM: shorter than the \
         period, so they test nothing",
        heard - ours
    );
    assert_stopped_by_watchdog(bus.board(3), ours, "link 3 under link 2's traffic");
    // Link 2 stops in turn once its own commands end.
    assert_stopped_by_watchdog(bus.board(2), last_for_2, "link 2");
}

/// The period is an assembly-time option: 1..=262 ms (Timer1's 16 bits at 4 us per tick),
/// 0 to assemble the watchdog out; anything else is an assembly error, not a wrong period.
#[test]
fn the_period_option_is_range_checked_at_assembly() {
    let _turn = system_tests::one_at_a_time();
    system_tests::gpsim::ensure_built().unwrap(); // names the apt package if gpasm is missing
    let out_dir = std::env::temp_dir().join(format!("vservo-wdt-asm-{}", std::process::id()));
    std::fs::create_dir_all(&out_dir).unwrap();
    let assemble = |ms: &str| {
        let out = std::process::Command::new("gpasm")
            .current_dir(system_tests::gpsim::legacy_pic_dir())
            .args(["-D", "LINK=1", "-D", &format!("CMD_WATCHDOG_MS={ms}"), "-o"])
            .arg(out_dir.join(format!("wdt{ms}.hex")))
            .arg("joint.asm")
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).to_string(),
        )
    };
    for ms in ["0", "1", "100", "262"] {
        let (ok, log) = assemble(ms);
        assert!(ok, "CMD_WATCHDOG_MS={ms} must assemble:\n{log}");
    }
    for ms in ["263", "1000", "-1"] {
        let (ok, log) = assemble(ms);
        assert!(!ok, "CMD_WATCHDOG_MS={ms} must be rejected");
        assert!(log.contains("CMD_WATCHDOG_MS must be"), "{ms}: {log}");
    }
    let _ = std::fs::remove_dir_all(&out_dir);
}
