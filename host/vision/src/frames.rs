//! Frame sequences on disk: which files make up a sequence, in which order.

use std::path::{Path, PathBuf};

use super::VisionError;

/// The frames named by `spec`: a directory (every `.png` / `.pgm` in it) or a glob pattern
/// (`frames/*.png`), in natural order (`f2.png` before `f10.png`). Fails if none match.
pub fn list_frames(spec: &str) -> Result<Vec<PathBuf>, VisionError> {
    let path = Path::new(spec);
    let err = |reason: String| VisionError::Image {
        path: path.to_path_buf(),
        reason,
    };
    let mut files: Vec<PathBuf> = if path.is_dir() {
        std::fs::read_dir(path)
            .map_err(|e| err(e.to_string()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.is_file()
                    && p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                        e.eq_ignore_ascii_case("png") || e.eq_ignore_ascii_case("pgm")
                    })
            })
            .collect()
    } else {
        glob::glob(spec)
            .map_err(|e| {
                err(format!(
                    "not a directory, and not a valid glob pattern: {e}"
                ))
            })?
            .filter_map(Result::ok)
            .filter(|p| p.is_file())
            .collect()
    };
    if files.is_empty() {
        return Err(err(if path.is_dir() {
            "directory holds no .png or .pgm frames".into()
        } else {
            "no frames match (give a directory or a glob such as 'frames/*.png')".into()
        }));
    }
    files.sort_by_key(|p| natural_key(&p.to_string_lossy()));
    Ok(files)
}

/// Sort key splitting a name into text and numbers, so numbers compare by value.
fn natural_key(s: &str) -> Vec<(String, u64)> {
    let mut key = Vec::new();
    let mut text = String::new();
    let mut chars = s.chars().peekable();
    while let Some(&c) = chars.peek() {
        if c.is_ascii_digit() {
            let mut n = 0u64;
            while let Some(&d) = chars.peek().filter(|d| d.is_ascii_digit()) {
                n = n
                    .saturating_mul(10)
                    .saturating_add(u64::from(d as u8 - b'0'));
                chars.next();
            }
            key.push((std::mem::take(&mut text), n));
        } else {
            text.push(c);
            chars.next();
        }
    }
    key.push((text, 0));
    key
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn directory_and_glob_in_natural_order() {
        let dir = tempfile::tempdir().unwrap();
        for name in ["f10.png", "f2.png", "f1.pgm", "notes.txt"] {
            std::fs::write(dir.path().join(name), b"x").unwrap();
        }
        let names = |v: Vec<PathBuf>| -> Vec<String> {
            v.iter()
                .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
                .collect()
        };
        let d = dir.path().to_str().unwrap();
        assert_eq!(
            names(list_frames(d).unwrap()),
            ["f1.pgm", "f2.png", "f10.png"]
        );
        assert_eq!(
            names(list_frames(&format!("{d}/*.png")).unwrap()),
            ["f2.png", "f10.png"]
        );
        let err = list_frames(&format!("{d}/*.jpg")).unwrap_err().to_string();
        assert!(err.contains("no frames match"), "{err}");
    }
}
