//! Hostile-input helpers shared by every loader: bounded, quoted values in messages
//! ([`shorten`]), "did you mean" suggestions for unknown keys ([`suggest`],
//! [`improve_message`]), strict YAML reading ([`from_yaml_str`]: no tags, no strings where
//! numbers are expected, a size bound) and plausibility bounds of physical values.

use serde::de::DeserializeOwned;

/// Longest value echoed in a message (characters); longer ones are cut with `...`.
pub const MAX_ECHO: usize = 80;

/// Largest URDF text accepted (bytes): far above any real robot description (meshes are
/// separate files), small enough to parse in well under a second.
pub const MAX_URDF_BYTES: usize = 64 << 20;

/// Largest YAML file read (config, DH table, sim spec): 16 MiB.
pub const MAX_YAML_BYTES: u64 = 16 << 20;

/// Largest plausible length in a robot model (an origin, a DH `d`/`a`, a TCP): 1 km.
pub const MAX_LENGTH_M: f64 = 1e3;

/// Largest plausible angle in a robot model (rad): anything beyond is a unit mistake or junk.
pub const MAX_ANGLE_RAD: f64 = 1e3;

/// `s` cut to [`MAX_ECHO`] characters (on a character boundary) followed by `...` and the
/// total length when it is longer; control characters are shown escaped.
pub fn shorten(s: &str) -> String {
    let n = s.chars().count();
    let mut out: String = s
        .chars()
        .take(MAX_ECHO)
        .flat_map(|c| {
            if c.is_control() {
                c.escape_default().collect::<Vec<_>>()
            } else {
                vec![c]
            }
        })
        .collect();
    if n > MAX_ECHO {
        out.push_str(&format!("... ({n} characters)"));
    }
    out
}

/// A list of names for a message: at most `max` of them, then `... (N in all)`.
pub fn short_list<S: AsRef<str>>(items: &[S], max: usize) -> String {
    let mut s: Vec<String> = items
        .iter()
        .take(max)
        .map(|x| shorten(x.as_ref()))
        .collect();
    if items.len() > max {
        s.push(format!("... ({} in all)", items.len()));
    }
    s.join(", ")
}

/// The known key closest to `unknown` if it is plausibly a typo of it.
pub fn suggest<'a>(unknown: &str, known: &[&'a str]) -> Option<&'a str> {
    let u = unknown.to_ascii_lowercase();
    let mut best: Option<(&str, usize)> = None;
    for k in known {
        let d = strsim::damerau_levenshtein(&u, &k.to_ascii_lowercase());
        if best.is_none_or(|(_, b)| d < b) {
            best = Some((k, d));
        }
    }
    let (k, d) = best?;
    let limit = (k.chars().count().max(unknown.chars().count()) / 3).max(1) + 1;
    (d <= limit && d < k.chars().count().max(2)).then_some(k)
}

/// ` (did you mean `x`?)` or nothing.
pub fn did_you_mean(unknown: &str, known: &[&str]) -> String {
    match suggest(unknown, known) {
        Some(k) => format!(" (did you mean `{k}`?)"),
        None => String::new(),
    }
}

/// A serde message made more helpful: an `unknown field `x`, expected ...` gets the nearest
/// known field as a suggestion; very long quoted values are shortened.
pub fn improve_message(msg: &str) -> String {
    let mut out = shorten_quoted(msg);
    for marker in ["unknown field `", "unknown variant `"] {
        let Some(at) = msg.find(marker) else {
            continue;
        };
        let rest = &msg[at + marker.len()..];
        let Some(end) = rest.find('`') else { continue };
        let unknown = &rest[..end];
        let Some(exp) = rest.find("expected") else {
            continue;
        };
        // Candidates are the backticked words after "expected".
        let tail = &rest[exp..];
        let tail = tail.split(" at line ").next().unwrap_or(tail);
        let known: Vec<&str> = tail.split('`').skip(1).step_by(2).collect();
        if let Some(k) = suggest(unknown, &known) {
            out.push_str(&format!(" (did you mean `{k}`?)"));
        }
        break;
    }
    out
}

