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

#[test]
fn calibrate_stores_thresholds_in_the_profile_and_leaves_the_log_alone() {
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("encoder.csv");
    let profile = dir.path().join("user.json");
    encoder_log(&log);
    let before = std::fs::read(&log).unwrap();
    std::fs::write(&profile, r#"{"body_mass_kg": 70, "height_m": 1.70}"#).unwrap();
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
    let run = gazegate(&[
        "calibrate",
        "--log",
        log.to_str().unwrap(),
        "--profile",
        profile.to_str().unwrap(),
    ]);
    assert_eq!(run.status.code(), Some(2));
    assert!(
        text(&run.stderr).contains("encoder.csv:3"),
        "{}",
        text(&run.stderr)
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
