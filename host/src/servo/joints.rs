//! The arm's joints as the servo loop sees them: volts out, measured angles in, over either bus
//! protocol. The same code drives the simulated boards of the mock bus, the firmware under QEMU
//! and a real arm: only the transport differs.
//!
//! Conventions: joint angles in radians, the robot model's signs; a board's position in encoder
//! counts (motor side, after the board's own `invert`); `q = offset + counts / counts_per_rad`.

use crate::bus::legacy::LegacyClient;
use crate::bus::transport::Transport;
use crate::bus::v2::V2Client;
use crate::bus::{BusError, BusStats};
use crate::robot::Drives;
use nalgebra::Vector6;
use protocol::v2::{Config, Faults, ResetCause};

pub use super::faults::BoardStatus;

/// How one joint's counts and drive map to the model: a row of the arm configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointScale {
    /// Encoder counts per joint radian, signed (gear ratio x counts per motor turn / 2 pi, times
    /// the wiring's sign).
    pub counts_per_rad: f64,
    /// Joint angle at count 0 (rad).
    pub offset_rad: f64,
    /// Volts at full duty (the H-bridge supply).
    pub volts_full_scale: f64,
    /// Joint limits (rad), enforced by the host and, on v2 boards, by the boards' soft limits.
    pub limits_rad: (f64, f64),
    /// The joint has a power-off brake on its board's brake output (v2: `Config::brake`; the
    /// board releases it only while it drives the joint).
    pub brake: bool,
}

impl JointScale {
    /// The six joints of the simulated PUMA: the drives' gears and encoders, no offset.
    pub fn from_drives(d: &Drives, limits: &[(f64, f64); 6]) -> [JointScale; 6] {
        std::array::from_fn(|i| JointScale {
            counts_per_rad: d.gear[i] * d.encoder_counts_per_motor_rev / std::f64::consts::TAU,
            offset_rad: 0.0,
            volts_full_scale: d.supply_v,
            limits_rad: limits[i],
            brake: false,
        })
    }

    /// The joints of an arm configuration, as its convention states (`config::arm`): signed
    /// counts per radian, home offset, bridge volts at full duty, limits and brake.
    pub fn for_config(cfg: &crate::config::ArmConfig) -> Vec<JointScale> {
        let full = cfg.bus.protocol.duty_full_scale() as f64;
        cfg.joints
            .iter()
            .map(|j| JointScale {
                counts_per_rad: j.sign as f64 * j.counts_per_rev as f64 * j.gear_ratio
                    / std::f64::consts::TAU,
                offset_rad: j.home_offset_deg.to_radians(),
                volts_full_scale: j.volts_per_duty * full,
                limits_rad: j.limits_rad(),
                brake: j.brake,
            })
            .collect()
    }

    /// Joint angle (rad) of a board position.
    pub fn angle(&self, counts: i64) -> f64 {
        self.offset_rad + counts as f64 / self.counts_per_rad
    }

    /// Board position of a joint angle (rounded to the count).
    pub fn counts(&self, q: f64) -> i64 {
        ((q - self.offset_rad) * self.counts_per_rad).round() as i64
    }

    /// Duty fraction in [-1, 1] for `volts` (clamped).
    pub fn duty(&self, volts: f64) -> f64 {
        if volts.is_finite() {
            (volts / self.volts_full_scale).clamp(-1.0, 1.0)
        } else {
            0.0
        }
    }
}

/// One reading of every joint.
#[derive(Debug, Clone, PartialEq)]
pub struct JointReading {
    /// Joint angles (rad); a joint that did not answer keeps its previous value.
    pub q: Vector6<f64>,
    /// Which joints answered this exchange.
    pub answered: [bool; 6],
    /// Latched faults (watchdog, e-stop, over-current, driver) reported by any joint.
    pub latched_fault: Option<(usize, String)>,
    /// A joint whose board reset since start (it reports the unconfigured latch), and the
    /// reset cause it gives: every joint has been stopped already.
    pub board_reset: Option<(usize, String)>,
    /// Frames dropped or links that failed during the exchange.
    pub errors: u32,
    /// How long before the exchange returned each joint's angle was sampled (s): 0 where
    /// every board samples at one moment near its end (a v2 sync). The legacy boards are read
    /// one after another, and on a loaded host the reads of one cycle can be milliseconds
    /// apart, so the loop's velocity estimate takes each joint's own sample times.
    pub age_s: [f64; 6],
}

