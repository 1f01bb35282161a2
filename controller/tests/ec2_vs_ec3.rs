//! The paper's comparison (SPEC 6, issue 7 "Show"): vision-gated assistance (EC3) rises at the
//! grasp, well before posture alone (EC2) can tell the user is lifting, and state 1 is shorter.

use gazegate_controller::{Condition, SimSetup, State, simulate, write_outputs};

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
    // Less residual effort for the user while lifting.
    assert!(ec3.metrics.lift_residual_rms_nm < ec2.metrics.lift_residual_rms_nm);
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
        header.starts_with("t_s,theta_rad") && header.ends_with("human_torque_nm,holding"),
        "{header}"
    );
    let cols = header.split(',').count();
    assert!(csv.lines().skip(1).all(|l| l.split(',').count() == cols));
    assert_eq!(written.len(), 3);
}
