//! Latched board faults are the operator's to clear. Before any motion (`servo run`, `jog`,
//! `play`, `bus duty`) every board's faults are read; an e-stop, over-current or driver fault
//! stops the start with an error naming the board and the fault, and so does a watchdog latch
//! unless it is the one the last clean stop on this bus left behind. Faults are cleared only by
//! an explicit act (`vservo bus clear`, `--clear-faults`), which prints what it cleared.
//!
//! Why the watchdog latch needs a record: a v2 board's watchdog cannot be switched off and is
//! armed by the host's motion commands, so it trips after every pause of a host that drove
//! the board, the normal end of a run included. On the board, the latch a normal end leaves and the latch a host that died
//! mid-motion leaves look the same. So a host that stops the boards cleanly writes down, per
//! board, its id, uptime and watchdog trip count at that moment ([`StopLedger`]); at the next
//! start a watchdog-only latch is the expected one when it is the same board (same id, no reset
//! since) with no trip since but the one that follows the stop. Anything else (a crash, a lost
//! link, a board touched by another host since) stops the start.
//!
//! Legacy PIC boards have no fault latch: their board watchdog (where the firmware has one)
//! stops the PWM and the next command drives again, so there is nothing to read or clear.

use super::joints::JointBus;
use protocol::v2::Faults;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One board's faults and identity, as read before a start or after a stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BoardStatus {
    /// Joint number (1-based).
    pub joint: usize,
    /// Bus address.
    pub address: u8,
    /// Fault bits (latched and status).
    pub faults: Faults,
    /// The board's unique id.
    pub board_id: u32,
    /// Milliseconds since the board's reset.
    pub uptime_ms: u32,
    /// Watchdog expiries since the board's reset.
    pub watchdog_trips: u32,
}

/// The latched fault bits that ClearFaults clears, by name ("watchdog,estop"), "-" for none.
pub fn latched_names(f: Faults) -> String {
    names(Faults(f.0 & Faults::CLEARABLE.0))
}

/// Every bit set, by name ("watchdog,min-limit"), "-" for none.
pub fn names(f: Faults) -> String {
    let v: Vec<&str> = f.names().collect();
    if v.is_empty() {
        "-".into()
    } else {
        v.join(",")
    }
}

/// Whether the only latched fault is the watchdog.
fn watchdog_only(f: Faults) -> bool {
    operator_fault(f) && {
        let mut rest = f;
        rest.remove(Faults::WATCHDOG);
        !operator_fault(rest)
    }
}

/// A board as the last clean stop left it, or as the last host to start found it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StopRecord {
    /// Bus address.
    pub address: u8,
    /// The board's unique id.
    pub board_id: u32,
    /// Its uptime at the stop (ms).
    pub uptime_ms: u32,
    /// Its watchdog trips at the stop.
    pub watchdog_trips: u32,
    /// Whether the stop left its watchdog running, so that the pause after it may trip it once
    /// more (it does not when the next host feeds the board within the watchdog period).
    pub pause_trip: bool,
}

impl StopRecord {
    /// The record of a clean stop.
    fn of(s: &BoardStatus) -> StopRecord {
        StopRecord {
            address: s.address,
            board_id: s.board_id,
            uptime_ms: s.uptime_ms,
            watchdog_trips: s.watchdog_trips,
            pause_trip: !s.faults.contains(Faults::WATCHDOG),
        }
    }

    /// The record of a board a host has just started on: no trip from now on is explained
    /// until that host stops cleanly. Without it, when a host started within the watchdog
    /// period after a clean stop (so the pause never tripped), the trip of that host dying
    /// mid-motion passed for the pause's.
    fn claimed(s: &BoardStatus) -> StopRecord {
        StopRecord {
            pause_trip: false,
            ..StopRecord::of(s)
        }
    }

    /// Whether `now`'s watchdog latch is the one this stop was bound to leave: same board, not
    /// reset since, and no trip since the record but the one the stop's pause may leave.
    fn explains(&self, now: &BoardStatus) -> bool {
        let expected = self.watchdog_trips + u32::from(self.pause_trip);
        self.board_id == now.board_id
            && now.uptime_ms >= self.uptime_ms
            && now.watchdog_trips <= expected
    }
}

