//! `vservo sim`: closed-loop visual-servo simulation of a scenario (docs/reference.md §7).
//!
//! By default the whole chain: rendered frames, the AIS tracker, the controller and
//! six simulated boards on the mock bus, through the servo loop the live arm uses. `--bus
//! direct` runs the exact-feature study instead (drives and encoders modelled directly, control
//! at 1 kHz), which is what `vservo sweep` and the §7 table use.

use crate::control::Kind;
use crate::robot::perturbed::{AppliedPlant, PlantError};
use crate::scenario::Scenario;
use crate::scenario::{builtin, builtin_names};
use crate::servo::Stage;
use crate::sim::chain::{self, BusKind, ChainOptions, ChainResult, Fault, FeatureMode};
use crate::sim::plot;
use crate::sim::{RunOptions, SimResult};
use anyhow::Context;
use std::path::{Path, PathBuf};

/// The scenario `vservo sim` runs when none is named.
///
/// The §7 translation + rotation row on an arm that differs from the controllers' model (a
/// payload, mass and friction errors): the default shows the stack on a plant it does not know
/// exactly, as every real arm is.
pub const DEFAULT_SCENARIO: &str = crate::scenario::LOADED_ARM;

/// How the joints are reached.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BusArg {
    /// v2 boards (the firmware's board core) on the mock bus.
    V2,
    /// The board core in legacy (PIC-protocol) mode on the mock bus.
    Legacy,
    /// No bus: drives and encoders modelled directly (the exact-feature study).
    Direct,
}

/// Arguments of `vservo sim`. Their doc comments are the `--help` text, written for a
/// terminal: its brackets and angle brackets are the usual notation, not links or tags.
#[derive(Debug, clap::Args)]
#[allow(rustdoc::broken_intra_doc_links, rustdoc::invalid_html_tags)]
pub struct Args {
    /// A built-in scenario (see --list) or a scenario TOML file.
    #[arg(long, default_value = DEFAULT_SCENARIO)]
    pub scenario: String,
    /// The controller.
    #[arg(long, value_enum, default_value_t = Kind::Robust)]
    pub controller: Kind,
    /// Simulated seconds (overrides the scenario's duration_s).
    #[arg(long)]
    pub duration: Option<f64>,

