//! `vservo track`: track features through a sequence of frames with the AIS tracker, and
//! `vservo track render-table31`: write the rendered Table 3.1 sequence (with its ground
//! truth) so that the reproduction can be run from the command line.
//!
//! ```text
//! vservo track render-table31 --out-dir /tmp/t31
//! vservo track --frames /tmp/t31 --feature 90,415.96 --out track.csv --truth /tmp/t31/truth.csv
//! ```

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context};
use indicatif::{ProgressBar, ProgressStyle};

use crate::vision::ais::Mutation;
use crate::vision::frames::list_frames;
use crate::vision::synth::Table31;
use crate::vision::{AisTracker, AisTrackerConfig, FeatureState, GreyImage, Representation};

/// Arguments of `vservo track`.
#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct Args {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    track: TrackArgs,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Render the Table 3.1 sequence (PNG frames + truth.csv) into a directory.
    RenderTable31(RenderArgs),
}

/// Cell representation on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Repr {
    /// 25x25 grey template, zero-mean NCC.
    Template,
    /// 15-bin grey histogram, Hellinger.
    Histogram,
    /// 12 control points on a circle, normal gradients.
    Contour,
}

impl From<Repr> for Representation {
    fn from(r: Repr) -> Self {
        match r {
            Repr::Template => Representation::Template,
            Repr::Histogram => Representation::Histogram,
            Repr::Contour => Representation::Contour,
        }
    }
}

/// Options of the tracking run.
#[derive(Debug, Clone, clap::Args)]
pub struct TrackArgs {
    /// Frames: a directory of .png/.pgm files or a glob such as 'frames/*.png' (natural order).
    #[arg(long)]
    pub frames: Option<String>,
    /// A feature to track, centre "U,V" in pixels of the first frame (repeatable).
    #[arg(long = "feature", value_parser = parse_point)]
    pub features: Vec<(f32, f32)>,
    /// Cell representation.
    #[arg(long, value_enum, default_value_t = Repr::Template)]
    pub repr: Repr,
    /// Window side in pixels.
    #[arg(long, default_value_t = 25)]
    pub size: usize,
    /// Clones per feature and frame.
    #[arg(long, default_value_t = 250)]
    pub clones: usize,
    /// Memory cells per feature (cell 1 never changes).
    #[arg(long, default_value_t = 3)]
    pub cells: usize,
    /// Half-side of the search region, pixels.
    #[arg(long, default_value_t = 20)]
    pub radius: usize,
    /// Somatic mutation rate a [3.28].
    #[arg(long, default_value_t = 0.15)]
    pub mutation: f32,
    /// Draw a uniformly from [0, MAX] each frame instead (the reference's range: 0.3).
    #[arg(long, value_name = "MAX")]
    pub mutation_max: Option<f32>,
    /// Length scale (px) of the dynamics factor [3.27]; off unless given.
    #[arg(long, value_name = "PX")]
    pub dynamics: Option<f32>,
    /// Affinity below which a feature is reported lost (default by representation).
    #[arg(long)]
    pub lost_threshold: Option<f32>,
    /// Contour radius, pixels.
    #[arg(long, default_value_t = 20.0)]
    pub contour_radius: f32,
    /// Turn off the hill-climb and sub-pixel refinement of the winning clone.
    #[arg(long)]
    pub no_refine: bool,
    /// Turn off the template's drift correction against cell 1.
    #[arg(long)]
    pub no_drift_correction: bool,
    /// Seed of the clone sampler.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output CSV: frame,feature,u,v,score,lost.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Ground truth CSV (columns frame,feature,u,v) to report the mean position error against.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Print the closing summary as JSON on standard output (the tracking time per
    /// feature-frame excludes reading and decoding the frames).
    #[arg(long)]
    pub json: bool,
}

/// Options of `render-table31`.
#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    /// Directory to write frame_0000.png ... and truth.csv into (created).
    #[arg(long)]
    pub out_dir: PathBuf,
    /// Pixels of u per frame.
    #[arg(long, default_value_t = 3.0)]
    pub step: f32,
    /// Gaussian noise, grey levels.
    #[arg(long, default_value_t = 2.0)]
    pub noise: f32,
    /// Texture and noise seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
}