/// Where clean stops are recorded: one small JSON file per bus port.
#[derive(Debug, Clone)]
pub struct StopLedger {
    dir: PathBuf,
}

#[derive(Serialize, Deserialize)]
struct LedgerFile {
    port: String,
    boards: Vec<StopRecord>,
}

impl StopLedger {
    /// A ledger in `dir`.
    pub fn at(dir: &Path) -> StopLedger {
        StopLedger {
            dir: dir.to_path_buf(),
        }
    }

    /// `$VSERVO_STATE_DIR`, else `$XDG_STATE_HOME/vservo`, else `~/.local/state/vservo`; none
    /// without a home (then every watchdog latch needs an explicit clear).
    pub fn default_location() -> Option<StopLedger> {
        let env = |k: &str| {
            std::env::var_os(k)
                .filter(|v| !v.is_empty())
                .map(PathBuf::from)
        };
        let dir = env("VSERVO_STATE_DIR")
            .or_else(|| env("XDG_STATE_HOME").map(|d| d.join("vservo")))
            .or_else(|| env("HOME").map(|h| h.join(".local/state/vservo")))?;
        Some(StopLedger::at(&dir))
    }

    fn file(&self, port: &str) -> PathBuf {
        let name: String = port
            .chars()
            .map(|c| if c.is_ascii_alphanumeric() { c } else { '_' })
            .collect();
        self.dir.join(format!("clean-stop-{name}.json"))
    }

    /// Records a clean stop of `boards` on `port` (the port's other boards keep their record).
    pub fn record(&self, port: &str, boards: &[BoardStatus]) -> anyhow::Result<()> {
        self.write(port, &boards.iter().map(StopRecord::of).collect::<Vec<_>>())
    }

    /// Records that a host has started on `boards` (after clearing their latches): until it
    /// stops cleanly, a watchdog trip on them is that host's, never a clean stop's.
    pub fn claim(&self, port: &str, boards: &[BoardStatus]) -> anyhow::Result<()> {
        self.write(
            port,
            &boards.iter().map(StopRecord::claimed).collect::<Vec<_>>(),
        )
    }

    fn write(&self, port: &str, boards: &[StopRecord]) -> anyhow::Result<()> {
        use anyhow::Context;
        std::fs::create_dir_all(&self.dir)
            .with_context(|| format!("cannot create {}", self.dir.display()))?;
        let mut kept = self.last(port);
        kept.retain(|r| boards.iter().all(|b| b.address != r.address));
        kept.extend(boards.iter().copied());
        kept.sort_by_key(|r| r.address);
        let f = LedgerFile {
            port: port.to_string(),
            boards: kept,
        };
        let path = self.file(port);
        std::fs::write(&path, serde_json::to_string_pretty(&f)?)
            .with_context(|| format!("cannot write {}", path.display()))
    }

    /// The last clean stop recorded on `port` (none if missing or unreadable).
    pub fn last(&self, port: &str) -> Vec<StopRecord> {
        std::fs::read_to_string(self.file(port))
            .ok()
            .and_then(|t| serde_json::from_str::<LedgerFile>(&t).ok())
            .filter(|f| f.port == port)
            .map_or_else(Vec::new, |f| f.boards)
    }
}

/// What the start found on one board.
#[derive(Debug, Clone, PartialEq)]
pub struct Finding {
    /// The board.
    pub status: BoardStatus,
    /// Whether its latch is the one the last clean stop left (watchdog only, explained).
    pub expected: bool,
}

/// Whether `f` holds a latch that the operator clears (ClearFaults): watchdog, e-stop,
/// over-current, driver. The UNCONFIGURED latch of a board that has just powered up is not
/// one: every start configures the boards, which clears it.
fn operator_fault(f: Faults) -> bool {
    f.0 & Faults::CLEARABLE.0 != 0
}

