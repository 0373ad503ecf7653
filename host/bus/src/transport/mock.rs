//! The client side of the in-process mock bus.

use std::time::{Duration, Instant};

use super::Transport;
use crate::mock::MockBus;
use crate::BusResult;

/// A [`Transport`] onto a [`MockBus`]. Its clock is the bus's virtual time. A paced port keeps
/// that clock on the wall clock both ways: it sleeps so that virtual time never runs ahead
/// (a reply takes its wire time), and before each use it runs the bus up to the wall clock,
/// so the time the host spent elsewhere passes for the boards too (their motors keep turning,
/// their watchdogs run out), as it would on real boards.
pub struct MockPort {
    bus: MockBus,
    paced: Option<(Instant, Duration)>,
    line_errors: u64,
}

impl MockPort {
    pub(crate) fn new(bus: MockBus, paced: bool) -> Self {
        let start = bus.now();
        MockPort {
            bus,
            paced: paced.then(|| (Instant::now(), start)),
            line_errors: 0,
        }
    }

    /// The bus this port is on.
    pub fn bus(&self) -> &MockBus {
        &self.bus
    }

    /// Runs the bus up to the wall clock (paced ports only).
    fn catch_up(&self) {
        if let Some((wall0, virt0)) = self.paced {
            let wall_now = virt0 + wall0.elapsed();
            if wall_now > self.bus.now() {
                self.bus.advance_to(wall_now);
            }
        }
    }

    fn pace(&self, virtual_now: Duration) {
        if let Some((wall0, virt0)) = self.paced {
            let due = wall0 + virtual_now.saturating_sub(virt0);
            let now = Instant::now();
            if due > now {
                std::thread::sleep(due - now);
            }
        }
    }
}

impl Transport for MockPort {
    fn port(&self) -> &str {
        "mock"
    }
    fn baud(&self) -> u32 {
        self.bus.baud()
    }
    fn latency(&self) -> Duration {
        Duration::ZERO
    }
    fn now(&self) -> Duration {
        self.catch_up();
        self.bus.now()
    }
    fn send(&mut self, bytes: &[u8]) -> BusResult<()> {
        self.catch_up();
        self.bus.lock().host_send(bytes);
        Ok(())
    }
    fn recv(&mut self, buf: &mut [u8], deadline: Duration) -> BusResult<usize> {
        self.catch_up();
        let (n, now) = {
            let mut w = self.bus.lock();
            w.advance_until_rx(deadline.as_nanos() as u64);
            let mut n = 0;
            while n < buf.len() {
                match w.host_take() {
                    Some(rx) => {
                        buf[n] = rx.byte;
                        self.line_errors += rx.framing_error as u64;
                        n += 1;
                    }
                    None => break,
                }
            }
            (n, Duration::from_nanos(w.now()))
        };
        self.pace(now);
        Ok(n)
    }
    fn wait_until(&mut self, t: Duration) {
        self.bus.advance_to(t);
        self.pace(t);
    }
    fn discard_input(&mut self) -> BusResult<()> {
        self.catch_up();
        self.bus.lock().host_discard();
        Ok(())
    }
    fn take_line_errors(&mut self) -> u64 {
        std::mem::take(&mut self.line_errors)
    }
}
