//! The joints as the station sees them: every connection a command opens is wrapped so that
//! each bus cycle's statistics and latched faults reach the page, without a second host on
//! the bus.

use crate::bus::BusStats;
use crate::servo::joints::{BoardStatus, JointBus, JointError, JointReading};
use nalgebra::Vector6;
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// What the last bus cycles showed.
#[derive(Debug, Clone, Default)]
pub struct BusHealth {
    /// Statistics of the current (or last) connection.
    pub stats: BusStats,
    /// Cycles per second over the last second.
    pub rate_hz: f64,
    /// Latched faults per joint seen in the readings (index: joint - 1).
    pub latched: Vec<Option<String>>,
    /// Joints that did not answer the last cycle.
    pub unanswered: Vec<usize>,
    /// When the rate window started, and the cycle count then.
    window: Option<(Instant, u64)>,
}

/// Shared bus health.
pub type SharedHealth = Arc<Mutex<BusHealth>>;

/// A connection to the joints that reports to `health`.
pub struct Metered {
    inner: Box<dyn JointBus>,
    health: SharedHealth,
}

impl Metered {
    /// Wraps `inner`.
    pub fn new(inner: Box<dyn JointBus>, health: SharedHealth) -> Metered {
        Metered { inner, health }
    }

    fn note(&self, r: &JointReading) {
        let stats = self.inner.stats();
        let n = self.inner.len();
        if let Ok(mut h) = self.health.lock() {
            let now = Instant::now();
            match h.window {
                Some((t, c)) if now.duration_since(t).as_secs_f64() >= 1.0 => {
                    h.rate_hz = (stats.cycles.saturating_sub(c)) as f64
                        / now.duration_since(t).as_secs_f64();
                    h.window = Some((now, stats.cycles));
                }
                Some(_) => {}
                None => h.window = Some((now, stats.cycles)),
            }
            h.stats = stats;
            h.latched = vec![None; n];
            if let Some((i, f)) = &r.latched_fault {
                if let Some(slot) = h.latched.get_mut(*i) {
                    *slot = Some(f.clone());
                }
            }
            h.unanswered = (0..n).filter(|&i| !r.answered[i]).map(|i| i + 1).collect();
        }
    }
}

impl JointBus for Metered {
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn len(&self) -> usize {
        self.inner.len()
    }
    fn start(
        &mut self,
        watchdog_ms: u16,
        home: Option<&Vector6<f64>>,
    ) -> Result<JointReading, JointError> {
        let r = self.inner.start(watchdog_ms, home)?;
        self.note(&r);
        Ok(r)
    }
    fn exchange(&mut self, volts: &Vector6<f64>) -> Result<JointReading, JointError> {
        let r = self.inner.exchange(volts)?;
        self.note(&r);
        Ok(r)
    }
    fn stop(&mut self, hard: bool) -> Result<(), JointError> {
        let r = self.inner.stop(hard);
        if let Ok(mut h) = self.health.lock() {
            h.stats = self.inner.stats();
            h.rate_hz = 0.0;
            h.window = None;
        }
        r
    }
    fn stats(&self) -> BusStats {
        self.inner.stats()
    }
    fn port(&self) -> String {
        self.inner.port()
    }
    fn board_status(&mut self) -> Result<Vec<BoardStatus>, JointError> {
        self.inner.board_status()
    }
    fn clear_faults(&mut self, joint: usize) -> Result<(), JointError> {
        self.inner.clear_faults(joint)
    }
    fn read_positions(&mut self, watchdog_ms: u16) -> Result<Vector6<f64>, JointError> {
        self.inner.read_positions(watchdog_ms)
    }
}
