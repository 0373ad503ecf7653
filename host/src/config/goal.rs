//! The taught goal (`goal.toml`, written by `vservo servo teach`): the desired feature pixels,
//! the tracker settings they were found with, the joint angles at teach time, and the desired
//! image saved beside it as PNG (the tracker's first memory cells are cut from it).

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use serde::{Deserialize, Serialize};
use toml::value::{Date, Datetime, Offset, Time};

use super::toml_file::{read, ConfigError, TomlDoc};
use crate::vision::{AisTrackerConfig, Representation};

/// A taught goal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Goal {
    /// When it was taught (UTC).
    pub taught_at: Datetime,
    /// The desired image, a PNG file name relative to the goal file's directory.
    pub image: String,
    /// Joint angles at teach time (deg), joint 1 first.
    pub joints_deg: Vec<f64>,
    /// Desired feature pixels [u, v] (column, row; vision's convention), in raw image
    /// coordinates: where the tracker found them in the goal image, before any lens
    /// undistortion (a run undistorts them with the configured camera's calibration).
    pub features_px: Vec<[f64; 2]>,
    /// The tracker settings the features were taught with.
    pub tracker: TrackerSettings,
}

/// The tracker settings a goal keeps (the rest are [`AisTrackerConfig::new`]'s defaults).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerSettings {
    /// Cell representation.
    pub representation: RepresentationName,
    /// Window side (px).
    pub window: usize,
    /// Memory cells per B-cell.
    pub cells: usize,
    /// Clones per frame.
    pub clones: usize,
    /// Seed of the clone sampler.
    pub seed: u64,
}

/// [`Representation`] as written in the file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RepresentationName {
    /// Grey patch, NCC.
    Template,
    /// 15-bin histogram.
    Histogram,
    /// Normal-gradient responses on a circle.
    Contour,
}

impl From<Representation> for RepresentationName {
    fn from(r: Representation) -> Self {
        match r {
            Representation::Template => RepresentationName::Template,
            Representation::Histogram => RepresentationName::Histogram,
            Representation::Contour => RepresentationName::Contour,
        }
    }
}

impl From<RepresentationName> for Representation {
    fn from(r: RepresentationName) -> Self {
        match r {
            RepresentationName::Template => Representation::Template,
            RepresentationName::Histogram => Representation::Histogram,
            RepresentationName::Contour => Representation::Contour,
        }
    }
}

impl TrackerSettings {
    /// The settings of a tracker configuration.
    pub fn of(cfg: &AisTrackerConfig) -> TrackerSettings {
        TrackerSettings {
            representation: cfg.representation.into(),
            window: cfg.size,
            cells: cfg.cells,
            clones: cfg.clones,
            seed: cfg.seed,
        }
    }

    /// A tracker configuration with these settings and the representation's other defaults.
    pub fn config(&self) -> AisTrackerConfig {
        AisTrackerConfig {
            size: self.window,
            cells: self.cells,
            clones: self.clones,
            seed: self.seed,
            ..AisTrackerConfig::new(self.representation.into())
        }
    }
}

impl Goal {
    /// Reads and checks a goal file; errors name the file, key and line. The image is not
    /// read, but must exist.
    pub fn load(path: &Path) -> Result<Goal, ConfigError> {
        let text = read(path)?;
        let doc = TomlDoc::new(path, &text);
        let goal: Goal = doc.parse()?;
        goal.validate(&doc)?;
        let image = goal.image_path(path);
        if !image.is_file() {
            return Err(doc.key_error(
                "image",
                format!("the desired image {} is not there", image.display()),
            ));
        }
        Ok(goal)
    }

    /// Writes the goal (with a header comment); the image is the caller's to save at
    /// [`Goal::image_path`].
    pub fn save(&self, path: &Path) -> Result<(), ConfigError> {
        let body = toml::to_string(self).map_err(|e| ConfigError::io(path, e))?;
        let text = format!(
            "# Goal taught by `vservo servo teach`; replayed by `vservo servo run`.\n\
             # features_px: desired feature pixels [u, v] in the raw image (before lens\n\
             # undistortion); joints_deg: the arm at teach time.\n\n{body}"
        );
        std::fs::write(path, text).map_err(|e| ConfigError::io(path, e))
    }

    /// The desired image's path: `image` beside the goal file.
    pub fn image_path(&self, goal_file: &Path) -> PathBuf {
        goal_file
            .parent()
            .unwrap_or(Path::new(""))
            .join(&self.image)
    }

