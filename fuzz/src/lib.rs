//! Fuzzing of gazegate's parsers of untrusted files, as property tests (stable Rust has no
//! cargo-fuzz here): each parser crate's `tests/fuzz.rs` feeds its public entry points
//! [`noise`] (arbitrary bytes, biased towards delimiters) and structure-aware mutations of valid
//! inputs ([`mutated`] for line-and-field text, [`mutated_json`] for JSON), and checks that every
//! outcome is a value or a named error, never a panic or a hang.
//!
//! [`config`] runs [`cases`] cases: a few hundred by default (CI), `GAZEGATE_FUZZ_CASES=10000`
//! for the long run.
#![deny(missing_docs)]

mod edit;
mod json;

use proptest::prelude::*;
use proptest::test_runner::Config;

pub use edit::{Edit, apply, mutated};
pub use json::mutated_json;

/// Cases in the default (CI) run of each property.
pub const CI_CASES: u32 = 256;

/// Cases per property: `GAZEGATE_FUZZ_CASES` when set to a number, else [`CI_CASES`].
pub fn cases() -> u32 {
    std::env::var("GAZEGATE_FUZZ_CASES")
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(CI_CASES)
}

/// The proptest configuration of a fuzz property: [`cases`] cases and no regression files
/// written into the source tree (a failure prints its minimal input; it becomes a unit test).
pub fn config() -> Config {
    Config {
        cases: cases(),
        failure_persistence: None,
        ..Config::default()
    }
}

/// Field values that have broken parsers: signs, overflow, NaN and infinities, empty text,
/// separators and quotes, BOM and NUL, traversal paths, YAML and JSON syntax.
pub const HOSTILE: &[&str] = &[
    "",
    " ",
    "\t",
    "-1",
    "0",
    "-0",
    "1",
    "0.5",
    "1.0000001",
    "1e308",
    "-1e308",
    "1e309",
    "1e-320",
    "NaN",
    "nan",
    "-nan",
    "inf",
    "-inf",
    "infinity",
    "9223372036854775807",
    "9223372036854775808",
    "-9223372036854775808",
    "-9223372036854775809",
    "18446744073709551615",
    "18446744073709551616",
    "100000000000",
    "4294967296",
    "0x1F",
    "+1",
    "1_000",
    "1,5",
    "\"",
    "\"\"",
    "'",
    "#",
    ",",
    ";",
    "\r",
    "\r\n",
    "\u{feff}",
    "\u{0}",
    "é",
    "../../../etc/passwd",
    "/etc/passwd",
    "..",
    ".",
    "~",
    "*a",
    "&a",
    "!!binary",
    "{",
    "[",
    "}",
    "]",
    "null",
    "true",
    "[]",
    "{}",
    ":",
    "- x",
    "NA",
];

/// One hostile field: from [`HOSTILE`], any integer or float (NaN and infinities included),
/// short arbitrary text, or a very long number or run of one character.
pub fn hostile() -> impl Strategy<Value = String> {
    prop_oneof![
        8 => prop::sample::select(HOSTILE).prop_map(String::from),
        2 => any::<i64>().prop_map(|v| v.to_string()),
        2 => any::<f64>().prop_map(|v| v.to_string()),
        1 => "\\PC{0,12}",
        1 => (1usize..20_000).prop_map(|n| "9".repeat(n)),
        1 => (1usize..20_000, any::<char>()).prop_map(|(n, c)| c.to_string().repeat(n)),
    ]
}

/// Arbitrary bytes (up to `max_len`), half of them drawn from delimiters and number characters
/// so that the noise reaches past a parser's first check.
pub fn noise(max_len: usize) -> impl Strategy<Value = Vec<u8>> {
    let byte = prop_oneof![
        any::<u8>(),
        prop::sample::select(&b" ,;\t\n\r\"'#.-+0123456789eE:[]{}"[..]),
    ];
    prop::collection::vec(byte, 0..max_len)
}
