//! `vservo robot`: evaluate the PUMA 560 model (fkine, jacob0, rne) for checking it against
//! other tools (Corke's toolbox: `p560.fkine(qn)`, `p560.jacob0(qn)`, `p560.rne(qn, qd, qdd)`).

use crate::robot::{fkine, jacob0, rne, Robot};
use anyhow::Context;
use nalgebra::Vector6;

/// What to evaluate.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum What {
    /// Tool pose (position m, rotation matrix).
    Fkine,
    /// Geometric Jacobian in the base frame (rows vx vy vz wx wy wz).
    Jacob0,
    /// Inverse dynamics, N m (rigid body unless --motors).
    Rne,
}

/// Arguments of `vservo robot`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// What to evaluate.
    #[arg(value_enum)]
    pub what: What,
    /// Joint angles, rad: six comma-separated numbers, or qz, qr, qn.
    #[arg(long, allow_hyphen_values = true)]
    pub q: String,
    /// Joint velocities, rad/s (rne; default zero).
    #[arg(long, allow_hyphen_values = true)]
    pub qd: Option<String>,
    /// Joint accelerations, rad/s^2 (rne; default zero).
    #[arg(long, allow_hyphen_values = true)]
    pub qdd: Option<String>,
    /// Include motor armature inertia and friction in rne (the toolbox's default).
    #[arg(long)]
    pub motors: bool,
    /// JSON output.
    #[arg(long)]
    pub json: bool,
}

/// Parses six joint values (or a named pose).
pub fn parse_joints(flag: &str, s: &str) -> anyhow::Result<Vector6<f64>> {
    use crate::robot::{QN, QR, QZ};
    match s.trim() {
        "qz" => return Ok(Vector6::from(QZ)),
        "qr" => return Ok(Vector6::from(QR)),
        "qn" => return Ok(Vector6::from(QN)),
        _ => {}
    }
    let v: Vec<f64> = s
        .split(',')
        .enumerate()
        .map(|(i, x)| {
            let x = x.trim();
            x.parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .with_context(|| format!("--{flag}: value {} `{x}` is not a finite number", i + 1))
        })
        .collect::<anyhow::Result<_>>()?;
    anyhow::ensure!(
        v.len() == 6,
        "--{flag}: expected 6 comma-separated values, got {}",
        v.len()
    );
    Ok(Vector6::from_column_slice(&v))
}

/// Runs `vservo robot`.
pub fn run(args: Args) -> anyhow::Result<()> {
    let q = parse_joints("q", &args.q)?;
    let robot = if args.motors {
        Robot::puma560()
    } else {
        Robot::puma560().rigid_body()
    };
    match args.what {
        What::Fkine => {
            let t = fkine(&robot, &q);
            let p = t.translation.vector;
            let r = t.rotation.to_rotation_matrix().into_inner();
            let rows: Vec<[f64; 3]> = (0..3).map(|i| [r[(i, 0)], r[(i, 1)], r[(i, 2)]]).collect();
            if args.json {
                println!(
                    "{}",
                    serde_json::json!({ "position_m": [p.x, p.y, p.z], "rotation": rows })
                );
            } else {
                println!("position (m): {:.4} {:.4} {:.4}", p.x, p.y, p.z);
                for row in rows {
                    println!("  {:8.4} {:8.4} {:8.4}", row[0], row[1], row[2]);
                }
            }
        }
        What::Jacob0 => {
            let j = jacob0(&robot, &q);
            let rows: Vec<Vec<f64>> = (0..6)
                .map(|i| (0..6).map(|c| j[(i, c)]).collect())
                .collect();
            if args.json {
                println!("{}", serde_json::json!({ "jacob0": rows }));
            } else {
                for row in rows {
                    println!(
                        "{}",
                        row.iter()
                            .map(|x| format!("{x:9.4}"))
                            .collect::<Vec<_>>()
                            .join(" ")
                    );
                }
            }
        }
        What::Rne => {
            let qd = args
                .qd
                .as_deref()
                .map(|s| parse_joints("qd", s))
                .transpose()?
                .unwrap_or_else(Vector6::zeros);
            let qdd = args
                .qdd
                .as_deref()
                .map(|s| parse_joints("qdd", s))
                .transpose()?
                .unwrap_or_else(Vector6::zeros);
            let tau = rne(&robot, &q, &qd, &qdd);
            let v: Vec<f64> = tau.iter().copied().collect();
            if args.json {
                println!("{}", serde_json::json!({ "tau_nm": v }));
            } else {
                println!(
                    "tau (N m): {}",
                    v.iter()
                        .map(|x| format!("{x:.4}"))
                        .collect::<Vec<_>>()
                        .join(" ")
                );
            }
        }
    }
    Ok(())
}
