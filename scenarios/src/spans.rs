//! Where each field of a scenario file is: field paths to byte spans and back.
//!
//! The file is parsed once into `toml`'s spanned document tree; this index flattens it into
//! `(path, key span, value span)` entries with paths written the way error messages name fields
//! (`flight.tremor_amplitude_mm`, `artifacts[2].region`, `flight.route[3]`). Serde errors carry a
//! span and need the path; validation errors carry a path and need the span.

use std::ops::Range;

use toml::Spanned;
use toml::de::{DeTable, DeValue};

/// One field of the file.
#[derive(Clone, Debug)]
struct Entry {
    /// Dotted field path.
    path: String,
    /// The key (for array elements: the element itself).
    key: Range<usize>,
    /// The value (for `[table]` and `[[array]]` headers: the header).
    value: Range<usize>,
}

/// Every field of one parsed file, in document order of discovery.
#[derive(Clone, Debug, Default)]
pub(crate) struct SpanIndex {
    entries: Vec<Entry>,
}

/// Which span of a field an error should point at.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Part {
    /// The key (unknown keys, conflicts).
    Key,
    /// The value (wrong types, out-of-range values).
    Value,
}

/// `a.b` or `a[3]` from a parent path and a key or index.
fn join(parent: &str, key: &str) -> String {
    if parent.is_empty() {
        key.to_owned()
    } else {
        format!("{parent}.{key}")
    }
}

/// The path one level up: `a.b[2].c` → `a.b[2]` → `a.b` → `a` → `` (empty) → `None`.
pub(crate) fn parent_path(path: &str) -> Option<&str> {
    if path.is_empty() {
        return None;
    }
    match path.rfind(['.', '[']) {
        Some(cut) => Some(&path[..cut]),
        None => Some(""),
    }
}

impl SpanIndex {
    /// Indexes a parsed document.
    pub(crate) fn new(root: &Spanned<DeTable<'_>>) -> Self {
        let mut index = SpanIndex::default();
        index.add_table("", root.get_ref());
        index
    }

    fn add_table(&mut self, prefix: &str, table: &DeTable<'_>) {
        for (key, value) in table.iter() {
            let path = join(prefix, key.get_ref());
            self.add_value(path, key.span(), value);
        }
    }

    fn add_value(&mut self, path: String, key: Range<usize>, value: &Spanned<DeValue<'_>>) {
        self.entries.push(Entry {
            path: path.clone(),
            key,
            value: value.span(),
        });
        match value.get_ref() {
            DeValue::Table(table) => self.add_table(&path, table),
            DeValue::Array(items) => {
                for (i, item) in items.iter().enumerate() {
                    self.add_value(format!("{path}[{i}]"), item.span(), item);
                }
            }
            _ => {}
        }
    }

    /// The span of `path`'s key or value; a field that is not in the file (a default) falls
    /// back to its nearest ancestor that is, and the top level to the start of the file.
    pub(crate) fn span_of(&self, path: &str, part: Part) -> Range<usize> {
        let mut at = Some(path);
        while let Some(p) = at {
            if let Some(e) = self.entries.iter().find(|e| e.path == p) {
                // An ancestor stands in for a missing field: point at its key (the header).
                let exact = p == path;
                return match (part, exact) {
                    (Part::Value, true) => e.value.clone(),
                    _ => e.key.clone(),
                };
            }
            at = parent_path(p);
        }
        0..0
    }

    /// Whether `path` is written in the file.
    #[cfg(test)]
    pub(crate) fn contains(&self, path: &str) -> bool {
        self.entries.iter().any(|e| e.path == path)
    }

    /// The field a serde error's span belongs to: the entry whose key or value span is exactly
    /// that span (the deepest, since an array of tables shares its first element's header
    /// span), else the smallest entry containing the span's start; `""` for the top level.
    pub(crate) fn path_at(&self, span: &Range<usize>) -> String {
        let exact = self
            .entries
            .iter()
            .filter(|e| e.key == *span || e.value == *span)
            .max_by_key(|e| e.path.len());
        if let Some(e) = exact {
            return e.path.clone();
        }
        self.path_containing(span.start)
    }

    /// The table a "missing field" error's span belongs to: the entry whose value span is
    /// exactly that span (the deepest), else the top level.
    pub(crate) fn table_at(&self, span: &Range<usize>) -> String {
        self.entries
            .iter()
            .filter(|e| e.value == *span && !span.is_empty())
            .max_by_key(|e| e.path.len())
            .map(|e| e.path.clone())
            .unwrap_or_default()
    }

