//! The direction of the modules inside this crate (docs/architecture.md, "Inside `host`").
//!
//! `bus`, `vision` and the model (`robot`, `control`) are crates of their own, so the compiler
//! holds their direction. The modules of this crate share one crate, so the compiler cannot:
//! this test reads every source file of a module and fails on any `crate::m` path to a module
//! `m` that its row below does not allow. The rows form a strict order, so an allowed edge can
//! never close a circle.

use std::collections::BTreeSet;
use std::path::Path;

/// Each module of the crate and what it may import, lowest layer first. A module may use the
/// library crates named in its row and any module in an earlier row that its row names.
const LAYERS: &[(&str, &[&str])] = &[
    ("render", &["robot", "vision"]),
    ("scenario", &["render", "robot", "control", "vision"]),
    ("config", &["bus", "control", "robot", "vision"]),
    ("camera", &["config", "render", "robot", "vision"]),
    (
        "servo",
        &[
            "bus", "camera", "config", "control", "render", "robot", "scenario", "vision",
        ],
    ),
    (
        "sim",
        &[
            "bus", "camera", "config", "control", "render", "robot", "scenario", "servo", "vision",
        ],
    ),
    (
        "station",
        &[
            "bus", "camera", "config", "control", "render", "robot", "scenario", "servo", "vision",
        ],
    ),
];

/// The top-level names a `crate::` path can start with: this crate's modules and the
/// re-exported library crates. `cli` may use everything and is not checked.
const NAMES: &[&str] = &[
    "bus", "camera", "cli", "config", "control", "render", "robot", "scenario", "servo", "sim",
    "station", "vision",
];

/// Source text without `//` comments (doc comments name modules in prose and links).
fn code_of(text: &str) -> String {
    text.lines()
        .map(|l| l.split("//").next().unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The top-level names every `crate::name` and `crate::{a, b::c, ..}` path in `code` starts with.
fn crate_paths(code: &str) -> BTreeSet<String> {
    let mut names = BTreeSet::new();
    let mut rest = code;
    while let Some(i) = rest.find("crate::") {
        rest = &rest[i + "crate::".len()..];
        if let Some(group) = rest.strip_prefix('{') {
            // the top level of a braced group: the names before `::`, `,` or `}` at depth 0
            let mut depth = 0usize;
            let mut item = String::new();
            let mut at_start = true;
            for c in group.chars() {
                match c {
                    '{' => depth += 1,
                    '}' if depth == 0 => break,
                    '}' => depth -= 1,
                    ',' if depth == 0 => at_start = true,
                    c if depth == 0 && at_start && (c.is_alphanumeric() || c == '_') => {
                        item.push(c)
                    }
                    _ if depth == 0 && at_start && !item.is_empty() => {
                        names.insert(std::mem::take(&mut item));
                        at_start = false;
                    }
                    _ => {}
                }
            }
            if !item.is_empty() {
                names.insert(item);
            }
        } else {
            let name: String = rest
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            names.insert(name);
        }
    }
    names
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            rust_files(&path, out);
        } else if path.extension().is_some_and(|x| x == "rs") {
            out.push(path);
        }
    }
}

#[test]
fn the_path_finder_reads_single_and_grouped_paths() {
    let code = "use crate::config::ArmConfig;\nuse crate::{camera::Frame, servo::{run, Tick}};\n\
                let x = crate::robot::Robot::puma560();";
    let found: Vec<String> = crate_paths(code).into_iter().collect();
    assert_eq!(found, ["camera", "config", "robot", "servo"]);
    assert!(crate_paths(&code_of("// see crate::sim::run\nfn f() {}")).is_empty());
}

#[test]
fn every_module_imports_only_what_its_layer_allows() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut wrong = Vec::new();
    for (i, (module, allowed)) in LAYERS.iter().enumerate() {
        // an allowed module of this crate must sit in an earlier row: the order has no circle
        for a in *allowed {
            if let Some(j) = LAYERS.iter().position(|(m, _)| m == a) {
                assert!(j < i, "{module} may use {a}, which is not below it");
            }
        }
        let mut files = Vec::new();
        let dir = src.join(module);
        if dir.is_dir() {
            rust_files(&dir, &mut files);
        } else {
            files.push(src.join(format!("{module}.rs")));
        }
        assert!(!files.is_empty(), "no sources for {module}");
        for f in files {
            let text =
                std::fs::read_to_string(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display()));
            for name in crate_paths(&code_of(&text)) {
                if name != *module
                    && NAMES.contains(&name.as_str())
                    && !allowed.contains(&name.as_str())
                {
                    wrong.push(format!(
                        "{} uses crate::{name}",
                        f.strip_prefix(&src).unwrap().display()
                    ));
                }
            }
        }
    }
    assert!(
        wrong.is_empty(),
        "imports against the layers:\n{}",
        wrong.join("\n")
    );
}
