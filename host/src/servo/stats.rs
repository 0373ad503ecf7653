//! Loop figures: time per stage, tick lateness (jitter), missed deadlines and camera-to-command
//! latency. Kept as running sums plus a bounded sample of lateness for percentiles, so a long
//! run costs constant memory.

use serde::Serialize;

/// Where time goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, PartialOrd, Ord)]
#[serde(rename_all = "kebab-case")]
pub enum Stage {
    /// Waiting for the next tick (live: sleeping; simulator: integrating the arm and boards).
    Wait,
    /// The bus exchange (wall time of the client's work and, live, of the wire).
    Bus,
    /// Polling features (simulator: rendering and tracking inline; live: a queue read).
    Vision,
    /// Rendering frames (simulator or render camera).
    Render,
    /// Tracking features (AIS tracker).
    Track,
    /// The controller and [5.3].
    Control,
    /// The arm dynamics and the simulated boards (simulator only).
    Plant,
}

impl Stage {
    /// Name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Wait => "wait",
            Stage::Bus => "bus",
            Stage::Vision => "vision",
            Stage::Render => "render",
            Stage::Track => "track",
            Stage::Control => "control",
            Stage::Plant => "plant",
        }
    }
}

/// Summary of a set of durations (s).
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct Spread {
    /// Samples.
    pub n: u64,
    /// Mean (s).
    pub mean_s: f64,
    /// 99th percentile (s) of the retained samples.
    pub p99_s: f64,
    /// Largest (s).
    pub max_s: f64,
}

#[derive(Clone, Default)]
struct Samples {
    n: u64,
    sum: f64,
    max: f64,
    kept: Vec<f64>,
}

impl std::fmt::Debug for Samples {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Samples({})", self.n)
    }
}

impl Samples {
    const KEEP: usize = 100_000;

    fn push(&mut self, x: f64) {
        self.n += 1;
        self.sum += x;
        self.max = self.max.max(x);
        if self.kept.len() < Self::KEEP {
            self.kept.push(x);
        } else {
            // Keep a uniform-ish sample: overwrite in a stride.
            let i = (self.n as usize * 7919) % Self::KEEP;
            self.kept[i] = x;
        }
    }

    fn spread(&self) -> Spread {
        if self.n == 0 {
            return Spread::default();
        }
        let mut v = self.kept.clone();
        v.sort_by(f64::total_cmp);
        let p99 = v[((v.len() as f64 * 0.99) as usize).min(v.len() - 1)];
        Spread {
            n: self.n,
            mean_s: self.sum / self.n as f64,
            p99_s: p99,
            max_s: self.max,
        }
    }
}

/// The loop's timing figures.
#[derive(Debug, Clone, Serialize)]
pub struct Timings {
    /// Tick period (s).
    pub period_s: f64,
    /// Wall time per stage (s), in stage order.
    pub stage_wall_s: Vec<(Stage, f64)>,
    /// How late each tick started against its schedule (s): the loop's jitter.
    pub lateness: Spread,
    /// From a frame's exposure to the controller using it (s).
    pub latency: Spread,
    /// Ticks whose work ran past the next tick's start.
    pub missed_deadlines: u64,
    #[serde(skip)]
    late: Samples,
    #[serde(skip)]
    lat: Samples,
}

impl Timings {
    /// Empty figures for a loop of `period_s`.
    pub fn new(period_s: f64) -> Timings {
        Timings {
            period_s,
            stage_wall_s: Vec::new(),
            lateness: Spread::default(),
            latency: Spread::default(),
            missed_deadlines: 0,
            late: Samples::default(),
            lat: Samples::default(),
        }
    }

    /// Adds wall time to a stage.
    pub fn add(&mut self, stage: Stage, s: f64) {
        self.add_total(stage, s);
    }

    /// Adds a total for a stage (a backend's own stages).
    pub fn add_total(&mut self, stage: Stage, s: f64) {
        match self.stage_wall_s.iter_mut().find(|(st, _)| *st == stage) {
            Some((_, t)) => *t += s,
            None => {
                self.stage_wall_s.push((stage, s));
                self.stage_wall_s.sort_by_key(|(st, _)| *st);
            }
        }
    }

    /// Records how late a tick started.
    pub fn lateness(&mut self, s: f64) {
        self.late.push(s.max(0.0));
        self.lateness = self.late.spread_cheap();
    }

    /// Records a camera-to-command latency.
    pub fn latency(&mut self, s: f64) {
        self.lat.push(s.max(0.0));
        self.latency = self.lat.spread_cheap();
    }

    /// Counts a missed deadline.
    pub fn missed(&mut self) {
        self.missed_deadlines += 1;
    }

    /// Fills in the percentiles (call once at the end).
    pub fn finish(&mut self) {
        self.lateness = self.late.spread();
        self.latency = self.lat.spread();
    }

    /// Wall time of a stage (s).
    pub fn stage(&self, stage: Stage) -> f64 {
        self.stage_wall_s
            .iter()
            .find(|(s, _)| *s == stage)
            .map_or(0.0, |(_, t)| *t)
    }
}

impl Samples {
    /// Mean and max without sorting (kept current every tick; percentiles at the end).
    fn spread_cheap(&self) -> Spread {
        Spread {
            n: self.n,
            mean_s: if self.n > 0 {
                self.sum / self.n as f64
            } else {
                0.0
            },
            p99_s: f64::NAN,
            max_s: self.max,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_and_stage_totals() {
        let mut t = Timings::new(0.005);
        for i in 0..1000 {
            t.lateness(i as f64 * 1e-6);
        }
        t.add(Stage::Bus, 0.5);
        t.add(Stage::Bus, 0.25);
        t.add_total(Stage::Render, 2.0);
        t.finish();
        assert_eq!(t.lateness.n, 1000);
        assert!((t.lateness.p99_s - 990e-6).abs() < 2e-6, "{:?}", t.lateness);
        assert!((t.lateness.max_s - 999e-6).abs() < 1e-12);
        assert!((t.stage(Stage::Bus) - 0.75).abs() < 1e-12);
        assert_eq!(t.stage(Stage::Render), 2.0);
        assert_eq!(t.stage(Stage::Control), 0.0);
    }
}
