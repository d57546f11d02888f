//! The robot at the side-road gate: it fuses the pole's CPMs with the CAMs of connected cars
//! (V2X first), predicts which vehicle enters the Zone of Danger within τ_th, and raises a
//! STOP gesture while a local road user tries to merge. It also repeats DENMs and sends its
//! own CAMs. Runs on the robot's own computer: no OpenCV, no ONNX Runtime.
//!
//! Layers, lowest first (a module imports only from layers below its own):
//! 1. [`geo`] (the road line), [`config`] sections' plain types;
//! 2. [`world`] projects and fuses, [`decision`] is the SAFE/DANGER machine, [`repeater`] and
//!    [`beacon`] are the V2X duties, [`merge`] is the merge signal, [`gesture`] talks to the
//!    robot, [`log`] is the log line's format;
//! 3. [`ros`]: the robot's ROS graph through rosbridge (gestures out, pose and merge in);
//! 4. [`config`] the loader, [`telemetry`] serves health and metrics;
//! 5. [`moderation`]: one decision cycle as a function of (now, inputs), no I/O;
//! 6. [`runner`]: the live loop around it (sockets, ticker, the ROS link).
//!
//! Not here: the worlds that drive this core in virtual time (crate `simulation`: the harness,
//! the seed-run simulator, the campaign, the KPIs) and the `moderator` binary (crate
//! `moderator-cli`). ARCHITECTURE.md holds the floor table that `tests/architecture.rs` reads.

pub mod beacon;
pub mod broker;
pub mod config;
pub mod decision;
pub mod geo;
pub mod gesture;
pub mod log;
pub mod merge;
pub mod moderation;
pub mod pose;
pub mod repeater;
pub mod ros;
pub mod runner;
pub mod telemetry;
pub mod world;
