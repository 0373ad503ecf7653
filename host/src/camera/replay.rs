//! Frames from disk replayed at a camera's rate: a directory of PNG/PGM files or a glob, in
//! natural order ([`crate::vision::frames::list_frames`]), one every 1/rate seconds.
//!
//! Pacing is by an absolute schedule (frame k is due at start + k / rate), so decoding time does
//! not add up into drift. A consumer that falls more than a period behind makes the schedule
//! restart from now rather than burst the frames it missed: a camera drops frames, it does not
//! queue them.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use super::{CameraError, CameraSource, Frame};
use crate::vision::frames::list_frames;
use crate::vision::GreyImage;

/// A replayed frame sequence.
pub struct ReplayCamera {
    spec: String,
    files: Vec<PathBuf>,
    looping: bool,
    size: (u32, u32),
    rate_hz: f64,
    period: Duration,
    /// Next file to show.
    next: usize,
    /// The first file, decoded at open to learn the size; shown first.
    first: Option<GreyImage>,
    index: u64,
    schedule_start: Option<Instant>,
    /// Frames since `schedule_start`.
    scheduled: u32,
}

impl ReplayCamera {
    /// Lists the frames of `spec` (directory or glob) and decodes the first to learn the frame
    /// size; `looping` starts over after the last frame instead of ending.
    pub fn open(spec: &str, rate_hz: f64, looping: bool) -> Result<ReplayCamera, CameraError> {
        let fail = |reason: String| CameraError::Failed {
            source_name: spec.to_string(),
            reason,
        };
        if !(rate_hz.is_finite() && rate_hz > 0.0) {
            return Err(fail(format!("frame rate {rate_hz} Hz must be positive")));
        }
        let files = list_frames(spec).map_err(|e| fail(e.to_string()))?;
        let first = load(&files[0])?;
        Ok(ReplayCamera {
            spec: spec.to_string(),
            size: (first.width() as u32, first.height() as u32),
            files,
            looping,
            rate_hz,
            period: Duration::from_secs_f64(1.0 / rate_hz),
            next: 0,
            first: Some(first),
            index: 0,
            schedule_start: None,
            scheduled: 0,
        })
    }

    /// The files replayed, in order.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// When the next frame is due (restarting the schedule if it fell behind).
    fn due(&mut self) -> Instant {
        let now = Instant::now();
        let start = *self.schedule_start.get_or_insert(now);
        let due = start + self.period * self.scheduled;
        if now > due + self.period {
            self.schedule_start = Some(now);
            self.scheduled = 0;
            return now;
        }
        due
    }
}

/// Decodes one frame; the error names the file.
fn load(file: &std::path::Path) -> Result<GreyImage, CameraError> {
    GreyImage::load(file).map_err(|e| CameraError::Failed {
        source_name: file.display().to_string(),
        reason: match e {
            crate::vision::VisionError::Image { reason, .. } => reason,
            other => other.to_string(),
        },
    })
}

impl CameraSource for ReplayCamera {
    fn name(&self) -> String {
        self.spec.clone()
    }

    fn size(&self) -> (u32, u32) {
        self.size
    }

    fn rate_hz(&self) -> f64 {
        self.rate_hz
    }

