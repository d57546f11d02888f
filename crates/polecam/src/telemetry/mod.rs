//! What the running pole tells its operators: the health of the camera paths with `/health`,
//! `/metrics` and the systemd watchdog ([`health`]), and the telemetry server with the live view
//! ([`live`]). The per-stage latency samples the stages write are [`crate::samples`], a floor
//! below the stages (ARCHITECTURE.md): health reads the stages, the server reads health.

pub mod health;
pub mod live;