fn parse_point(s: &str) -> Result<(f32, f32), String> {
    let (u, v) = s
        .split_once(',')
        .ok_or_else(|| format!("expected U,V, got '{s}'"))?;
    let u: f32 = u.trim().parse().map_err(|_| format!("bad U in '{s}'"))?;
    let v: f32 = v.trim().parse().map_err(|_| format!("bad V in '{s}'"))?;
    if !(u.is_finite() && v.is_finite()) {
        return Err(format!("U,V must be finite, got '{s}'"));
    }
    Ok((u, v))
}

/// Runs `vservo track`.
pub fn run(args: Args) -> anyhow::Result<()> {
    match args.command {
        Some(Command::RenderTable31(r)) => render_table31(&r),
        None => {
            let t = args.track;
            let out = t
                .out
                .clone()
                .ok_or_else(|| anyhow!("--out <CSV> is required"))?;
            let file = std::fs::File::create(&out)
                .with_context(|| format!("cannot create {}", out.display()))?;
            let mut w = std::io::BufWriter::new(file);
            let summary = track(&t, &mut w)?;
            w.flush()
                .with_context(|| format!("writing {}", out.display()))?;
            if t.json {
                println!("{}", serde_json::to_string_pretty(&summary.to_json())?);
            } else {
                eprintln!("{summary}");
            }
            eprintln!("wrote {}", out.display());
            Ok(())
        }
    }
}

/// What a tracking run did, for the closing summary.
#[derive(Debug, Clone)]
pub struct Summary {
    /// Frames read (including the first).
    pub frames: usize,
    /// Features tracked.
    pub features: usize,
    /// Frame-feature pairs reported lost.
    pub lost: usize,
    /// Time spent reading and decoding frames.
    pub load: Duration,
    /// Time spent in [`AisTracker::update`].
    pub tracking: Duration,
    /// Mean position error against `--truth`, per feature (`None` where no truth was given).
    pub errors: Vec<Option<f64>>,
}

impl Summary {
    /// Seconds in [`AisTracker::update`] per feature and frame (the first frame only starts
    /// the tracker).
    pub fn tracking_s_per_feature_frame(&self) -> f64 {
        self.tracking_s_per_frame() / self.features.max(1) as f64
    }

    /// Seconds in [`AisTracker::update`] per frame after the first.
    pub fn tracking_s_per_frame(&self) -> f64 {
        self.tracking.as_secs_f64() / self.frames.saturating_sub(1).max(1) as f64
    }

    /// Seconds reading and decoding per frame.
    pub fn load_s_per_frame(&self) -> f64 {
        self.load.as_secs_f64() / self.frames.max(1) as f64
    }

    /// The summary for `--json`.
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "frames": self.frames,
            "features": self.features,
            "lost_pairs": self.lost,
            "tracking_us_per_feature_frame": 1e6 * self.tracking_s_per_feature_frame(),
            "tracking_ms_per_frame": 1e3 * self.tracking_s_per_frame(),
            "load_ms_per_frame": 1e3 * self.load_s_per_frame(),
            "mean_error_px": self.errors,
        })
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "tracked {} feature(s) through {} frames: {:.3} ms per frame, {:.3} ms per feature per frame (loading {:.1} ms per frame); {} lost frame-feature pairs",
            self.features,
            self.frames,
            1e3 * self.tracking_s_per_frame(),
            1e3 * self.tracking_s_per_feature_frame(),
            1e3 * self.load_s_per_frame(),
            self.lost
        )?;
        for (i, e) in self.errors.iter().enumerate() {
            if let Some(e) = e {
                writeln!(
                    f,
                    "feature {i}: mean position error {e:.3} px against the truth"
                )?;
            }
        }
        Ok(())
    }
}

fn config_of(t: &TrackArgs) -> AisTrackerConfig {
    let mut c = AisTrackerConfig::new(t.repr.into());
    c.size = t.size;
    c.clones = t.clones;
    c.cells = t.cells;
    c.search_radius = t.radius;
    c.mutation = match t.mutation_max {
        Some(max) => Mutation::Random { max },
        None => Mutation::Fixed(t.mutation),
    };
    c.dynamics = t.dynamics;
    if let Some(l) = t.lost_threshold {
        c.lost_threshold = l;
    }
    c.contour_radius = t.contour_radius;
    c.refine = !t.no_refine;
    c.drift_correction = !t.no_drift_correction;
    c.seed = t.seed;
    c
}

fn load(path: &Path, index: usize) -> anyhow::Result<GreyImage> {
    GreyImage::load(path).with_context(|| format!("frame {index}"))
}

