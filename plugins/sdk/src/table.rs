//! Compact per-row columns of a [`crate::Table`]: [`Origins`] (row provenance) and [`Series`]
//! (series labels). Both store a few bytes per row instead of a `String` per row, so a table
//! of ten million rows costs tens of megabytes, not a gigabyte.

use std::collections::HashMap;
use std::fmt;

/// The provenance of every row, e.g. `data/probe.csv:12` or `rec.mcap: dwell 1.0-2.0 s`.
///
/// Stored as a list of distinct *sources* (a file name, or a whole free-form text) and per row
/// a line number (4 bytes; 0 = no line, the origin is the source text alone), with the source
/// of each run of consecutive rows. [`Origins::get`] gives an [`Origin`] that displays as
/// `source:line` (or `source`); [`Origins::push`] splits a `text:line` back into its parts, so
/// every text round-trips exactly.
#[derive(Debug, Clone, Default)]
pub struct Origins {
    sources: Vec<String>,
    lookup: HashMap<String, u32>,
    /// `(first row, source)` of each run of rows with the same source, in row order.
    runs: Vec<(usize, u32)>,
    lines: Vec<u32>,
}

/// One row's provenance ([`Origins::get`]); `Display` gives `source:line` or `source`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Origin<'a> {
    /// The file (or the whole text when there is no line).
    pub source: &'a str,
    /// The line (1-based), if any.
    pub line: Option<u32>,
}

impl fmt::Display for Origin<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.line {
            Some(l) => write!(f, "{}:{l}", self.source),
            None => f.write_str(self.source),
        }
    }
}

impl Origins {
    /// No rows.
    pub fn new() -> Origins {
        Origins::default()
    }

    /// Number of rows.
    pub fn len(&self) -> usize {
        self.lines.len()
    }

    /// True without rows.
    pub fn is_empty(&self) -> bool {
        self.lines.is_empty()
    }

    fn source_id(&mut self, source: &str) -> u32 {
        if let Some(&(_, s)) = self.runs.last()
            && self.sources[s as usize] == source
        {
            return s;
        }
        if let Some(&s) = self.lookup.get(source) {
            return s;
        }
        let s = u32::try_from(self.sources.len()).expect("fewer than 2^32 distinct row sources");
        self.sources.push(source.to_string());
        self.lookup.insert(source.to_string(), s);
        s
    }

    fn push_parts(&mut self, source: &str, line: u32) {
        let s = self.source_id(source);
        if self.runs.last().is_none_or(|&(_, last)| last != s) {
            self.runs.push((self.lines.len(), s));
        }
        self.lines.push(line);
    }

    /// Append a row from `file` at `line` (1-based); shown as `file:line`.
    pub fn push_line(&mut self, file: &str, line: u64) {
        match u32::try_from(line) {
            Ok(l) if l > 0 => self.push_parts(file, l),
            _ => self.push_parts(&format!("{file}:{line}"), 0),
        }
    }

    /// Append a row's provenance text. A text ending in `:N` (a positive line number written
    /// without leading zeros) is stored as the source before it and the line.
    pub fn push(&mut self, text: &str) {
        if let Some((source, digits)) = text.rsplit_once(':')
            && !digits.is_empty()
            && !digits.starts_with('0')
            && digits.bytes().all(|b| b.is_ascii_digit())
            && let Ok(l) = digits.parse::<u32>()
        {
            self.push_parts(source, l);
        } else {
            self.push_parts(text, 0);
        }
    }

    /// Append the provenance of row `row` of `other` (nothing past its end).
    pub fn push_from(&mut self, other: &Origins, row: usize) {
        if let Some(o) = other.get(row) {
            self.push_parts(o.source, o.line.unwrap_or(0));
        }
    }

