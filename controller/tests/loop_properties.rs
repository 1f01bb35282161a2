//! Property tests over whole simulated runs (controller + safety wrapper + simulated user):
//! torque and rate limits hold, assistance is continuous across every FSM transition, and a
//! stale or dropped gate removes the box term within the configured time.

use gazegate_controller::{
    AssistanceBudget, Condition, ControllerParams, Outage, SimRun, SimSetup, State, StoopTask,
    simulate,
};
use proptest::prelude::*;

/// A shortened task (keeps each case fast) with randomised timing.
fn task(move_s: f64, dwell_s: f64, carry_s: f64, latency_s: f64) -> StoopTask {
    StoopTask {
        stand_start_s: 0.5,
        move_s,
        dwell_s,
        grasp_after_s: 0.5 * dwell_s,
        carry_s,
        stand_end_s: 0.5,
        gate_on_latency_s: latency_s,
        gate_off_latency_s: latency_s,
        ..StoopTask::default()
    }
}

fn run(setup: &SimSetup, condition: Condition) -> SimRun {
    simulate(setup, condition).expect("simulation runs")
}

fn check_limits_and_continuity(
    run: &SimRun,
    params: &ControllerParams,
) -> Result<(), TestCaseError> {
    let dt = params.dt_s();
    let s = &params.safety;
    let mut prev = 0.0;
    let mut prev_support = 0.0;
    for (i, r) in run.rows.iter().enumerate() {
        let tau = r.applied_tau_nm;
        prop_assert!(
            tau.abs() <= s.max_torque_nm + 1e-9,
            "|tau| = {} at {}",
            tau.abs(),
            r.tick.t_s
        );
        prop_assert!(
            (tau - prev).abs() <= s.max_torque_rate_nm_per_s * dt + 1e-9,
            "rate {} N m/s at {}",
            (tau - prev) / dt,
            r.tick.t_s
        );
        if i > 0 && r.tick.trigger.is_some() {
            // A jump would be the size of the reference change (tens of N m); the ramp starts
            // from the switching value, so one tick moves it by at most the reference's own
            // drift with theta plus a sliver of the smoothstep.
            let step = (r.tick.support_nm - prev_support).abs();
            prop_assert!(
                step < 0.1,
                "support jumps by {step} N m at the transition at {} s",
                r.tick.t_s
            );
        }
        prev = tau;
        prev_support = r.tick.support_nm;
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, .. ProptestConfig::default() })]

    #[test]
    fn torque_and_rate_stay_within_limits_and_transitions_are_continuous(
        move_s in 0.6f64..1.4,
        dwell_s in 0.4f64..1.0,
        carry_s in 0.3f64..1.2,
        latency_s in 0.05f64..0.6,
        max_torque in 10.0f64..50.0,
        rate in 40.0f64..500.0,
        ec3 in any::<bool>(),
    ) {
        let mut setup = SimSetup { task: task(move_s, dwell_s, carry_s, latency_s), ..SimSetup::default() };
        setup.params.safety.max_torque_nm = max_torque;
        setup.params.safety.max_torque_rate_nm_per_s = rate;
        // A limit the paper's gamma cannot fit is refused at start: run at the largest gamma
        // that fits, so the assistance peaks at the limit and the tracking term goes beyond it.
        let thresholds = setup.profile.thresholds.unwrap();
        let fit = AssistanceBudget::of(&setup.params, &setup.profile, thresholds).gamma_that_fits();
        setup.params.assistance.gamma = fit.min(0.25);
        let condition = if ec3 { Condition::Ec3 } else { Condition::Ec2 };
        let r = run(&setup, condition);
        prop_assert!(r.rows.iter().any(|x| x.tick.trigger.is_some()), "the task crosses the thresholds");
        check_limits_and_continuity(&r, &setup.params)?;
    }

    #[test]
    fn a_stale_or_dropped_gate_removes_the_box_term_within_the_configured_time(
        into_carry in 0.0f64..1.0,
        max_age in 0.05f64..0.5,
        dropped in any::<bool>(),
    ) {
        let mut setup = SimSetup { task: task(1.0, 0.8, 2.5, 0.2), ..SimSetup::default() };
        setup.params.safety.gate_max_age_s = max_age;
        let e = setup.task.events();
        // Fail while carrying the box, with the box term on.
        let at_s = e.lift_end_s + into_carry;
        setup.outage = Some(if dropped { Outage::Dropped { at_s } } else { Outage::Silent { at_s } });
        let r = run(&setup, Condition::Ec3);
        let p = &setup.params;
        let before = r.rows.iter().rev().find(|x| x.tick.t_s < at_s).unwrap();
        prop_assert_eq!(before.tick.alpha_b, 1.0, "box term on before the outage");
        let limit = at_s + p.safety.box_term_fallback_s(&p.assistance);
        let dt = p.dt_s();
        let view_deadline = at_s + if dropped { 0.0 } else { max_age } + setup.task.gate_period_s + 2.0 * dt;
        for x in r.rows.iter().filter(|x| x.tick.t_s >= view_deadline) {
            prop_assert_eq!(x.tick.alpha_b, 0.0, "alpha_b still on at {} s", x.tick.t_s);
        }
        let window_has_transition = r.rows.iter().any(|x| x.tick.t_s >= at_s && x.tick.t_s <= limit + 2.0 * dt && x.tick.trigger.is_some());
        let settled = r.rows.iter().find(|x| x.tick.t_s >= limit + setup.task.gate_period_s + 2.0 * dt).unwrap();
        if !window_has_transition {
            let posture_only = p.assistance.gamma * settled.tick.alpha_w * settled.tick.tau_w_nm;
            prop_assert!((settled.tick.support_nm - posture_only).abs() < 1e-6,
                "support {} vs posture-only {} at {} s", settled.tick.support_nm, posture_only, settled.tick.t_s);
            prop_assert_eq!(settled.tick.state, State::StandWithBox, "posture-only keeps the FSM going");
        }
    }
}