/// Tracks the features of `t` through its frames, writing CSV rows to `out`. Errors name the
/// frame file or the feature at fault.
pub fn track(t: &TrackArgs, out: &mut impl Write) -> anyhow::Result<Summary> {
    let spec = t
        .frames
        .as_deref()
        .ok_or_else(|| anyhow!("--frames <DIR|GLOB> is required"))?;
    if t.features.is_empty() {
        bail!("give at least one --feature U,V");
    }
    let paths = list_frames(spec)?;
    let truth = t.truth.as_deref().map(read_truth).transpose()?;
    let started = Instant::now();
    let first = load(&paths[0], 0)?;
    let mut load_time = started.elapsed();
    let mut tracker = AisTracker::new(&first, &t.features, config_of(t))
        .with_context(|| format!("starting on {}", paths[0].display()))?;
    writeln!(out, "frame,feature,u,v,score,lost")?;
    let mut errors = vec![(0.0f64, 0usize); t.features.len()];
    let mut lost = 0;
    let mut emit =
        |frame: usize, states: &[FeatureState], out: &mut dyn Write| -> anyhow::Result<()> {
            for (i, s) in states.iter().enumerate() {
                writeln!(
                    out,
                    "{frame},{i},{:.3},{:.3},{:.4},{}",
                    s.u,
                    s.v,
                    s.score,
                    u8::from(s.lost)
                )?;
                lost += usize::from(s.lost);
                if let Some(&(tu, tv)) = truth.as_ref().and_then(|m| m.get(&(frame, i))) {
                    errors[i].0 += f64::from(s.u - tu).hypot(f64::from(s.v - tv));
                    errors[i].1 += 1;
                }
            }
            Ok(())
        };
    emit(0, &tracker.states(), out)?;
    let bar = if t.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(paths.len() as u64)
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} frames {elapsed_precise} eta {eta}")
            .expect("valid template"),
    );
    bar.inc(1);
    let mut tracking = Duration::ZERO;
    for (k, path) in paths.iter().enumerate().skip(1) {
        let t0 = Instant::now();
        let frame = load(path, k)?;
        let t1 = Instant::now();
        let states = tracker
            .update(&frame)
            .with_context(|| format!("frame {k} ({})", path.display()))?;
        tracking += t1.elapsed();
        load_time += t1 - t0;
        emit(k, &states, out)?;
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(Summary {
        frames: paths.len(),
        features: t.features.len(),
        lost,
        load: load_time,
        tracking,
        errors: errors
            .iter()
            .map(|&(s, n)| (n > 0).then(|| s / n as f64))
            .collect(),
    })
}

/// Reads a truth CSV with (at least) the columns frame, feature, u, v.
fn read_truth(
    path: &Path,
) -> anyhow::Result<std::collections::HashMap<(usize, usize), (f32, f32)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines
        .next()
        .unwrap_or("")
        .split(',')
        .map(str::trim)
        .collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| anyhow!("{}: no '{name}' column in the header", path.display()))
    };
    let (cf, ci, cu, cv) = (col("frame")?, col("feature")?, col("u")?, col("v")?);
    let mut map = std::collections::HashMap::new();
    for (n, line) in lines.enumerate().filter(|(_, l)| !l.trim().is_empty()) {
        let f: Vec<&str> = line.split(',').map(str::trim).collect();
        let get = |c: usize| {
            f.get(c)
                .copied()
                .ok_or_else(|| anyhow!("{}: line {}: too few columns", path.display(), n + 2))
        };
        let bad = || format!("{}: line {}: not a number", path.display(), n + 2);
        map.insert(
            (
                get(cf)?.parse().with_context(bad)?,
                get(ci)?.parse().with_context(bad)?,
            ),
            (
                get(cu)?.parse().with_context(bad)?,
                get(cv)?.parse().with_context(bad)?,
            ),
        );
    }
    Ok(map)
}