    /// Append every row of `other`.
    pub fn append(&mut self, other: &Origins) {
        for (k, &(start, s)) in other.runs.iter().enumerate() {
            let end = other.runs.get(k + 1).map_or(other.lines.len(), |r| r.0);
            let id = self.source_id(&other.sources[s as usize]);
            if self.runs.last().is_none_or(|&(_, last)| last != id) {
                self.runs.push((self.lines.len(), id));
            }
            self.lines.extend_from_slice(&other.lines[start..end]);
        }
    }

    /// Row `i`'s provenance, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<Origin<'_>> {
        let line = *self.lines.get(i)?;
        // the run holding row i: the last run starting at or before it
        let k = self.runs.partition_point(|&(start, _)| start <= i);
        let s = self.runs[k.checked_sub(1)?].1;
        Some(Origin {
            source: &self.sources[s as usize],
            line: (line > 0).then_some(line),
        })
    }

    /// The first row's provenance.
    pub fn first(&self) -> Option<Origin<'_>> {
        self.get(0)
    }

    /// Every row's provenance, in order (linear in the rows).
    pub fn iter(&self) -> impl ExactSizeIterator<Item = Origin<'_>> + '_ {
        let mut k = 0;
        (0..self.lines.len()).map(move |i| {
            while k + 1 < self.runs.len() && self.runs[k + 1].0 <= i {
                k += 1;
            }
            let line = self.lines[i];
            Origin {
                source: &self.sources[self.runs[k].1 as usize],
                line: (line > 0).then_some(line),
            }
        })
    }

    /// Every row's provenance as text.
    pub fn to_strings(&self) -> Vec<String> {
        self.iter().map(|o| o.to_string()).collect()
    }
}

/// Two sets of origins are equal when every row's provenance is.
impl PartialEq for Origins {
    fn eq(&self, other: &Origins) -> bool {
        self.len() == other.len() && self.iter().zip(other.iter()).all(|(a, b)| a == b)
    }
}

impl<S: AsRef<str>> FromIterator<S> for Origins {
    fn from_iter<I: IntoIterator<Item = S>>(iter: I) -> Origins {
        let mut o = Origins::new();
        for s in iter {
            o.push(s.as_ref());
        }
        o
    }
}

/// The series label of every row: the distinct labels in order of first appearance and per
/// row the index of its label (4 bytes per row).
#[derive(Debug, Clone, Default)]
pub struct Series {
    labels: Vec<String>,
    lookup: HashMap<String, u32>,
    index: Vec<u32>,
}

impl Series {
    /// No rows.
    pub fn new() -> Series {
        Series::default()
    }

    /// Number of rows (0 when the data has no series labels).
    pub fn len(&self) -> usize {
        self.index.len()
    }

    /// True without rows.
    pub fn is_empty(&self) -> bool {
        self.index.is_empty()
    }

    /// Append a row labelled `label`.
    pub fn push(&mut self, label: &str) {
        let id = match self.index.last() {
            Some(&last) if self.labels[last as usize] == label => last,
            _ => match self.lookup.get(label) {
                Some(&id) => id,
                None => {
                    let id = u32::try_from(self.labels.len())
                        .expect("fewer than 2^32 distinct series labels");
                    self.labels.push(label.to_string());
                    self.lookup.insert(label.to_string(), id);
                    id
                }
            },
        };
        self.index.push(id);
    }

    /// Append `n` rows labelled `label`.
    pub fn push_n(&mut self, label: &str, n: usize) {
        if n == 0 {
            return;
        }
        self.push(label);
        let id = self.index[self.index.len() - 1];
        self.index.extend(std::iter::repeat_n(id, n - 1));
    }

    /// Append every row of `other`.
    pub fn append(&mut self, other: &Series) {
        for (a, b) in other.runs() {
            self.push_n(&other.labels[other.index[a] as usize], b - a);
        }
    }

    /// The row ranges of equal consecutive labels.
    fn runs(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        let mut start = 0;
        std::iter::from_fn(move || {
            if start >= self.index.len() {
                return None;
            }
            let id = self.index[start];
            let len = self.index[start..].iter().take_while(|&&x| x == id).count();
            let r = (start, start + len);
            start += len;
            Some(r)
        })
    }

