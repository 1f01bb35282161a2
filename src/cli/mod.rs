//! One module per subcommand.

pub mod bench;
pub mod board_sim;
pub mod calibrate;
pub mod control;
pub mod dataset;
pub mod demo;
pub mod eval;
pub mod export;
pub mod gate_eval;
mod imgsz;
pub mod model;
pub mod predict;
mod pretrained;
pub mod replay;
pub mod serve;
pub(crate) mod served;
pub mod sim;
pub mod study;
pub mod train;
mod wait;
