//! One module per `moderator` subcommand, as the pole's `src/commands/`: each holds its
//! command-line arguments (clap) and what it does.

pub mod campaign;
pub mod check;
pub mod kpi;
pub mod replay;
pub mod run;
pub mod simulate;
pub mod sumo;
