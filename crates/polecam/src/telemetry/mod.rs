//! What the running pole tells its operators, in one folder: the per-stage latency samples
//! ([`samples`], the crate's one ring buffer, written by the stages), the health of the camera
//! paths with `/health`, `/metrics` and the systemd watchdog ([`health`]), and the telemetry
//! server with the live view ([`live`]). The three stand on different floors of the house
//! (ARCHITECTURE.md): the stages write samples, health reads the stages, the server reads both.

pub mod health;
pub mod live;
pub mod samples;
