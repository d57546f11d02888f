//! The robot at the side-road gate: it fuses the pole's CPMs with the CAMs of connected cars
//! (V2X first), predicts which vehicle enters the Zone of Danger within the merge's horizon (its
//! manoeuvre's clearing time plus the robot's own reach, [`manoeuvre`]), and raises a
//! STOP gesture while a local road user tries to merge. It also repeats DENMs and sends its
//! own CAMs. Runs on the robot's own computer: no OpenCV, no ONNX Runtime.
//!
//! The modules are floors of one house: the pure decision core (fusion in [`world`], the
//! SAFE/DANGER machine in [`decision`], one cycle as a function of (now, inputs) in
//! [`moderation`]) with the live loop around it in [`runner`]. The floor table is
//! ARCHITECTURE.md's, which `tests/architecture.rs` reads and enforces: it is not repeated here.
//!
//! Not here: the worlds that drive this core in virtual time (crate `simulation`: the harness,
//! the seed-run simulator, the campaign, the KPIs) and the `moderator` binary (crate
//! `moderator-cli`).

pub mod beacon;
pub mod broker;
pub mod config;
pub mod decision;
pub mod geo;
pub mod gesture;
pub mod log;
pub mod manoeuvre;
pub mod merge;
pub mod moderation;
pub mod pose;
pub mod projection;
pub mod record;
pub mod repeater;
pub mod ros;
pub mod runner;
pub mod speed_cap;
pub mod telemetry;
pub mod track;
pub mod world;
pub mod zone;
