//! A real camera's imperfections, frame by frame: sensor read and shot noise, exposure motion
//! blur, a defocus PSF, slow gain and black-level drift, a slow change of the scene's light,
//! and 8-bit quantisation.
//!
//! The default is a 640x480 monochrome interlaced CCD at 30 frames/s of the reference's era
//! (a Sony ICX-class sensor behind an 8-bit frame grabber); every value and what it assumes is
//! in docs/vision.md, "The simulated camera". `ideal = true` turns every effect off (a study of
//! the tracker or the laws on clean frames).
//!
//! Each effect draws from its own seeded stream, so changing one (say the read noise) does not
//! change the draws of another (the drift), and a run is the same on any number of threads.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use super::sensor::{Lighting, RenderOptions};
use crate::vision::calib::Distortion;

const PINHOLE: Distortion = Distortion {
    k1: 0.0,
    k2: 0.0,
    p1: 0.0,
    p2: 0.0,
    k3: 0.0,
};

/// Largest |k1|, |k2|, |k3| a scenario may give: well past any real lens's (a 12 mm lens on a
/// small CCD: k1 about -0.1).
pub const MAX_RADIAL: f64 = 2.0;
/// Largest |p1|, |p2|.
pub const MAX_TANGENTIAL: f64 = 0.1;

/// The camera's imperfections (a scenario's `[camera_model]` table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraModel {
    /// Turns every effect below off: the frames are the renderer's base options as they are
    /// (clean, sharp, constant light).
    pub ideal: bool,
    /// Read noise of the sensor, its analogue video chain and the grabber's converter
    /// (standard deviation, grey levels).
    pub read_noise_grey: f32,
    /// Electrons at the grabber's full scale (255 grey levels): sets the photon shot noise, of
    /// standard deviation sqrt(grey * 255 / full_well_e) grey levels; 0: no shot noise.
    pub full_well_e: f32,
    /// Exposure time (s): the image integrates the camera's motion over it (motion blur) and
    /// is timed at its middle; 0: an instantaneous exposure.
    pub exposure_s: f64,
    /// Defocus and lens PSF: Gaussian standard deviation (px); 0: sharp.
    pub defocus_sigma_px: f32,
    /// Random walk of the log of the gain (auto-gain, auto-exposure, lamp ageing), per
    /// square root of a second.
    pub gain_drift_per_sqrt_s: f32,
    /// Random walk of the black level (grey levels per square root of a second).
    pub black_level_drift_per_sqrt_s: f32,
    /// Relative swing of the scene's light (clouds past a window, a lamp warming up).
    pub lighting_amplitude: f32,
    /// Period of that swing (s).
    pub lighting_period_s: f64,
    /// Round to whole grey levels and clamp to 0..255, as an 8-bit grabber delivers.
    pub quantise: bool,
    /// Lens distortion (OpenCV's k1, k2, p1, p2, k3, as `vservo calibrate` estimates them),
    /// applied whether or not the sensor is `ideal`: it is the lens's geometry, not the
    /// sensor's noise. The controller sees features undistorted with the same coefficients
    /// (a calibrated lens), the tracker works on the raw image. All zero: a pinhole.
    pub distortion: Distortion,
    /// Seed of the camera's own streams (pixel noise, drifts, the light's phase); unset: drawn
    /// from the scenario's `seed`. Another camera seed is another realisation of the same
    /// camera on the same arm and scene: what a rate over runs needs.
    pub seed: Option<u64>,
}

impl Default for CameraModel {
    fn default() -> Self {
        CameraModel::REALISTIC
    }
}

impl CameraModel {
    /// The reference's kind of camera (docs/vision.md, "The simulated camera").
    pub const REALISTIC: CameraModel = CameraModel {
        ideal: false,
        read_noise_grey: 0.6,
        full_well_e: 15_000.0,
        exposure_s: 1.0 / 60.0,
        defocus_sigma_px: 0.5,
        gain_drift_per_sqrt_s: 0.002,
        black_level_drift_per_sqrt_s: 0.05,
        lighting_amplitude: 0.04,
        lighting_period_s: 120.0,
        quantise: true,
        distortion: PINHOLE,
        seed: None,
    };

    /// A camera without imperfections.
    pub const IDEAL: CameraModel = CameraModel {
        ideal: true,
        read_noise_grey: 0.0,
        full_well_e: 0.0,
        exposure_s: 0.0,
        defocus_sigma_px: 0.0,
        gain_drift_per_sqrt_s: 0.0,
        black_level_drift_per_sqrt_s: 0.0,
        lighting_amplitude: 0.0,
        lighting_period_s: 120.0,
        quantise: true,
        distortion: PINHOLE,
        seed: None,
    };