    fn validate(&self, doc: &TomlDoc<'_>) -> Result<(), ConfigError> {
        let err = |key: &str, msg: String| Err(doc.key_error(key, msg));
        if !self.image.to_ascii_lowercase().ends_with(".png") {
            return err("image", format!("{:?} is not a .png file name", self.image));
        }
        if self.features_px.is_empty() {
            return err("features_px", "no features".into());
        }
        if let Some(i) = self
            .features_px
            .iter()
            .position(|p| !(p[0].is_finite() && p[1].is_finite() && p[0] >= 0.0 && p[1] >= 0.0))
        {
            return err(
                &format!("features_px[{i}]"),
                format!("{:?} is not a pixel (finite, >= 0)", self.features_px[i]),
            );
        }
        if self.joints_deg.is_empty() || self.joints_deg.len() > 6 {
            return err(
                "joints_deg",
                format!("{} angles; give 1 to 6", self.joints_deg.len()),
            );
        }
        if let Some(i) = self.joints_deg.iter().position(|q| !q.is_finite()) {
            return err(&format!("joints_deg[{i}]"), "not a number".into());
        }
        let t = &self.tracker;
        if t.window < 3 || t.window.is_multiple_of(2) {
            return err(
                "tracker.window",
                format!("{} must be odd and >= 3", t.window),
            );
        }
        if t.cells == 0 {
            return err("tracker.cells", "must be >= 1".into());
        }
        if t.clones == 0 {
            return err("tracker.clones", "must be >= 1".into());
        }
        Ok(())
    }
}

/// `t` as a TOML date-time in UTC, to the second.
pub fn utc_datetime(t: SystemTime) -> Datetime {
    let secs = t
        .duration_since(SystemTime::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's `civil_from_days`).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = (doy - (153 * mp + 2) / 5 + 1) as u8;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u8;
    let year = (yoe + era * 400 + i64::from(month <= 2)) as u16;
    Datetime {
        date: Some(Date { year, month, day }),
        time: Some(Time {
            hour: (rem / 3600) as u8,
            minute: (rem / 60 % 60) as u8,
            second: Some((rem % 60) as u8),
            nanosecond: None,
        }),
        offset: Some(Offset::Z),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::GreyImage;
    use std::time::Duration;

    fn goal() -> Goal {
        Goal {
            taught_at: utc_datetime(SystemTime::UNIX_EPOCH + Duration::from_secs(1_797_137_000)),
            image: "goal.png".into(),
            joints_deg: vec![0.0, 45.0, -180.0, 0.0, 45.0, 0.0],
            features_px: vec![
                [195.0, 115.5],
                [445.0, 115.5],
                [445.0, 365.0],
                [195.0, 365.0],
            ],
            tracker: TrackerSettings::of(&AisTrackerConfig::new(Representation::Template)),
        }
    }

    #[test]
    fn utc_dates_of_known_instants() {
        let at = |s| utc_datetime(SystemTime::UNIX_EPOCH + Duration::from_secs(s)).to_string();
        assert_eq!(at(0), "1970-01-01T00:00:00Z");
        assert_eq!(at(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(at(1_797_137_000), "2026-12-13T04:43:20Z");
    }

    #[test]
    fn save_then_load_gives_the_same_goal() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("goal.toml");
        let g = goal();
        GreyImage::new(8, 8, 100.0)
            .save(&g.image_path(&path))
            .unwrap();
        g.save(&path).unwrap();
        assert_eq!(Goal::load(&path).unwrap(), g);
        let cfg = g.tracker.config();
        assert_eq!(cfg, AisTrackerConfig::new(Representation::Template));
    }

    #[test]
    fn errors_name_the_key_and_line() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("goal.toml");
        let g = goal();
        GreyImage::new(8, 8, 0.0)
            .save(&g.image_path(&path))
            .unwrap();
        g.save(&path).unwrap();
        let good = std::fs::read_to_string(&path).unwrap();
        let line_of = |text: &str, key: &str| {
            1 + text
                .lines()
                .position(|l| l.starts_with(key))
                .unwrap_or_else(|| panic!("{key} in {text}"))
        };
        let check = |text: String, key: &str, expect: &str, line: usize| {
            std::fs::write(&path, &text).unwrap();
            let e = Goal::load(&path).unwrap_err();
            let msg = e.to_string();
            assert!(msg.contains(key) && msg.contains(expect), "{msg}");
            assert_eq!(e.line(), Some(line), "{msg}\n{text}");
        };
        let bad = good.replace("window = 25", "window = 24");
        check(
            bad.clone(),
            "tracker.window",
            "odd",
            line_of(&bad, "window"),
        );
        let bad = good.replace("cells = 3", "cells = \"three\"");
        check(
            bad.clone(),
            "tracker.cells",
            "invalid type",
            line_of(&bad, "cells"),
        );
        let bad = good.replace("image = \"goal.png\"", "image = \"other.png\"");
        check(bad.clone(), "image", "not there", line_of(&bad, "image"));
        let bad = good.replace("seed = ", "sed = ");
        check(
            bad.clone(),
            "tracker.sed",
            "unknown field",
            line_of(&bad, "sed"),
        );
    }
}
