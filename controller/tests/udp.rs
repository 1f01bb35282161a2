//! The UDP transport against the board simulator on loopback: round trip, CRC rejection,
//! timeouts, and the control loop's fallback when the board goes silent.

use std::ops::ControlFlow;
use std::sync::atomic::Ordering;
use std::time::Duration;

use gazegate_controller::{
    BoardConfig, Command, Controller, ControllerParams, EStop, Exoskeleton, Fault, HumanParams,
    MonotonicClock, PlantError, SafePlant, SafetyState, SimPlant, StoopTask, Tick, UdpConfig,
    UdpExoskeleton, UserProfile, run_loop, spawn_board,
};

/// The simulated user the board side drives.
fn sim_plant() -> SimPlant {
    SimPlant::new(
        &UserProfile::default(),
        Default::default(),
        HumanParams::default(),
        StoopTask::default(),
    )
}

fn board() -> gazegate_controller::BoardHandle {
    spawn_board(sim_plant(), BoardConfig::default()).expect("board binds 127.0.0.1:0")
}

fn connect(addr: std::net::SocketAddr, reply_timeout_ms: u64, max_missed: u32) -> UdpExoskeleton {
    UdpExoskeleton::connect(
        addr,
        UdpConfig {
            reply_timeout_ms,
            max_missed,
        },
    )
    .unwrap()
}

fn host(addr: std::net::SocketAddr, max_missed: u32) -> UdpExoskeleton {
    // A generous reply timeout: the test machine is shared and busy.
    connect(addr, 50, max_missed)
}

/// A default controller behind the safety layer on a UDP link, with the scripted task's gate.
fn control_loop(
    exo: UdpExoskeleton,
) -> (
    SafePlant<UdpExoskeleton>,
    Controller,
    gazegate_controller::ScriptedGate,
) {
    let params = ControllerParams::default();
    let profile = UserProfile::default();
    let plant = SafePlant::new(exo, params.safety.clone());
    let controller = Controller::new(params, &profile, profile.thresholds.unwrap());
    (plant, controller, StoopTask::default().gate())
}

#[test]
fn sensors_and_commands_round_trip_over_loopback() {
    let board = board();
    let mut exo = host(board.addr(), 3);
    let s = exo.read(0.0).expect("the board answers");
    // The simulated user starts upright at the task's standing angle, 0.05 rad (f32 on the wire).
    assert!((s.theta_rad - 0.05).abs() < 1e-3, "{s:?}");
    assert_eq!(s.estop, EStop::Released);
    exo.command(Command::Torque { tau_nm: -9.0 }, 0.0).unwrap();
    // The board ramps at its own 1000 N m/s: -9 N m after 9 ms.
    std::thread::sleep(Duration::from_millis(30));
    let s = exo.read(0.0).unwrap();
    // -9 N m at 4.5 N m/A (0.1 N m/A * 50 * 0.9) is -2 A.
    assert!((s.current_a + 2.0).abs() < 1e-3, "{s:?}");
    assert!(board.received() >= 3);
    assert_eq!(exo.rejected(), 0);
}

#[test]
fn corrupted_replies_are_rejected_then_the_link_is_lost() {
    let board = board();
    let mut exo = host(board.addr(), 2);
    exo.read(0.0).unwrap();
    board.faults().corrupt_crc.store(true, Ordering::SeqCst);
    assert!(matches!(exo.read(0.0), Err(PlantError::Timeout { .. })));
    assert!(exo.rejected() >= 1, "the bad CRC was counted");
    assert!(matches!(
        exo.read(0.0),
        Err(PlantError::LinkLost { missed: 2, .. })
    ));
    board.faults().corrupt_crc.store(false, Ordering::SeqCst);
    assert!(exo.read(0.0).is_ok(), "a good reply resets the miss count");
}

#[test]
fn no_board_at_all_is_a_timeout_not_a_hang() {
    // Bind and drop a socket to get a port nobody listens on.
    let port = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let mut exo = host(port, 2);
    assert!(exo.read(0.0).is_err());
    assert!(matches!(exo.read(0.0), Err(PlantError::LinkLost { .. })));
}

#[test]
fn a_silent_board_makes_the_loop_ramp_down_and_the_board_expires_its_command() {
    let board = board();
    let (mut plant, mut controller, mut gate) = control_loop(connect(board.addr(), 5, 10));
    let mut clock = MonotonicClock::default();
    let faults = board.faults();
    let mut silenced_at = None;
    let mut fault_at = None;
    let mut sink = |tick: &Tick, _applied: f64, safety: SafetyState| {
        if tick.t_s > 0.3 && silenced_at.is_none() {
            faults.silent.store(true, Ordering::SeqCst);
            silenced_at = Some(tick.t_s);
        }
        if fault_at.is_none() && !matches!(safety, SafetyState::Normal) {
            fault_at = Some((tick.t_s, safety));
        }
        ControlFlow::Continue(())
    };
    let summary = run_loop(
        &mut controller,
        &mut plant,
        &mut gate,
        &mut clock,
        1.2,
        &mut sink,
    )
    .unwrap();
    let (t_fault, state) = fault_at.expect("the loop noticed the silent board");
    assert!(
        matches!(
            state,
            SafetyState::RampDown {
                fault: Fault::LinkLost,
                ..
            }
        ),
        "{state:?}"
    );
    // 10 misses of 5 ms each after the board went quiet (plus scheduling slack).
    assert!(
        t_fault - silenced_at.unwrap() < 0.5,
        "fault after {} s",
        t_fault - silenced_at.unwrap()
    );
    assert!(summary.ticks > 100);
    // The host keeps sending commands while it ramps down, so the board's command expiry
    // fires only once the host stops: check it by waiting past command_timeout_ms.
    drop(plant);
    std::thread::sleep(Duration::from_millis(250));
    assert!(
        board.expirations() >= 1,
        "the board disabled its stale command"
    );
}

#[test]
fn the_loop_waits_for_a_board_that_starts_late() {
    let addr = std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap();
    let late = std::thread::spawn(move || {
        std::thread::sleep(Duration::from_millis(200));
        let board = spawn_board(
            sim_plant(),
            BoardConfig {
                bind: addr,
                ..BoardConfig::default()
            },
        )
        .unwrap();
        std::thread::sleep(Duration::from_millis(900));
        board
    });
    let (mut plant, mut controller, mut gate) = control_loop(connect(addr, 5, 40));
    let mut ticks = 0u64;
    let mut sink = |_t: &Tick, _a: f64, _s: SafetyState| {
        ticks += 1;
        ControlFlow::Continue(())
    };
    let summary = run_loop(
        &mut controller,
        &mut plant,
        &mut gate,
        &mut MonotonicClock::default(),
        0.3,
        &mut sink,
    )
    .unwrap();
    assert!(summary.ticks > 10 && ticks == summary.ticks);
    late.join().unwrap().stop();
}