/// Why the joints could not be driven at all.
pub type JointError = BusError;

/// The joints behind a bus.
pub trait JointBus: Send {
    /// Port and protocol, for messages and the run log.
    fn describe(&self) -> String;
    /// Number of joints driven (1..=6; the rest of the 6-vector is held at 0).
    fn len(&self) -> usize;
    /// Whether no joint is driven.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Finds every joint, configures its watchdog (ms) and limits and reads where the joints
    /// are. `home`, when given, presets the board positions to those angles first (the arm is
    /// known to be there). It clears no fault but a watchdog-only latch, the trace of this
    /// host's own pauses (callers read the boards through [`super::faults::gate`] first); any
    /// other latch comes back in the reading's `latched_fault`.
    fn start(
        &mut self,
        watchdog_ms: u16,
        home: Option<&Vector6<f64>>,
    ) -> Result<JointReading, JointError>;
    /// Commands `volts` to every joint and reads them back (one bus cycle).
    fn exchange(&mut self, volts: &Vector6<f64>) -> Result<JointReading, JointError>;
    /// Stops every joint (duty 0; on v2 an emergency stop as well when `hard`).
    fn stop(&mut self, hard: bool) -> Result<(), JointError>;
    /// Bus statistics so far.
    fn stats(&self) -> BusStats;
    /// The port, as configured (the key of the clean-stop record).
    fn port(&self) -> String;
    /// Every board's faults and identity, changing nothing. Legacy boards have no fault latch:
    /// none.
    fn board_status(&mut self) -> Result<Vec<BoardStatus>, JointError> {
        Ok(Vec::new())
    }
    /// Clears the latched faults of joint `joint` (1-based).
    fn clear_faults(&mut self, _joint: usize) -> Result<(), JointError> {
        Ok(())
    }
    /// Where the joints are, changing nothing on the boards: no configuration, no cleared
    /// latch, no fed watchdog (a front end opening on an arm must not hide what the last host
    /// left latched). Boards without a fault latch (legacy) are read by a start and a stop.
    fn read_positions(&mut self, watchdog_ms: u16) -> Result<Vector6<f64>, JointError> {
        let q = self.start(watchdog_ms, None)?.q;
        self.stop(false)?;
        Ok(q)
    }
}

/// Joints on v2 boards at addresses 1..=n, driven by one sync cycle per exchange.
pub struct V2Joints<T: Transport> {
    client: V2Client<T>,
    scale: Vec<JointScale>,
    last_q: Vector6<f64>,
    sync_slot_us: Option<u16>,
}

impl<T: Transport> V2Joints<T> {
    /// Joints `scale[i]` at address `i + 1`.
    pub fn new(client: V2Client<T>, scale: &[JointScale]) -> Self {
        V2Joints {
            client,
            scale: scale.iter().take(6).copied().collect(),
            last_q: Vector6::zeros(),
            sync_slot_us: None,
        }
    }

    /// Configures every board's sync reply slot (µs) at start, and the client's deadlines to
    /// match (boards behind an emulator or a USB bridge need a long slot).
    pub fn with_sync_slot(mut self, us: u16) -> Self {
        self.sync_slot_us = Some(us);
        self.client = self
            .client
            .with_sync_slot(std::time::Duration::from_micros(us as u64));
        self
    }

    /// The client (for tests and diagnostics).
    pub fn client_mut(&mut self) -> &mut V2Client<T> {
        &mut self.client
    }

    fn duties(&self, volts: &Vector6<f64>) -> Vec<i16> {
        let full = protocol::v2::DUTY_FULL_SCALE as f64;
        self.scale
            .iter()
            .enumerate()
            .map(|(i, s)| (s.duty(volts[i]) * full).round() as i16)
            .collect()
    }
}

impl<T: Transport> V2Joints<T> {
    /// Joint `i`'s board reset in the middle of the run (its configuration, limits and
    /// watchdog period are gone): stop every joint at once, then ask the board why it reset.
    /// The run ends on it; the cause is for the operator.
    fn reset_cause(&mut self, i: usize) -> String {
        let zeros = vec![0i16; self.scale.len()];
        let _ = self.client.sync(&zeros);
        match self.client.identify(i as u8 + 1) {
            Ok(id) => reset_cause_name(id.reset_cause).to_string(),
            Err(e) => format!("unknown (Identify failed: {e})"),
        }
    }
}

