//! `vservo sim`: closed-loop visual-servo simulation of a scenario (thesis-facts §7).

use crate::control::Kind;
use crate::sim::scenario::{builtin, builtin_names};
use crate::sim::{RunOptions, Scenario};
use anyhow::Context;

/// The scenario `vservo sim` runs when none is named.
pub const DEFAULT_SCENARIO: &str = "planar-rotation";

/// Arguments of `vservo sim`.
#[derive(Debug, clap::Args)]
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
    /// Print the summary as JSON.
    #[arg(long)]
    pub json: bool,
    /// Write plots (SVG) of the feature error, image trajectories and joints into this directory.
    #[arg(long)]
    pub plot: Option<std::path::PathBuf>,
    /// List the built-in scenarios and exit.
    #[arg(long)]
    pub list: bool,
    /// Run the full duration even after the error has settled.
    #[arg(long)]
    pub full: bool,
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
    let s = Scenario::load(&args.scenario)?;
    let opts = RunOptions {
        duration_s: args.duration,
        stop_when_settled_s: (!args.full).then_some(3.0),
        ..Default::default()
    };
    let r = crate::sim::run(&s, args.controller, &opts)?;
    if let Some(dir) = &args.plot {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create plot directory {}", dir.display()))?;
        super::sweep::plot_run(&r, dir)?;
    }
    let m = &r.summary;
    if args.json {
        println!("{}", serde_json::to_string_pretty(m)?);
    } else {
        println!(
            "scenario {} with the {} controller",
            m.scenario, m.controller
        );
        println!("  converged          {}", m.converged);
        match m.settling_time_s {
            Some(t) => println!("  settling time      {t:.2} s"),
            None => println!("  settling time      - (did not settle)"),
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
    Ok(())
}
