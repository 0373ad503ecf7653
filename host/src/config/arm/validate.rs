//! Checking a loaded configuration: every key's range and the keys' agreement, each error
//! naming its key; `[simulated_arm]` only on a mock bus with the PUMA's six joints.

use super::*;

impl ArmConfig {
    /// `[simulated_arm]` is only for the mock bus, whose boards it can drive, and only for joints
    /// wired as the simulated PUMA's: the key at fault and what is wrong.
    fn check_simulated_arm(
        &self,
        p: &crate::robot::perturbed::PlantError,
    ) -> Result<(), (String, String)> {
        if !matches!(PortSpec::parse(&self.bus.port), Ok(PortSpec::Mock)) {
            return Err((
                "simulated_arm".into(),
                format!(
                    "a simulated arm drives simulated boards: it needs port = \"mock\", not {:?}",
                    self.bus.port
                ),
            ));
        }
        if let Err((key, msg)) = p.validate() {
            let key = key.replacen("plant.", "simulated_arm.", 1);
            return Err((key, msg));
        }
        if self.joints.len() != 6 {
            return Err((
                "simulated_arm".into(),
                format!(
                    "the simulated PUMA 560 has six joints; {} [[joint]] tables given",
                    self.joints.len()
                ),
            ));
        }
        let robot = crate::robot::Robot::puma560();
        let gears = robot.gears();
        let supply = crate::robot::Drives::puma(&robot).supply_v;
        let full = f64::from(self.bus.protocol.duty_full_scale());
        for (i, j) in self.joints.iter().enumerate() {
            let wired = f64::from(j.sign) * j.gear_ratio;
            if (wired - gears[i]).abs() > 1e-6 * gears[i].abs() {
                return Err((
                    format!("joint[{i}].gear_ratio"),
                    format!(
                        "the simulated PUMA's joint {} turns its motor {} times per turn \
                         (sign {}, gear_ratio {}); this joint says sign {} x {}",
                        i + 1,
                        gears[i],
                        gears[i].signum(),
                        gears[i].abs(),
                        j.sign,
                        j.gear_ratio
                    ),
                ));
            }
            let volts = j.volts_per_duty * full;
            if (volts - supply).abs() > 1e-6 * supply {
                return Err((
                    format!("joint[{i}].volts_per_duty"),
                    format!(
                        "the simulated PUMA's bridges run at {supply} V: volts_per_duty must be \
                         {} for this protocol, not {}",
                        supply / full,
                        j.volts_per_duty
                    ),
                ));
            }
        }
        Ok(())
    }