/// The gRPC seam: a publisher (what the stream client will own) feeds a `SharedGate`; the
/// stream dropping (`link_down`) takes the box term out while posture assistance goes on.
#[test]
fn a_dropped_decision_stream_falls_back_to_posture_only() {
    use gazegate_controller::{
        Controller, GateLevel, SafePlant, SafetyState, SharedGate, SimClock, SimPlant, Tick,
        run_loop,
    };
    let setup = SimSetup {
        task: task(1.0, 0.8, 3.0, 0.2),
        ..SimSetup::default()
    };
    let p = setup.params.clone();
    let e = setup.task.events();
    let profile = setup.profile.clone();
    let plant = SimPlant::new(
        &profile,
        p.motor.clone(),
        setup.human.clone(),
        setup.task.clone(),
    );
    let mut plant = SafePlant::new(plant, p.safety.clone());
    let mut controller = Controller::new(p.clone(), &profile, profile.thresholds.unwrap());
    let (publisher, mut gate) = SharedGate::new();
    let drop_at = e.lift_end_s + 0.5;
    let mut ticks: Vec<Tick> = Vec::new();
    let mut sink = |tick: &Tick, _applied: f64, _s: SafetyState| {
        // Decisions at 25 fps, as the service would stream them.
        let t = tick.t_s;
        if t < drop_at && (t / 0.04).fract() < 0.001 / 0.04 {
            let on = t >= e.grasp_s + 0.2 && t < e.release_s + 0.2;
            publisher.decision(if on { GateLevel::On } else { GateLevel::Off }, t);
        }
        if (t - drop_at).abs() < 5e-4 {
            publisher.link_down();
        }
        ticks.push(*tick);
        std::ops::ControlFlow::Continue(())
    };
    run_loop(
        &mut controller,
        &mut plant,
        &mut gate,
        &mut SimClock::default(),
        e.end_s,
        &mut sink,
    )
    .unwrap();
    let at = |t: f64| ticks.iter().find(|x| x.t_s >= t).unwrap();
    assert_eq!(
        at(drop_at - 0.05).alpha_b,
        1.0,
        "box term on while the stream runs"
    );
    let after = at(drop_at + p.assistance.t_tau_s + 0.01);
    assert_eq!(after.alpha_b, 0.0);
    assert_eq!(after.state, State::StandWithBox);
    assert!(
        (after.support_nm - p.assistance.gamma * after.tau_w_nm).abs() < 1e-6,
        "posture-only support"
    );
    assert!(
        ticks
            .iter()
            .filter(|x| x.t_s > drop_at)
            .all(|x| x.gate == gazegate_controller::GateView::Unavailable)
    );
}
