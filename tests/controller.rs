//! `gazegate sim`, `calibrate`, `control` and `board-sim` through the binary.

use std::path::Path;
use std::process::{Command, Stdio};

use crate::util::{gazegate, text};

#[test]
fn sim_writes_the_figure_csvs_and_prints_both_conditions() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim");
    let run = gazegate(&["sim", "--condition", "both", "--out", out.to_str().unwrap()]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let stdout = text(&run.stdout);
    assert!(
        stdout.lines().any(|l| l.starts_with("EC2"))
            && stdout.lines().any(|l| l.starts_with("EC3")),
        "{stdout}"
    );
    for f in ["stooping.png", "sim_ec2.csv", "sim_ec3.csv", "metrics.json"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let metrics: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap();
    let lag = |c: &str| metrics[c]["grasp_to_assistance_lag_s"].as_f64().unwrap();
    assert!(lag("ec3") < lag("ec2"));
}

/// Slow bend/stand cycles as an encoder log: 1.5 s upright, 2 s down, 1.5 s bent, 2 s up.
fn encoder_log(path: &Path) {
    let mut csv = String::from("t_s,theta_rad,current_a\n");
    let mut t: f64 = 0.0;
    while t < 3.0 * 7.0 + 1.5 {
        let p = t % 7.0;
        let s = |u: f64| u * u * (3.0 - 2.0 * u);
        let theta = if p < 1.5 {
            0.1
        } else if p < 3.5 {
            0.1 + 1.0 * s((p - 1.5) / 2.0)
        } else if p < 5.0 {
            1.1
        } else {
            1.1 - 1.0 * s((p - 5.0) / 2.0)
        };
        csv.push_str(&format!("{t:.3},{theta:.5},0.0\n"));
        t += 0.01;
    }
    std::fs::write(path, csv).unwrap();
}

/// A folder with an encoder log (`encoder.csv`) and a profile (`user.json`) of `body` (JSON).
fn calibration_inputs(body: &str) -> (tempfile::TempDir, std::path::PathBuf, std::path::PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let (log, profile) = (dir.path().join("encoder.csv"), dir.path().join("user.json"));
    encoder_log(&log);
    std::fs::write(&profile, body).unwrap();
    (dir, log, profile)
}

#[test]
fn calibrate_stores_thresholds_in_the_profile_and_leaves_the_log_alone() {
    let (_dir, log, profile) = calibration_inputs(r#"{"body_mass_kg": 70, "height_m": 1.70}"#);
    let before = std::fs::read(&log).unwrap();
    let run = gazegate(&[
        "calibrate",
        "--log",
        log.to_str().unwrap(),
        "--profile",
        profile.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let p: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&profile).unwrap()).unwrap();
    // Plateaus 0.1 and 1.1 rad, each threshold 3 degrees (0.0524 rad) inside its plateau.
    let stand = p["thresholds"]["theta_stand_rad"].as_f64().unwrap();
    let bend = p["thresholds"]["theta_bend_rad"].as_f64().unwrap();
    assert!(
        (stand - 0.1524).abs() < 0.01 && (bend - 1.0476).abs() < 0.01,
        "{p}"
    );
    assert_eq!(p["body_mass_kg"].as_f64(), Some(70.0));
    assert_eq!(
        std::fs::read(&log).unwrap(),
        before,
        "the input log is not modified"
    );

    std::fs::write(&log, "t_s,theta_rad\n0.0,0.1\n0.01,oops\n").unwrap();
    refused(
        &["calibrate", "--log", arg(&log), "--profile", arg(&profile)],
        "encoder.csv:3",
    );
}

#[test]
fn control_on_the_simulated_device_logs_every_tick() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("ticks.csv");
    let run = gazegate(&[
        "control",
        "--device",
        "sim",
        "--fast",
        "--duration-s",
        "2",
        "--log",
        log.to_str().unwrap(),
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let csv = std::fs::read_to_string(&log).unwrap();
    let mut lines = csv.lines();
    assert!(
        lines
            .next()
            .unwrap()
            .starts_with("t_s,theta_rad,omega_rad_s")
    );
    // 2 s at 1 kHz.
    assert_eq!(lines.count(), 2000);
    assert!(
        text(&run.stdout).contains("2000 ticks"),
        "{}",
        text(&run.stdout)
    );
}

#[test]
fn control_realtime_reports_each_switch_and_the_overruns() {
    let run = gazegate(&[
        "control",
        "--device",
        "sim",
        "--duration-s",
        "0.3",
        "--realtime",
    ]);
    assert!(run.status.success(), "{}", text(&run.stderr));
    let stderr = text(&run.stderr);
    // Granted or refused depends on the machine; either way each switch is reported.
    for switch in [
        "memory lock: ",
        "SCHED_FIFO: ",
        "CPU pinning: ",
        "1 ns timer slack: ",
    ] {
        assert!(
            stderr
                .lines()
                .any(|l| l.starts_with(&format!("realtime: {switch}"))),
            "{switch} not reported: {stderr}"
        );
    }
    assert!(
        text(&run.stdout).contains(" overruns ("),
        "{}",
        text(&run.stdout)
    );
    let fast = gazegate(&["control", "--device", "sim", "--fast", "--realtime"]);
    assert_eq!(
        fast.status.code(),
        Some(2),
        "simulated time has no real-time thread"
    );
}

#[test]
fn control_reaches_the_board_simulator_over_udp() {
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let mut board = Command::new(env!("CARGO_BIN_EXE_gazegate"))
        .args([
            "board-sim",
            "--port",
            &port.to_string(),
            "--duration-s",
            "20",
        ])
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    std::thread::sleep(std::time::Duration::from_millis(200));
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("ticks.csv");
    let device = format!("udp://127.0.0.1:{port}");
    let run = gazegate(&[
        "control",
        "--device",
        &device,
        "--duration-s",
        "1",
        "--log",
        log.to_str().unwrap(),
    ]);
    let _ = board.kill();
    let _ = board.wait();
    assert!(run.status.success(), "{}", text(&run.stderr));
    let rows = std::fs::read_to_string(&log).unwrap().lines().count() - 1;
    assert!(rows > 100, "{rows} ticks in 1 s");

    let bad = gazegate(&["control", "--device", "tcp://nowhere"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(text(&bad.stderr).contains("udp://"));
}

/// `metrics.json` of a `sim` run in `out`.
fn sim_metrics(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("metrics.json")).unwrap()).unwrap()
}

/// Run `gazegate ARGV`, which must succeed; its stdout and stderr.
fn ok(argv: &[&str]) -> (String, String) {
    let run = gazegate(argv);
    assert!(run.status.success(), "{argv:?}: {}", text(&run.stderr));
    (text(&run.stdout), text(&run.stderr))
}

/// Run `gazegate ARGV`, which must fail with exit code 2 and `needle` in its stderr.
fn refused(argv: &[&str], needle: &str) {
    let run = gazegate(argv);
    assert_eq!(run.status.code(), Some(2), "{argv:?}");
    let stderr = text(&run.stderr);
    assert!(stderr.contains(needle), "{argv:?}: {stderr}");
}

/// A path as the `&str` an argument list takes.
fn arg(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn sim_runs_ec3_from_the_detector_through_the_service_and_from_its_timeline() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    let (onnx, rec) = (root.join("m.onnx"), root.join("rec"));
    let pretrained = crate::util::pretrained();
    let names = "box-grasped,box-not-grasped";
    ok(&[
        "export",
        "--weights",
        arg(&pretrained),
        "--imgsz",
        "256",
        "--dynamic",
        "--names",
        names,
        "--out",
        arg(&onnx),
    ]);
    // A recording on the task's timeline: grasp at 2.6 s, release at 7.3 s.
    ok(&["dataset", "record", "--out", arg(&rec)]);
    let served = root.join("served");
    let (stdout, _) = ok(&[
        "sim",
        "--model",
        arg(&onnx),
        "--recording",
        arg(&rec),
        "--out",
        arg(&served),
    ]);
    assert!(stdout.contains("rising /"), "{stdout}");
    let m = sim_metrics(&served);
    // The detector's gate (N_on frames of gaze on the held carton, then the service's
    // latency) brings the box term in after the grasp, well before posture alone.
    let onset = m["ec3"]["box_onset_lag_s"]
        .as_f64()
        .expect("the box term came");
    assert!(onset > 0.0 && onset < 1.0, "{m}");
    assert_eq!(
        m["ec3"]["premature_assistance_s"].as_f64(),
        Some(0.0),
        "{m}"
    );
    let lag = |c: &str| m[c]["grasp_to_assistance_lag_s"].as_f64().unwrap();
    assert!(lag("ec3") < lag("ec2"), "{m}");
    // The service's timeline went to the output folder, as `gazegate replay` writes it; fed
    // back as the gate it gives the same run.
    let again = root.join("again");
    let timeline = served.join("timeline.csv");
    ok(&[
        "sim",
        "--gate-timeline",
        arg(&timeline),
        "--out",
        arg(&again),
    ]);
    let onset2 = sim_metrics(&again)["ec3"]["box_onset_lag_s"]
        .as_f64()
        .unwrap();
    // The CSV rounds times to 0.1 ms and latencies to 10 us.
    assert!((onset - onset2).abs() < 0.002, "{onset} vs {onset2}");
}

/// A timeline CSV in `gazegate replay`'s columns for the default task, 25 fps, the gate on
/// over `[on, off)`, every decision 20 ms after its frame.
fn timeline_csv(path: &Path, on: f64, off: f64) {
    let mut csv = String::from(
        "frame,timestamp_s,image,gaze_x_px,gaze_y_px,gaze_status,chi_plus,chi_minus,r_on,r_off,gate,edge,latency_ms\n",
    );
    for i in 0..250 {
        let t = i as f64 * 0.04;
        let gate = u8::from(t >= on && t < off);
        csv.push_str(&format!(
            "{i},{t:.4},VIDEO#{i},320.00,240.00,valid,{gate},0,0.0,0.0,{gate},,20.00\n"
        ));
    }
    std::fs::write(path, csv).unwrap();
}

#[test]
fn sim_from_a_timeline_with_an_early_edge_reports_premature_assistance() {
    let dir = tempfile::tempdir().unwrap();
    let timeline = dir.path().join("timeline.csv");
    // The default task grasps at 2.6 s and releases at 7.3 s; this gate rises at 2.0 s.
    timeline_csv(&timeline, 2.0, 7.6);
    let out = dir.path().join("sim");
    let argv = ["sim", "--gate-timeline", arg(&timeline), "--out", arg(&out)];
    ok(&argv);
    let m = sim_metrics(&out);
    assert!(
        m["ec3"]["premature_assistance_s"].as_f64().unwrap() > 0.2,
        "{m}"
    );
    assert!(m["ec3"]["box_onset_lag_s"].as_f64().unwrap() < -0.2, "{m}");
    // A bad row is named by file and line.
    let bad = "timestamp_s,gate,latency_ms\n0.00,0,20\n0.04,maybe,20\n";
    std::fs::write(&timeline, bad).unwrap();
    refused(&argv, "timeline.csv:3");
}

#[test]
fn sim_gate_errors_from_the_command_line_show_in_the_figures() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim");
    // An early edge (0.4 s before the grasp) and a false "on" while upright before the bend.
    ok(&[
        "sim",
        "--condition",
        "ec3",
        "--gate-latency-s",
        "-0.4",
        "--gate-off-latency-s",
        "0.25",
        "--false-on",
        "-2.5,0.3",
        "--gate-dropout",
        "0.2",
        "--out",
        arg(&out),
    ]);
    let m = sim_metrics(&out);
    assert!(
        m["ec3"]["premature_assistance_s"].as_f64().unwrap() > 0.1,
        "{m}"
    );
    refused(
        &["sim", "--false-on", "soon", "--out", arg(&out)],
        "START,DURATION",
    );
}

#[test]
fn a_profile_whose_assistance_cannot_fit_the_limit_is_warned_at_calibration_and_refused_at_start() {
    let (dir, log, profile) = calibration_inputs(r#"{"body_mass_kg": 110, "height_m": 1.90}"#);
    // The thresholds are a measurement: written, with a warning.
    let (_, warning) = ok(&["calibrate", "--log", arg(&log), "--profile", arg(&profile)]);
    for part in ["warning:", "max_torque_nm", "gamma <="] {
        assert!(warning.contains(part), "{part}: {warning}");
    }
    let p = arg(&profile);
    let sim_out = dir.path().join("sim");
    let control = [
        "control",
        "--device",
        "sim",
        "--fast",
        "--duration-s",
        "0.5",
        "--profile",
        p,
    ];
    refused(&control, "does not fit the torque limit");
    refused(
        &["sim", "--profile", p, "--out", arg(&sim_out)],
        "does not fit the torque limit",
    );
    // With the gamma the warning names, it starts.
    let gamma: f64 = warning
        .split("gamma <= ")
        .nth(1)
        .and_then(|r| r.split(|c: char| !(c.is_ascii_digit() || c == '.')).next())
        .and_then(|g| g.parse().ok())
        .expect("a gamma in the warning");
    let params = dir.path().join("params.json");
    std::fs::write(
        &params,
        format!(r#"{{"assistance": {{"gamma": {gamma}}}}}"#),
    )
    .unwrap();
    let mut with_params = control.to_vec();
    with_params.extend(["--params", arg(&params)]);
    ok(&with_params);
}
