//! Line-and-field mutations of a valid text: the edits a hostile or broken file makes to a good
//! one (a field replaced, dropped or added, a line repeated or lost, a cut, a splice).

use proptest::prelude::*;

/// One edit. Line and field indices are taken modulo the text's line and field counts, so any
/// edit applies to any text.
#[derive(Debug, Clone)]
pub enum Edit {
    /// Replace field `.1` of line `.0`.
    Replace(usize, usize, String),
    /// Remove field `.1` of line `.0` (a missing column).
    Remove(usize, usize),
    /// Insert a field before field `.1` of line `.0` (an extra column).
    Insert(usize, usize, String),
    /// Copy line `.0` before line `.1`.
    CopyLine(usize, usize),
    /// Remove line `.0`.
    DropLine(usize),
    /// Repeat line `.0` `.1` times in place (up to thousands: many rows, a long file).
    RepeatLine(usize, usize),
    /// Insert raw text at a byte offset.
    Splice(usize, String),
    /// Cut the text at a byte offset.
    Truncate(usize),
}

/// Any [`Edit`], replacement text from [`crate::hostile`].
pub fn edit() -> impl Strategy<Value = Edit> {
    let index = || 0usize..64;
    prop_oneof![
        6 => (index(), index(), crate::hostile()).prop_map(|(l, f, v)| Edit::Replace(l, f, v)),
        2 => (index(), index()).prop_map(|(l, f)| Edit::Remove(l, f)),
        2 => (index(), index(), crate::hostile()).prop_map(|(l, f, v)| Edit::Insert(l, f, v)),
        1 => (index(), index()).prop_map(|(a, b)| Edit::CopyLine(a, b)),
        1 => index().prop_map(Edit::DropLine),
        1 => (index(), 1usize..3000).prop_map(|(l, n)| Edit::RepeatLine(l, n)),
        1 => (any::<usize>(), crate::hostile()).prop_map(|(at, v)| Edit::Splice(at, v)),
        1 => any::<usize>().prop_map(Edit::Truncate),
    ]
}

/// `valid` with one to five [`Edit`]s, fields split at `sep`.
pub fn mutated(valid: String, sep: char) -> impl Strategy<Value = String> {
    prop::collection::vec(edit(), 1..6).prop_map(move |edits| apply(&valid, sep, &edits))
}

/// Apply `edits` in order to `text`, fields split at `sep`.
pub fn apply(text: &str, sep: char, edits: &[Edit]) -> String {
    let mut text = text.to_string();
    for e in edits {
        text = apply_one(&text, sep, e);
    }
    text
}

fn apply_one(text: &str, sep: char, edit: &Edit) -> String {
    let mut lines: Vec<Vec<String>> = text
        .split('\n')
        .map(|l| l.split(sep).map(String::from).collect())
        .collect();
    let n = lines.len();
    let field = |line: &[String], f: usize| f % line.len().max(1);
    match edit {
        Edit::Replace(l, f, v) => {
            let line = &mut lines[l % n];
            let f = field(line, *f);
            line[f] = v.clone();
        }
        Edit::Remove(l, f) => {
            let line = &mut lines[l % n];
            let f = field(line, *f);
            line.remove(f);
        }
        Edit::Insert(l, f, v) => {
            let line = &mut lines[l % n];
            let f = field(line, *f);
            line.insert(f, v.clone());
        }
        Edit::CopyLine(a, b) => {
            let copy = lines[a % n].clone();
            lines.insert(b % n, copy);
        }
        Edit::DropLine(l) => {
            lines.remove(l % n);
        }
        Edit::RepeatLine(l, times) => {
            let l = l % n;
            let copies = std::iter::repeat_n(lines[l].clone(), *times);
            lines.splice(l..l, copies);
        }
        Edit::Splice(at, v) => {
            let at = boundary(text, *at);
            return format!("{}{v}{}", &text[..at], &text[at..]);
        }
        Edit::Truncate(at) => return text[..boundary(text, *at)].to_string(),
    }
    let sep = sep.to_string();
    lines
        .iter()
        .map(|l| l.join(&sep))
        .collect::<Vec<_>>()
        .join("\n")
}

/// A char boundary of `text` chosen by `at`.
fn boundary(text: &str, at: usize) -> usize {
    let mut at = at % (text.len() + 1);
    while !text.is_char_boundary(at) {
        at -= 1;
    }
    at
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edits_change_the_field_or_line_they_name() {
        let t = "a,b,c\nd,e,f";
        assert_eq!(
            apply(t, ',', &[Edit::Replace(1, 4, "X".into())]),
            "a,b,c\nd,X,f"
        );
        assert_eq!(apply(t, ',', &[Edit::Remove(0, 0)]), "b,c\nd,e,f");
        assert_eq!(
            apply(t, ',', &[Edit::Insert(0, 1, "X".into())]),
            "a,X,b,c\nd,e,f"
        );
        assert_eq!(
            apply(t, ',', &[Edit::CopyLine(1, 0)]),
            "d,e,f\na,b,c\nd,e,f"
        );
        assert_eq!(apply(t, ',', &[Edit::DropLine(2)]), "d,e,f");
        assert_eq!(
            apply(t, ',', &[Edit::RepeatLine(0, 2)]),
            "a,b,c\na,b,c\na,b,c\nd,e,f"
        );
        assert_eq!(
            apply("aé", ',', &[Edit::Truncate(2)]),
            "a",
            "cut on a char boundary"
        );
        assert_eq!(
            apply(t, ',', &[Edit::Splice(1, "!".into())]),
            "a!,b,c\nd,e,f"
        );
    }
}