/// The boards with a latched fault the operator must clear, each marked expected or not.
pub fn findings(status: &[BoardStatus], last: &[StopRecord]) -> Vec<Finding> {
    status
        .iter()
        .filter(|s| operator_fault(s.faults))
        .map(|s| Finding {
            status: *s,
            expected: watchdog_only(s.faults)
                && last.iter().any(|r| r.address == s.address && r.explains(s)),
        })
        .collect()
}

/// Reads every board before a start. Clears the watchdog latches the last clean stop left
/// (saying so), and every latch when `clear` (the operator's explicit act, saying what);
/// otherwise any other latch is an error naming each board, its fault and how to clear it.
/// `names` are the joints' names (joint i at `names[i - 1]`), `clear_hint` the command that
/// clears. Returns the lines to print.
pub fn gate(
    joints: &mut dyn JointBus,
    names: &[String],
    ledger: Option<&StopLedger>,
    clear: bool,
    clear_hint: &str,
) -> anyhow::Result<Vec<String>> {
    let port = joints.port();
    let last = ledger.map(|l| l.last(&port)).unwrap_or_default();
    let found = findings(&joints.board_status()?, &last);
    let name = |j: usize| names.get(j - 1).map_or("?", |s| s.as_str()).to_string();
    let blocking: Vec<&Finding> = found.iter().filter(|f| !f.expected).collect();
    if !clear && !blocking.is_empty() {
        let list: Vec<String> = blocking
            .iter()
            .map(|f| {
                let s = f.status;
                let why = if watchdog_only(s.faults) {
                    " (not left by a clean stop: the last host died or lost the bus while the \
                     board was armed)"
                } else {
                    ""
                };
                format!(
                    "board {} (joint {} {}): {} latched{why}",
                    s.address,
                    s.joint,
                    name(s.joint),
                    latched_names(s.faults)
                )
            })
            .collect();
        anyhow::bail!(
            "{}: latched faults, nothing moved:\n  {}\ncheck the arm, then clear them with \
             {clear_hint}",
            port,
            list.join("\n  ")
        );
    }
    let to_clear: Vec<&Finding> = found.iter().filter(|f| clear || f.expected).collect();
    let mut lines = Vec::new();
    for f in &to_clear {
        let s = f.status;
        joints.clear_faults(s.joint)?;
        lines.push(if f.expected && !clear {
            format!(
                "board {} (joint {} {}): cleared the watchdog latch left by the last clean stop",
                s.address,
                s.joint,
                name(s.joint)
            )
        } else {
            format!(
                "board {} (joint {} {}): cleared {}",
                s.address,
                s.joint,
                name(s.joint),
                latched_names(s.faults)
            )
        });
    }
    if clear && to_clear.is_empty() {
        lines.push(format!("{port}: no latched faults to clear"));
    }
    Ok(lines)
}

/// Right before a host drives the boards: records their state with no trip to come, so that
/// until this host stops cleanly ([`record_clean_stop`]) a watchdog latch on them is its own:
/// if it dies mid-motion, the next start names the latch instead of clearing it. Unrecorded,
/// the last clean stop's record would excuse that trip: refused.
pub fn record_start(joints: &mut dyn JointBus, ledger: Option<&StopLedger>) -> anyhow::Result<()> {
    let Some(ledger) = ledger else { return Ok(()) };
    let port = joints.port();
    joints
        .board_status()
        .map_err(anyhow::Error::from)
        .and_then(|s| ledger.claim(&port, &s))
        .map_err(|e| e.context(format!("{port}: cannot record the start; nothing moved")))
}