    /// The smallest entry whose key or value contains byte `pos`; failing that, the last entry
    /// that starts before it (a syntax error just after a field); `""` when there is none.
    pub(crate) fn path_containing(&self, pos: usize) -> String {
        let inside = |r: &Range<usize>| r.start <= pos && pos < r.end;
        let containing = self
            .entries
            .iter()
            .flat_map(|e| [(e, &e.key), (e, &e.value)])
            .filter(|(_, r)| inside(r))
            .min_by_key(|(e, r)| (r.end - r.start, usize::MAX - e.path.len()));
        if let Some((e, _)) = containing {
            return e.path.clone();
        }
        self.entries
            .iter()
            .filter(|e| e.key.start <= pos)
            .max_by_key(|e| e.key.start)
            .map(|e| e.path.clone())
            .unwrap_or_default()
    }
}

/// 1-based line and column (in characters) of byte offset `pos` in `text`; offsets past the end
/// or inside a character are clamped.
pub(crate) fn line_column(text: &str, pos: usize) -> (usize, usize) {
    let mut pos = pos.min(text.len());
    while !text.is_char_boundary(pos) {
        pos -= 1;
    }
    let before = &text[..pos];
    let line = before.matches('\n').count() + 1;
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let column = before[line_start..].chars().count() + 1;
    (line, column)
}

#[cfg(test)]
mod tests {
    use super::*;

    const TEXT: &str = "schema = 1\n\n[flight]\nkind = \"route\"\nroute = [\"Trachea\", \"RMB\"]\n\
                        breathing = { amplitude_mm = 2.0 }\n\n[[artifacts]]\nkind = \"noise\"\n\n\
                        [[artifacts]]\nkind = \"mucus\"\n";

    fn index() -> SpanIndex {
        let doc = DeTable::parse(TEXT).expect("valid TOML");
        SpanIndex::new(&doc)
    }

    fn at(span: Range<usize>) -> (usize, usize) {
        line_column(TEXT, span.start)
    }

    #[test]
    fn paths_map_to_lines_and_columns() {
        let index = index();
        assert_eq!(at(index.span_of("schema", Part::Key)), (1, 1));
        assert_eq!(at(index.span_of("schema", Part::Value)), (1, 10));
        assert_eq!(at(index.span_of("flight.route[1]", Part::Value)), (5, 21));
        assert_eq!(
            at(index.span_of("flight.breathing.amplitude_mm", Part::Value)),
            (6, 30)
        );
        assert_eq!(at(index.span_of("artifacts[1].kind", Part::Value)), (12, 8));
        // A default field points at its section's header; an unknown section at the start.
        assert_eq!(
            at(index.span_of("flight.tremor_amplitude_mm", Part::Value)),
            (3, 2)
        );
        assert_eq!(at(index.span_of("render.width", Part::Value)), (1, 1));
        assert!(index.contains("artifacts[0]"));
        assert!(!index.contains("artifacts[2]"));
    }

    #[test]
    fn spans_map_back_to_paths() {
        let index = index();
        for path in [
            "flight.kind",
            "flight.route[0]",
            "artifacts[1].kind",
            "artifacts[0]",
        ] {
            assert_eq!(index.path_at(&index.span_of(path, Part::Value)), path);
            assert_eq!(index.path_at(&index.span_of(path, Part::Key)), path);
        }
        let header = index.span_of("artifacts[1]", Part::Value);
        assert_eq!(index.table_at(&header), "artifacts[1]");
        assert_eq!(index.table_at(&(0..0)), "");
        // Inside the route array but between elements: the array itself.
        let route = index.span_of("flight.route", Part::Value);
        assert_eq!(index.path_containing(route.start), "flight.route");
    }

    #[test]
    fn parents_and_positions() {
        assert_eq!(parent_path("a.b[2].c"), Some("a.b[2]"));
        assert_eq!(parent_path("a.b[2]"), Some("a.b"));
        assert_eq!(parent_path("a"), Some(""));
        assert_eq!(parent_path(""), None);
        assert_eq!(line_column("ab\ncé\nx", 7), (3, 1));
        assert_eq!(line_column("ab\ncé\nx", 5), (2, 2));
        assert_eq!(line_column("ab", 99), (1, 3));
    }
}
