//! YOLO label files: one object per line, `class cx cy w h` normalised to [0, 1]; a line with more
//! numbers is a polygon `class x1 y1 x2 y2 ...` and stands for its bounding box (as Ultralytics
//! reads segmentation labels in a detection task).

use std::collections::HashMap;
use std::collections::hash_map::Entry;

use crate::boxes::{Label, XywhNorm};

/// Why a label line is rejected.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
#[non_exhaustive]
pub enum LineFault {
    /// Neither 5 fields nor a polygon (class + at least 3 points).
    FieldCount {
        /// Fields found.
        found: usize,
    },
    /// A field is not a number.
    NotNumeric {
        /// 1-based field position.
        field: usize,
        /// The text found.
        text: String,
    },
    /// The class is not a whole number.
    ClassNotInteger {
        /// The text found.
        text: String,
    },
    /// The class is not an index into `names`.
    ClassOutOfRange {
        /// The class found.
        class: i64,
        /// Number of classes.
        nc: usize,
    },
    /// A coordinate lies outside [0, 1].
    OutOfRange {
        /// 1-based field position.
        field: usize,
        /// The value.
        value: f64,
    },
    /// The box has zero (or negative) width or height.
    ZeroArea,
    /// The same box appears on an earlier line.
    Duplicate {
        /// 1-based line of the first occurrence.
        first_line: usize,
    },
}

impl std::fmt::Display for LineFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            // Six is `predict --save-conf`'s pre-label: the box plus its confidence.
            LineFault::FieldCount { found: 6 } => write!(
                f,
                "wrong field count: 6 fields (expected `class cx cy w h`, or a polygon); a sixth field is the confidence `predict --save-conf` appends: correct the pre-labels in a labelling tool and export them, or drop the last field"
            ),
            LineFault::FieldCount { found } => {
                write!(
                    f,
                    "wrong field count: {found} fields (expected `class cx cy w h`, or a polygon)"
                )
            }
            LineFault::NotNumeric { field, text } => {
                write!(f, "field {field} is not a number: `{text}`")
            }
            LineFault::ClassNotInteger { text } => {
                write!(f, "class `{text}` is not a whole number")
            }
            LineFault::ClassOutOfRange { class, nc } => {
                write!(f, "class {class} out of range (nc = {nc})")
            }
            LineFault::OutOfRange { field, value } => {
                write!(f, "field {field} = {value} outside [0, 1]")
            }
            LineFault::ZeroArea => write!(f, "zero-area box"),
            LineFault::Duplicate { first_line } => {
                write!(f, "duplicate box (same as line {first_line})")
            }
        }
    }
}

/// The parsed content of one label file.
#[derive(Debug, Clone, Default)]
pub struct ParsedLabels {
    /// Good boxes, in file order, with their 1-based line numbers.
    pub labels: Vec<(usize, Label)>,
    /// Rejected lines: 1-based line number and reason.
    pub faults: Vec<(usize, LineFault)>,
}

impl ParsedLabels {
    /// The good boxes alone.
    pub fn boxes(&self) -> Vec<Label> {
        self.labels.iter().map(|(_, l)| *l).collect()
    }
}

/// Parse the text of a label file for a dataset of `nc` classes.
pub fn parse_labels(text: &str, nc: usize) -> ParsedLabels {
    let mut out = ParsedLabels::default();
    // Box -> its first line: a hash lookup per line, where a scan of the earlier boxes made a
    // file of n boxes cost n^2 comparisons.
    let mut first_line_of: HashMap<(usize, [u32; 4]), usize> = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        match parse_line(line, nc) {
            Ok(label) => match first_line_of.entry(identity(&label)) {
                Entry::Occupied(first) => out.faults.push((
                    line_no,
                    LineFault::Duplicate {
                        first_line: *first.get(),
                    },
                )),
                Entry::Vacant(slot) => {
                    slot.insert(line_no);
                    out.labels.push((line_no, label));
                }
            },
            Err(fault) => out.faults.push((line_no, fault)),
        }
    }
    out
}

/// A key equal for boxes that compare equal: coordinates are finite, and `+ 0.0` turns -0 into 0.
fn identity(label: &Label) -> (usize, [u32; 4]) {
    let b = label.bbox;
    let bits = |v: f32| (v + 0.0).to_bits();
    (label.class, [bits(b.cx), bits(b.cy), bits(b.w), bits(b.h)])
}

