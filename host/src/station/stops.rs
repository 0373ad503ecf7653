//! The stops asked for at the station, and the emergency stops still on their way to the
//! boards.
//!
//! An e-stop ends the running loop at its next tick, and reaches the boards as a broadcast
//! on a thread of its own, once the bus is free ([`super::actions::estop`]). Until that
//! broadcast is out, nothing may begin. A clear of the faults begun in between would be
//! overtaken by it: the boards would latch again after the operator saw them cleared, and
//! the next move would be refused. A motion begun in between would forget the stop and hold
//! the bus, and the broadcast with it, until the motion ended.

use std::sync::{Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// What stops the loop, and the e-stops not yet sent.
#[derive(Debug, Default)]
pub struct Stops {
    /// Why the running loop must end, if it must.
    pub reason: Option<String>,
    /// E-stops pressed whose broadcast has not reached the bus yet.
    unsent_estops: u32,
}

/// [`Stops`] behind a lock, with a signal when an e-stop's broadcast is out.
#[derive(Debug, Default)]
pub struct StopLine {
    stops: Mutex<Stops>,
    sent: Condvar,
}

impl StopLine {
    /// The stops, locked (a poisoned lock taken as it is: a panicked thread must not lock
    /// the operator out of the e-stop).
    pub fn lock(&self) -> MutexGuard<'_, Stops> {
        self.stops.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Asks the running loop to end, for `reason`.
    pub fn ask(&self, reason: &str) {
        self.lock().reason = Some(reason.into());
    }

    /// Why the running loop must end, if it must.
    pub fn reason(&self) -> Option<String> {
        self.lock().reason.clone()
    }

    /// An e-stop pressed: the loop ends, and one more broadcast is owed to the boards.
    pub fn press_estop(&self, reason: &str) {
        let mut s = self.lock();
        s.reason = Some(reason.into());
        s.unsent_estops += 1;
    }

    /// Counts one e-stop's broadcast out when the returned guard drops: when its thread is
    /// done, however it ends.
    pub fn sent_on_drop(&self) -> SentOnDrop<'_> {
        SentOnDrop(self)
    }

    /// One e-stop's broadcast is out (sent, or failed for good).
    pub fn estop_sent(&self) {
        let mut s = self.lock();
        s.unsent_estops = s.unsent_estops.saturating_sub(1);
        self.sent.notify_all();
    }

    /// The stops once every e-stop pressed so far is out, waiting at most `wait`; `None`
    /// if one is still owed by then. Held, no e-stop can be pressed: what begins under it
    /// begins after every e-stop before it, and sees every one after it.
    pub fn settled(&self, wait: Duration) -> Option<MutexGuard<'_, Stops>> {
        let until = Instant::now() + wait;
        let mut s = self.lock();
        while s.unsent_estops > 0 {
            let left = until.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return None;
            }
            s = self
                .sent
                .wait_timeout(s, left)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
        Some(s)
    }
}

/// One owed e-stop, counted out when dropped ([`StopLine::sent_on_drop`]).
pub struct SentOnDrop<'a>(&'a StopLine);

impl Drop for SentOnDrop<'_> {
    fn drop(&mut self) {
        self.0.estop_sent();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;

    #[test]
    fn nothing_settles_before_every_pressed_estop_is_sent() {
        let line = Arc::new(StopLine::default());
        assert!(line.settled(Duration::ZERO).is_some());
        line.press_estop("e-stop");
        line.press_estop("e-stop");
        assert_eq!(line.reason().as_deref(), Some("e-stop"));
        // Owed two broadcasts: not settled, within the wait, after one of them.
        line.estop_sent();
        let t0 = Instant::now();
        assert!(line.settled(Duration::from_millis(50)).is_none());
        assert!(t0.elapsed() >= Duration::from_millis(50));
        // The other one sent from another thread while a beginner waits: it settles then.
        let l = line.clone();
        let sender = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(30));
            l.estop_sent();
        });
        let t0 = Instant::now();
        let mut s = line.settled(Duration::from_secs(10)).expect("settled");
        assert!(t0.elapsed() >= Duration::from_millis(25));
        s.reason = None;
        drop(s);
        sender.join().unwrap();
        assert_eq!(line.reason(), None);
        // More sent than pressed changes nothing.
        line.estop_sent();
        line.press_estop("again");
        assert!(line.settled(Duration::ZERO).is_none());
    }
}
