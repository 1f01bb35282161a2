//! What every CLI test needs: run the built binary and read what it printed.

use std::collections::BTreeMap;
use std::path::Path;
use std::process::{Command, Output};

/// Run `gazegate ARGS` in the current directory.
pub fn gazegate(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gazegate"))
        .args(args)
        .output()
        .expect("run gazegate")
}

/// Run `gazegate ARGS` in `cwd`.
pub fn gazegate_in(args: &[&str], cwd: &Path) -> Output {
    Command::new(env!("CARGO_BIN_EXE_gazegate"))
        .args(args)
        .current_dir(cwd)
        .output()
        .expect("run gazegate")
}

/// Bytes as text, lossily.
pub fn text(bytes: &[u8]) -> String {
    String::from_utf8_lossy(bytes).into_owned()
}

/// What the command printed on stdout.
pub fn stdout(o: &Output) -> String {
    text(&o.stdout)
}

/// What the command printed on stderr.
pub fn stderr(o: &Output) -> String {
    text(&o.stderr)
}

/// mAP50 of `model` on the val split of `data`, through `gazegate eval --json` (plots into `out`).
pub fn map50(model: &str, data: &str, out: &str, dir: &Path) -> f64 {
    let o = gazegate_in(
        &[
            "eval", "--model", model, "--data", data, "--json", "--out", out,
        ],
        dir,
    );
    assert!(o.status.success(), "eval {model}: {}", stderr(&o));
    let json: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    json["metrics"]["mean"]["map50"].as_f64().unwrap()
}

/// The pretrained checkpoint in the repository (see `assets/pretrained/README.md`).
pub fn pretrained() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("assets/pretrained/yolov9t-synth.safetensors")
}

/// A file of the Ultralytics yolov9t fixture (`tests/fixtures/yolov9t`, see its README).
pub fn fixture(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/yolov9t")
        .join(name)
}

/// A CSV file's rows as column -> value (a file that cannot be read names itself).
pub fn csv_rows(path: &Path) -> Vec<BTreeMap<String, String>> {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header = r.headers().unwrap().clone();
    r.records()
        .map(|rec| {
            header
                .iter()
                .zip(rec.unwrap().iter())
                .map(|(h, v)| (h.into(), v.into()))
                .collect()
        })
        .collect()
}