fn parse_line(line: &str, nc: usize) -> Result<Label, LineFault> {
    let fields: Vec<&str> = line.split_whitespace().collect();
    let n = fields.len();
    if !(n == 5 || (n >= 7 && n % 2 == 1)) {
        return Err(LineFault::FieldCount { found: n });
    }
    let mut values = Vec::with_capacity(n);
    for (i, text) in fields.iter().enumerate() {
        let v: f64 = text.parse().map_err(|_| LineFault::NotNumeric {
            field: i + 1,
            text: text.to_string(),
        })?;
        if !v.is_finite() {
            return Err(LineFault::NotNumeric {
                field: i + 1,
                text: text.to_string(),
            });
        }
        values.push(v);
    }
    let class = values[0];
    if class.fract() != 0.0 {
        return Err(LineFault::ClassNotInteger {
            text: fields[0].to_string(),
        });
    }
    if class < 0.0 || class as usize >= nc {
        return Err(LineFault::ClassOutOfRange {
            class: class as i64,
            nc,
        });
    }
    if let Some((i, &v)) = values
        .iter()
        .enumerate()
        .skip(1)
        .find(|(_, v)| !(0.0..=1.0).contains(*v))
    {
        return Err(LineFault::OutOfRange {
            field: i + 1,
            value: v,
        });
    }
    let bbox = if n == 5 {
        XywhNorm {
            cx: values[1] as f32,
            cy: values[2] as f32,
            w: values[3] as f32,
            h: values[4] as f32,
        }
    } else {
        let xs = values[1..].iter().step_by(2);
        let ys = values[2..].iter().step_by(2);
        let (x1, x2) = xs.fold((f64::MAX, f64::MIN), |(lo, hi), &x| (lo.min(x), hi.max(x)));
        let (y1, y2) = ys.fold((f64::MAX, f64::MIN), |(lo, hi), &y| (lo.min(y), hi.max(y)));
        XywhNorm {
            cx: ((x1 + x2) / 2.0) as f32,
            cy: ((y1 + y2) / 2.0) as f32,
            w: (x2 - x1) as f32,
            h: (y2 - y1) as f32,
        }
    };
    if bbox.w <= 0.0 || bbox.h <= 0.0 {
        return Err(LineFault::ZeroArea);
    }
    // A box may not reach past the image either (cx +- w/2 outside [0, 1] beyond rounding).
    let (x1, x2, y1, y2) = (
        bbox.cx - bbox.w / 2.0,
        bbox.cx + bbox.w / 2.0,
        bbox.cy - bbox.h / 2.0,
        bbox.cy + bbox.h / 2.0,
    );
    const SLACK: f32 = 1e-3;
    if x1 < -SLACK || y1 < -SLACK || x2 > 1.0 + SLACK || y2 > 1.0 + SLACK {
        let (field, value) = if x1 < -SLACK || x2 > 1.0 + SLACK {
            (4, bbox.w as f64)
        } else {
            (5, bbox.h as f64)
        };
        return Err(LineFault::OutOfRange { field, value });
    }
    Ok(Label {
        class: class as usize,
        bbox,
    })
}

