//! Building the PIC images and the gpsim bridge once per test process, and checking the tools.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use super::*;

/// What the harness needs, built once per test process.
#[derive(Debug, Clone)]
pub struct Artifacts {
    /// `legacy-pic-asm/build/`.
    pub build_dir: PathBuf,
    /// The bridge module, `libgpsim-bridge.so`.
    pub bridge: PathBuf,
}

impl Artifacts {
    /// The firmware image (`.cod`, which gpsim loads with symbols) for `link`.
    pub fn firmware(&self, link: u8) -> PathBuf {
        self.build_dir.join(format!("joint-link{link}.cod"))
    }
}

/// The tools the harness needs, with the apt package that provides each.
const TOOLS: &[(&str, &[&str], &str)] = &[
    ("gpasm", &["-v"], "gputils"),
    ("gpsim", &["--version"], "gpsim"),
    ("g++", &["--version"], "g++"),
    ("make", &["--version"], "make"),
    ("pkg-config", &["--version"], "pkg-config"),
];

pub(super) const INSTALL_HINT: &str =
    "the gpsim tests need the apt packages gputils gpsim gpsim-dev \
    libglib2.0-dev g++ make pkg-config (scripts/test.sh installs them)";

/// The legacy-pic-asm directory of this repository.
pub fn legacy_pic_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("legacy-pic-asm")
}

/// The six images and the bridge: prebuilt in `$LEGACY_PIC_BUILD_DIR` when that is set (as
/// `eval "$(legacy-pic-asm/build.sh --print-env)"` does), otherwise built here: the tools
/// are checked and `make hex bridge` runs in legacy-pic-asm/ (incremental: a no-op when up
/// to date). Done once per process; every later call returns the first outcome.
pub fn ensure_built() -> Result<Artifacts> {
    static BUILT: OnceLock<std::result::Result<Artifacts, String>> = OnceLock::new();
    BUILT
        .get_or_init(|| build().map_err(|e| e.0))
        .clone()
        .map_err(GpsimError)
}

fn build() -> Result<Artifacts> {
    if let Some(dir) = std::env::var_os("LEGACY_PIC_BUILD_DIR") {
        let build_dir = PathBuf::from(dir);
        let artifacts = Artifacts {
            bridge: build_dir.join("libgpsim-bridge.so"),
            build_dir,
        };
        return check_artifacts(artifacts, "LEGACY_PIC_BUILD_DIR is set but");
    }
    for (tool, args, package) in TOOLS {
        match Command::new(tool).args(*args).output() {
            Ok(_) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return err(format!(
                    "`{tool}` not found (apt package {package}): {INSTALL_HINT}"
                ))
            }
            Err(e) => return err(format!("cannot run `{tool}`: {e}")),
        }
    }
    if !Path::new("/usr/include/gpsim/modules.h").exists() {
        return err(format!(
            "gpsim headers missing (/usr/include/gpsim/modules.h, apt package gpsim-dev): \
             {INSTALL_HINT}"
        ));
    }
    let dir = legacy_pic_dir();
    let out = Command::new("make")
        .arg("-C")
        .arg(&dir)
        .args(["hex", "bridge"])
        .output()
        .map_err(|e| GpsimError(format!("cannot run make in {}: {e}", dir.display())))?;
    if !out.status.success() {
        return err(format!(
            "building the legacy firmware and gpsim bridge failed (make -C {} hex bridge):\n{}{}",
            dir.display(),
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let build_dir = dir.join("build");
    let artifacts = Artifacts {
        bridge: build_dir.join("libgpsim-bridge.so"),
        build_dir,
    };
    check_artifacts(artifacts, "make succeeded but")
}

fn check_artifacts(artifacts: Artifacts, context: &str) -> Result<Artifacts> {
    let mut files: Vec<PathBuf> = (1..=6).map(|l| artifacts.firmware(l)).collect();
    files.push(artifacts.bridge.clone());
    for f in files {
        if !f.exists() {
            return err(format!(
                "{context} {} is missing (legacy-pic-asm/build.sh builds it)",
                f.display()
            ));
        }
    }
    Ok(artifacts)
}
