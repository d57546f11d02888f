//! The robot at the side-road gate: it fuses the pole's CPMs with the CAMs of connected cars
//! (V2X first), predicts which vehicle enters the Zone of Danger within τ_th, and raises a
//! STOP gesture while a local road user tries to merge. It also repeats DENMs and sends its
//! own CAMs. Runs on the robot's own computer: no OpenCV, no ONNX Runtime.
//!
//! [`world`] projects and fuses, [`decision`] is the SAFE/DANGER machine, [`gesture`] talks to
//! the robot, [`repeater`] and [`beacon`] are the V2X duties, [`runner`] is the live loop,
//! [`kpi`] reads its logs, [`simulate`] replays the seed paper's experiment over loopback UDP.

pub mod beacon;
pub mod config;
pub mod decision;
pub mod geo;
pub mod gesture;
pub mod kpi;
pub mod repeater;
pub mod runner;
pub mod simulate;
pub mod world;
