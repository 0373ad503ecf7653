//! Track features through a folder of frames with the AIS tracker, from the library alone.
//!
//! ```text
//! cargo run -p host --release --example track_frames                    # a rendered sequence
//! cargo run -p host --release --example track_frames -- 'frames/*.png' 90,416 300,200
//! ```
//!
//! With no arguments it tracks the centre of the rendered Table 3.1 sequence (a textured
//! target moving along a curve and turning) and prints the error against its ground truth.

use vservo::vision::frames::list_frames;
use vservo::vision::synth::Table31;
use vservo::vision::{AisTracker, AisTrackerConfig, GreyImage, Representation};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let config = AisTrackerConfig::new(Representation::Template);
    if let Some(spec) = args.first() {
        let seeds = args[1..]
            .iter()
            .map(|s| {
                let (u, v) = s
                    .split_once(',')
                    .ok_or_else(|| anyhow::anyhow!("feature {s:?}: expected U,V"))?;
                Ok((u.trim().parse::<f32>()?, v.trim().parse::<f32>()?))
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        anyhow::ensure!(!seeds.is_empty(), "give at least one feature as U,V");
        let paths = list_frames(spec)?;
        let first = GreyImage::load(&paths[0])?;
        let mut tracker = AisTracker::new(&first, &seeds, config)?;
        for (k, path) in paths.iter().enumerate().skip(1) {
            let states = tracker.update(&GreyImage::load(path)?)?;
            let cols: Vec<String> = states
                .iter()
                .map(|s| {
                    format!(
                        "({:.1}, {:.1}){}",
                        s.u,
                        s.v,
                        if s.lost { " lost" } else { "" }
                    )
                })
                .collect();
            println!("frame {k}: {}", cols.join("  "));
        }
        return Ok(());
    }
    // 3 px steps along u, grey noise of sigma 2 (the tracker tests' sequence).
    let seq = Table31::new(1, 3.0, 2.0);
    let start = seq.path[0];
    let mut tracker = AisTracker::new(&seq.frame(0), &[(start.u, start.v)], config)?;
    let (mut worst, mut sum) = (0f32, 0f32);
    for k in 1..seq.len() {
        let s = tracker.update(&seq.frame(k))?[0];
        let truth = seq.path[k];
        let err = ((s.u - truth.u).powi(2) + (s.v - truth.v).powi(2)).sqrt();
        worst = worst.max(err);
        sum += err;
        if k % 20 != 0 {
            continue;
        }
        println!(
            "frame {k:2}: tracked ({:6.1}, {:6.1})  truth ({:6.1}, {:6.1})  error {err:4.1} px{}",
            s.u,
            s.v,
            truth.u,
            truth.v,
            if s.lost { "  lost" } else { "" }
        );
    }
    println!(
        "over {} frames: mean error {:.2} px, largest {worst:.1} px",
        seq.len(),
        sum / (seq.len() - 1) as f32
    );
    Ok(())
}