/// Format labels as a YOLO label file (6 decimals, as Ultralytics' converters write).
pub fn format_labels(labels: &[Label]) -> String {
    let mut s = String::new();
    for l in labels {
        let b = l.bbox;
        s.push_str(&format!(
            "{} {:.6} {:.6} {:.6} {:.6}\n",
            l.class, b.cx, b.cy, b.w, b.h
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    macro_rules! fault {
        ($name:ident, $line:expr, $expected:expr) => {
            #[test]
            fn $name() {
                let parsed = parse_labels($line, 2);
                assert!(parsed.labels.is_empty(), "{:?}", parsed.labels);
                assert_eq!(parsed.faults, vec![(1, $expected)]);
            }
        };
    }

    fault!(
        four_fields_are_a_wrong_field_count,
        "0 0.5 0.5 0.1",
        LineFault::FieldCount { found: 4 }
    );
    fault!(
        six_fields_are_a_wrong_field_count,
        "0 0.5 0.5 0.1 0.1 0.2",
        LineFault::FieldCount { found: 6 }
    );
    #[test]
    fn a_save_conf_pre_label_says_where_its_sixth_field_comes_from() {
        let text = LineFault::FieldCount { found: 6 }.to_string();
        assert!(text.contains("predict --save-conf"), "{text}");
        let text = LineFault::FieldCount { found: 4 }.to_string();
        assert!(!text.contains("save-conf"), "{text}");
    }
    fault!(
        a_word_is_not_numeric,
        "0 0.5 abc 0.1 0.1",
        LineFault::NotNumeric {
            field: 3,
            text: "abc".into()
        }
    );
    fault!(
        nan_is_not_numeric,
        "0 0.5 nan 0.1 0.1",
        LineFault::NotNumeric {
            field: 3,
            text: "nan".into()
        }
    );
    fault!(
        a_fractional_class_is_rejected,
        "0.5 0.5 0.5 0.1 0.1",
        LineFault::ClassNotInteger { text: "0.5".into() }
    );
    fault!(
        class_two_is_out_of_range_for_two_classes,
        "2 0.5 0.5 0.1 0.1",
        LineFault::ClassOutOfRange { class: 2, nc: 2 }
    );
    fault!(
        a_negative_class_is_out_of_range,
        "-1 0.5 0.5 0.1 0.1",
        LineFault::ClassOutOfRange { class: -1, nc: 2 }
    );
    fault!(
        a_centre_above_one_is_out_of_range,
        "0 1.2 0.5 0.1 0.1",
        LineFault::OutOfRange {
            field: 2,
            value: 1.2
        }
    );
    fault!(
        a_box_past_the_edge_is_out_of_range,
        "0 0.95 0.5 0.2 0.1",
        LineFault::OutOfRange {
            field: 4,
            value: 0.2f32 as f64
        }
    );
    fault!(
        zero_width_is_zero_area,
        "1 0.5 0.5 0 0.1",
        LineFault::ZeroArea
    );

    #[test]
    fn a_repeated_box_is_a_duplicate_of_its_first_line() {
        let parsed = parse_labels(
            "0 0.5 0.5 0.1 0.1\n\n1 0.2 0.2 0.1 0.1\n0 0.5 0.5 0.1 0.1\n",
            2,
        );
        assert_eq!(parsed.labels.len(), 2);
        assert_eq!(
            parsed.faults,
            vec![(4, LineFault::Duplicate { first_line: 1 })]
        );
    }

    #[test]
    fn duplicates_are_found_among_many_boxes_in_one_pass() {
        // 100 000 distinct boxes, then the first again: pairwise comparison took n^2 / 2 steps
        // (minutes); a hash lookup per line is what keeps this test quick.
        let mut text = String::new();
        for k in 0..100_000 {
            let (cx, cy) = (
                0.1 + (k % 1000) as f64 * 0.0005,
                0.1 + (k / 1000) as f64 * 0.005,
            );
            text.push_str(&format!("{} {cx:.6} {cy:.6} 0.01 0.01\n", k % 2));
        }
        text.push_str("0 0.100000 0.100000 0.01 0.01\n-0 0.1 0.1 0.01 0.01\n");
        let parsed = parse_labels(&text, 2);
        assert_eq!(parsed.labels.len(), 100_000);
        let dup = LineFault::Duplicate { first_line: 1 };
        assert_eq!(
            parsed.faults,
            vec![(100_001, dup.clone()), (100_002, dup)],
            "-0 is the same class as 0"
        );
    }

    #[test]
    fn a_polygon_stands_for_its_bounding_box() {
        let parsed = parse_labels("1 0.1 0.2 0.5 0.2 0.5 0.6 0.1 0.6\n", 2);
        let b = parsed.labels[0].1.bbox;
        assert!(parsed.faults.is_empty());
        assert!((b.cx - 0.3).abs() < 1e-6 && (b.cy - 0.4).abs() < 1e-6);
        assert!((b.w - 0.4).abs() < 1e-6 && (b.h - 0.4).abs() < 1e-6);
    }

    #[test]
    fn formatted_labels_parse_back() {
        let labels = vec![Label {
            class: 1,
            bbox: XywhNorm {
                cx: 0.25,
                cy: 0.5,
                w: 0.125,
                h: 0.0625,
            },
        }];
        let parsed = parse_labels(&format_labels(&labels), 2);
        assert_eq!(parsed.boxes(), labels);
    }
}
