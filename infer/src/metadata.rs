//! Reading Ultralytics-convention `metadata_props` (values are Python literals: `names` =
//! `{0: 'person', 1: 'bicycle'}`, `imgsz` = `[640, 640]`, `stride` = `32`, `task` = `detect`).
//! Only the small literal subset those writers produce is parsed: dicts of int → str, lists of
//! ints, plain ints and bare strings.

use std::collections::BTreeMap;

/// What a model file says about itself.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ModelMetadata {
    /// Class names by index (empty when the file has none).
    pub names: Vec<String>,
    /// Largest stride.
    pub stride: Option<usize>,
    /// `[height, width]` the model was exported for.
    pub imgsz: Option<[usize; 2]>,
    /// `detect`, `segment`, `pose`, … when given.
    pub task: Option<String>,
    /// Export batch size when given.
    pub batch: Option<usize>,
    /// Who wrote the file (`author`), when given.
    pub author: Option<String>,
    /// Free-text `description`, when given.
    pub description: Option<String>,
    /// Every entry as written.
    pub raw: BTreeMap<String, String>,
}

/// Parse the entries; an entry that is present but malformed is an error naming it.
pub fn parse_metadata(props: &[(String, String)]) -> Result<ModelMetadata, String> {
    let raw: BTreeMap<String, String> = props.iter().cloned().collect();
    let mut md = ModelMetadata {
        raw: raw.clone(),
        ..Default::default()
    };
    if let Some(v) = raw.get("names") {
        md.names = parse_names(v).map_err(|e| format!("metadata names {v:?}: {e}"))?;
    }
    if let Some(v) = raw.get("stride") {
        md.stride = Some(parse_int(v).map_err(|e| format!("metadata stride {v:?}: {e}"))?);
    }
    if let Some(v) = raw.get("imgsz") {
        md.imgsz = Some(parse_imgsz(v).map_err(|e| format!("metadata imgsz {v:?}: {e}"))?);
    }
    if let Some(v) = raw.get("batch") {
        md.batch = Some(parse_int(v).map_err(|e| format!("metadata batch {v:?}: {e}"))?);
    }
    md.task = raw.get("task").map(|t| unquote(t.trim()));
    md.author = raw.get("author").cloned();
    md.description = raw.get("description").cloned();
    Ok(md)
}

fn parse_int(v: &str) -> Result<usize, String> {
    let v = v.trim();
    // Older exporters wrote the stride as a float ("32.0").
    let v = v.strip_suffix(".0").unwrap_or(v);
    v.parse()
        .map_err(|_| "not a non-negative integer".to_string())
}

fn parse_imgsz(v: &str) -> Result<[usize; 2], String> {
    let inner = v
        .trim()
        .trim_start_matches(['[', '('])
        .trim_end_matches([']', ')']);
    let parts: Vec<usize> = inner
        .split(',')
        .filter(|s| !s.trim().is_empty())
        .map(parse_int)
        .collect::<Result<_, _>>()?;
    match parts[..] {
        [s] => Ok([s, s]),
        [h, w] => Ok([h, w]),
        _ => Err("expected [height, width]".into()),
    }
}

fn unquote(s: &str) -> String {
    let b = s.as_bytes();
    if b.len() >= 2 && (b[0] == b'\'' || b[0] == b'"') && b[b.len() - 1] == b[0] {
        s[1..s.len() - 1].to_string()
    } else {
        s.to_string()
    }
}

/// `{0: 'a', 1: "b's"}` → `["a", "b's"]`; indices must be 0..n without gaps.
fn parse_names(v: &str) -> Result<Vec<String>, String> {
    let s = v.trim();
    let body = s
        .strip_prefix('{')
        .and_then(|r| r.strip_suffix('}'))
        .ok_or("expected a {index: 'name'} dict")?;
    let mut chars = body.chars().peekable();
    let mut names: BTreeMap<usize, String> = BTreeMap::new();
    loop {
        while chars.peek().is_some_and(|c| c.is_whitespace() || *c == ',') {
            chars.next();
        }
        if chars.peek().is_none() {
            break;
        }
        let mut key = String::new();
        while let Some(&c) = chars.peek() {
            if c == ':' {
                break;
            }
            key.push(c);
            chars.next();
        }
        if chars.next() != Some(':') {
            return Err("missing ':' after an index".into());
        }
        let index: usize = key
            .trim()
            .parse()
            .map_err(|_| format!("index {:?} is not an integer", key.trim()))?;
        while chars.peek().is_some_and(|c| c.is_whitespace()) {
            chars.next();
        }
        let quote = chars
            .next()
            .filter(|c| *c == '\'' || *c == '"')
            .ok_or("a name is not a quoted string")?;
        let mut name = String::new();
        loop {
            match chars.next() {
                None => return Err("unterminated string".into()),
                Some('\\') => match chars.next() {
                    Some('n') => name.push('\n'),
                    Some('t') => name.push('\t'),
                    Some('r') => name.push('\r'),
                    Some(c) => name.push(c),
                    None => return Err("unterminated string".into()),
                },
                Some(c) if c == quote => break,
                Some(c) => name.push(c),
            }
        }
        names.insert(index, name);
    }
    let n = names.len();
    if names.keys().copied().ne(0..n) {
        return Err(format!("indices are not 0..{n}"));
    }
    Ok(names.into_values().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn props(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn ultralytics_entries_parse() {
        // Values as Ultralytics 8.x writes them for a COCO model (str() of each value).
        let md = parse_metadata(&props(&[
            ("names", "{0: 'person', 1: 'bicycle', 2: \"it's\"}"),
            ("stride", "32"),
            ("imgsz", "[640, 640]"),
            ("task", "detect"),
            ("batch", "1"),
        ]))
        .unwrap();
        assert_eq!(md.names, ["person", "bicycle", "it's"]);
        assert_eq!(md.stride, Some(32));
        assert_eq!(md.imgsz, Some([640, 640]));
        assert_eq!(md.task.as_deref(), Some("detect"));
        assert_eq!(md.batch, Some(1));
    }

    #[test]
    fn malformed_names_are_named() {
        let err = parse_metadata(&props(&[("names", "{0: 'a', 2: 'b'}")])).unwrap_err();
        assert!(
            err.contains("metadata names") && err.contains("0..2"),
            "{err}"
        );
        let err = parse_metadata(&props(&[("names", "['a', 'b']")])).unwrap_err();
        assert!(err.contains("dict"), "{err}");
    }

    #[test]
    fn absent_metadata_is_empty() {
        let md = parse_metadata(&[]).unwrap();
        assert!(md.names.is_empty() && md.stride.is_none() && md.imgsz.is_none());
    }
}
