//! The end-to-end test of the main job: `gazegate demo --quick` from nothing to a report, with
//! the numbers it reports checked for sense. It fine-tunes the built-in pretrained yolov9-t, so a
//! few epochs are enough for the detector to find the boxes and for the served gate to switch on.

use serde_json::Value;

use crate::util::{gazegate, stderr, stdout};

fn json(path: &std::path::Path) -> Value {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_slice(&bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn demo_quick_finds_the_boxes_switches_the_gate_during_the_grasp_and_ec3_beats_ec2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("demo");
    let run = gazegate(&["demo", "--quick", "--out", out.to_str().unwrap()]);
    assert!(run.status.success(), "{}\n{}", stdout(&run), stderr(&run));
    // Stage 9 says how to redo it by hand: the service, the controller following a session,
    // and the recording replayed into that session.
    let said = stdout(&run);
    for c in [
        "$ gazegate serve --model",
        "$ gazegate control --server http://127.0.0.1:50051 --session SESSION_ID",
        "$ gazegate replay",
        "/v1/sessions",
    ] {
        assert!(said.contains(c), "{c}: {said}");
    }

    // The detector: the held-out split's macro mAP50 of the fine-tuned model.
    let eval = json(&out.join("eval/metrics.json"));
    let summary = &eval["metrics"]["mean"];
    let map50 = summary["map50"]
        .as_f64()
        .unwrap_or_else(|| panic!("no map50 in {summary}"));
    assert!(
        map50 >= 0.5,
        "held-out mAP50 {map50}: the fine-tuned detector should find the boxes"
    );

    // The service: every frame answered, the controller heard them, the gate on while held.
    let live = json(&out.join("live/metrics.json"));
    let service = &live["service"];
    let frames = service["frames"].as_u64().unwrap();
    assert!(frames > 100, "{frames} frames streamed");
    assert!(
        service["frames_with_detections"].as_u64().unwrap() * 2 >= frames,
        "boxes should be found in most frames: {service}"
    );
    assert!(
        service["decisions_heard_by_controller"].as_u64().unwrap() >= frames * 9 / 10,
        "{service}"
    );
    assert!(
        service["rising_edges"].as_u64().unwrap() >= 1,
        "the gate never switched on: {service}"
    );
    // Latest frame wins: every frame sent was answered or counted as dropped, and old evidence
    // was never taken for fresh: the box term never ran on evidence older than the bound.
    let dropped = service["frames_dropped"].as_u64().unwrap();
    assert_eq!(
        service["frames_sent"].as_u64(),
        Some(frames + dropped),
        "{service}"
    );
    let evidence = &live["evidence"];
    assert_eq!(evidence["stale_box_s"].as_f64(), Some(0.0), "{evidence}");
    let (grasp, release) = (
        live["task"]["grasp_s"].as_f64().unwrap(),
        live["task"]["release_s"].as_f64().unwrap(),
    );
    // On within N_on frames (0.32 s) and a little detector delay of the hands closing, not
    // before: while the carton is only eyed it must read as not grasped.
    let first_on = service["first_gate_on_s"].as_f64().unwrap();
    assert!(
        first_on >= grasp - 0.2 && first_on <= grasp + 1.0 && first_on < release,
        "gate on at {first_on} s, grasp at {grasp} s"
    );

    // The controller: the served gate brings assistance in sooner than posture alone.
    let lag = |run: &str| {
        live[run]["grasp_to_assistance_lag_s"]
            .as_f64()
            .unwrap_or_else(|| panic!("{run}: no assistance: {live}"))
    };
    let (ec2, ec3) = (lag("ec2"), lag("ec3_live"));
    assert!(ec3 < ec2, "EC3 lag {ec3} s should be below EC2's {ec2} s");
    // Not by coming early: no box assistance before the grasp.
    let served = &live["ec3_live"];
    assert_eq!(
        served["premature_assistance_count"].as_u64(),
        Some(0),
        "{served}"
    );
    assert_eq!(
        served["premature_assistance_s"].as_f64(),
        Some(0.0),
        "{served}"
    );
    // Nor late: the gate falls soon after the carton is put down (issue 18: under 1 s), and
    // the box term's torque then ramps out (measured on the torque since issue 36: under the
    // 1 N m threshold within T_tau = 0.8 s).
    let late = served["late_release_s"].as_f64().unwrap();
    assert!(
        late < 1.0 + 0.8,
        "box assistance still on {late} s after the release: {served}"
    );
    // The gate per recording on five recordings no training set saw (seeds 1000-1004, the
    // tasks varied): what the wearer feels, beyond the one live recording. Each is scored
    // against its own phases; a premature start or a gate that never falls would fail here.
    let gate = json(&out.join("gate/scores.json"));
    let recordings = gate["recordings"].as_array().unwrap();
    assert_eq!(recordings.len(), 5, "{gate}");
    let clean = recordings.iter().filter(|r| r["clean"] == true).count();
    assert!(
        clean >= 4 && gate["aggregate"]["never_off"] == 0,
        "the gate per recording: {clean} of 5 clean: {}",
        std::fs::read_to_string(out.join("gate/table.txt")).unwrap_or_default()
    );
    assert_eq!(gate["aggregate"]["missed"], 0, "{gate}");
    // The reference sweep ran and found where vision stops paying.
    let sweep = json(&out.join("sim/sweep.json"));
    assert!(
        sweep["points"].as_array().is_some_and(|p| p.len() >= 9),
        "{sweep}"
    );

    // The report reads like one: the numbers of metrics.json in formatted tables (the summary's
    // detector table first), figures with their sizes, raw files linked rather than pasted.
    let report = std::fs::read_to_string(out.join("report/index.html")).unwrap();
    assert!(
        report.matches("data:image/png;base64,").count() >= 6,
        "the report should embed its figures"
    );
    assert!(
        report.matches("<img ").count() == report.matches(" width=\"").count(),
        "every figure states its size"
    );
    let summary = report.split("<h2>Dataset</h2>").next().unwrap();
    assert!(
        summary.contains("<h2>Summary</h2>") && summary.contains(&format!("<td>{map50:.3}</td>")),
        "the summary holds the held-out mAP50 {map50:.3}"
    );
    let late_cell = format!("<td>{late:.3}</td>");
    assert!(
        summary.contains(&late_cell),
        "the summary holds the late release {late:.3} s"
    );
    for raw in ["grasp_to_assistance_lag_s", "\"map50\"", "train/box_loss"] {
        assert!(
            !report.contains(raw),
            "raw data pasted into the report: {raw}"
        );
    }
    assert!(
        summary.contains(&format!(
            "{clean} of 5 recordings the training never saw were clean"
        )),
        "the summary states the gate per recording"
    );
    for link in [
        "../gate/scores.json",
        "../eval/metrics.json",
        "../train/results.csv",
        "../live/timeline.csv",
        "../sim/sweep.json",
    ] {
        assert!(
            report.contains(&format!("href=\"{link}\"")) && out.join("report").join(link).is_file(),
            "{link}"
        );
    }
    rendered_in_chromium(&out.join("report/index.html"), &format!("{map50:.3}"));
}

/// Chromium's headless shell, which `scripts/test` installs.
fn chromium() -> Option<std::path::PathBuf> {
    let path = std::env::var_os("PATH")?;
    [
        "chromium-headless-shell",
        "chromium",
        "chromium-browser",
        "google-chrome",
    ]
    .iter()
    .flat_map(|name| std::env::split_paths(&path).map(move |dir| dir.join(name)))
    .find(|p| p.is_file())
}

/// Open the report in a real browser: no script or console error, every figure decoded at the
/// size the page states, the tables hold `expected`; a screenshot is kept in the target folder.
fn rendered_in_chromium(index: &std::path::Path, expected: &str) {
    let Some(chrome) = chromium() else {
        eprintln!(
            "\n!!!!! SKIPPED: no Chromium (scripts/test installs chromium-headless-shell), the report was not rendered !!!!!\n"
        );
        return;
    };
    // A copy of the page with a probe that reports what the browser made of it.
    let probe = r#"<script>
window.__errors = [];
window.addEventListener('error', e => window.__errors.push(String(e.message || e.type)), true);
const origError = console.error; console.error = (...a) => { window.__errors.push(a.join(' ')); origError(...a); };
window.addEventListener('load', () => {
  const imgs = [...document.images];
  const bad = imgs.filter(i => !i.complete || i.naturalWidth === 0 || i.naturalWidth != i.getAttribute('width') || i.naturalHeight != i.getAttribute('height'));
  const cells = [...document.querySelectorAll('td')].map(t => t.textContent);
  const out = document.createElement('pre'); out.id = 'probe';
  out.textContent = 'PROBE images=' + imgs.length + ' bad=' + bad.length + ' errors=' + window.__errors.length + ' cells=' + cells.length + ' tables=' + document.querySelectorAll('table').length + ' [' + window.__errors.join('|') + '] CELLS ' + cells.join(';');
  document.body.appendChild(out);
});
</script>"#;
    let html =
        std::fs::read_to_string(index)
            .unwrap()
            .replacen("<head>", &format!("<head>\n{probe}"), 1);
    let probed = index.with_file_name("probed.html");
    std::fs::write(&probed, html).unwrap();
    let artefacts = std::path::Path::new(env!("CARGO_TARGET_TMPDIR"));
    let shot = artefacts.join("demo-report.png");
    let run = |extra: &[&str]| {
        std::process::Command::new(&chrome)
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--hide-scrollbars",
                "--allow-file-access-from-files",
                "--virtual-time-budget=10000",
                "--window-size=1280,6000",
            ])
            .args(extra)
            .arg(format!("file://{}", probed.display()))
            .output()
            .unwrap()
    };
    let dom = run(&["--dump-dom"]);
    let text = String::from_utf8_lossy(&dom.stdout).into_owned();
    // The probe's own source holds the words too: take its output element.
    let line = text
        .lines()
        .find_map(|l| l.split("<pre id=\"probe\">").nth(1))
        .unwrap_or_else(|| {
            panic!(
                "the probe did not run: {}",
                String::from_utf8_lossy(&dom.stderr)
            )
        });
    let field = |k: &str| {
        line.split(&format!("{k}="))
            .nth(1)
            .and_then(|v| v.split(' ').next())
            .and_then(|v| v.parse::<usize>().ok())
            .unwrap()
    };
    assert!(
        field("images") >= 6 && field("bad") == 0,
        "figures not decoded at their stated size: {line}"
    );
    assert_eq!(field("errors"), 0, "script or console errors: {line}");
    assert!(field("tables") >= 6, "{line}");
    assert!(
        line.split("CELLS ")
            .nth(1)
            .unwrap()
            .split(';')
            .any(|c| c == expected),
        "no cell holds {expected}: {line}"
    );
    let screenshot = run(&[&format!("--screenshot={}", shot.display())]);
    assert!(
        shot.is_file(),
        "no screenshot: {}",
        String::from_utf8_lossy(&screenshot.stderr)
    );
    let (w, h) = image::image_dimensions(&shot).unwrap();
    assert!(w >= 1000 && h >= 1000, "{w}x{h}");
    eprintln!("the rendered report: {}", shot.display());
}

#[test]
fn demo_refuses_an_unreadable_checkpoint_before_doing_any_work() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("junk.safetensors"), b"not a checkpoint").unwrap();
    for w in ["missing.safetensors", "junk.safetensors"] {
        let out = crate::util::gazegate_in(
            &["demo", "--quick", "--weights", w, "--out", "d"],
            dir.path(),
        );
        assert!(!out.status.success(), "{w}");
        let e = stderr(&out);
        assert!(e.contains(w), "{w}: {e}");
        assert!(
            !dir.path().join("d").exists(),
            "{w}: nothing made before the check"
        );
    }
}