/// After a clean stop: records every board's state so that the watchdog latch the stop leaves
/// does not block the next start. A failure only warns: the next start then asks for a clear.
pub fn record_clean_stop(joints: &mut dyn JointBus, ledger: Option<&StopLedger>) {
    let Some(ledger) = ledger else { return };
    let port = joints.port();
    let recorded = joints
        .board_status()
        .map_err(anyhow::Error::from)
        .and_then(|s| ledger.record(&port, &s));
    if let Err(e) = recorded {
        eprintln!("warning: the clean stop was not recorded ({e}); the next start will ask to clear the boards' watchdog latch");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn board(faults: Faults, uptime_ms: u32, trips: u32) -> BoardStatus {
        BoardStatus {
            joint: 1,
            address: 1,
            faults,
            board_id: 0xB0A2D,
            uptime_ms,
            watchdog_trips: trips,
        }
    }

    #[test]
    fn a_board_just_powered_up_is_not_an_operator_fault_but_its_other_latches_are() {
        // UNCONFIGURED alone: the start configures the board, which clears it.
        assert!(findings(&[board(Faults::UNCONFIGURED, 10, 0)], &[]).is_empty());
        let mut both = Faults::UNCONFIGURED;
        both.insert(Faults::ESTOP);
        let f = findings(&[board(both, 10, 0)], &[]);
        assert_eq!(f.len(), 1);
        assert!(!f[0].expected);
        assert_eq!(latched_names(both), "estop");
        assert_eq!(names(both), "estop,unconfigured");
    }

    #[test]
    fn only_the_watchdog_latch_a_clean_stop_left_is_expected() {
        let stop = [StopRecord::of(&board(Faults::NONE, 1000, 2))];
        // The one trip after the stop: expected.
        let f = findings(&[board(Faults::WATCHDOG, 5000, 3)], &stop);
        assert!(f[0].expected, "{f:?}");
        // A second trip since (another host drove the board, or one died mid-motion): not.
        let f = findings(&[board(Faults::WATCHDOG, 5000, 4)], &stop);
        assert!(!f[0].expected);
        // A host started since (claimed the board) and its watchdog ran out: not the stop's,
        // even though the pause after the stop never tripped it.
        let claimed = [StopRecord::claimed(&board(Faults::NONE, 1050, 2))];
        let f = findings(&[board(Faults::WATCHDOG, 5000, 3)], &claimed);
        assert!(!f[0].expected, "{f:?}");
        // The board reset since (uptime went back): not the stop's latch.
        let f = findings(&[board(Faults::WATCHDOG, 500, 3)], &stop);
        assert!(!f[0].expected);
        // Another board at the address.
        let mut other = board(Faults::WATCHDOG, 5000, 3);
        other.board_id = 7;
        assert!(!findings(&[other], &stop)[0].expected);
        // No record at all.
        assert!(!findings(&[board(Faults::WATCHDOG, 5000, 3)], &[])[0].expected);
        // An e-stop is never expected, with or without the watchdog.
        let mut both = Faults::WATCHDOG;
        both.insert(Faults::ESTOP);
        assert!(!findings(&[board(both, 5000, 3)], &stop)[0].expected);
        assert!(!findings(&[board(Faults::ESTOP, 5000, 2)], &stop)[0].expected);
        // A stop recorded after the trip already latched (a `bus scan` after a run): no
        // further trip is the stop's.
        let late = [StopRecord::of(&board(Faults::WATCHDOG, 1000, 3))];
        assert!(findings(&[board(Faults::WATCHDOG, 5000, 3)], &late)[0].expected);
        assert!(!findings(&[board(Faults::WATCHDOG, 5000, 4)], &late)[0].expected);
        // A board without a latch is no finding.
        assert!(findings(&[board(Faults::AT_MAX_LIMIT, 5000, 9)], &[]).is_empty());
    }

    #[test]
    fn the_ledger_keeps_one_record_per_port() {
        let dir = tempfile::tempdir().unwrap();
        let l = StopLedger::at(&dir.path().join("state"));
        assert!(l.last("tcp://127.0.0.1:9").is_empty());
        l.record("tcp://127.0.0.1:9", &[board(Faults::NONE, 10, 1)])
            .unwrap();
        assert_eq!(l.last("tcp://127.0.0.1:9")[0].watchdog_trips, 1);
        assert!(l.last("/dev/ttyUSB0").is_empty());
        // A stop of one board (`bus duty`) keeps the others' records.
        let mut b2 = board(Faults::NONE, 10, 5);
        b2.address = 2;
        l.record("tcp://127.0.0.1:9", &[b2]).unwrap();
        let last = l.last("tcp://127.0.0.1:9");
        assert_eq!(last.len(), 2);
        assert_eq!((last[1].address, last[1].watchdog_trips), (2, 5));
    }
}
