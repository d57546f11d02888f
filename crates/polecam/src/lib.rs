//! `polecam`: the pole unit of a non-line-of-sight merge at run time. Two cameras look along
//! the main road; each frame is cropped to the road, run through a YOLO detector on ONNX
//! Runtime, tracked, and every track becomes a position on the road and a speed. The object
//! table feeds ETSI CPMs at 5 Hz to the On-Board Unit.
//!
//! The modules are floors of one house, in the order the data flows; a module imports only
//! from floors below its own. The floor table is ARCHITECTURE.md's, which
//! `tests/architecture.rs` reads and enforces: it is not repeated here.
//!
//! Not here: the ETSI messages, the OBU link, time and geodesy (crate `v2x`); the calibration
//! wizard (crate `calibration`); the `polecam` binary and its tools (the root package); the
//! robot side (crate `moderator`).

pub mod assets;
pub mod queue;
pub mod samples;
pub mod types;
pub mod validation;

pub mod capture;
pub mod detect;
pub mod emit;
pub mod geometry;
pub mod merge;
pub mod output;
pub mod privacy;
pub mod roi;
pub mod track;

pub mod config;
pub mod record;
pub mod telemetry;

pub mod pipeline;
