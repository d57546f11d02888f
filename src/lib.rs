//! `polecam`: the pole unit of a non-line-of-sight merge. Two cameras look along the main road;
//! each frame is cropped to the road, run through a YOLO detector on ONNX Runtime, tracked, and
//! every track becomes a distance along the road and a speed. The object table feeds ETSI CPMs
//! at 5 Hz to the On-Board Unit.
//!
//! The modules are floors of one house, in the order the data flows (ARCHITECTURE.md draws
//! it); a module imports only from floors below its own, never from a later stage or a tool:
//!
//! 0. ground floor — [`types`] (what flows between the stages), [`assets`], [`queue`],
//!    [`telemetry`] (latency samples), [`validation`] (config problems);
//! 1. [`capture`] → 2. [`roi`] → 3. [`detect`] → 4. [`track`] → 5. [`geometry`] (the
//!    calibration file, distances, the per-track [`geometry::Projector`]) → 6. [`emit`] (object
//!    table, CPM scheduler, OBU link), [`output`] (JSON lines, annotated frames) and [`merge`]
//!    (the gate's merge signal);
//! 7. [`health`] watches the running stages (health, metrics, systemd watchdog);
//! 8. [`config`] composes every stage's section, resolves paths and loads the calibrations;
//!    [`live`] serves health, metrics and the live view in the browser;
//! 9. [`pipeline`] wires them ([`pipeline::CameraPath`] is preprocess → infer → decode → track);
//! 10. [`commands`]: the tools that drive it (run, detect, listen, bench, soak, check, calibrate).
//!
//! Not here: the ETSI messages, the OBU link, time and geodesy helpers (crate `v2x`), the robot
//! side (crate `moderator`).

pub mod assets;
pub mod queue;
pub mod telemetry;
pub mod types;
pub mod validation;

pub mod capture;
pub mod roi;
pub mod detect;
pub mod track;
pub mod geometry;
pub mod emit;
pub mod merge;
pub mod output;

pub mod health;

pub mod config;
pub mod live;

pub mod pipeline;

pub mod commands;
