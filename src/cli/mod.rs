//! One module per subcommand.

pub mod bench;
pub mod board_sim;
pub mod calibrate;
pub mod control;
pub mod dataset;
pub mod demo;
pub mod eval;
pub mod study;
pub mod sim;
pub mod model;
pub mod export;
pub mod predict;
pub mod train;
pub mod serve;
pub mod replay;