    fn grab(&mut self) -> Result<Frame, CameraError> {
        if self.next == self.files.len() {
            if !self.looping {
                return Err(CameraError::Exhausted {
                    source_name: self.spec.clone(),
                });
            }
            self.next = 0;
        }
        let file = &self.files[self.next];
        let image = match self.first.take() {
            Some(img) => img,
            None => load(file)?,
        };
        let size = (image.width() as u32, image.height() as u32);
        if size != self.size {
            return Err(CameraError::Failed {
                source_name: file.display().to_string(),
                reason: format!(
                    "frame is {}x{}, the sequence is {}x{}",
                    size.0, size.1, self.size.0, self.size.1
                ),
            });
        }
        let due = self.due();
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
        self.next += 1;
        self.scheduled += 1;
        let index = self.index;
        self.index += 1;
        Ok(Frame {
            image,
            captured: due,
            index,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A directory with frames f0..f{n-1}.png of `w`x`h`, frame k filled with grey 10 k.
    fn frames(n: usize, w: usize, h: usize) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        for k in 0..n {
            GreyImage::new(w, h, 10.0 * k as f32)
                .save(&dir.path().join(format!("f{k}.png")))
                .unwrap();
        }
        dir
    }

    #[test]
    fn replays_in_natural_order_then_ends_or_loops() {
        let dir = frames(11, 8, 6);
        let spec = dir.path().to_str().unwrap();
        let mut cam = ReplayCamera::open(spec, 1000.0, false).unwrap();
        assert_eq!(cam.size(), (8, 6));
        let greys: Vec<f32> = (0..11)
            .map(|_| cam.grab().unwrap().image.get(0, 0))
            .collect();
        // f10 comes after f9, not after f1.
        assert_eq!(greys, (0..11).map(|k| 10.0 * k as f32).collect::<Vec<_>>());
        assert!(matches!(cam.grab(), Err(CameraError::Exhausted { .. })));

        let mut cam = ReplayCamera::open(&format!("{spec}/f1*.png"), 1000.0, true).unwrap();
        let seq: Vec<(u64, f32)> = (0..5)
            .map(|_| {
                let f = cam.grab().unwrap();
                (f.index, f.image.get(0, 0))
            })
            .collect();
        assert_eq!(
            seq,
            [(0, 10.0), (1, 100.0), (2, 10.0), (3, 100.0), (4, 10.0)]
        );
    }

    #[test]
    fn keeps_the_rate() {
        let dir = frames(3, 4, 4);
        let mut cam = ReplayCamera::open(dir.path().to_str().unwrap(), 20.0, true).unwrap();
        let t0 = Instant::now();
        let stamps: Vec<Instant> = (0..6).map(|_| cam.grab().unwrap().captured).collect();
        let elapsed = t0.elapsed();
        // Six frames at 20 Hz: the last is due 5 periods (250 ms) after the first, and grab
        // returns no earlier than a frame is due.
        assert!(elapsed >= Duration::from_millis(250), "{elapsed:?}");
        for w in stamps.windows(2) {
            assert_eq!(w[1] - w[0], Duration::from_millis(50));
        }
    }

    #[test]
    fn a_consumer_that_falls_behind_gets_no_burst() {
        let dir = frames(2, 4, 4);
        let mut cam = ReplayCamera::open(dir.path().to_str().unwrap(), 20.0, true).unwrap();
        let first = cam.grab().unwrap().captured;
        std::thread::sleep(Duration::from_millis(200));
        // Three periods missed: the late frame comes now, the next one a period later.
        let late = cam.grab().unwrap().captured;
        assert!(late - first >= Duration::from_millis(200));
        let next = cam.grab().unwrap().captured;
        assert_eq!(next - late, Duration::from_millis(50));
    }

    #[test]
    fn mixed_sizes_and_corrupt_files_are_named() {
        let dir = frames(2, 8, 6);
        GreyImage::new(9, 6, 0.0)
            .save(&dir.path().join("f2.png"))
            .unwrap();
        let mut cam = ReplayCamera::open(dir.path().to_str().unwrap(), 1000.0, false).unwrap();
        cam.grab().unwrap();
        cam.grab().unwrap();
        let e = cam.grab().unwrap_err().to_string();
        assert!(
            e.contains("f2.png") && e.contains("9x6") && e.contains("8x6"),
            "{e}"
        );

        std::fs::write(dir.path().join("f1.png"), b"not a png").unwrap();
        let mut cam = ReplayCamera::open(dir.path().to_str().unwrap(), 1000.0, false).unwrap();
        cam.grab().unwrap();
        let e = cam.grab().unwrap_err();
        assert!(matches!(e, CameraError::Failed { .. }));
        assert!(e.to_string().contains("f1.png"), "{e}");

        // A corrupt first frame fails at open, naming it.
        std::fs::write(dir.path().join("f0.png"), b"").unwrap();
        let e = ReplayCamera::open(dir.path().to_str().unwrap(), 30.0, false)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("f0.png"), "{e}");
    }

    #[test]
    fn bad_specs_and_rates_fail_clearly() {
        let dir = tempfile::tempdir().unwrap();
        let spec = dir.path().to_str().unwrap();
        let e = ReplayCamera::open(spec, 30.0, false)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("no .png or .pgm frames"), "{e}");
        let e = ReplayCamera::open(spec, 0.0, false)
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("must be positive"), "{e}");
    }
}