/// The name of a reset cause in reports (`power-on`, `pin`, `watchdog`, `software`, `unknown`).
pub fn reset_cause_name(c: ResetCause) -> &'static str {
    match c {
        ResetCause::PowerOn => "power-on",
        ResetCause::Pin => "pin",
        ResetCause::Watchdog => "watchdog",
        ResetCause::Software => "software",
        ResetCause::Unknown => "unknown",
    }
}

fn latched(i: usize, f: Faults) -> Option<(usize, String)> {
    f.latched().then(|| (i, super::faults::latched_names(f)))
}

impl<T: Transport> JointBus for V2Joints<T> {
    fn describe(&self) -> String {
        format!(
            "{} (v2, {} baud)",
            self.client.transport().port(),
            self.client.transport().baud()
        )
    }

    fn len(&self) -> usize {
        self.scale.len()
    }

    fn start(
        &mut self,
        watchdog_ms: u16,
        home: Option<&Vector6<f64>>,
    ) -> Result<JointReading, JointError> {
        for (i, s) in self.scale.clone().iter().enumerate() {
            let addr = i as u8 + 1;
            self.client.identify(addr)?;
            if let Some(q) = home {
                self.client.set_position(addr, s.counts(q[i]) as i32)?;
            }
            let (lo, hi) = (s.counts(s.limits_rad.0), s.counts(s.limits_rad.1));
            let old = self.client.config(addr)?;
            let config = Config {
                watchdog_ms,
                sync_slot_us: self.sync_slot_us.unwrap_or(old.sync_slot_us),
                position_min: lo.min(hi).clamp(i32::MIN as i64, i32::MAX as i64) as i32,
                position_max: lo.max(hi).clamp(i32::MIN as i64, i32::MAX as i64) as i32,
                limits_enabled: true,
                brake: s.brake,
                ..old
            };
            self.client.configure(addr, config)?;
        }
        // One zero-duty sync reads every position and feeds every watchdog at once. A watchdog
        // that ran out during the configuration pass above is this host's own pause: cleared,
        // then read again. Any other latch is reported, not cleared.
        let zeros = vec![0i16; self.scale.len()];
        let mut report = self.client.sync(&zeros)?;
        let own_pause: Vec<u8> = report
            .replies
            .iter()
            .enumerate()
            .filter_map(|(i, r)| {
                let f = (*r)?.faults;
                let mut rest = f;
                rest.remove(Faults::WATCHDOG);
                (f.contains(Faults::WATCHDOG) && !rest.latched()).then_some(i as u8 + 1)
            })
            .collect();
        if !own_pause.is_empty() {
            for &a in &own_pause {
                self.client.clear_faults(a)?;
            }
            report = self.client.sync(&zeros)?;
        }
        let mut fault = None;
        for (i, s) in self.scale.clone().iter().enumerate() {
            let st = match report.replies.get(i).copied().flatten() {
                Some(st) => (st.position, st.faults),
                None => {
                    let st = self.client.state(i as u8 + 1)?;
                    (st.position, st.faults)
                }
            };
            self.last_q[i] = s.angle(st.0 as i64);
            fault = fault.or_else(|| latched(i, st.1));
        }
        Ok(JointReading {
            q: self.last_q,
            answered: std::array::from_fn(|i| i < self.scale.len()),
            latched_fault: fault,
            board_reset: None,
            errors: 0,
            age_s: [0.0; 6],
        })
    }

    fn exchange(&mut self, volts: &Vector6<f64>) -> Result<JointReading, JointError> {
        let duties = self.duties(volts);
        let report = self.client.sync(&duties)?;
        let mut answered = [false; 6];
        let mut fault = None;
        let mut reset = None;
        for (i, r) in report.replies.iter().enumerate().take(6) {
            if let Some(st) = r {
                answered[i] = true;
                self.last_q[i] = self.scale[i].angle(st.position as i64);
                fault = fault.or_else(|| latched(i, st.faults));
                if reset.is_none() && st.faults.contains(Faults::UNCONFIGURED) {
                    reset = Some(i);
                }
            }
        }
        let board_reset = reset.map(|i| (i, self.reset_cause(i)));
        Ok(JointReading {
            q: self.last_q,
            answered,
            latched_fault: fault,
            board_reset,
            errors: report.dropped + report.collisions,
            age_s: [0.0; 6],
        })
    }

