//! The exoskeleton controller client (SPEC section 6): biomechanics, the assistance FSM, the
//! variable admittance law, calibration, safety, the plant interface with a simulator and a
//! UDP transport, and the EC2 / EC3 stooping simulation.
//!
//! The math is pure structs with `update`-style methods, no I/O and no allocation per tick
//! (style habit 13): [`Biomechanics`], [`Fsm`], [`Ramp`], [`Admittance`], [`GateWatchdog`],
//! and [`Controller`], which chains them ([`AssistanceBudget`] checks at start that its
//! assistance fits the torque limit). Plumbing sits around them: the [`Exoskeleton`] plant
//! trait ([`SimPlant`], [`UdpExoskeleton`]), the [`SafePlant`] wrapper (torque and rate limits,
//! angle limits, sensor faults, e-stop), the board simulator with the driver's own limits
//! ([`Drive`]), the [`GateSource`] seam to the gaze-gate service (and, for the simulator, the
//! gate error model [`GateErrors`] and the recorded gate [`RecordedGate`]), and [`run_loop`]
//! with an injected [`Clock`].
//!
//! All parameters live in [`ControllerParams`], whose defaults are the paper's numbers
//! (gamma 0.25, T_tau 0.8 s, M 0.5, C_soft 5, K 40, zeta 0.9, T_K 0.4 s, delta_theta 0.07 rad,
//! 0.2 rad/s, 1 kHz).
//!
//! Frames: theta is the trunk angle from vertical, flexion positive; torques are in the joint
//! frame (positive flexes), so gravity-balancing assistance is negative and reported as a
//! positive "support" / "assistance" magnitude.
//!
//! ```
//! use gazegate_controller::{Condition, SimSetup, simulate};
//!
//! let mut setup = SimSetup::default();
//! setup.task.stand_end_s = 0.2; // keep the doctest short
//! let ec3 = simulate(&setup, Condition::Ec3).unwrap();
//! let lag = ec3.metrics.grasp_to_assistance_lag_s.unwrap();
//! assert!(lag < setup.params.assistance.t_tau_s);
//! ```
//!
//! The UDP wire format is documented on the [`wire`] module and in `docs/controller.md`.
#![deny(missing_docs)]

// Grouped by concern: the control law, the plant side (simulator, UDP board and its
// simulator), the gate seam, the 1 kHz loop, the per-user profile, and the EC2 / EC3 experiment.
mod control;
mod csv_file;
mod error;
mod experiment;
mod gate;
mod json_file;
mod plant;
mod rt;
mod user;

// Each module keeps its short crate path (`crate::fsm`, `crate::sim`, ...) inside the crate.
use control::{admittance, biomech, budget, controller, fsm, params, ramp, safety};
use experiment::{gate_model, metrics, study, sweep};
use gate::client;
use plant::{board, drive, sim, udp};
use rt::{bench, realtime, runner};
use user::{calibrate, profile};

pub use admittance::{Admittance, AdmittanceInput, AdmittanceOutput, Mode};
pub use bench::{LoopBenchReport, LoopTiming, Spread, bench_control_loop, control_figures};
pub use biomech::{Biomechanics, G_M_PER_S2, GravityTorques};
pub use board::{
    BoardConfig, BoardFaults, BoardHandle, BoardRefusals, HostLink, Refusal, seq_is_after,
    spawn_board,
};
pub use budget::AssistanceBudget;
pub use calibrate::{Calibration, CalibrationRule, calibrate, calibrate_log};
pub use client::{GateClient, GateClientConfig, GateClientStats};
pub use controller::{Controller, Tick};
pub use drive::{Drive, DriveLimits};
pub use error::{Error, PlantError, Result};
pub use experiment::{
    Condition, SimRow, SimRun, SimSetup, THETA_BEND_COLOUR, THETA_STAND_COLOUR, TICK_COLUMNS,
    draw_figure, simulate, simulate_with, write_outputs, write_rows_csv, write_tick_fields,
};
pub use fsm::{Activation, Fsm, FsmInput, GateView, State, Transition, Trigger};
pub use gate::{
    AuditTick, EvidenceAudit, GateDecision, GateLevel, GatePublisher, GateSample, GateSource,
    GateWatchdog, GlassesClock, Heard, LinkState, NoVision, Outage, ScriptedGate, SharedGate,
    audit_evidence,
};
pub use gate_model::{
    Burst, GateErrors, LossyGate, RecordedDecision, RecordedGate, TIMELINE_COLUMNS,
};
pub use metrics::{
    ASSISTANCE_THRESHOLD_NM, METRIC_COLUMNS, MOVING_RAD_S, MetricSample, OPPOSING_BOUND_NM,
    SimMetrics, assistance_reaching, metric_row, opposing_nm, sim_metrics,
};
pub use params::{
    AdmittanceParams, AssistanceParams, ControllerParams, MotorParams, SafetyParams, TrackingParams,
};
pub use plant::{Command, EStop, Exoskeleton, Sensors, TorqueEstimator};
pub use profile::{
    HIP_HEIGHT_FRACTION, STERNUM_HEIGHT_FRACTION, Thresholds, UPPER_BODY_MASS_FRACTION, UserProfile,
};
pub use ramp::{Ramp, smoothstep};
pub use realtime::{FifoPriority, Outcome, RealTime, RealTimeReport};
pub use runner::{
    Clock, DEFAULT_SPIN_US, MonotonicClock, RunSummary, START_TIMEOUT_S, SimClock, TickSink,
    run_loop,
};
pub use safety::{EStopHandle, Fault, SafePlant, SafetyState};
pub use sim::{HumanParams, SimPlant, StoopTask, TaskEvents};
pub use study::{Study, run_study};
pub use sweep::{CasePoint, GateCase, GateSweep, SweepPoint, SweepReport, sweep_gate};
pub use udp::{UdpConfig, UdpExoskeleton, wire};
