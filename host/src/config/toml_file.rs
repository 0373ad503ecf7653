//! Reading a TOML configuration file so that every error names the file, the key and the line.
//!
//! Two kinds of error need locating: those `toml` finds while deserializing (wrong type,
//! unknown key, missing key), which carry a byte span but no public key path, and the semantic
//! checks done afterwards (a value out of range), which know the key path but no position. Both
//! are resolved against the document's spanned tree ([`toml::de::DeTable`]): the key path of
//! the deepest entry covering a span, or the span of a given key path.

use std::ops::Range;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use toml::de::{DeTable, DeValue};
use toml::Spanned;

/// Why a configuration file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read or written.
    #[error("{}: {reason}", file.display())]
    Io {
        /// The file.
        file: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A key is malformed, missing, unknown or out of range (or the TOML syntax is broken at
    /// that place).
    #[error("{}:{line}:{column}: `{key}`: {message}", file.display())]
    Key {
        /// The file.
        file: PathBuf,
        /// Line (from 1).
        line: usize,
        /// Column (from 1).
        column: usize,
        /// Dotted key path, e.g. `joint[2].gear_ratio` (joint numbers from 0 as in TOML
        /// arrays); `(document)` when the error is not inside any key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// A line of a line-oriented file (the joint path) is wrong.
    #[error("{}:{line}: {message}", file.display())]
    Line {
        /// The file.
        file: PathBuf,
        /// Line (from 1).
        line: usize,
        /// What is wrong.
        message: String,
    },
}

impl ConfigError {
    /// The line the error points at (None for I/O errors).
    pub fn line(&self) -> Option<usize> {
        match self {
            ConfigError::Io { .. } => None,
            ConfigError::Key { line, .. } | ConfigError::Line { line, .. } => Some(*line),
        }
    }

    pub(crate) fn io(file: &Path, e: impl std::fmt::Display) -> ConfigError {
        ConfigError::Io {
            file: file.to_path_buf(),
            reason: e.to_string(),
        }
    }
}

/// Reads a file to a string; the error names the file.
pub(crate) fn read(file: &Path) -> Result<String, ConfigError> {
    std::fs::read_to_string(file).map_err(|e| ConfigError::io(file, e))
}

/// A TOML document being read from `file`.
pub(crate) struct TomlDoc<'a> {
    file: &'a Path,
    text: &'a str,
    tree: Option<Spanned<DeTable<'a>>>,
}

impl<'a> TomlDoc<'a> {
    /// Wraps `text` read from `file`.
    pub(crate) fn new(file: &'a Path, text: &'a str) -> Self {
        TomlDoc {
            file,
            text,
            // Recoverable, so that a syntax error still has the keys around it located.
            tree: Some(DeTable::parse_recoverable(text).0),
        }
    }

    /// Deserializes the document; errors are located (line, column and key path).
    pub(crate) fn parse<T: DeserializeOwned>(&self) -> Result<T, ConfigError> {
        toml::from_str(self.text).map_err(|e| {
            let span = e.span().unwrap_or(0..0);
            let mut key = self.path_at(&span);
            // A missing key is reported at the table it is missing from: name the key itself.
            if let Some(field) = backticked_after(e.message(), "missing field ") {
                key = if key.is_empty() {
                    field.to_string()
                } else {
                    format!("{key}.{field}")
                };
            }
            self.error_at(span.start, key, e.message().trim().to_string())
        })
    }

    /// An error about the key at dotted `path` (`camera.fx`, `joint[1].sign`), located at its
    /// value (or at the nearest enclosing table that exists, e.g. for a key left out).
    pub(crate) fn key_error(&self, path: &str, message: impl Into<String>) -> ConfigError {
        let start = self.span_of(path).map_or(0, |s| s.start);
        self.error_at(start, path.to_string(), message.into())
    }

    fn error_at(&self, offset: usize, key: String, message: String) -> ConfigError {
        let (line, column) = line_col(self.text, offset);
        ConfigError::Key {
            file: self.file.to_path_buf(),
            line,
            column,
            key: if key.is_empty() {
                "(document)".into()
            } else {
                key
            },
            message,
        }
    }

    /// Key path of the deepest entry whose key or value covers `span`.
    fn path_at(&self, span: &Range<usize>) -> String {
        let Some(tree) = &self.tree else {
            return String::new();
        };
        if let Some(path) = find_in_table(tree.get_ref(), span) {
            return path;
        }
        // Not inside any entry (a syntax error next to a key): the last key before it on the
        // same line.
        let mut keys = Vec::new();
        collect_keys(tree.get_ref(), "", &mut keys);
        let line = line_col(self.text, span.start).0;
        keys.into_iter()
            .filter(|(_, at)| *at <= span.start && line_col(self.text, *at).0 == line)
            .max_by_key(|(_, at)| *at)
            .map(|(path, _)| path)
            .unwrap_or_default()
    }

    /// Span of the value at `path`, or of the deepest part of it that exists.
    fn span_of(&self, path: &str) -> Option<Range<usize>> {
        let tree = self.tree.as_ref()?;
        let mut found = None;
        let mut table = tree.get_ref();
        let mut segments = path.split('.').peekable();
        while let Some(seg) = segments.next() {
            let (name, index) = match seg.split_once('[') {
                Some((n, i)) => (n, i.trim_end_matches(']').parse::<usize>().ok()),
                None => (seg, None),
            };
            let Some((_, mut value)) = table.iter().find(|(k, _)| k.get_ref().as_ref() == name)
            else {
                return found;
            };
            found = Some(value.span());
            if let (Some(i), DeValue::Array(items)) = (index, value.get_ref()) {
                let Some(item) = items.get(i) else {
                    return found;
                };
                value = item;
                found = Some(value.span());
            }
            match value.get_ref() {
                DeValue::Table(t) => table = t,
                _ if segments.peek().is_some() => return found,
                _ => {}
            }
        }
        found
    }
}

fn contains(outer: &Range<usize>, inner: &Range<usize>) -> bool {
    outer.start <= inner.start && inner.end <= outer.end.max(outer.start + 1)
}

// Spans of tables opened by a header cover only the header, so every entry is searched
// rather than only those whose span contains the error's.
fn find_in_table(table: &DeTable<'_>, span: &Range<usize>) -> Option<String> {
    for (key, value) in table.iter() {
        let name = key.get_ref().as_ref();
        if let Some(sub) = find_in_value(value, span) {
            return Some(format!("{name}{sub}"));
        }
        if contains(&key.span(), span) || contains(&value.span(), span) {
            return Some(name.to_string());
        }
    }
    None
}

/// The path suffix (`.key`, `[i]`, `[i].key`) below `value` that covers `span`.
fn find_in_value(value: &Spanned<DeValue<'_>>, span: &Range<usize>) -> Option<String> {
    match value.get_ref() {
        DeValue::Table(t) => find_in_table(t, span).map(|p| format!(".{p}")),
        DeValue::Array(items) => items.iter().enumerate().find_map(|(i, item)| {
            find_in_value(item, span)
                .map(|sub| format!("[{i}]{sub}"))
                .or_else(|| contains(&item.span(), span).then(|| format!("[{i}]")))
        }),
        _ => None,
    }
}

/// Every key path below `table` with the offset of its key.
fn collect_keys(table: &DeTable<'_>, prefix: &str, out: &mut Vec<(String, usize)>) {
    for (key, value) in table.iter() {
        let path = format!("{prefix}{}", key.get_ref());
        out.push((path.clone(), key.span().start));
        match value.get_ref() {
            DeValue::Table(t) => collect_keys(t, &format!("{path}."), out),
            DeValue::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    if let DeValue::Table(t) = item.get_ref() {
                        collect_keys(t, &format!("{path}[{i}]."), out);
                    }
                }
            }
            _ => {}
        }
    }
}