    /// Cap on the controllers' joint reference speeds, rad/s (overrides the scenario's
    /// max_joint_speed_rad_s; default 1)
    #[arg(long, value_name = "RAD_S")]
    pub max_joint_speed: Option<f64>,
    /// Damping of the controllers' least-squares inverse, px per unit of motion (overrides the
    /// scenario's pinv_damping; default 0, the pseudo-inverse)
    #[arg(long, value_name = "MU")]
    pub pinv_damping: Option<f64>,
    /// The P and quasi-Newton laws' joint servo feeds the nominal model's friction forward at
    /// the joint reference's velocity (the scenario's joint_friction_feedforward; default off,
    /// the reference's PID alone).
    #[arg(long)]
    pub friction_feedforward: bool,
    /// Payload at the flange, kg (overrides the scenario's plant.payload_kg; 0..10, rated 2.5)
    #[arg(long, value_name = "KG")]
    pub payload: Option<f64>,
    /// Largest relative error of each link's mass, first moments and inertia in the simulated
    /// arm (overrides plant.mass_error; 0..0.9)
    #[arg(long, value_name = "FRACTION")]
    pub mass_error: Option<f64>,
    /// Largest relative error of each joint's friction in the simulated arm (overrides
    /// plant.friction_error; 0..0.9)
    #[arg(long, value_name = "FRACTION")]
    pub friction_error: Option<f64>,
    /// Largest relative error of each motor's torque constant and armature inertia (overrides
    /// plant.motor_error; 0..0.9)
    #[arg(long, value_name = "FRACTION")]
    pub motor_error: Option<f64>,
    /// Render clean frames (the scenario's `[camera_model] ideal = true`): no noise, blur,
    /// drift or change of light.
    #[arg(long)]
    pub ideal_camera: bool,
    /// Seed of the rendered camera's noise and drifts (the scenario's `[camera_model] seed`;
    /// default: from the scenario's seed): another realisation of the same camera on the same
    /// arm and scene.
    #[arg(long, value_name = "SEED")]
    pub camera_seed: Option<u64>,
    /// Features from rendered frames tracked by the AIS tracker, or the exact projections.
    #[arg(long, value_enum, default_value_t = FeatureMode::Tracked)]
    pub features: FeatureMode,
    /// The joints' bus.
    #[arg(long, value_enum, default_value_t = BusArg::V2)]
    pub bus: BusArg,
    /// Bus baud rate.
    #[arg(long, default_value_t = 1_000_000)]
    pub baud: u32,
    /// Control (bus) rate, Hz.
    #[arg(long, default_value_t = 1000.0)]
    pub rate: f64,
    /// Inject a fault: silent:JOINT@S (a board falls silent), reset:JOINT@S (a board resets),
    /// ber:RATE@S (bit errors on the line), occlude[:FEATURE]@S[+DURATION] (features hidden),
    /// occlude[:FEATURE]@teach (hidden in the desired image: the teach fails).
    /// Repeatable.
    #[arg(long = "fault", value_parser = Fault::parse)]
    pub faults: Vec<Fault>,
    /// Where to write the summary, trace and plots (default: sim-out/<scenario>-<controller>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Write plots (PNG and SVG) into this directory instead of the output directory.
    #[arg(long)]
    pub plot: Option<PathBuf>,
    /// Also write every Nth rendered frame with the tracked features drawn on it (PNG).
    #[arg(long, value_name = "N")]
    pub frames_every: Option<usize>,
    /// Also write an animated GIF of the tracked frames (run.gif in the output directory).
    #[arg(long)]
    pub gif: bool,
    /// Render every pixel of every frame, not only the tracker's search neighbourhoods: the
    /// same run, slower (frames written with --frames-every or --gif are always whole).
    #[arg(long)]
    pub whole_frames: bool,
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// List the built-in scenarios and exit.
    #[arg(long)]
    pub list: bool,
    /// Run the full duration even after the error has settled.
    #[arg(long)]
    pub full: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// The JSON summary of a whole-chain run: the exact runner's fields plus the chain's own.
#[derive(Debug, serde::Serialize)]
struct ChainSummary<'a> {
    #[serde(flatten)]
    summary: &'a crate::sim::Summary,
    features: FeatureMode,
    /// Seed of the rendered camera's noise and drifts (tracked features only).
    camera_seed: Option<u64>,
    bus: &'a str,
    end: &'a crate::servo::EndReason,
    joints_stopped: bool,
    frames: u64,
    ticks: u64,
    control_rate_hz: f64,
    bus_errors: u64,
    bus_timeouts: u64,
    bus_crc_errors: u64,
    sim_seconds_per_wall_second: f64,
    time_share: Vec<(&'static str, f64)>,
    output_dir: String,
    plant: AppliedPlant,
}

/// The JSON summary of a direct run: the runner's summary and the plant it ran on.
#[derive(Debug, serde::Serialize)]
struct DirectSummary<'a> {
    #[serde(flatten)]
    summary: &'a crate::sim::Summary,
    plant: AppliedPlant,
}

/// Applies `--payload`, `--mass-error`, `--friction-error` and `--motor-error` to the
/// scenario's `[plant]` table, each checked as its key (the error names the flag and the key).
pub(crate) fn apply_plant_flags(s: &mut Scenario, args: &Args) -> anyhow::Result<()> {
    type Slot = fn(&mut PlantError) -> &mut f64;
    let flags: [(&str, Option<f64>, Slot); 4] = [
        ("--payload", args.payload, |p| &mut p.payload_kg),
        ("--mass-error", args.mass_error, |p| &mut p.mass_error),
        ("--friction-error", args.friction_error, |p| {
            &mut p.friction_error
        }),
        ("--motor-error", args.motor_error, |p| &mut p.motor_error),
    ];
    for (flag, value, slot) in flags {
        if let Some(v) = value {
            *slot(&mut s.plant) = v;
            s.validate().context(flag)?;
        }
    }
    Ok(())
}