/// Longest word (run without whitespace or quotes) [`bound_message`] leaves whole: longer
/// than any path or name a person would write.
pub const MAX_WORD: usize = 256;

/// A message safe to print: every word (run without whitespace or quotes) longer than
/// [`MAX_WORD`] characters is cut to [`MAX_ECHO`] with `...` (a 10 MB series label or value
/// echoed from a file), and the whole message to 64 KiB.
pub fn bound_message(msg: &str) -> String {
    let mut out = shorten_words(msg, MAX_WORD);
    if out.len() > 64 * 1024 {
        let mut cut = 64 * 1024;
        while !out.is_char_boundary(cut) {
            cut -= 1;
        }
        out.truncate(cut);
        out.push_str("... (message cut)");
    }
    out
}

/// Shorten every word of more than [`MAX_ECHO`] characters.
fn shorten_quoted(msg: &str) -> String {
    shorten_words(msg, MAX_ECHO)
}

fn shorten_words(msg: &str, max_word: usize) -> String {
    if msg.len() <= max_word {
        return msg.to_string();
    }
    // Cut every long run without whitespace or quotes: values, not prose.
    let mut out = String::with_capacity(4 * MAX_ECHO);
    let mut word = String::new();
    let flush = |word: &mut String, out: &mut String| {
        if word.chars().count() > max_word {
            out.push_str(&shorten(word));
        } else {
            out.push_str(word);
        }
        word.clear();
    };
    for c in msg.chars() {
        if c.is_whitespace() || c == '`' || c == '"' || c == '\'' {
            flush(&mut word, &mut out);
            out.push(c);
        } else {
            word.push(c);
        }
    }
    flush(&mut word, &mut out);
    out
}

/// Refuse, before opening it, a path that is neither a regular file nor a directory: opening
/// a FIFO for reading waits for a writer without end, a device streams without end, a socket
/// cannot be opened. Symbolic links are followed.
pub fn check_not_special(path: &std::path::Path) -> Result<(), std::io::Error> {
    let ft = std::fs::metadata(path)?.file_type();
    if ft.is_file() || ft.is_dir() {
        return Ok(());
    }
    #[cfg(unix)]
    let kind = {
        use std::os::unix::fs::FileTypeExt;
        if ft.is_fifo() {
            "a FIFO (named pipe)"
        } else if ft.is_char_device() || ft.is_block_device() {
            "a device file"
        } else if ft.is_socket() {
            "a socket"
        } else {
            "a special file"
        }
    };
    #[cfg(not(unix))]
    let kind = "a special file";
    Err(std::io::Error::other(format!(
        "is {kind}, not a regular file: kincal reads its inputs from regular files only"
    )))
}

/// Read a small text file (YAML) with a size bound; errors are plain messages.
pub fn read_text_bounded(path: &std::path::Path, max: u64) -> Result<String, std::io::Error> {
    use std::io::Read;
    check_not_special(path)?;
    let f = std::fs::File::open(path)?;
    let meta = f.metadata()?;
    if meta.is_dir() {
        return Err(std::io::Error::other("is a directory"));
    }
    let mut text = String::new();
    let n = f.take(max + 1).read_to_string(&mut text)?;
    if n as u64 > max {
        return Err(std::io::Error::other(format!(
            "larger than {} MiB: not a kincal input file",
            max >> 20
        )));
    }
    Ok(text)
}