fn render_table31(r: &RenderArgs) -> anyhow::Result<()> {
    std::fs::create_dir_all(&r.out_dir)
        .with_context(|| format!("cannot create {}", r.out_dir.display()))?;
    if r.step.is_nan() || r.step <= 0.0 {
        bail!("--step must be positive");
    }
    let seq = Table31::new(r.seed, r.step, r.noise);
    let bar = ProgressBar::new(seq.len() as u64);
    let mut truth = String::from("frame,feature,u,v,angle_deg\n");
    for (i, p) in seq.path.iter().enumerate() {
        seq.frame(i)
            .save(&r.out_dir.join(format!("frame_{i:04}.png")))?;
        truth.push_str(&format!(
            "{i},0,{:.4},{:.4},{:.4}\n",
            p.u,
            p.v,
            p.angle.to_degrees()
        ));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let tp = r.out_dir.join("truth.csv");
    std::fs::write(&tp, truth).with_context(|| format!("cannot write {}", tp.display()))?;
    let p0 = seq.path[0];
    eprintln!(
        "wrote {} frames and {} ; track with:\n  vservo track --frames {} --feature {:.2},{:.2} --out track.csv --truth {}",
        seq.len(),
        tp.display(),
        r.out_dir.display(),
        p0.u,
        p0.v,
        tp.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        track: TrackArgs,
    }

    fn args(extra: &[&str]) -> TrackArgs {
        let mut v = vec!["vservo"];
        v.extend_from_slice(extra);
        Cli::try_parse_from(v).unwrap().track
    }

    fn frames(dir: &Path, n: usize) {
        let tex = crate::vision::synth::value_noise(120, 90, 4);
        for i in 0..n {
            // the texture shifted one pixel right per frame
            let img =
                GreyImage::from_fn(100, 80, |u, v| tex.get((u + 10).saturating_sub(i), v + 5));
            img.save(&dir.join(format!("f{i}.png"))).unwrap();
        }
    }

    #[test]
    fn tracks_a_directory_and_writes_the_csv() {
        let dir = tempfile::tempdir().unwrap();
        frames(dir.path(), 6);
        let d = dir.path().to_str().unwrap();
        let mut out = Vec::new();
        let s = track(
            &args(&[
                "--frames",
                d,
                "--feature",
                "40,40",
                "--feature",
                "60,30",
                "--quiet",
            ]),
            &mut out,
        )
        .unwrap();
        assert_eq!(s.frames, 6);
        let text = String::from_utf8(out).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines[0], "frame,feature,u,v,score,lost");
        assert_eq!(lines.len(), 1 + 6 * 2);
        let last: Vec<f32> = lines[11].split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!((last[0], last[1]), (5.0, 0.0));
        assert!(
            (last[2] - 45.0).abs() < 0.2 && (last[3] - 40.0).abs() < 0.2,
            "{}",
            lines[11]
        );
        assert_eq!(last[5], 0.0);
        // the JSON summary: the time per feature-frame is the update time over 5 x 2 pairs
        let j = s.to_json();
        assert_eq!(j["frames"], 6);
        assert_eq!(j["features"], 2);
        let per_pair = j["tracking_us_per_feature_frame"].as_f64().unwrap();
        assert!(
            (per_pair - s.tracking.as_secs_f64() * 1e6 / 10.0).abs() < 1e-6,
            "{j}"
        );
        assert!(per_pair > 0.0, "{j}");
    }

    #[test]
    fn bad_input_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        frames(dir.path(), 3);
        let d = dir.path().to_str().unwrap();
        // a feature window outside the frame names the feature
        let err = format!(
            "{:#}",
            track(
                &args(&[
                    "--frames",
                    d,
                    "--feature",
                    "40,40",
                    "--feature",
                    "95,40",
                    "--quiet"
                ]),
                &mut Vec::new()
            )
            .unwrap_err()
        );
        assert!(
            err.contains("feature 1") && err.contains("outside"),
            "{err}"
        );
        // a frame of another size names the file
        GreyImage::new(50, 50, 0.0)
            .save(&dir.path().join("f3.png"))
            .unwrap();
        let err = format!(
            "{:#}",
            track(
                &args(&["--frames", d, "--feature", "40,40", "--quiet"]),
                &mut Vec::new()
            )
            .unwrap_err()
        );
        assert!(err.contains("f3.png") && err.contains("50x50"), "{err}");
        // a corrupt frame names the file
        std::fs::write(dir.path().join("f3.png"), b"garbage").unwrap();
        let err = format!(
            "{:#}",
            track(
                &args(&["--frames", d, "--feature", "40,40", "--quiet"]),
                &mut Vec::new()
            )
            .unwrap_err()
        );
        assert!(err.contains("f3.png"), "{err}");
        // no frames
        let err = format!(
            "{:#}",
            track(
                &args(&["--frames", "/nonexistent/*.png", "--feature", "40,40"]),
                &mut Vec::new()
            )
            .unwrap_err()
        );
        assert!(err.contains("no frames match"), "{err}");
        assert!(parse_point("12;3").is_err() && parse_point("1,x").is_err());
    }
}