    /// The semantic checks serde cannot do, each error located at its key.
    pub(super) fn validate(&self, doc: &TomlDoc<'_>) -> Result<(), ConfigError> {
        let err = |key: &str, msg: String| Err(doc.key_error(key, msg));
        if let Err(e) = PortSpec::parse(&self.bus.port) {
            return err("bus.port", e.to_string());
        }
        if let Err(e) = crate::bus::transport::check_baud(&self.bus.port, self.bus.baud) {
            return err("bus.baud", e.to_string());
        }
        if self.joints.is_empty() || self.joints.len() > 6 {
            return err(
                "joint",
                format!(
                    "{} joints given; give 1 to 6 [[joint]] tables",
                    self.joints.len()
                ),
            );
        }
        let mut ids = Vec::new();
        for (i, j) in self.joints.iter().enumerate() {
            let key = |k: &str| format!("joint[{i}].{k}");
            let (id_key, id, other) = match self.bus.protocol {
                Protocol::V2 => ("address", j.address, j.link.map(|_| "link")),
                Protocol::Legacy => ("link", j.link, j.address.map(|_| "address")),
            };
            if let Some(other) = other {
                return err(
                    &key(other),
                    format!(
                        "protocol {:?} joints have an `{id_key}`, not a `{other}`",
                        self.bus.protocol
                    ),
                );
            }
            match id {
                None => {
                    return err(
                        &format!("joint[{i}]"),
                        format!("missing `{id_key}` (1..=15)"),
                    )
                }
                Some(a) if !(1..=15).contains(&a) => {
                    return err(&key(id_key), format!("{a} is outside 1..=15"))
                }
                Some(a) if ids.contains(&a) => {
                    return err(&key(id_key), format!("{a} is used by another joint"))
                }
                // The sync cycle gives the board at address k the k-th duty and reply slot.
                Some(a) if self.bus.protocol == Protocol::V2 && usize::from(a) != i + 1 => {
                    return err(
                        &key(id_key),
                        format!(
                            "{a} must be {}: v2 joints are listed in address order, joint k at \
                             address k (the sync cycle's k-th slot)",
                            i + 1
                        ),
                    )
                }
                Some(a) => ids.push(a),
            }
            if j.counts_per_rev == 0 {
                return err(&key("counts_per_rev"), "must be positive".into());
            }
            if !(j.gear_ratio.is_finite() && j.gear_ratio > 0.0) {
                return err(
                    &key("gear_ratio"),
                    format!(
                        "{} must be positive (the direction is `sign`)",
                        j.gear_ratio
                    ),
                );
            }
            if j.sign != 1 && j.sign != -1 {
                return err(&key("sign"), format!("{} must be +1 or -1", j.sign));
            }
            let [lo, hi] = j.limits_deg;
            if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                return err(
                    &key("limits_deg"),
                    format!("[{lo}, {hi}] must be [lo, hi] with lo < hi"),
                );
            }
            if !(lo..=hi).contains(&j.home_offset_deg) {
                return err(
                    &key("home_offset_deg"),
                    format!("{} is outside limits_deg [{lo}, {hi}]", j.home_offset_deg),
                );
            }
            if !(j.max_velocity_deg_s.is_finite() && j.max_velocity_deg_s > 0.0) {
                return err(&key("max_velocity_deg_s"), "must be positive".into());
            }
            if let Some(a) = j.armature_kg_m2 {
                if !(a.is_finite() && a > 0.0 && a < 1.0) {
                    return err(
                        &key("armature_kg_m2"),
                        format!("{a} is not a motor's rotor inertia in kg m^2 (PUMA: 2e-4)"),
                    );
                }
            }
            if !(j.volts_per_duty.is_finite() && j.volts_per_duty > 0.0 && j.volts_per_duty < 1.0) {
                return err(
                    &key("volts_per_duty"),
                    format!(
                        "{} is not volts per duty count (e.g. 24 V / {} = {})",
                        j.volts_per_duty,
                        self.bus.protocol.duty_full_scale(),
                        24.0 / f64::from(self.bus.protocol.duty_full_scale())
                    ),
                );
            }
        }
        if let Some(p) = &self.simulated_arm {
            if let Err((key, msg)) = self.check_simulated_arm(p) {
                return err(&key, msg);
            }
        }
        let c = &self.camera;
        if c.width == 0 || c.height == 0 {
            return err(
                if c.width == 0 {
                    "camera.width"
                } else {
                    "camera.height"
                },
                "must be positive".into(),
            );
        }
        if !(c.rate_hz.is_finite() && c.rate_hz > 0.0) {
            return err("camera.rate_hz", "must be positive".into());
        }
        match c.source {
            CameraKind::V4l2 if c.device.is_none() => {
                return err(
                    "camera.device",
                    "source \"v4l2\" needs a device (e.g. /dev/video0)".into(),
                )
            }
            CameraKind::Replay if c.frames.is_none() => {
                return err(
                    "camera.frames",
                    "source \"replay\" needs frames (a directory or a glob)".into(),
                )
            }
            _ => {}
        }
        let inline = [("fx", c.fx), ("fy", c.fy), ("u0", c.u0), ("v0", c.v0)];
        let given = inline.iter().filter(|(_, v)| v.is_some()).count();
        match (&c.intrinsics_file, given) {
            (Some(_), 0) => {
                if let Err(e) = c.intrinsics() {
                    return err("camera.intrinsics_file", e.to_string());
                }
            }
            (Some(_), _) => {
                return err(
                    "camera.intrinsics_file",
                    "give intrinsics_file or fx, fy, u0, v0, not both".into(),
                )
            }
            (None, 4) => {
                for (k, v) in inline {
                    let v = v.unwrap_or_default();
                    if k.starts_with('f') && !(v.is_finite() && v > 0.0) {
                        return err(&format!("camera.{k}"), format!("{v} must be positive"));
                    }
                }
            }
            (None, _) => {
                let missing: Vec<_> = inline
                    .iter()
                    .filter(|(_, v)| v.is_none())
                    .map(|(k, _)| *k)
                    .collect();
                return err(
                    &format!("camera.{}", missing[0]),
                    format!("missing {} (or give intrinsics_file)", missing.join(", ")),
                );
            }
        }
        let ctl = &self.controller;
        if !(ctl.rate_hz.is_finite() && (1.0..=10_000.0).contains(&ctl.rate_hz)) {
            return err(
                "controller.rate_hz",
                format!("{} is outside 1..=10000 Hz", ctl.rate_hz),
            );
        }
        let g = &ctl.gains;
        for (k, v) in [
            ("kp", &g.kp),
            ("kd", &g.kd),
            ("pid_kp", &g.pid_kp),
            ("pid_kd", &g.pid_kd),
            ("pid_ki", &g.pid_ki),
            ("pid_friction_v", &g.pid_friction_v),
        ] {
            let Some(v) = v else { continue };
            let key = format!("controller.gains.{k}");
            if v.len() != self.joints.len() {
                return err(
                    &key,
                    format!("{} values for {} joints", v.len(), self.joints.len()),
                );
            }
            if let Some(x) = v.iter().find(|x| !(x.is_finite() && **x >= 0.0)) {
                return err(&key, format!("{x} is not a finite gain >= 0"));
            }
        }
        if let Some(m) = g.pinv_damping.filter(|m| !(m.is_finite() && *m >= 0.0)) {
            return err(
                "controller.gains.pinv_damping",
                format!("{m} is not a finite damping >= 0"),
            );
        }
        if let Some(v) = &g.pid_friction_v {
            // A feed-forward at the bridge's supply would drive the joint on its own.
            let full = self.bus.protocol.duty_full_scale() as f64;
            for (i, (fv, j)) in v.iter().zip(&self.joints).enumerate() {
                let supply = j.volts_per_duty * full;
                if *fv >= supply {
                    return err(
                        "controller.gains.pid_friction_v",
                        format!(
                            "{fv} V for joint {} is not below its {supply} V supply",
                            i + 1
                        ),
                    );
                }
            }
        }
        if self.safety.watchdog_ms == 0 || self.safety.watchdog_ms > 60_000 {
            return err(
                "safety.watchdog_ms",
                format!("{} is outside 1..=60000", self.safety.watchdog_ms),
            );
        }
        if self.safety.max_bus_errors == 0 {
            return err(
                "safety.max_bus_errors",
                "0 failed cycles would stop on the first cycle; give 1 or more".into(),
            );
        }
        if let Some(ms) = self.safety.max_frame_age_ms {
            if !(ms.is_finite() && ms > 0.0 && ms <= 10_000.0) {
                return err(
                    "safety.max_frame_age_ms",
                    format!("{ms} is outside (0, 10000] ms"),
                );
            }
        }
        if self.safety.lost_feature_stop.is_some() {
            return err(
                "safety.lost_feature_stop",
                "this key was removed: a lost feature always ends in the controlled stop (hold \
                 under gravity compensation, then every joint stopped); delete the line"
                    .into(),
            );
        }
        if let Some(l) = self.bus.latency_ms {
            if !(l > 0.0 && l <= 10_000.0) {
                return err("bus.latency_ms", format!("{l} is outside (0, 10000] ms"));
            }
        }
        Ok(())
    }
}