/// Runs `vservo sim`.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.list {
        for n in builtin_names() {
            let s = builtin(&n).expect("built-in names resolve");
            println!("{n:24} {}", s.description);
        }
        return Ok(());
    }
    if let Some(d) = args.duration {
        anyhow::ensure!(
            d.is_finite() && d > 0.0 && d <= 600.0,
            "--duration must be in (0, 600] s, got {d}"
        );
    }
    let mut s = Scenario::load(&args.scenario)?;
    s.cap_joint_speed(args.max_joint_speed)
        .context("--max-joint-speed")?;
    if let Some(m) = args.pinv_damping {
        s.pinv_damping = Some(m);
        s.validate().context("--pinv-damping")?;
    }
    apply_plant_flags(&mut s, &args)?;
    s.camera_model.ideal |= args.ideal_camera;
    if args.camera_seed.is_some() {
        s.camera_model.seed = args.camera_seed;
    }
    s.joint_friction_feedforward |= args.friction_feedforward;
    let out = args.out.clone().unwrap_or_else(|| {
        PathBuf::from("sim-out").join(format!("{}-{}", s.name, args.controller.name()))
    });
    std::fs::create_dir_all(&out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    let plot_dir = args.plot.clone().unwrap_or_else(|| out.clone());
    std::fs::create_dir_all(&plot_dir)
        .with_context(|| format!("cannot create plot directory {}", plot_dir.display()))?;
    let bus = match args.bus {
        BusArg::Direct => return run_direct(&args, &s, &out, &plot_dir),
        BusArg::V2 => BusKind::V2,
        BusArg::Legacy => BusKind::Legacy,
    };
    let opts = ChainOptions {
        features: args.features,
        bus,
        baud: args.baud,
        rate_hz: args.rate,
        duration_s: args.duration,
        stop_when_settled_s: (!args.full).then_some(3.0),
        faults: args.faults.clone(),
        whole_frames: args.whole_frames,
        ..ChainOptions::default()
    };
    let duration = args.duration.unwrap_or(s.duration_s);
    let bar = progress_bar(duration, args.quiet || args.json);
    let mut on_tick = |t: f64| bar.set_position((t * 100.0) as u64);
    let mut frames = FrameOutput::new(&out, args.frames_every, args.gif, &s)?;
    let mut on_frame = |t: f64, img: &crate::vision::GreyImage, f: &[crate::control::Feature]| {
        frames.push(t, img, f)
    };
    let r = chain::run_chain(
        &s,
        args.controller,
        &opts,
        Some(&mut on_tick),
        (args.frames_every.is_some() || args.gif).then_some(&mut on_frame),
    )?;
    bar.finish_and_clear();
    let written = frames.finish()?;
    write_outputs(&r.sim, &out, &plot_dir)?;
    let plant = crate::sim::runner::sim_arm(&s);
    let camera_seed = (args.features == FeatureMode::Tracked).then(|| s.camera_seed());
    let summary = chain_summary(&r, &args, &out, plant.applied.clone(), camera_seed);
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .with_context(|| format!("cannot write {}", out.join("summary.json").display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(&r.sim.summary);
        println!("  plant              {}", plant.describe());
        print_chain(&summary, &r);
        if written > 0 {
            println!("  frames written     {written}");
        }
        println!("wrote {}", out.display());
    }
    Ok(())
}

fn progress_bar(duration: f64, hidden: bool) -> indicatif::ProgressBar {
    if hidden {
        return indicatif::ProgressBar::hidden();
    }
    let bar = indicatif::ProgressBar::new((duration * 100.0) as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {msg} {elapsed_precise} eta {eta}")
            .expect("valid template"),
    );
    bar.set_message("simulating");
    bar
}

/// Rendered frames with the tracked features drawn on them, as PNGs and/or a GIF.
struct FrameOutput {
    dir: PathBuf,
    every: Option<usize>,
    gif: Option<plot::Animation>,
    desired: Vec<nalgebra::Vector2<f64>>,
    seen: usize,
    written: usize,
    error: Option<anyhow::Error>,
}

impl FrameOutput {
    fn new(out: &Path, every: Option<usize>, gif: bool, s: &Scenario) -> anyhow::Result<Self> {
        let desired = if every.is_some() || gif {
            let robot = crate::sim::runner::model_robot(s);
            crate::scenario::world::World::new(s, &robot)?.desired_px
        } else {
            Vec::new()
        };
        let dir = out.join("frames");
        if every.is_some() {
            std::fs::create_dir_all(&dir)
                .with_context(|| format!("cannot create {}", dir.display()))?;
        }
        Ok(FrameOutput {
            dir,
            every: every.map(|n| n.max(1)),
            gif: gif.then(|| plot::Animation::new(2)),
            desired,
            seen: 0,
            written: 0,
            error: None,
        })
    }

    fn push(&mut self, _t: f64, img: &crate::vision::GreyImage, f: &[crate::control::Feature]) {
        let i = self.seen;
        self.seen += 1;
        let want_png = self.every.is_some_and(|n| i.is_multiple_of(n));
        if !want_png && self.gif.is_none() {
            return;
        }
        let tracked: Vec<(f64, f64, bool)> = f.iter().map(|f| (f.px.x, f.px.y, !f.lost)).collect();
        let rgb = plot::overlay(img, &tracked, &self.desired);
        if want_png && self.error.is_none() {
            let p = self.dir.join(format!("frame-{i:05}.png"));
            match rgb.save(&p) {
                Ok(()) => self.written += 1,
                Err(e) => self.error = Some(anyhow::anyhow!("cannot write {}: {e}", p.display())),
            }
        }
        if let Some(g) = &mut self.gif {
            g.push(&rgb);
        }
    }

    fn finish(self) -> anyhow::Result<usize> {
        if let Some(e) = self.error {
            return Err(e);
        }
        if let Some(g) = &self.gif {
            if !g.is_empty() {
                g.write(&self.dir.with_file_name("run.gif"))?;
            }
        }
        Ok(self.written)
    }
}

/// Plots and the trace CSV.
fn write_outputs(r: &SimResult, out: &Path, plot_dir: &Path) -> anyhow::Result<()> {
    plot::write_run_plots(r, plot_dir)?;
    crate::sim::adaptation::write_plot(r, plot_dir)?;
    let mut csv = String::from("t_s,error_px,stopped");
    for i in 0..r.desired_px.len() {
        csv += &format!(",u{i},v{i}");
    }
    for j in 1..=6 {
        csv += &format!(",q{j}_rad");
    }
    csv += ",camera_x_m,camera_y_m,camera_z_m";
    csv += crate::sim::adaptation::CSV_HEADER;
    csv += "\n";
    for t in &r.trace {
        csv += &format!("{:.4},{:.4},{}", t.t, t.error_px, t.stopped as u8);
        for f in &t.features {
            csv += &format!(",{:.3},{:.3}", f[0], f[1]);
        }
        for q in t.q.iter().chain(t.camera_xyz.iter()) {
            csv += &format!(",{q:.6}");
        }
        csv += &crate::sim::adaptation::csv_columns(t);
        csv += "\n";
    }
    let p = out.join("trace.csv");
    std::fs::write(&p, csv).with_context(|| format!("cannot write {}", p.display()))
}

fn chain_summary<'a>(
    r: &'a ChainResult,
    args: &Args,
    out: &Path,
    plant: AppliedPlant,
    camera_seed: Option<u64>,
) -> ChainSummary<'a> {
    let m = &r.sim.summary;
    let t = &r.report.timings;
    let stages = [
        Stage::Render,
        Stage::Track,
        Stage::Control,
        Stage::Bus,
        Stage::Plant,
    ];
    let total: f64 = stages.iter().map(|s| t.stage(*s)).sum::<f64>().max(1e-12);
    ChainSummary {
        summary: m,
        features: args.features,
        camera_seed,
        bus: match args.bus {
            BusArg::V2 => "v2",
            BusArg::Legacy => "legacy",
            BusArg::Direct => "direct",
        },
        end: &r.report.end,
        joints_stopped: r.report.joints_stopped && r.boards_stopped,
        frames: r.report.frames,
        ticks: r.report.ticks,
        control_rate_hz: args.rate,
        bus_errors: r.report.bus_errors,
        bus_timeouts: r.bus.timeouts,
        bus_crc_errors: r.bus.crc_errors,
        sim_seconds_per_wall_second: m.sim_time_s / m.wall_time_s.max(1e-9),
        time_share: stages
            .iter()
            .map(|s| (s.name(), t.stage(*s) / total))
            .collect(),
        output_dir: out.display().to_string(),
        plant,
    }
}

