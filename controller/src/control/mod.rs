//! The control law of one tick: gravity torques, the FSM, the smoothstep ramps, the variable
//! admittance, the controller that chains them, its parameters, and the safety wrapper.

pub(crate) mod admittance;
pub(crate) mod biomech;
pub(crate) mod budget;
pub(crate) mod controller;
pub(crate) mod fsm;
pub(crate) mod params;
pub(crate) mod ramp;
pub(crate) mod safety;
