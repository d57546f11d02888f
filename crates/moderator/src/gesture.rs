//! Where the STOP / PASS commands go: the log, a UDP/JSON datagram, or a ROS topic through a
//! rosbridge v2 WebSocket (the usual way for a non-ROS process to talk to the robot's ROS).

use std::net::SocketAddr;

use serde::Serialize;
use tokio::net::UdpSocket;

use crate::decision::Decision;

/// One command to the robot.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct GestureCommand {
    /// "STOP" (lane centre, stop sign) or "PASS" (arms neutral, step back).
    pub command: &'static str,
    pub reason: String,
    pub t_unix_ms: u64,
}

impl GestureCommand {
    pub fn from_decision(d: Decision, reason: &str, t_unix_ms: u64) -> Option<Self> {
        let command = match d {
            Decision::Stop => "STOP",
            Decision::Pass => "PASS",
            Decision::Hold => return None,
        };
        Some(Self { command, reason: reason.to_string(), t_unix_ms })
    }
}

/// Parsed `gesture.sink`: `log`, `udp://HOST:PORT`, `ros` (the `[ros]` link's gesture topic)
/// or `ws://HOST:PORT/TOPIC` (shorthand for a rosbridge at `ws://HOST:PORT`, topic `/TOPIC`).
#[derive(Debug, Clone, PartialEq)]
pub enum SinkSpec {
    Log,
    Udp(SocketAddr),
    Ros,
    Rosbridge { url: String, topic: String },
}

impl std::str::FromStr for SinkSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "log" {
            return Ok(Self::Log);
        }
        if s == "ros" {
            return Ok(Self::Ros);
        }
        if s.starts_with("udp://") {
            return v2x::link::parse_udp_url(s).map(Self::Udp);
        }
        if let Some(rest) = s.strip_prefix("ws://") {
            let (hostport, topic) =
                rest.split_once('/').ok_or_else(|| format!("'{s}': rosbridge sink is ws://HOST:PORT/TOPIC"))?;
            if topic.is_empty() || hostport.is_empty() {
                return Err(format!("'{s}': rosbridge sink is ws://HOST:PORT/TOPIC"));
            }
            return Ok(Self::Rosbridge { url: format!("ws://{hostport}"), topic: format!("/{topic}") });
        }
        Err(format!("'{s}' is not log, udp://HOST:PORT, ros or ws://HOST:PORT/TOPIC"))
    }
}

/// The log and UDP sinks; ROS gestures go through [`crate::ros::RosLink`], which acknowledges
/// delivery.
pub enum GestureSink {
    Log,
    Udp {
        socket: UdpSocket,
        target: SocketAddr,
    },
    /// Handled by the ROS link.
    Ros,
}

impl GestureSink {
    pub async fn open(spec: &SinkSpec) -> std::io::Result<Self> {
        Ok(match spec {
            SinkSpec::Log => Self::Log,
            SinkSpec::Udp(target) => {
                Self::Udp { socket: UdpSocket::bind(v2x::link::ephemeral_bind_for(*target)).await?, target: *target }
            }
            SinkSpec::Ros | SinkSpec::Rosbridge { .. } => Self::Ros,
        })
    }

    /// Sends a command (log, UDP). The failure is returned so that the caller counts it;
    /// nothing here panics or blocks the decision loop.
    pub async fn send(&mut self, cmd: &GestureCommand) -> Result<(), String> {
        match self {
            Self::Log => {
                tracing::info!(target: "gesture", "{} — {}", cmd.command, cmd.reason);
                Ok(())
            }
            Self::Udp { socket, target } => {
                let json = serde_json::to_string(cmd).map_err(|e| e.to_string())?;
                socket
                    .send_to(json.as_bytes(), *target)
                    .await
                    .map(|_| ())
                    .map_err(|e| format!("gesture UDP {target}: {e}"))
            }
            Self::Ros => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn sink_specs() {
        assert_eq!("log".parse::<SinkSpec>().unwrap(), SinkSpec::Log);
        assert!(matches!("udp://127.0.0.1:9".parse::<SinkSpec>().unwrap(), SinkSpec::Udp(_)));
        assert_eq!(
            "ws://robot:9090/moderator/gesture".parse::<SinkSpec>().unwrap(),
            SinkSpec::Rosbridge { url: "ws://robot:9090".into(), topic: "/moderator/gesture".into() }
        );
        assert_eq!("ros".parse::<SinkSpec>().unwrap(), SinkSpec::Ros);
        assert!("ws://robot:9090".parse::<SinkSpec>().is_err());
        assert!("mqtt://x".parse::<SinkSpec>().is_err());
    }
}