fn print_chain(c: &ChainSummary, r: &ChainResult) {
    let camera = c
        .camera_seed
        .map_or(String::new(), |seed| format!(" (camera seed {seed})"));
    println!(
        "  chain              {:?} features{camera}, {} bus at {} Hz: {} frames, {} ticks",
        c.features, c.bus, c.control_rate_hz, c.frames, c.ticks
    );
    println!(
        "  ended              {}",
        serde_json::to_string(c.end).unwrap_or_default()
    );
    println!(
        "  joints stopped     {} (every board's applied duty 0 at the end: {})",
        c.joints_stopped, r.boards_stopped
    );
    println!(
        "  bus                {} errors, {} timeouts, {} CRC errors",
        c.bus_errors, c.bus_timeouts, c.bus_crc_errors
    );
    let shares: Vec<String> = c
        .time_share
        .iter()
        .map(|(n, f)| format!("{n} {:.0} %", f * 100.0))
        .collect();
    println!("  wall time share    {}", shares.join(", "));
}

fn print_summary(m: &crate::sim::Summary) {
    println!(
        "scenario {} with the {} controller",
        m.scenario, m.controller
    );
    println!("  converged          {}", m.converged);
    match m.settling_time_s {
        Some(t) => println!(
            "  settling time      {t:.2} s (error inside {:.1} px from then on)",
            m.band_px
        ),
        None => println!(
            "  settling time      - (did not end inside {:.1} px)",
            m.band_px
        ),
    }
    if let Some(rms) = m.rms_after_settling_px {
        println!("  after settling     RMS error {rms:.2} px");
    }
    if let Some(lag) = m.lag_s {
        println!("  tracking lag       {lag:.3} s behind the moving target");
    }
    println!(
        "  feature error      initial {:.1} px, final {:.2} px, mean {:.2} px",
        m.initial_feature_error_px, m.final_feature_error_px, m.mean_feature_error_px
    );
    println!(
        "  features lost      {}{}",
        m.features_lost,
        m.lost_at_s
            .map(|t| format!(" (at {t:.2} s; controlled stop)"))
            .unwrap_or_default()
    );
    println!(
        "  camera pose error  {:.2} cm, {:.2} deg{}",
        m.final_pose_error_cm,
        m.final_rotation_error_deg,
        if m.wrong_pose {
            " (wrong pose matching the image)"
        } else {
            ""
        }
    );
    println!(
        "  simulated {:.2} s in {:.2} s wall ({:.1}x real time)",
        m.sim_time_s,
        m.wall_time_s,
        m.sim_time_s / m.wall_time_s.max(1e-9)
    );
}

