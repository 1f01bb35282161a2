//! The assistance finite-state machine (SPEC 6 table):
//!
//! | transition | trigger                          | alpha_w, alpha_b |
//! |------------|----------------------------------|------------------|
//! | 0 -> 1     | theta >= theta_bend              | 0, 0             |
//! | 1 -> 2     | theta <= theta_stand or gate = 1 | 1, 1             |
//! | 2 -> 3     | theta >= theta_bend              | 0, 1             |
//! | 3 -> 0     | theta <= theta_stand or gate = 0 | 1, 0             |
//!
//! A state keeps the alphas of the transition that entered it (state 0 starts with 1, 0), and
//! alpha_b is forced to 0 unless the gate is on.
//!
//! How triggers are read (our interpretation, needed to make the table well-defined):
//! - **Angle triggers are crossings.** "theta >= theta_bend" fires when theta passes from below
//!   to at-or-above the threshold, "theta <= theta_stand" when it passes from above to
//!   at-or-below. Read as levels, a gate-driven 1 -> 2 while still bent would fall straight into
//!   2 -> 3, and a release while bent (3 -> 0) straight into 0 -> 1.
//! - **Gate triggers are levels**, and only when the gate is known: "gate = 1" fires whenever
//!   the gate is on in state 1, "gate = 0" whenever it is off in state 3. A gate that is
//!   unavailable (posture-only EC2, or a stale / dropped link) fires no gate trigger, so the
//!   machine runs on posture alone.
//! - At most one transition per update; when two triggers hold, the table's left one wins.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::profile::Thresholds;

/// The four FSM states (SPEC 6 numbering).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[repr(u8)]
pub enum State {
    /// 0: standing, no box.
    StandNoBox = 0,
    /// 1: bending to pick a box up.
    BendToPick = 1,
    /// 2: standing with a box.
    StandWithBox = 2,
    /// 3: bending to put the box down.
    BendToPlace = 3,
}

impl State {
    /// The SPEC number of the state.
    pub fn index(self) -> u8 {
        self as u8
    }

    /// The (alpha_w, alpha_b) set by the transition into this state (before gate masking).
    pub fn activation(self) -> Activation {
        match self {
            State::StandNoBox => Activation::new(1.0, 0.0),
            State::BendToPick => Activation::new(0.0, 0.0),
            State::StandWithBox => Activation::new(1.0, 1.0),
            State::BendToPlace => Activation::new(0.0, 1.0),
        }
    }
}

impl fmt::Display for State {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = match self {
            State::StandNoBox => "stand_no_box",
            State::BendToPick => "bend_to_pick",
            State::StandWithBox => "stand_with_box",
            State::BendToPlace => "bend_to_place",
        };
        write!(f, "{} {name}", self.index())
    }
}

/// What caused a transition.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Trigger {
    /// theta crossed up to theta_bend.
    ThetaBend,
    /// theta crossed down to theta_stand.
    ThetaStand,
    /// The gate is on.
    GateOn,
    /// The gate is off.
    GateOff,
}

/// The gate as the controller sees it after the watchdog.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum GateView {
    /// Fresh decision: the user holds a box.
    On,
    /// Fresh decision: the user does not hold a box.
    Off,
    /// No usable decision (no vision, stale, link down): posture-only.
    Unavailable,
}

/// Activation weights; 0 or 1 in the table.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Activation {
    /// Weight of the upper-body term.
    pub alpha_w: f64,
    /// Weight of the box term.
    pub alpha_b: f64,
}

impl Activation {
    const fn new(alpha_w: f64, alpha_b: f64) -> Self {
        Self { alpha_w, alpha_b }
    }

    /// alpha_b may be 1 only while the gate is on.
    pub fn masked(self, gate: GateView) -> Self {
        match gate {
            GateView::On => self,
            GateView::Off | GateView::Unavailable => Self {
                alpha_b: 0.0,
                ..self
            },
        }
    }
}

/// One state change.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Transition {
    /// Previous state.
    pub from: State,
    /// New state.
    pub to: State,
    /// What fired.
    pub trigger: Trigger,
}

/// The FSM's input for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FsmInput {
    /// Trunk angle.
    pub theta_rad: f64,
    /// Gate after the watchdog.
    pub gate: GateView,
}

