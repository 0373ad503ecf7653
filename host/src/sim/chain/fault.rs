//! The faults a whole-chain run can inject (`--fault`): a board falling silent or resetting,
//! bit errors on the wire, an occluded feature, and their parsing.

/// A fault injected during a run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Fault {
    /// Joint `joint` (1-based) stops answering from `at_s`.
    SilentBoard {
        /// Joint (1-based).
        joint: u8,
        /// From (s).
        at_s: f64,
    },
    /// Joint `joint`'s board (1-based) resets at `at_s`, as at power-up (a brown-out).
    BoardReset {
        /// Joint (1-based).
        joint: u8,
        /// At (s).
        at_s: f64,
    },
    /// Bit errors on the line from `at_s` (probability per bit).
    BitErrors {
        /// Bit error rate.
        ber: f64,
        /// From (s).
        at_s: f64,
    },
    /// Something passes in front of the features from `at_s` for `for_s`.
    Occlusion {
        /// The feature (0-based), or every feature.
        feature: Option<usize>,
        /// From (s).
        at_s: f64,
        /// For (s).
        for_s: f64,
    },
    /// Something covers the features in the desired image while the goal is taught (a bad
    /// teach to rehearse): the teach must fail.
    TeachOcclusion {
        /// The feature (0-based), or every feature.
        feature: Option<usize>,
    },
}
impl Fault {
    /// Parses `silent:J@T`, `reset:J@T`, `ber:RATE@T`, `occlude[:F]@T[+D]` (D defaults to
    /// 5 s) and `occlude[:F]@teach`.
    pub fn parse(s: &str) -> Result<Fault, String> {
        let bad = || {
            format!(
                "bad fault {s:?}: expected silent:JOINT@SECONDS, reset:JOINT@SECONDS, \
                 ber:RATE@SECONDS, occlude[:FEATURE]@SECONDS[+DURATION] or \
                 occlude[:FEATURE]@teach"
            )
        };
        let (what, when) = s.split_once('@').ok_or_else(bad)?;
        if when.trim() == "teach" {
            return match what.split_once(':') {
                None if what == "occlude" => Ok(Fault::TeachOcclusion { feature: None }),
                Some(("occlude", f)) => Ok(Fault::TeachOcclusion {
                    feature: Some(f.trim().parse::<usize>().map_err(|_| bad())?),
                }),
                _ => Err(bad()),
            };
        }
        let (at, dur) = match when.split_once('+') {
            Some((a, d)) => (a, Some(d)),
            None => (when, None),
        };
        let num = |x: &str| -> Result<f64, String> {
            x.trim()
                .parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && *v >= 0.0)
                .ok_or_else(bad)
        };
        let at_s = num(at)?;
        let (kind, arg) = match what.split_once(':') {
            Some((k, a)) => (k, Some(a)),
            None => (what, None),
        };
        let joint = |j: &str| {
            j.trim()
                .parse::<u8>()
                .ok()
                .filter(|j| (1..=6).contains(j))
                .ok_or_else(|| format!("bad fault {s:?}: joint must be 1..=6"))
        };
        match (kind, arg) {
            ("silent", Some(j)) => Ok(Fault::SilentBoard {
                joint: joint(j)?,
                at_s,
            }),
            ("reset", Some(j)) => Ok(Fault::BoardReset {
                joint: joint(j)?,
                at_s,
            }),
            ("ber", Some(r)) => {
                let ber = num(r)?;
                if ber > 0.5 {
                    return Err(format!("bad fault {s:?}: a bit error rate is at most 0.5"));
                }
                Ok(Fault::BitErrors { ber, at_s })
            }
            ("occlude", f) => Ok(Fault::Occlusion {
                feature: match f {
                    Some(f) => Some(f.trim().parse::<usize>().map_err(|_| bad())?),
                    None => None,
                },
                at_s,
                for_s: dur.map(num).transpose()?.unwrap_or(5.0),
            }),
            _ => Err(bad()),
        }
    }
}