/// The exact-feature study: the servo loop at `--rate` (1 kHz by default) on the simulated arm,
/// drives and encoders modelled directly.
fn run_direct(args: &Args, s: &Scenario, out: &Path, plot_dir: &Path) -> anyhow::Result<()> {
    anyhow::ensure!(
        args.features == FeatureMode::Exact,
        "--bus direct runs with exact features only: add --features exact"
    );
    anyhow::ensure!(
        args.faults.is_empty(),
        "--fault needs the mock bus (--bus v2 or legacy)"
    );
    anyhow::ensure!(
        args.rate.is_finite() && (50.0..=5000.0).contains(&args.rate),
        "the control rate must be in [50, 5000] Hz, got {}",
        args.rate
    );
    let opts = RunOptions {
        duration_s: args.duration,
        stop_when_settled_s: (!args.full).then_some(3.0),
        rate_hz: args.rate,
        ..Default::default()
    };
    let r = crate::sim::run(s, args.controller, &opts)?;
    write_outputs(&r, out, plot_dir)?;
    let m = &r.summary;
    let plant = crate::sim::runner::sim_arm(s);
    let summary = DirectSummary {
        summary: m,
        plant: plant.applied.clone(),
    };
    std::fs::write(
        out.join("summary.json"),
        serde_json::to_string_pretty(&summary)? + "\n",
    )
    .with_context(|| format!("cannot write {}", out.join("summary.json").display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&summary)?);
    } else {
        print_summary(m);
        println!("  plant              {}", plant.describe());
        println!("wrote {}", out.display());
    }
    Ok(())
}