/// The machine: current state plus the previous side of each threshold (for crossings).
#[derive(Debug, Clone, PartialEq)]
pub struct Fsm {
    thresholds: Thresholds,
    state: State,
    /// `Some(theta >= theta_bend)` at the previous update; `None` before the first one.
    was_bent: Option<bool>,
    /// `Some(theta <= theta_stand)` at the previous update.
    was_standing: Option<bool>,
}

impl Fsm {
    /// A machine in state 0.
    pub fn new(thresholds: Thresholds) -> Self {
        Self {
            thresholds,
            state: State::StandNoBox,
            was_bent: None,
            was_standing: None,
        }
    }

    /// The current state.
    pub fn state(&self) -> State {
        self.state
    }

    /// The thresholds in use.
    pub fn thresholds(&self) -> Thresholds {
        self.thresholds
    }

    /// Back to state 0, forgetting the previous angle (lifecycle `stop`).
    pub fn reset(&mut self) {
        *self = Self::new(self.thresholds);
    }

    /// Alphas of the current state, masked by the gate.
    pub fn activation(&self, gate: GateView) -> Activation {
        self.state.activation().masked(gate)
    }

    /// Feed one sample; returns the transition taken, if any. `dt` is not needed: the table
    /// has no timers.
    pub fn update(&mut self, input: FsmInput) -> Option<Transition> {
        let bent = input.theta_rad >= self.thresholds.theta_bend_rad;
        let standing = input.theta_rad <= self.thresholds.theta_stand_rad;
        // A crossing needs a previous sample on the other side; NaN compares false everywhere
        // and so never crosses (the safety wrapper handles NaN).
        let crossed_bend = bent && self.was_bent == Some(false);
        let crossed_stand = standing && self.was_standing == Some(false);
        if !input.theta_rad.is_nan() {
            self.was_bent = Some(bent);
            self.was_standing = Some(standing);
        }
        let (to, trigger) = match self.state {
            State::StandNoBox if crossed_bend => (State::BendToPick, Trigger::ThetaBend),
            State::BendToPick if crossed_stand => (State::StandWithBox, Trigger::ThetaStand),
            State::BendToPick if input.gate == GateView::On => {
                (State::StandWithBox, Trigger::GateOn)
            }
            State::StandWithBox if crossed_bend => (State::BendToPlace, Trigger::ThetaBend),
            State::BendToPlace if crossed_stand => (State::StandNoBox, Trigger::ThetaStand),
            State::BendToPlace if input.gate == GateView::Off => {
                (State::StandNoBox, Trigger::GateOff)
            }
            _ => return None,
        };
        let transition = Transition {
            from: self.state,
            to,
            trigger,
        };
        self.state = to;
        Some(transition)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const TH: Thresholds = Thresholds {
        theta_stand_rad: 0.3,
        theta_bend_rad: 0.5,
    };

    /// A machine put into `state` by driving it there through the table.
    fn in_state(state: State) -> Fsm {
        let mut fsm = Fsm::new(TH);
        let mut feed = |theta: f64, gate| {
            fsm.update(FsmInput {
                theta_rad: theta,
                gate,
            })
        };
        feed(0.1, GateView::Unavailable);
        let path: &[(f64, GateView)] = match state {
            State::StandNoBox => &[],
            State::BendToPick => &[(0.6, GateView::Unavailable)],
            State::StandWithBox => &[(0.6, GateView::Unavailable), (0.2, GateView::Unavailable)],
            State::BendToPlace => &[
                (0.6, GateView::Unavailable),
                (0.2, GateView::Unavailable),
                (0.6, GateView::Unavailable),
            ],
        };
        for &(theta, gate) in path {
            feed(theta, gate);
        }
        assert_eq!(fsm.state(), state);
        fsm
    }

    /// One row: from `from`, with the previous sample at `prev` and then `theta` / `gate`,
    /// the machine goes to `to` by `trigger`, and the new state's alphas are the row's.
    macro_rules! row {
        ($($name:ident: $from:ident, prev $prev:expr, theta $theta:expr, gate $gate:ident => $to:ident by $trigger:ident, alphas ($aw:expr, $ab:expr);)*) => {$(
            #[test]
            fn $name() {
                let mut fsm = in_state(State::$from);
                fsm.update(FsmInput { theta_rad: $prev, gate: GateView::Unavailable });
                assert_eq!(fsm.state(), State::$from, "the setup sample must not move the machine");
                let t = fsm.update(FsmInput { theta_rad: $theta, gate: GateView::$gate }).expect("a transition");
                assert_eq!((t.from, t.to, t.trigger), (State::$from, State::$to, Trigger::$trigger));
                // alpha_b shows unmasked only with the gate on.
                assert_eq!(fsm.activation(GateView::On), Activation::new($aw, $ab));
                assert_eq!(fsm.activation(GateView::Off).alpha_b, 0.0);
            }
        )*};
    }

    row! {
        row_0_to_1_when_theta_reaches_theta_bend: StandNoBox, prev 0.4, theta 0.5, gate Unavailable => BendToPick by ThetaBend, alphas (0.0, 0.0);
        row_1_to_2_when_theta_returns_to_theta_stand: BendToPick, prev 0.4, theta 0.3, gate Unavailable => StandWithBox by ThetaStand, alphas (1.0, 1.0);
        row_1_to_2_shortcut_when_the_gate_turns_on_while_bent: BendToPick, prev 0.9, theta 0.9, gate On => StandWithBox by GateOn, alphas (1.0, 1.0);
        row_2_to_3_when_theta_reaches_theta_bend: StandWithBox, prev 0.4, theta 0.55, gate On => BendToPlace by ThetaBend, alphas (0.0, 1.0);
        row_3_to_0_when_theta_returns_to_theta_stand: BendToPlace, prev 0.35, theta 0.25, gate On => StandNoBox by ThetaStand, alphas (1.0, 0.0);
        row_3_to_0_when_the_gate_turns_off_while_bent: BendToPlace, prev 0.9, theta 0.9, gate Off => StandNoBox by GateOff, alphas (1.0, 0.0);
    }

    #[test]
    fn state_zero_starts_with_posture_assistance_only() {
        let fsm = Fsm::new(TH);
        assert_eq!(fsm.state(), State::StandNoBox);
        assert_eq!(fsm.activation(GateView::On), Activation::new(1.0, 0.0));
    }

    #[test]
    fn staying_bent_does_not_retrigger_a_bend_after_a_gate_shortcut() {
        let mut fsm = in_state(State::BendToPick);
        fsm.update(FsmInput {
            theta_rad: 1.0,
            gate: GateView::On,
        });
        assert_eq!(fsm.state(), State::StandWithBox);
        for _ in 0..10 {
            assert_eq!(
                fsm.update(FsmInput {
                    theta_rad: 1.0,
                    gate: GateView::On
                }),
                None
            );
        }
        // Rising through theta_bend while standing up is not a bend either.
        assert_eq!(
            fsm.update(FsmInput {
                theta_rad: 0.4,
                gate: GateView::On
            }),
            None
        );
        assert_eq!(fsm.state(), State::StandWithBox);
    }

    #[test]
    fn an_unavailable_gate_fires_no_gate_trigger() {
        let mut fsm = in_state(State::BendToPick);
        assert_eq!(
            fsm.update(FsmInput {
                theta_rad: 1.0,
                gate: GateView::Unavailable
            }),
            None
        );
        let mut fsm = in_state(State::BendToPlace);
        assert_eq!(
            fsm.update(FsmInput {
                theta_rad: 1.0,
                gate: GateView::Unavailable
            }),
            None
        );
        assert_eq!(
            fsm.update(FsmInput {
                theta_rad: 1.0,
                gate: GateView::Off
            })
            .map(|t| t.to),
            Some(State::StandNoBox)
        );
    }

    #[test]
    fn the_first_sample_never_counts_as_a_crossing() {
        let mut fsm = Fsm::new(TH);
        assert_eq!(
            fsm.update(FsmInput {
                theta_rad: 1.2,
                gate: GateView::Off
            }),
            None
        );
        let mut fsm = Fsm::new(TH);
        fsm.update(FsmInput {
            theta_rad: 0.1,
            gate: GateView::Off,
        });
        assert!(
            fsm.update(FsmInput {
                theta_rad: f64::NAN,
                gate: GateView::Off
            })
            .is_none()
        );
        assert_eq!(
            fsm.update(FsmInput {
                theta_rad: 0.6,
                gate: GateView::Off
            })
            .map(|t| t.to),
            Some(State::BendToPick)
        );
    }
}