    fn stop(&mut self, hard: bool) -> Result<(), JointError> {
        let zeros = vec![0i16; self.scale.len()];
        let first = self.client.sync(&zeros).map(|_| ());
        if hard {
            self.client.estop()?;
        }
        first
    }

    fn stats(&self) -> BusStats {
        self.client.stats().clone()
    }

    fn port(&self) -> String {
        self.client.transport().port().to_string()
    }

    fn board_status(&mut self) -> Result<Vec<BoardStatus>, JointError> {
        (0..self.scale.len())
            .map(|i| {
                let address = i as u8 + 1;
                let id = self.client.identify(address)?;
                let st = self.client.state(address)?;
                Ok(BoardStatus {
                    joint: i + 1,
                    address,
                    faults: st.faults,
                    board_id: id.board_id,
                    uptime_ms: id.uptime_ms,
                    watchdog_trips: st.errors.watchdog_trips,
                })
            })
            .collect()
    }

    fn clear_faults(&mut self, joint: usize) -> Result<(), JointError> {
        self.client.clear_faults(joint as u8).map(|_| ())
    }

    fn read_positions(&mut self, _watchdog_ms: u16) -> Result<Vector6<f64>, JointError> {
        for (i, sc) in self.scale.clone().iter().enumerate() {
            let st = self.client.state(i as u8 + 1)?;
            self.last_q[i] = sc.angle(st.position as i64);
        }
        Ok(self.last_q)
    }
}

/// Joints on legacy (PIC-protocol) boards, joint i at link `links[i]` (1..=n unless told),
/// driven by the reference's read-then-write cycle.
pub struct LegacyJoints<T: Transport> {
    client: LegacyClient<T>,
    scale: Vec<JointScale>,
    links: Vec<u8>,
    /// PWM value for full duty (the PIC's Timer2 period).
    pwm_full_scale: f64,
    /// Position (counts) at which each joint was homed: the PIC boards count from 0x8000 at
    /// reset and have no preset in the cycle, so the host keeps the home itself.
    zero: [i64; 6],
    last_q: Vector6<f64>,
}

impl<T: Transport> LegacyJoints<T> {
    /// Joints `scale[i]` at link `i + 1`; PWM `pwm_full_scale` is full duty.
    pub fn new(client: LegacyClient<T>, scale: &[JointScale], pwm_full_scale: f64) -> Self {
        let scale: Vec<JointScale> = scale.iter().take(6).copied().collect();
        LegacyJoints {
            client,
            links: (1..=scale.len() as u8).collect(),
            scale,
            pwm_full_scale,
            zero: [0; 6],
            last_q: Vector6::zeros(),
        }
    }

    /// Joint i at link `links[i]` instead (the links of the arm configuration).
    pub fn with_links(mut self, links: &[u8]) -> Self {
        assert_eq!(links.len(), self.scale.len(), "one link per joint");
        self.links = links.to_vec();
        self
    }
}

impl<T: Transport> JointBus for LegacyJoints<T> {
    fn describe(&self) -> String {
        format!(
            "{} (legacy, {} baud)",
            self.client.transport().port(),
            self.client.transport().baud()
        )
    }

    fn len(&self) -> usize {
        self.scale.len()
    }

    fn start(
        &mut self,
        _watchdog_ms: u16,
        home: Option<&Vector6<f64>>,
    ) -> Result<JointReading, JointError> {
        // The PIC boards' command watchdog is fixed when their firmware is assembled (100 ms by
        // default), so there is nothing to configure; the host's own deadline checks stand in.
        for i in 0..self.scale.len() {
            let r = self.client.read_encoder(self.links[i])?;
            let s = self.scale[i];
            self.zero[i] = match home {
                Some(q) => r.position - s.counts(q[i]),
                None => 0,
            };
            self.last_q[i] = s.angle(r.position - self.zero[i]);
        }
        Ok(JointReading {
            q: self.last_q,
            answered: std::array::from_fn(|i| i < self.scale.len()),
            latched_fault: None,
            board_reset: None,
            errors: 0,
            age_s: [0.0; 6],
        })
    }

