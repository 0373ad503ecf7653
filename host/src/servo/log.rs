//! The run log: one CSV line per control tick (time, features, joints, commands, lateness),
//! written through a line buffer so every finished line is on disk, whatever ends the run
//! (Ctrl-C, a crash, a killed process lose at most the line being written).
//!
//! The features (`u{i}_ideal`, `v{i}_ideal`) are the controller's: ideal pixels, undistorted
//! with the camera's calibration (the raw image pixels when it has no distortion).

use super::run::Tick;
use std::io::{LineWriter, Write};
use std::path::{Path, PathBuf};

/// A CSV run log.
pub struct RunLog {
    out: LineWriter<std::fs::File>,
    path: PathBuf,
    n_features: usize,
    failed: Option<String>,
}

impl RunLog {
    /// Creates `path` and writes the header for `n_features` features.
    pub fn create(path: &Path, n_features: usize) -> anyhow::Result<RunLog> {
        use anyhow::Context;
        let file = std::fs::File::create(path)
            .with_context(|| format!("cannot create run log {}", path.display()))?;
        let mut out = LineWriter::new(file);
        let mut h = String::from("t_s,new_frame,holding,error_px");
        for i in 0..n_features {
            h += &format!(",u{i}_ideal,v{i}_ideal,lost{i}");
        }
        for j in 1..=6 {
            h += &format!(",q{j}_rad");
        }
        for j in 1..=6 {
            h += &format!(",qd{j}_rad_s");
        }
        for j in 1..=6 {
            h += &format!(",volts{j}");
        }
        h += ",tick_work_s\n";
        out.write_all(h.as_bytes())
            .with_context(|| format!("cannot write run log {}", path.display()))?;
        Ok(RunLog {
            out,
            path: path.to_path_buf(),
            n_features,
            failed: None,
        })
    }

    /// Appends one tick. A write error is kept (reported by [`RunLog::finish`]) rather than
    /// stopping the arm mid-motion over a full disk.
    pub fn write(&mut self, t: &Tick, work_s: f64) {
        if self.failed.is_some() {
            return;
        }
        let mut l = format!(
            "{:.6},{},{},{:.3}",
            t.t, t.new_frame as u8, t.holding as u8, t.error_px
        );
        for i in 0..self.n_features {
            match t.features.get(i) {
                Some(f) => l += &format!(",{:.3},{:.3},{}", f.px.x, f.px.y, f.lost as u8),
                None => l += ",,,1",
            }
        }
        for x in t.q.iter().chain(t.qd.iter()) {
            l += &format!(",{x:.6}");
        }
        for v in t.volts.iter() {
            l += &format!(",{v:.3}");
        }
        l += &format!(",{work_s:.6}\n");
        if let Err(e) = self.out.write_all(l.as_bytes()) {
            self.failed = Some(e.to_string());
        }
    }

    /// Flushes; an error names the file.
    pub fn finish(mut self) -> anyhow::Result<PathBuf> {
        let flushed = self.out.flush();
        match (self.failed, flushed) {
            (Some(e), _) => anyhow::bail!("run log {}: write failed: {e}", self.path.display()),
            (None, Err(e)) => anyhow::bail!("run log {}: flush failed: {e}", self.path.display()),
            (None, Ok(())) => Ok(self.path),
        }
    }
}
