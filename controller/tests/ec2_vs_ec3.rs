//! The paper's comparison (SPEC 6): vision-gated assistance (EC3) rises at the grasp, well
//! before posture alone (EC2) can tell the user is lifting, and state 1 is shorter. The
//! simulated user responds to the device, so the numbers are the model's findings: the motion,
//! the user's effort and the timing change with the assistance, its timing and its stiffness.

use gazegate_controller::{
    Condition, GateSweep, ScriptedGate, SimClock, SimRun, SimSetup, State, simulate, simulate_with,
    sweep_gate, write_outputs,
};

#[test]
fn ec3_assists_at_the_grasp_and_shortens_state_1() {
    let setup = SimSetup::default();
    let ec2 = simulate(&setup, Condition::Ec2).unwrap();
    let ec3 = simulate(&setup, Condition::Ec3).unwrap();
    let t_tau = setup.params.assistance.t_tau_s;
    let lag3 = ec3
        .metrics
        .grasp_to_assistance_lag_s
        .expect("EC3 reaches state 2");
    let lag2 = ec2
        .metrics
        .grasp_to_assistance_lag_s
        .expect("EC2 reaches state 2");
    // EC3: the gate latency (0.25 s) plus at most one gate frame (0.04 s).
    assert!(
        lag3 < 0.5 * t_tau,
        "EC3 lag {lag3} s is not well under T_tau = {t_tau} s"
    );
    assert!(lag3 >= setup.task.gate_on_latency_s - 1e-9);
    // EC2 waits for the user to be nearly upright again.
    assert!(lag2 > 1.0, "EC2 lag {lag2} s");
    assert!(
        ec3.metrics.time_in_state1_s < ec2.metrics.time_in_state1_s - 0.5,
        "state 1: EC3 {} s vs EC2 {} s",
        ec3.metrics.time_in_state1_s,
        ec2.metrics.time_in_state1_s
    );
    // From the onset the applied assistance climbs: by half a ramp later it is up by several N m.
    let assist_at = |r: &gazegate_controller::SimRun, t: f64| {
        -r.rows
            .iter()
            .find(|x| x.tick.t_s >= t)
            .unwrap()
            .applied_tau_nm
    };
    let onset = ec3.events.grasp_s + lag3;
    let rise = assist_at(&ec3, onset + 0.5 * t_tau) - assist_at(&ec3, onset);
    assert!(
        rise > 3.0,
        "EC3 assistance rose by only {rise} N m in T_tau / 2 after the onset"
    );
    // The assistance is actually rising during the lift in EC3 and not in EC2.
    let e = ec3.events;
    let mid_lift = |r: &gazegate_controller::SimRun| {
        let row = r
            .rows
            .iter()
            .find(|x| x.tick.t_s >= 0.5 * (e.lift_start_s + e.lift_end_s))
            .unwrap();
        -row.applied_tau_nm
    };
    assert!(
        mid_lift(&ec3) > 10.0 && mid_lift(&ec2) < 2.0,
        "mid-lift assistance EC3 {} EC2 {}",
        mid_lift(&ec3),
        mid_lift(&ec2)
    );
    // Less effort for the user while lifting, no box term before the grasp, and the box term
    // off within the gate's own off-latency (plus a frame) after the release.
    assert!(
        ec3.metrics.lift_rms_user_nm < ec2.metrics.lift_rms_user_nm - 5.0,
        "{:?} {:?}",
        ec3.metrics,
        ec2.metrics
    );
    assert!(
        ec3.metrics.lift_peak_user_nm < ec2.metrics.lift_peak_user_nm,
        "{:?}",
        ec3.metrics
    );
    assert_eq!(ec3.metrics.premature_assistance_count, 0);
    assert!(
        ec3.metrics.late_release_s <= setup.task.gate_off_latency_s + 0.041,
        "{:?}",
        ec3.metrics
    );
    // The user feels the device: the two conditions do not move alike.
    let apart = ec2
        .rows
        .iter()
        .zip(&ec3.rows)
        .map(|(a, b)| (a.tick.theta_rad - b.tick.theta_rad).abs())
        .fold(0.0, f64::max);
    assert!(
        apart > 0.01,
        "EC2 and EC3 trunk angles differ by at most {apart} rad"
    );
    // EC2 never uses the box term.
    assert!(ec2.rows.iter().all(|r| r.tick.alpha_b == 0.0));
    assert!(
        ec3.rows
            .iter()
            .any(|r| r.tick.alpha_b == 1.0 && r.tick.state == State::StandWithBox)
    );

    let dir = tempfile::tempdir().unwrap();
    let written = write_outputs(dir.path(), &[ec2, ec3]).unwrap();
    let png = std::fs::read(dir.path().join("stooping.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    let csv = std::fs::read_to_string(dir.path().join("sim_ec3.csv")).unwrap();
    let header = csv.lines().next().unwrap();
    assert!(
        header.starts_with("t_s,theta_rad")
            && header.ends_with("human_torque_nm,intended_theta_rad,holding"),
        "{header}"
    );
    let cols = header.split(',').count();
    assert!(csv.lines().skip(1).all(|l| l.split(',').count() == cols));
    assert_eq!(written.len(), 3);
}

fn ec3_with_gate(setup: &SimSetup, gate: ScriptedGate) -> SimRun {
    let mut gate = gate;
    simulate_with(setup, Condition::Ec3, &mut gate, &mut SimClock::default()).unwrap()
}

#[test]
fn a_gate_that_rises_before_the_grasp_is_reported_as_premature_with_a_negative_lag() {
    let setup = SimSetup::default();
    let e = setup.task.events();
    // The gaze lingers on the box and the gate rises 0.6 s before the hands close on it.
    let early = ec3_with_gate(
        &setup,
        ScriptedGate::new(vec![(e.grasp_s - 0.6, e.release_s + 0.25)], 0.04),
    );
    let m = early.metrics;
    assert_eq!(m.premature_assistance_count, 1, "{m:?}");
    assert!((m.premature_assistance_s - 0.6).abs() < 0.05, "{m:?}");
    assert!(m.grasp_to_assistance_lag_s.unwrap() < -0.5, "{m:?}");
    // A gate that stays on 2 s after the release: late release, seen as such.
    let late = ec3_with_gate(
        &setup,
        ScriptedGate::new(vec![(e.grasp_s + 0.25, e.release_s + 2.0)], 0.04),
    );
    assert!(late.metrics.late_release_s > 0.9, "{:?}", late.metrics);
}

#[test]
fn a_wrong_stiffness_changes_the_motion_and_the_users_effort() {
    let setup = SimSetup::default();
    let normal = simulate(&setup, Condition::Ec3).unwrap().metrics;
    let mut stiff = setup.clone();
    stiff.params.admittance.k_hard_nm_per_rad = 400.0;
    let stiff = simulate(&stiff, Condition::Ec3).unwrap().metrics;
    // Ten times the paper's K: the leading spring shoves the trunk off the intended path and
    // the user works harder to lift against it.
    assert!(
        stiff.tracking_max_rad > normal.tracking_max_rad + 0.01
            && stiff.lift_rms_user_nm > normal.lift_rms_user_nm + 2.0,
        "K 400: {stiff:?}\nK 40: {normal:?}"
    );
}

#[test]
fn the_latency_sweep_finds_where_vision_stops_beating_posture() {
    let setup = SimSetup::default();
    let sweep = GateSweep {
        latencies_s: vec![0.1, 0.5, 1.0, 2.0],
        dropouts: vec![0.0, 0.9],
        seed: 7,
    };
    let report = sweep_gate(&setup, &sweep).unwrap();
    let ec2_lag = report.ec2.grasp_to_assistance_lag_s.unwrap();
    for p in &report.points {
        eprintln!(
            "latency {:.2} dropout {:.1}: lag {:?} lift peak {:.1} (EC2 {:.1}) beats {}",
            p.latency_s,
            p.dropout,
            p.ec3.grasp_to_assistance_lag_s,
            p.ec3.lift_peak_user_nm,
            report.ec2.lift_peak_user_nm,
            p.beats_ec2
        );
    }
    let at = |l: f64, d: f64| {
        report
            .points
            .iter()
            .find(|p| p.latency_s == l && p.dropout == d)
            .unwrap()
    };
    assert!(at(0.1, 0.0).beats_ec2 && at(0.5, 0.0).beats_ec2);
    // Later than posture alone can tell, the gate adds nothing: EC3 falls back to EC2's lag.
    assert!(2.0 > ec2_lag);
    let late = at(2.0, 0.0);
    assert!(!late.beats_ec2, "{late:?}");
    assert!(
        (late.ec3.grasp_to_assistance_lag_s.unwrap() - ec2_lag).abs() < 0.05,
        "{late:?}"
    );
    let even = report.break_even_latency_s(0.0).unwrap();
    assert!(even > 0.5 && even <= 2.0, "{even}");
    // Losing 90 % of the decisions makes the gate stale (posture-only) most of the time.
    let lossy = at(0.1, 0.9);
    assert!(
        lossy.ec3.lift_peak_user_nm > at(0.1, 0.0).ec3.lift_peak_user_nm,
        "{lossy:?}"
    );
}
