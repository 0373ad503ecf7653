//! The joint path of `vservo servo play path.txt`: one pose per line, `t_s q1 ... qn` with the
//! angles in degrees, whitespace- or comma-separated; `#` starts a comment; blank lines are
//! allowed; times strictly increase. Between poses the path is linear in joint space; before the
//! first pose and after the last it holds the end pose.

use std::path::Path;

use super::arm::ArmConfig;
use super::toml_file::{read, ConfigError};

/// Timed joint poses.
#[derive(Debug, Clone, PartialEq)]
pub struct JointPath {
    /// (t in s, angles in deg, line number in the file).
    poses: Vec<(f64, Vec<f64>, usize)>,
}

impl JointPath {
    /// Reads a path file; errors name the file and line.
    pub fn load(path: &Path) -> Result<JointPath, ConfigError> {
        Self::parse(path, &read(path)?)
    }

    /// Parses path text as if read from `file`.
    pub fn parse(file: &Path, text: &str) -> Result<JointPath, ConfigError> {
        let err = |line: usize, message: String| ConfigError::Line {
            file: file.to_path_buf(),
            line,
            message,
        };
        let mut poses: Vec<(f64, Vec<f64>, usize)> = Vec::new();
        for (i, raw) in text.lines().enumerate() {
            let line = i + 1;
            let content = raw.split('#').next().unwrap_or("");
            let fields: Vec<&str> = content
                .split(|c: char| c == ',' || c.is_whitespace())
                .filter(|f| !f.is_empty())
                .collect();
            if fields.is_empty() {
                continue;
            }
            let values = fields
                .iter()
                .map(|f| {
                    f.parse::<f64>()
                        .ok()
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| err(line, format!("{f:?} is not a number")))
                })
                .collect::<Result<Vec<f64>, _>>()?;
            let (t, q) = (values[0], values[1..].to_vec());
            if q.is_empty() || q.len() > 6 {
                return Err(err(
                    line,
                    format!(
                        "{} joint angles; expected `t_s q1 .. qn` with 1 to 6 angles",
                        q.len()
                    ),
                ));
            }
            if let Some((t0, q0, line0)) = poses.last() {
                if q.len() != q0.len() {
                    return Err(err(
                        line,
                        format!("{} joint angles, line {line0} has {}", q.len(), q0.len()),
                    ));
                }
                if t <= *t0 {
                    return Err(err(
                        line,
                        format!(
                            "time {t} s is not after {t0} s (line {line0}); times must increase"
                        ),
                    ));
                }
            }
            poses.push((t, q, line));
        }
        if poses.is_empty() {
            return Err(err(
                text.lines().count().max(1),
                "no poses in the file".into(),
            ));
        }
        Ok(JointPath { poses })
    }

    /// Number of joints per pose.
    pub fn joints(&self) -> usize {
        self.poses[0].1.len()
    }

    /// Time of the first pose (s).
    pub fn start(&self) -> f64 {
        self.poses[0].0
    }

    /// Time of the last pose (s).
    pub fn end(&self) -> f64 {
        self.poses[self.poses.len() - 1].0
    }

    /// The poses: (t in s, angles in deg).
    pub fn poses(&self) -> impl Iterator<Item = (f64, &[f64])> {
        self.poses.iter().map(|(t, q, _)| (*t, q.as_slice()))
    }

    /// The pose at time `t` (deg), linear between poses, held before the first and after the
    /// last.
    pub fn at_deg(&self, t: f64) -> Vec<f64> {
        let k = self.poses.partition_point(|(ti, _, _)| *ti <= t);
        if k == 0 {
            return self.poses[0].1.clone();
        }
        if k == self.poses.len() {
            return self.poses[k - 1].1.clone();
        }
        let ((t0, q0, _), (t1, q1, _)) = (&self.poses[k - 1], &self.poses[k]);
        let s = (t - t0) / (t1 - t0);
        q0.iter().zip(q1).map(|(a, b)| a + s * (b - a)).collect()
    }

    /// The pose at time `t` (rad).
    pub fn at_rad(&self, t: f64) -> Vec<f64> {
        self.at_deg(t).into_iter().map(f64::to_radians).collect()
    }

    /// Checks the path against an arm: as many angles as joints, every pose inside the soft
    /// limits, and no segment faster than a joint's `max_velocity_deg_s`. The error names
    /// the line (of `file`) and the joint.
    pub fn check(&self, file: &Path, arm: &ArmConfig) -> Result<(), ConfigError> {
        let err = |line: usize, message: String| ConfigError::Line {
            file: file.to_path_buf(),
            line,
            message,
        };
        let (_, _, first) = &self.poses[0];
        if self.joints() != arm.joints.len() {
            return Err(err(
                *first,
                format!(
                    "{} joint angles, the arm has {} joints",
                    self.joints(),
                    arm.joints.len()
                ),
            ));
        }
        for (k, (t, q, line)) in self.poses.iter().enumerate() {
            let rad: Vec<f64> = q.iter().map(|d| d.to_radians()).collect();
            arm.check_limits(&rad)
                .map_err(|e| err(*line, e.to_string()))?;
            if k == 0 {
                continue;
            }
            let (t0, q0, _) = &self.poses[k - 1];
            for (j, cfg) in arm.joints.iter().enumerate() {
                let speed = (q[j] - q0[j]).abs() / (t - t0);
                if speed > cfg.max_velocity_deg_s {
                    return Err(err(
                        *line,
                        format!(
                            "joint {} ({}) would move at {speed:.1} deg/s, over its max_velocity_deg_s {}",
                            j + 1,
                            cfg.name,
                            cfg.max_velocity_deg_s
                        ),
                    ));
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "\
# t_s  q1..q6 (deg)
0    0 0 0 0 0 0

1.0, 10, 20, -30, 0, 0, 0   # commas work too
3.0  10 20 -30 0 0 90
";

    fn parse(text: &str) -> Result<JointPath, ConfigError> {
        JointPath::parse(Path::new("path.txt"), text)
    }

    #[test]
    fn interpolates_linearly_and_holds_the_ends() {
        let p = parse(FILE).unwrap();
        assert_eq!(p.joints(), 6);
        assert_eq!((p.start(), p.end()), (0.0, 3.0));
        assert_eq!(p.at_deg(-1.0), vec![0.0; 6]);
        assert_eq!(p.at_deg(0.5), vec![5.0, 10.0, -15.0, 0.0, 0.0, 0.0]);
        assert_eq!(p.at_deg(1.0), vec![10.0, 20.0, -30.0, 0.0, 0.0, 0.0]);
        assert_eq!(p.at_deg(2.0)[5], 45.0);
        assert_eq!(p.at_deg(9.0)[5], 90.0);
        assert!((p.at_rad(3.0)[5] - std::f64::consts::FRAC_PI_2).abs() < 1e-15);
    }

    #[test]
    fn errors_name_the_line() {
        let line_err = |text: &str| {
            let e = parse(text).unwrap_err();
            (e.line().unwrap(), e.to_string())
        };
        let (l, m) = line_err("0 1 2\n\n0.0 1 2\n");
        assert_eq!(l, 3);
        assert!(
            m.contains("path.txt:3") && m.contains("must increase"),
            "{m}"
        );
        let (l, m) = line_err("0 1 2\n1 1 x2\n");
        assert_eq!(l, 2);
        assert!(m.contains("\"x2\" is not a number"), "{m}");
        let (l, m) = line_err("0 1 2\n1 1 2 3\n");
        assert_eq!(l, 2);
        assert!(m.contains("3 joint angles, line 1 has 2"), "{m}");
        let (l, _) = line_err("# nothing\n\n");
        assert_eq!(l, 2);
        let (l, _) = line_err("5\n");
        assert_eq!(l, 1);
        let (l, _) = line_err("0 1 2 3 4 5 6 7\n");
        assert_eq!(l, 1);
    }

    #[test]
    fn check_against_the_arm_names_line_and_joint() {
        let arm = ArmConfig::puma_default();
        let file = Path::new("path.txt");
        parse(FILE).unwrap().check(file, &arm).unwrap();
        // Joint 3 beyond its +45 deg limit on line 2.
        let e = parse("0 0 0 0 0 0 0\n10 0 0 50 0 0 0\n")
            .unwrap()
            .check(file, &arm)
            .unwrap_err();
        assert_eq!(e.line(), Some(2));
        assert!(e.to_string().contains("joint 3 (elbow)"), "{e}");
        // Joint 1 at 100 deg/s, over its 60 deg/s.
        let e = parse("0 0 0 0 0 0 0\n# fast\n1 100 0 0 0 0 0\n")
            .unwrap()
            .check(file, &arm)
            .unwrap_err();
        assert_eq!(e.line(), Some(3));
        assert!(
            e.to_string().contains("joint 1 (waist)") && e.to_string().contains("100.0 deg/s"),
            "{e}"
        );
        let e = parse("0 0 0\n").unwrap().check(file, &arm).unwrap_err();
        assert!(e.to_string().contains("the arm has 6 joints"), "{e}");
    }
}