    fn exchange(&mut self, volts: &Vector6<f64>) -> Result<JointReading, JointError> {
        let commands: Vec<(u8, i32)> = self
            .scale
            .iter()
            .zip(&self.links)
            .enumerate()
            .map(|(i, (s, &link))| {
                (
                    link,
                    (s.duty(volts[i]) * self.pwm_full_scale).round() as i32,
                )
            })
            .collect();
        let cycle = self.client.cycle(&commands)?;
        let end = self.client.transport().now();
        let mut answered = [false; 6];
        let mut age_s = [0.0; 6];
        let mut errors = 0;
        // the cycle reports the links in the order asked: joint i is reading i
        for (i, (_, r)) in cycle.readings.into_iter().enumerate() {
            match r {
                Ok(r) => {
                    answered[i] = true;
                    self.last_q[i] = self.scale[i].angle(r.position - self.zero[i]);
                    age_s[i] = end.saturating_sub(r.at).as_secs_f64();
                }
                Err(_) => errors += 1,
            }
        }
        Ok(JointReading {
            q: self.last_q,
            answered,
            latched_fault: None,
            board_reset: None,
            errors,
            age_s,
        })
    }

    fn stop(&mut self, _hard: bool) -> Result<(), JointError> {
        let links = self.links.clone();
        self.client.stop(&links)?;
        // The stop is unanswered: return once its bytes have left the wire (two rounds of a
        // 3-byte resync and a 3-byte PWM command per link), after the transport's latency (a
        // USB adapter's buffer, a TCP hop), so that a host exiting next has really stopped the arm.
        let t = self.client.transport_mut();
        let bytes = 2 * (3 + 3 * links.len());
        let done = t.now() + crate::bus::timing::wire_time(bytes, t.baud()) + t.latency();
        t.wait_until(done);
        Ok(())
    }

    fn stats(&self) -> BusStats {
        self.client.stats().clone()
    }

    fn port(&self) -> String {
        self.client.transport().port().to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::bus::MockBus;

    /// A waist-like joint of a legacy board: 4096 counts per motor turn, a 62.6:1 gear.
    fn legacy_scale() -> JointScale {
        JointScale {
            counts_per_rad: 4096.0 * 62.6 / std::f64::consts::TAU,
            offset_rad: 0.0,
            volts_full_scale: 24.0,
            limits_rad: (-1.0, 1.0),
            brake: false,
        }
    }

    /// Joint i is driven and read at its configured link, whatever the order: a config that
    /// lists link 3 first drives board 3 with joint 1's command.
    #[test]
    fn legacy_joints_use_their_configured_links() {
        let bus = MockBus::legacy(3, 115_200);
        let scale = legacy_scale();
        let mut j = LegacyJoints::new(LegacyClient::new(bus.port()), &[scale; 2], 800.0)
            .with_links(&[3, 1]);
        j.start(100, None).unwrap();
        let mut v = Vector6::zeros();
        v[0] = 12.0;
        let r = j.exchange(&v).unwrap();
        assert!(r.answered[0] && r.answered[1], "{r:?}");
        assert_eq!(bus.joint(3).unwrap().duty(), 500);
        assert_eq!(bus.joint(1).unwrap().duty(), 0);
        assert_eq!(bus.joint(2).unwrap().duty(), 0);
        j.stop(false).unwrap();
        assert_eq!(bus.joint(3).unwrap().duty(), 0);
    }

    /// A legacy cycle reads its links one after another: each joint's angle comes with the
    /// age of its own sample, the first link's the oldest, each at least one link's reads
    /// (four bytes on the wire) older than the next.
    #[test]
    fn legacy_joints_report_each_sample_s_age() {
        let bus = MockBus::legacy(3, 115_200);
        let scale = legacy_scale();
        let mut j = LegacyJoints::new(LegacyClient::new(bus.port()), &[scale; 3], 800.0);
        j.start(100, None).unwrap();
        let r = j.exchange(&Vector6::zeros()).unwrap();
        let link_reads = crate::bus::timing::wire_time(4, 115_200).as_secs_f64();
        let age = r.age_s;
        assert!(age[2] > 0.0, "{age:?}");
        assert!(
            age[0] - age[1] > link_reads && age[1] - age[2] > link_reads,
            "{age:?}"
        );
        // the whole cycle: three links' reads and writes, well under 10 ms at this baud
        assert!(age[0] < 0.01 && age[3..] == [0.0; 3], "{age:?}");
    }
}
