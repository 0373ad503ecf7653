//! Who may command the arm. One page controls: the first to claim it, named by a random
//! session id the station hands out; every other page watches, and its commands are refused.
//! The controlling page proves it is still there with a heartbeat: during motion, 500 ms
//! without one stops the arm; at rest, control lapses after [`LAPSE`] so another page can
//! claim it.

use std::time::{Duration, Instant};

/// How long the controlling page may go without a heartbeat while the arm moves.
pub const MOTION_HEARTBEAT: Duration = Duration::from_millis(500);
/// How long it may go without one at rest before another page may claim control.
pub const LAPSE: Duration = Duration::from_secs(3);

/// Why a command was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Refusal {
    /// Another page controls the arm.
    Watching,
    /// No page has claimed control, or this page's claim lapsed.
    NotClaimed,
}

impl std::fmt::Display for Refusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Refusal::Watching => write!(
                f,
                "this page only watches: another page controls the arm (close it, or wait \
                 until its control lapses, then take control)"
            ),
            Refusal::NotClaimed => {
                write!(f, "this page does not control the arm: take control first")
            }
        }
    }
}

/// The controlling session and its last heartbeat.
#[derive(Debug, Default)]
pub struct Control {
    owner: Option<(String, Instant)>,
}

impl Control {
    /// Claims control for a new page at `now`: its session id, or who holds it. A claim
    /// takes over only from an owner silent for longer than [`LAPSE`] while `moving` is false.
    pub fn claim(&mut self, now: Instant, moving: bool) -> Result<String, Refusal> {
        if let Some((_, beat)) = &self.owner {
            if moving || now.duration_since(*beat) <= LAPSE {
                return Err(Refusal::Watching);
            }
        }
        let id = new_session_id();
        self.owner = Some((id.clone(), now));
        Ok(id)
    }

    /// A heartbeat (or any command) from `session` at `now`: Ok while it controls the arm.
    pub fn beat(&mut self, session: &str, now: Instant) -> Result<(), Refusal> {
        match &mut self.owner {
            Some((id, beat)) if id == session => {
                *beat = now;
                Ok(())
            }
            Some(_) => Err(Refusal::Watching),
            None => Err(Refusal::NotClaimed),
        }
    }

    /// Gives up control (the page said so).
    pub fn release(&mut self, session: &str) {
        if self.owner.as_ref().is_some_and(|(id, _)| id == session) {
            self.owner = None;
        }
    }

    /// Time since the controlling page's last heartbeat (None: nobody controls).
    pub fn silent_for(&self, now: Instant) -> Option<Duration> {
        self.owner
            .as_ref()
            .map(|(_, beat)| now.saturating_duration_since(*beat))
    }

    /// Whether some page controls the arm.
    pub fn claimed(&self) -> bool {
        self.owner.is_some()
    }
}

/// 128 random bits, in hex.
pub fn new_session_id() -> String {
    let bits: u128 = rand::random();
    format!("{bits:032x}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_page_controls_and_others_watch_until_it_lapses() {
        let t0 = Instant::now();
        let mut c = Control::default();
        let a = c.claim(t0, false).unwrap();
        assert_eq!(c.claim(t0, false), Err(Refusal::Watching));
        assert_eq!(c.beat("not-a", t0), Err(Refusal::Watching));
        assert_eq!(c.beat(&a, t0 + Duration::from_secs(1)), Ok(()));
        // Silent past the lapse, but the arm moving: still nobody else's.
        let late = t0 + Duration::from_secs(1) + LAPSE + Duration::from_millis(1);
        assert_eq!(c.claim(late, true), Err(Refusal::Watching));
        let b = c.claim(late, false).unwrap();
        assert_ne!(a, b);
        assert_eq!(c.beat(&a, late), Err(Refusal::Watching));
        c.release(&b);
        assert_eq!(c.beat(&b, late), Err(Refusal::NotClaimed));
    }
}