    /// Checks every value; the error names the key (as `camera_model.KEY`) and the range.
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        let within = |key: &'static str, x: f64, lo: f64, hi: f64, unit: &str| {
            if x.is_finite() && (lo..=hi).contains(&x) {
                Ok(())
            } else {
                Err((key, format!("must be in {lo}..{hi}{unit}, got {x}")))
            }
        };
        within(
            "camera_model.read_noise_grey",
            self.read_noise_grey.into(),
            0.0,
            20.0,
            " grey levels",
        )?;
        let fw = f64::from(self.full_well_e);
        if !(fw == 0.0 || (fw.is_finite() && (500.0..=1e6).contains(&fw))) {
            return Err((
                "camera_model.full_well_e",
                format!("must be 0 (no shot noise) or in 500..1000000 electrons, got {fw}"),
            ));
        }
        within("camera_model.exposure_s", self.exposure_s, 0.0, 0.1, " s")?;
        within(
            "camera_model.defocus_sigma_px",
            self.defocus_sigma_px.into(),
            0.0,
            5.0,
            " px",
        )?;
        let d = &self.distortion;
        for (key, x, bound) in [
            ("camera_model.distortion.k1", d.k1, MAX_RADIAL),
            ("camera_model.distortion.k2", d.k2, MAX_RADIAL),
            ("camera_model.distortion.k3", d.k3, MAX_RADIAL),
            ("camera_model.distortion.p1", d.p1, MAX_TANGENTIAL),
            ("camera_model.distortion.p2", d.p2, MAX_TANGENTIAL),
        ] {
            within(key, x, -bound, bound, "")?;
        }
        within(
            "camera_model.gain_drift_per_sqrt_s",
            self.gain_drift_per_sqrt_s.into(),
            0.0,
            0.1,
            "",
        )?;
        within(
            "camera_model.black_level_drift_per_sqrt_s",
            self.black_level_drift_per_sqrt_s.into(),
            0.0,
            5.0,
            " grey levels",
        )?;
        within(
            "camera_model.lighting_amplitude",
            self.lighting_amplitude.into(),
            0.0,
            0.5,
            "",
        )?;
        within(
            "camera_model.lighting_period_s",
            self.lighting_period_s,
            1.0,
            36_000.0,
            " s",
        )?;
        Ok(())
    }

    /// The camera's state over a run, its streams seeded from `seed`.
    pub fn start(&self, seed: u64) -> CameraRun {
        let stream = |n| {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            r.set_stream(n);
            r
        };
        let mut phase_rng = stream(3);
        let phase = rand::Rng::random::<f64>(&mut phase_rng) * std::f64::consts::TAU;
        CameraRun {
            model: *self,
            t: None,
            log_gain: 0.0,
            black: 0.0,
            phase,
            gain_rng: stream(1),
            black_rng: stream(2),
            noise_rng: stream(4),
        }
    }
}

/// A [`CameraModel`] running: the drifts so far and the streams.
#[derive(Debug, Clone)]
pub struct CameraRun {
    model: CameraModel,
    t: Option<f64>,
    log_gain: f64,
    black: f64,
    phase: f64,
    gain_rng: ChaCha8Rng,
    black_rng: ChaCha8Rng,
    noise_rng: ChaCha8Rng,
}

/// What one exposure needs.
#[derive(Debug, Clone, Copy)]
pub struct Exposure {
    /// Sensor settings of this frame (lighting, noise, PSF, quantisation).
    pub opts: RenderOptions,
    /// The exposure time (s); the frame integrates the scene over the `exposure_s` before
    /// the shutter closes.
    pub exposure_s: f64,
    /// The stream the frame's pixel noise is drawn from.
    pub noise_seed: u64,
}

impl CameraRun {
    /// The settings of the frame whose shutter closes at `t` (s), on top of `base` (its
    /// background and edge anti-aliasing; with an ideal model, `base` as it is). Times must
    /// not go backwards; a repeated time does not move the drifts.
    pub fn frame(&mut self, t: f64, base: &RenderOptions) -> Exposure {
        let noise_seed = rand::Rng::random(&mut self.noise_rng);
        let m = &self.model;
        if m.ideal {
            return Exposure {
                opts: RenderOptions {
                    lens: m.distortion,
                    ..*base
                },
                exposure_s: 0.0,
                noise_seed,
            };
        }
        let dt = self.t.map_or(0.0, |t0| (t - t0).max(0.0));
        self.t = Some(t);
        let step = dt.sqrt();
        let n = |r: &mut ChaCha8Rng| -> f64 { StandardNormal.sample(r) };
        self.log_gain += f64::from(m.gain_drift_per_sqrt_s) * step * n(&mut self.gain_rng);
        self.black += f64::from(m.black_level_drift_per_sqrt_s) * step * n(&mut self.black_rng);
        let light = 1.0
            + f64::from(m.lighting_amplitude)
                * (std::f64::consts::TAU * t / m.lighting_period_s + self.phase).sin();
        let gain = (light * self.log_gain.exp()) as f32;
        Exposure {
            opts: RenderOptions {
                blur_sigma_px: m.defocus_sigma_px,
                noise_sigma: m.read_noise_grey,
                full_well_e: m.full_well_e,
                quantise: m.quantise,
                lighting: Lighting {
                    gain: gain * base.lighting.gain,
                    offset: self.black as f32 + base.lighting.offset,
                },
                lens: m.distortion,
                ..*base
            },
            exposure_s: m.exposure_s,
            noise_seed,
        }
    }
}
