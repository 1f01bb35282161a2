//! The paper's comparison (SPEC 6): vision-gated assistance (EC3) rises at the grasp, well
//! before posture alone (EC2) can tell the user is lifting, and state 1 is shorter. The
//! simulated user responds to the device, so the numbers are the model's findings: the motion,
//! the user's effort and the timing change with the assistance, its timing and its stiffness.

use gazegate_controller::{
    Burst, Condition, GateSweep, OPPOSING_BOUND_NM, ScriptedGate, SimClock, SimRun, SimSetup,
    State, simulate, simulate_with, sweep_gate, write_outputs,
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
        row.metric_sample().support_nm
    };
    assert!(
        mid_lift(&ec3) > 10.0 && mid_lift(&ec2) < 0.5,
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
    // The box term reaches the user until its ramp-out falls under the threshold: the gate's
    // off-latency (plus a frame) and most of T_tau, never more.
    let late = ec3.metrics.late_release_s;
    let off = setup.task.gate_off_latency_s;
    assert!(
        late > off + 0.5 * t_tau && late <= off + 0.041 + t_tau,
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
    assert_eq!(ec2.metrics.box_onset_lag_s, None);
    assert_eq!(ec2.metrics.late_release_s, 0.0);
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
            && header
                .ends_with("device_tau_nm,opposing_nm,human_torque_nm,intended_theta_rad,holding"),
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
    // The box term needs the FSM in state 1 (reached at theta_bend, 0.6 s before the grasp)
    // and then a seventh of its 7 N m to reach the threshold (0.2 s of its ramp): premature
    // for about 0.35 s.
    assert_eq!(m.premature_assistance_count, 1, "{m:?}");
    assert!(
        m.premature_assistance_s > 0.3 && m.premature_assistance_s < 0.6,
        "{m:?}"
    );
    assert!(m.box_onset_lag_s.unwrap() < -0.3, "{m:?}");
    // The lift's assistance was already rising when the user came to rest at the box.
    assert!(m.grasp_to_assistance_lag_s.unwrap() < -0.25, "{m:?}");
    // A gate that stays on 2 s after the release: the box term stays until the user is upright
    // again (the posture trigger 3 -> 0 ends it, 1.5 s after the release), plus its ramp-out.
    let late = ec3_with_gate(
        &setup,
        ScriptedGate::new(vec![(e.grasp_s + 0.25, e.release_s + 2.0)], 0.04),
    );
    let clean = simulate(&setup, Condition::Ec3).unwrap().metrics;
    assert!(
        late.metrics.late_release_s > 1.5
            && late.metrics.late_release_s > clean.late_release_s + 0.8,
        "{:?}",
        late.metrics
    );
}

#[test]
fn a_false_edge_from_the_error_model_shows_up_as_premature_seconds() {
    let mut setup = SimSetup::default();
    let clean = simulate(&setup, Condition::Ec3).unwrap().metrics;
    assert_eq!(clean.premature_assistance_s, 0.0, "{clean:?}");
    // 0.2 s of false "on" while bent over the box, 0.35 s before the hands close on it.
    setup.gate_errors.false_on = vec![Burst {
        from_grasp_s: -0.35,
        duration_s: 0.2,
    }];
    let m = simulate(&setup, Condition::Ec3).unwrap().metrics;
    assert_eq!(m.premature_assistance_count, 1, "{m:?}");
    // The box term's ramp reaches the threshold near the burst's end and falls under it as
    // the burst ends: a short burst still shows.
    assert!(m.premature_assistance_s > 0.05, "{m:?}");
    // An early edge through the task itself (a negative latency is no longer refused): on
    // 0.4 s before the grasp, the box term reaches the threshold 0.2 s later.
    let mut early = SimSetup::default();
    early.task.gate_on_latency_s = -0.4;
    let m = simulate(&early, Condition::Ec3).unwrap().metrics;
    assert!(
        m.premature_assistance_s > 0.1 && m.box_onset_lag_s.unwrap() < -0.1,
        "{m:?}"
    );
}

#[test]
fn with_gamma_zero_every_assistance_benefit_reads_zero() {
    let mut setup = SimSetup::default();
    setup.params.assistance.gamma = 0.0;
    let ec2 = simulate(&setup, Condition::Ec2).unwrap();
    let ec3 = simulate(&setup, Condition::Ec3).unwrap();
    for m in [&ec2.metrics, &ec3.metrics] {
        assert_eq!(m.grasp_to_assistance_lag_s, None, "{m:?}");
        assert_eq!(m.box_onset_lag_s, None, "{m:?}");
        assert_eq!(m.premature_assistance_count, 0);
        assert_eq!(m.premature_assistance_s, 0.0);
        assert_eq!(m.late_release_s, 0.0);
        assert_eq!(m.peak_assistance_nm, 0.0);
        assert_eq!(m.mean_assistance_nm, 0.0);
    }
    // The FSM still takes the gate's shortcut, but nothing reaches the user: the two conditions
    // move alike and cost the user the same.
    assert!(ec3.metrics.time_in_state1_s < ec2.metrics.time_in_state1_s - 0.5);
    let (a, b) = (&ec2.metrics, &ec3.metrics);
    assert_eq!(a.lift_peak_user_nm, b.lift_peak_user_nm);
    assert_eq!(a.lift_rms_user_nm, b.lift_rms_user_nm);
    assert!(
        ec2.rows
            .iter()
            .zip(&ec3.rows)
            .all(|(x, y)| x.tick.theta_rad == y.tick.theta_rad)
    );
    // A whole sweep with gamma = 0: vision never beats posture.
    let sweep = GateSweep {
        latencies_s: vec![0.0, 0.25],
        dropouts: vec![0.0],
        ..GateSweep::default()
    };
    let report = sweep_gate(&setup, &sweep).unwrap();
    assert!(report.points.iter().all(|p| !p.beats_ec2));
    assert!(report.cases.iter().all(|c| !c.beats_ec2));
    assert!(
        report
            .all_ec3()
            .all(|m| m.late_release_s == 0.0 && m.premature_assistance_s == 0.0)
    );
}

#[test]
fn the_device_never_pushes_against_the_users_motion_in_any_task_or_sweep_point() {
    let setup = SimSetup::default();
    let mut worst: Vec<(String, f64)> = Vec::new();
    for c in [Condition::Ec2, Condition::Ec3] {
        let run = simulate(&setup, c).unwrap();
        // The per-tick figure and the run's peak agree.
        let peak = run.rows.iter().map(|r| r.opposing_nm()).fold(0.0, f64::max);
        assert!((peak - run.metrics.opposing_peak_nm).abs() < 1e-9);
        // Before the fix: 12.4 N m of flexion torque during EC2's lift, for 1.97 s.
        let lift = run
            .rows
            .iter()
            .filter(|r| r.tick.omega_rad_s < -0.5)
            .map(|r| r.device_tau_nm)
            .fold(f64::NEG_INFINITY, f64::max);
        assert!(
            lift < OPPOSING_BOUND_NM,
            "{c:?}: {lift} N m of flexion while lifting"
        );
        worst.push((c.name().into(), run.metrics.opposing_peak_nm));
    }
    let report = sweep_gate(&setup, &GateSweep::default()).unwrap();
    for p in &report.points {
        worst.push((
            format!("{} s / {}", p.latency_s, p.dropout),
            p.ec3.opposing_peak_nm,
        ));
    }
    for c in &report.cases {
        worst.push((c.name.clone(), c.ec3.opposing_peak_nm));
    }
    // Other users and a faster task too.
    for (mass, height, move_s) in [(55.0, 1.60, 1.2), (90.0, 1.85, 1.2), (75.0, 1.75, 0.8)] {
        let mut other = SimSetup::default();
        other.profile.body_mass_kg = mass;
        other.profile.height_m = height;
        other.task.move_s = move_s;
        for c in [Condition::Ec2, Condition::Ec3] {
            let m = simulate(&other, c).unwrap().metrics;
            worst.push((
                format!("{mass} kg, {move_s} s moves, {c:?}"),
                m.opposing_peak_nm,
            ));
        }
    }
    let (name, peak) = worst
        .iter()
        .cloned()
        .fold((String::new(), 0.0), |a, b| if b.1 > a.1 { b } else { a });
    assert!(
        peak < OPPOSING_BOUND_NM,
        "{name}: {peak} N m against the user's motion"
    );
}

#[test]
fn a_wrong_stiffness_changes_the_motion_and_pushes_against_the_user() {
    let setup = SimSetup::default();
    let normal = simulate(&setup, Condition::Ec3).unwrap().metrics;
    let mut stiff = setup.clone();
    stiff.params.admittance.k_hard_nm_per_rad = 400.0;
    let stiff = simulate(&stiff, Condition::Ec3).unwrap().metrics;
    // Ten times the paper's K: the leading spring (up to 28 N m) shoves the trunk off the
    // intended path, the user's effort changes, and at the reversals it pushes against them
    // beyond the bound the paper's K keeps.
    assert!(
        stiff.tracking_max_rad > normal.tracking_max_rad + 0.01
            && (stiff.lift_rms_user_nm - normal.lift_rms_user_nm).abs() > 1.0
            && stiff.opposing_peak_nm > OPPOSING_BOUND_NM
            && normal.opposing_peak_nm < OPPOSING_BOUND_NM,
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
        cases: Vec::new(),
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
