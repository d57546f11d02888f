//! Where the STOP / PASS commands go: the log, a UDP/JSON datagram, or a ROS topic through a
//! rosbridge v2 WebSocket (the usual way for a non-ROS process to talk to the robot's ROS).

use std::net::SocketAddr;

use futures_util::SinkExt;
use serde::Serialize;
use tokio::net::UdpSocket;
use tokio_tungstenite::tungstenite::Message;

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

/// Parsed `gesture.sink`: `log`, `udp://HOST:PORT`, `ws://HOST:PORT/TOPIC` (rosbridge).
#[derive(Debug, Clone, PartialEq)]
pub enum SinkSpec {
    Log,
    Udp(SocketAddr),
    Rosbridge { url: String, topic: String },
}

impl std::str::FromStr for SinkSpec {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "log" {
            return Ok(Self::Log);
        }
        if s.starts_with("udp://") {
            return v2x::link::parse_udp_url(s).map(Self::Udp);
        }
        if let Some(rest) = s.strip_prefix("ws://") {
            let (hostport, topic) = rest.split_once('/').ok_or_else(|| format!("'{s}': rosbridge sink is ws://HOST:PORT/TOPIC"))?;
            if topic.is_empty() || hostport.is_empty() {
                return Err(format!("'{s}': rosbridge sink is ws://HOST:PORT/TOPIC"));
            }
            return Ok(Self::Rosbridge { url: format!("ws://{hostport}"), topic: format!("/{topic}") });
        }
        Err(format!("'{s}' is not log, udp://HOST:PORT or ws://HOST:PORT/TOPIC"))
    }
}

type Ws = tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

pub enum GestureSink {
    Log,
    Udp { socket: UdpSocket, target: SocketAddr },
    Rosbridge { url: String, topic: String, ws: Option<Ws> },
}

impl GestureSink {
    pub async fn open(spec: &SinkSpec) -> std::io::Result<Self> {
        Ok(match spec {
            SinkSpec::Log => Self::Log,
            SinkSpec::Udp(target) => {
                Self::Udp { socket: UdpSocket::bind(v2x::link::ephemeral_bind_for(*target)).await?, target: *target }
            }
            SinkSpec::Rosbridge { url, topic } => Self::Rosbridge { url: url.clone(), topic: topic.clone(), ws: None },
        })
    }

    /// Sends a command. A failed rosbridge connection is retried on the next command; the
    /// failure is returned so that the caller counts it, but nothing here panics or blocks
    /// the decision loop for long.
    pub async fn send(&mut self, cmd: &GestureCommand) -> Result<(), String> {
        let json = serde_json::to_string(cmd).map_err(|e| e.to_string())?;
        match self {
            Self::Log => {
                tracing::info!(target: "gesture", "{} — {}", cmd.command, cmd.reason);
                Ok(())
            }
            Self::Udp { socket, target } => socket.send_to(json.as_bytes(), *target).await.map(|_| ()).map_err(|e| format!("gesture UDP {target}: {e}")),
            Self::Rosbridge { url, topic, ws } => {
                for attempt in 0..2 {
                    if ws.is_none() {
                        let connect = tokio::time::timeout(std::time::Duration::from_secs(2), tokio_tungstenite::connect_async(url.as_str())).await;
                        let mut stream = match connect {
                            Ok(Ok((s, _))) => s,
                            Ok(Err(e)) => return Err(format!("rosbridge {url}: {e}")),
                            Err(_) => return Err(format!("rosbridge {url}: connect timed out")),
                        };
                        // rosbridge v2: advertise the topic once per connection.
                        let adv = serde_json::json!({"op": "advertise", "topic": topic, "type": "std_msgs/String"});
                        stream.send(Message::text(adv.to_string())).await.map_err(|e| format!("rosbridge {url}: {e}"))?;
                        *ws = Some(stream);
                    }
                    let publish = serde_json::json!({"op": "publish", "topic": topic, "msg": {"data": json}});
                    match ws.as_mut().expect("connected above").send(Message::text(publish.to_string())).await {
                        Ok(()) => return Ok(()),
                        Err(e) => {
                            *ws = None;
                            if attempt == 1 {
                                return Err(format!("rosbridge {url}: {e}"));
                            }
                        }
                    }
                }
                Err(format!("rosbridge {url}: not connected"))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::StreamExt;

    #[test]
    fn sink_specs() {
        assert_eq!("log".parse::<SinkSpec>().unwrap(), SinkSpec::Log);
        assert!(matches!("udp://127.0.0.1:9".parse::<SinkSpec>().unwrap(), SinkSpec::Udp(_)));
        assert_eq!(
            "ws://robot:9090/moderator/gesture".parse::<SinkSpec>().unwrap(),
            SinkSpec::Rosbridge { url: "ws://robot:9090".into(), topic: "/moderator/gesture".into() }
        );
        assert!("ws://robot:9090".parse::<SinkSpec>().is_err());
        assert!("mqtt://x".parse::<SinkSpec>().is_err());
    }

    /// A local WebSocket server stands in for rosbridge and checks the v2 protocol messages.
    #[tokio::test(flavor = "current_thread")]
    async fn rosbridge_advertises_then_publishes() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let server = tokio::spawn(async move {
            let (tcp, _) = listener.accept().await.unwrap();
            let mut ws = tokio_tungstenite::accept_async(tcp).await.unwrap();
            let mut got = Vec::new();
            while got.len() < 3 {
                match ws.next().await {
                    Some(Ok(Message::Text(t))) => got.push(serde_json::from_str::<serde_json::Value>(&t).unwrap()),
                    Some(Ok(_)) => {}
                    _ => break,
                }
            }
            got
        });
        let spec: SinkSpec = format!("ws://{addr}/moderator/gesture").parse().unwrap();
        let mut sink = GestureSink::open(&spec).await.unwrap();
        sink.send(&GestureCommand { command: "STOP", reason: "car".into(), t_unix_ms: 1 }).await.unwrap();
        sink.send(&GestureCommand { command: "PASS", reason: "clear".into(), t_unix_ms: 2 }).await.unwrap();
        let got = server.await.unwrap();
        assert_eq!(got[0]["op"], "advertise");
        assert_eq!(got[0]["topic"], "/moderator/gesture");
        assert_eq!(got[0]["type"], "std_msgs/String");
        assert_eq!(got[1]["op"], "publish");
        let inner: serde_json::Value = serde_json::from_str(got[1]["msg"]["data"].as_str().unwrap()).unwrap();
        assert_eq!(inner["command"], "STOP");
        let inner: serde_json::Value = serde_json::from_str(got[2]["msg"]["data"].as_str().unwrap()).unwrap();
        assert_eq!(inner["command"], "PASS");
    }

    #[tokio::test(flavor = "current_thread")]
    async fn unreachable_rosbridge_is_an_error_not_a_panic() {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port(); // closed after drop
        let mut sink = GestureSink::open(&SinkSpec::Rosbridge { url: format!("ws://127.0.0.1:{port}"), topic: "/g".into() }).await.unwrap();
        assert!(sink.send(&GestureCommand { command: "STOP", reason: String::new(), t_unix_ms: 0 }).await.is_err());
    }
}