/// Why a YAML text was refused by [`from_yaml_str`] (the caller adds the file).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum YamlError {
    /// The text is larger than [`MAX_YAML_BYTES`].
    #[error("larger than {} MiB: not a kincal YAML file", MAX_YAML_BYTES >> 20)]
    TooLarge,
    /// Values are nested deeper than [`MAX_YAML_DEPTH`].
    #[error(
        "line {line}: values are nested more than {} deep: not a kincal YAML file",
        MAX_YAML_DEPTH
    )]
    TooDeep {
        /// The first line nested too deep.
        line: usize,
    },
    /// Not YAML at all (serde's message, improved by [`improve_message`]).
    #[error("{message}")]
    Syntax {
        /// What is wrong, with the line serde knows.
        message: String,
    },
    /// A YAML tag (`!!str 180.7`, `!custom`).
    #[error("{at}: YAML tag `{tag}` is not supported: write the plain value")]
    Tag {
        /// The key path of the tagged value (`document` for the root).
        at: String,
        /// The tag, shortened for the message.
        tag: String,
    },
    /// The document does not follow the schema: the message names the key (and its line when
    /// known) and suggests the nearest key for a typo.
    #[error("{message}")]
    Schema {
        /// What is wrong, prefixed with the key path and line.
        message: String,
    },
    /// A string (quoted or tagged) where the schema wants a number.
    #[error(
        "{}{message} (a quoted or tagged value is text, not a number: write the plain number)",
        key.as_deref().map(|k| format!("{k}: ")).unwrap_or_default()
    )]
    QuotedNumber {
        /// The key path of the first numeric-looking string, when found.
        key: Option<String>,
        /// Serde's message, prefixed with the key path and line.
        message: String,
    },
}

/// Deserialize YAML strictly: the text must be at most [`MAX_YAML_BYTES`], carry no tags
/// (`!!str 180.7`, `!custom`), and every value must have its schema type as written (a quoted
/// or tagged string is never read as a number). Messages name the key (and the line where
/// serde knows it) and suggest the nearest key for a typo.
pub fn from_yaml_str<T: DeserializeOwned>(text: &str) -> Result<T, YamlError> {
    if text.len() as u64 > MAX_YAML_BYTES {
        return Err(YamlError::TooLarge);
    }
    if let Some(line) = yaml_too_deep(text, MAX_YAML_DEPTH) {
        return Err(YamlError::TooDeep { line });
    }
    let direct = serde_yaml::from_str::<T>(text);
    let value: serde_yaml::Value = match serde_yaml::from_str(text) {
        Ok(v) => v,
        Err(e) => {
            return Err(YamlError::Syntax {
                message: improve_message(
                    &direct.err().map(|d| d.to_string()).unwrap_or(e.to_string()),
                ),
            });
        }
    };
    if let Some((path, tag)) = find_tag(&value, String::new()) {
        let at = if path.is_empty() {
            "document".into()
        } else {
            path
        };
        return Err(YamlError::Tag {
            at,
            tag: shorten(&tag),
        });
    }
    if let Err(e) = direct {
        return Err(YamlError::Schema {
            message: with_key::<T>(text, &value, improve_message(&e.to_string())),
        });
    }
    serde_yaml::from_value::<T>(value.clone()).map_err(|e| {
        let m = improve_message(&e.to_string());
        let message = with_key::<T>(text, &value, m);
        if message.contains("invalid type: string") {
            YamlError::QuotedNumber {
                key: find_numeric_string(&value, String::new()),
                message,
            }
        } else {
            YamlError::Schema { message }
        }
    })
}

/// A type error's message prefixed with the key path serde was at and its line (`model: 3`:
/// "invalid type: integer `3`, expected a string" names neither).
fn with_key<T: DeserializeOwned>(text: &str, value: &serde_yaml::Value, m: String) -> String {
    if !(m.contains("invalid type") || m.contains("invalid value") || m.contains("invalid length"))
    {
        return m;
    }
    match serde_path_to_error::deserialize::<_, T>(value.clone()) {
        Err(pe) => {
            let path = pe.path().to_string();
            if path.is_empty() || path == "." || m.starts_with(&path) {
                return m;
            }
            let line = key_line(text, &path)
                .filter(|_| !m.contains(" at line "))
                .map(|l| format!(" (line {l})"))
                .unwrap_or_default();
            format!("{}{line}: {m}", shorten(&path))
        }
        Ok(_) => m,
    }
}

