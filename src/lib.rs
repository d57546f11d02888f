//! `polecam`: the pole unit of a non-line-of-sight merge. Two cameras look along the main road;
//! each frame is cropped to the road, run through a YOLO detector on ONNX Runtime, tracked, and
//! every track becomes a distance along the road and a speed. The object table feeds ETSI CPMs
//! at 5 Hz to the On-Board Unit.
//!
//! The modules read as the pipeline, in order: [`capture`], [`roi`], [`detect`], [`track`],
//! [`geometry`], [`emit`]; [`types`] holds what flows between them and [`pipeline`] wires them.
//! Not here: the ETSI messages and the OBU link (crate `v2x`), the robot side (crate `moderator`).

pub mod assets;
pub mod bench;
pub mod calibration;
pub mod capture;
pub mod check;
pub mod config;
pub mod detect;
pub mod emit;
pub mod geometry;
pub mod health;
pub mod merge;
pub mod object_table;
pub mod output;
pub mod pipeline;
pub mod queue;
pub mod roi;
pub mod soak;
pub mod telemetry;
pub mod track;
pub mod types;
