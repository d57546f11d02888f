//! The tools that drive the pipeline, one module per `polecam` subcommand: each holds its
//! command-line arguments (clap) and what it does. No stage imports a tool.

pub mod bench;
pub mod check;
pub mod detect;
pub mod listen;
pub mod model;
pub mod pki;
pub mod replay;
pub mod run;
pub mod soak;