/// The line of the last key of `path` (`units.length` -> `length:`) when that key is written
/// once in `text` (else unknown).
fn key_line(text: &str, path: &str) -> Option<usize> {
    let last = path.rsplit('.').next()?;
    let key = last.split('[').next()?;
    if key.is_empty() {
        return None;
    }
    let is_key = |line: &str| {
        let mut rest = line;
        while let Some(at) = rest.find(key) {
            let before = rest[..at].chars().next_back();
            let after = rest[at + key.len()..].trim_start();
            if before.is_none_or(|c| !(c.is_alphanumeric() || c == '_')) && after.starts_with(':') {
                return true;
            }
            rest = &rest[at + key.len()..];
        }
        false
    };
    let hits: Vec<usize> = (text.lines().enumerate())
        .filter(|(_, l)| is_key(l.split(" #").next().unwrap_or(l)))
        .map(|(i, _)| i + 1)
        .collect();
    (hits.len() == 1).then(|| hits[0])
}

/// The key path of the first string that reads as a number.
fn find_numeric_string(v: &serde_yaml::Value, path: String) -> Option<String> {
    use serde_yaml::Value;
    match v {
        Value::String(s) if s.trim().parse::<f64>().is_ok() => Some(path),
        Value::Sequence(s) => s
            .iter()
            .enumerate()
            .find_map(|(i, x)| find_numeric_string(x, format!("{path}[{i}]"))),
        Value::Mapping(m) => m.iter().find_map(|(k, x)| {
            let key = k.as_str().map(shorten).unwrap_or_default();
            let p = if path.is_empty() {
                key
            } else {
                format!("{path}.{key}")
            };
            find_numeric_string(x, p)
        }),
        _ => None,
    }
}

/// Deepest nesting of YAML collections accepted (kincal files need fewer than 10 levels).
pub const MAX_YAML_DEPTH: usize = 64;

/// The line at which YAML nesting first exceeds `max`: flow collections (`[`, `{`) outside
/// quotes and comments, block nesting by indentation (more than `2 max` columns) or by
/// compact `- - -` sequences. Linear; the YAML parser is slow on deep nesting.
fn yaml_too_deep(text: &str, max: usize) -> Option<usize> {
    let mut depth = 0usize;
    for (i, line) in text.lines().enumerate() {
        let indent = line.len() - line.trim_start_matches([' ', '-']).len();
        if indent > 2 * max {
            return Some(i + 1);
        }
        let mut quote: Option<char> = None;
        let mut prev = ' ';
        for c in line.chars() {
            match quote {
                Some(q) => {
                    if c == q {
                        quote = None;
                    }
                }
                None => match c {
                    '"' | '\'' if prev.is_whitespace() || "[{,:".contains(prev) => quote = Some(c),
                    '#' if prev.is_whitespace() => break,
                    '[' | '{' => {
                        depth += 1;
                        if depth > max {
                            return Some(i + 1);
                        }
                    }
                    ']' | '}' => depth = depth.saturating_sub(1),
                    _ => {}
                },
            }
            prev = c;
        }
    }
    None
}

/// The first tagged node, as (key path, tag).
fn find_tag(v: &serde_yaml::Value, path: String) -> Option<(String, String)> {
    use serde_yaml::Value;
    match v {
        Value::Tagged(t) => Some((path, t.tag.to_string())),
        Value::Sequence(s) => s
            .iter()
            .enumerate()
            .find_map(|(i, x)| find_tag(x, format!("{path}[{i}]"))),
        Value::Mapping(m) => m.iter().find_map(|(k, x)| {
            if let Value::Tagged(t) = k {
                return Some((path.clone(), t.tag.to_string()));
            }
            let key = match k {
                Value::String(s) => shorten(s),
                other => shorten(&format!("{other:?}")),
            };
            let p = if path.is_empty() {
                key
            } else {
                format!("{path}.{key}")
            };
            find_tag(x, p)
        }),
        _ => None,
    }
}