    /// Row `i`'s label, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<&str> {
        self.index
            .get(i)
            .map(|&id| self.labels[id as usize].as_str())
    }

    /// Every row's label, in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &str> + '_ {
        self.index
            .iter()
            .map(|&id| self.labels[id as usize].as_str())
    }

    /// The distinct labels in order of first appearance.
    pub fn labels(&self) -> &[String] {
        &self.labels
    }

    /// Per row, the index of its label in [`Series::labels`].
    pub fn label_indices(&self) -> &[u32] {
        &self.index
    }
}

/// Two series columns are equal when every row's label is.
impl PartialEq for Series {
    fn eq(&self, other: &Series) -> bool {
        self.len() == other.len() && self.iter().eq(other.iter())
    }
}

/// Equal to a list of per-row labels.
impl<S: AsRef<str>> PartialEq<Vec<S>> for Series {
    fn eq(&self, other: &Vec<S>) -> bool {
        self.len() == other.len() && self.iter().zip(other).all(|(a, b)| a == b.as_ref())
    }
}

impl<S: AsRef<str>> FromIterator<S> for Series {
    fn from_iter<I: IntoIterator<Item = S>>(iter: I) -> Series {
        let mut s = Series::new();
        for l in iter {
            s.push(l.as_ref());
        }
        s
    }
}

impl<S: AsRef<str>> Extend<S> for Series {
    fn extend<I: IntoIterator<Item = S>>(&mut self, iter: I) {
        for l in iter {
            self.push(l.as_ref());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn origins_round_trip_every_text() {
        let texts = [
            "a.csv:3",
            "a.csv:4",
            "b.csv:1",
            "a.csv:9",
            "rec.mcap: dwell 1.000-2.000 s (5 samples)",
            "x:007",
            "x:0",
            "x:",
            "series 3",
            "c:d:12",
            "big:99999999999",
        ];
        let o: Origins = texts.iter().collect();
        assert_eq!(o.len(), texts.len());
        assert_eq!(o.to_strings(), texts);
        for (i, t) in texts.iter().enumerate() {
            assert_eq!(o.get(i).unwrap().to_string(), *t);
        }
        assert_eq!(o.get(texts.len()), None);
        assert_eq!(o.get(3).unwrap().line, Some(9));
        assert_eq!(o.get(9).unwrap().source, "c:d");
        // append and push_from keep every row
        let mut p = Origins::new();
        p.push_line("z.csv", 2);
        p.append(&o);
        p.push_from(&o, 1);
        p.push_line("z.csv", u64::MAX);
        let mut want = vec!["z.csv:2".to_string()];
        want.extend(texts.iter().map(|s| s.to_string()));
        want.push("a.csv:4".into());
        want.push(format!("z.csv:{}", u64::MAX));
        assert_eq!(p.to_strings(), want);
        // sources are shared: 3 + 1 rows of one file are one source
        let mut q = Origins::new();
        for l in 1..=1000 {
            q.push_line("one.csv", l);
        }
        assert_eq!((q.sources.len(), q.runs.len()), (1, 1));
        assert_eq!(q, (1..=1000).map(|l| format!("one.csv:{l}")).collect());
    }

    #[test]
    fn series_labels_and_rows() {
        let rows = ["b", "a", "b", "b", "", "a"];
        let s: Series = rows.iter().collect();
        assert_eq!(s, rows.to_vec());
        assert_eq!(s.labels(), ["b", "a", ""]);
        assert_eq!(s.label_indices(), [0, 1, 0, 0, 2, 1]);
        assert_eq!(s.get(4), Some(""));
        assert_eq!(s.get(6), None);
        let mut t = Series::new();
        t.push_n("a", 2);
        t.append(&s);
        t.extend(["c"]);
        let mut want = vec!["a", "a"];
        want.extend(rows);
        want.push("c");
        assert_eq!(t, want);
        assert_eq!(t.labels(), ["a", "b", "", "c"]);
    }
}