/// The text between the backticks following `prefix` in `message`.
fn backticked_after<'m>(message: &'m str, prefix: &str) -> Option<&'m str> {
    let rest = &message[message.find(prefix)? + prefix.len()..];
    let rest = rest.strip_prefix('`')?;
    Some(&rest[..rest.find('`')?])
}

/// Line and column (both from 1, column in characters) of byte `offset` in `text`.
pub(crate) fn line_col(text: &str, offset: usize) -> (usize, usize) {
    let offset = offset.min(text.len());
    let before = &text[..text.floor_char_boundary(offset)];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    (line, before[line_start..].chars().count() + 1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn line_and_column_from_one() {
        let text = "a = 1\nbb = 2\n";
        assert_eq!(line_col(text, 0), (1, 1));
        assert_eq!(line_col(text, 6), (2, 1));
        assert_eq!(line_col(text, 11), (2, 6));
        assert_eq!(line_col(text, 999), (3, 1));
    }

    #[test]
    fn key_paths_of_spans_and_spans_of_key_paths() {
        let text =
            "[bus]\nport = 'x'\n\n[[joint]]\nname = 'a'\n\n[[joint]]\nname = 'b'\nsign = 3\n";
        let file = Path::new("t.toml");
        let doc = TomlDoc::new(file, text);
        let sign = text.find("3\n").unwrap();
        assert_eq!(doc.path_at(&(sign..sign + 1)), "joint[1].sign");
        let e = doc.key_error("joint[1].sign", "must be +1 or -1");
        assert_eq!(e.line(), Some(9));
        assert!(
            e.to_string().starts_with("t.toml:9:8: `joint[1].sign`"),
            "{e}"
        );
        // A syntax error inside a table still names the key.
        let broken = text.replace("sign = 3", "sign = = 3");
        let e = TomlDoc::new(file, &broken)
            .parse::<toml::Table>()
            .unwrap_err()
            .to_string();
        assert!(
            e.starts_with("t.toml:9:") && e.contains("`joint[1].sign`"),
            "{e}"
        );
        // A key that is not there: located at its table.
        assert_eq!(doc.key_error("bus.baud", "missing").line(), Some(1));
    }
}