/// A number for a message: exponent form when very large or small (`1e300`, not 301 digits).
pub fn num(v: f64) -> String {
    if v != 0.0 && v.is_finite() && !(1e-4..1e6).contains(&v.abs()) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// A physical value that cannot be meant ([`check_length`], [`check_angle`],
/// `params::plausible_value`); the caller adds the key or element it came from.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ValueError {
    /// Not a finite number (NaN or infinite).
    #[error("{0} is not a finite number")]
    NotFinite(f64),
    /// A length (m) beyond [`MAX_LENGTH_M`].
    #[error(
        "{} m is beyond {} m (1 km): not a plausible robot dimension (wrong unit?)",
        num(*.0),
        MAX_LENGTH_M
    )]
    Length(f64),
    /// An angle (rad) beyond [`MAX_ANGLE_RAD`].
    #[error(
        "{} rad is beyond {} rad: not a plausible angle (wrong unit?)",
        num(*.0),
        MAX_ANGLE_RAD
    )]
    Angle(f64),
    /// A value of another unit beyond `max`.
    #[error("{} {unit} is beyond {max:e}: not a plausible value", num(*.value))]
    Other {
        /// The value (SI).
        value: f64,
        /// Its unit's symbol.
        unit: &'static str,
        /// The largest plausible magnitude.
        max: f64,
    },
}

/// An error if a length (m) is not finite or beyond [`MAX_LENGTH_M`].
pub fn check_length(v: f64) -> Result<(), ValueError> {
    if !v.is_finite() {
        Err(ValueError::NotFinite(v))
    } else if v.abs() > MAX_LENGTH_M {
        Err(ValueError::Length(v))
    } else {
        Ok(())
    }
}

/// An error if an angle (rad) is not finite or beyond [`MAX_ANGLE_RAD`].
pub fn check_angle(v: f64) -> Result<(), ValueError> {
    if !v.is_finite() {
        Err(ValueError::NotFinite(v))
    } else if v.abs() > MAX_ANGLE_RAD {
        Err(ValueError::Angle(v))
    } else {
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn typos_get_the_nearest_key_and_unrelated_words_nothing() {
        assert_eq!(suggest("nmae", &["name", "type", "file"]), Some("name"));
        assert_eq!(suggest("serise", &["series", "file"]), Some("series"));
        assert_eq!(suggest("fiel", &["name", "file"]), Some("file"));
        assert_eq!(suggest("banana", &["name", "type", "file"]), None);
        let m = improve_message(
            "unknown field `nmae`, expected one of `name`, `convention` at line 1 column 1",
        );
        assert!(m.ends_with("(did you mean `name`?)"), "{m}");
    }

    #[test]
    fn long_values_are_cut() {
        let long = "x".repeat(10_000);
        let s = shorten(&long);
        assert!(s.len() < 120 && s.contains("10000 characters"), "{s}");
        let m = improve_message(&format!(
            "bad value `{long}` here and more words to pad the message out enough to be long {}",
            "y ".repeat(200)
        ));
        assert!(m.len() < 1000, "{}", m.len());
        assert_eq!(shorten("é\u{7}"), "é\\u{7}");
    }

    #[derive(Debug, serde::Deserialize)]
    #[serde(deny_unknown_fields)]
    #[allow(dead_code)]
    struct S {
        d: f64,
        name: String,
    }

    #[test]
    fn tags_and_quoted_numbers_are_refused_plain_values_pass() {
        let ok: S = from_yaml_str("d: 180.7\nname: a\n").unwrap();
        assert_eq!(ok.d, 180.7);
        for bad in [
            "d: !!str 180.7\nname: a\n",
            "d: !custom 180.7\nname: a\n",
            "d: '180.7'\nname: a\n",
            "d: 1\nname: !foo a\n",
        ] {
            let e = from_yaml_str::<S>(bad).unwrap_err().to_string();
            assert!(e.contains("d") || e.contains("name"), "{bad}: {e}");
        }
        let e = from_yaml_str::<S>("d: 1\nnmae: a\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("did you mean `name`"), "{e}");
    }
}
