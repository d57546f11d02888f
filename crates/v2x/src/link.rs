//! The link to the On-Board Unit: a sender that frames and counts, a receiver that recognises
//! any framing, counts what it rejects by kind, logs each kind at most once a minute, and keeps
//! going. Two transports: UDP (`udp://HOST:PORT`, any framing) and raw Ethernet
//! (`eth://IFACE`, GN framing; [`crate::ethernet`]).

use std::collections::BTreeMap;
use std::net::{SocketAddr, ToSocketAddrs};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use tokio::net::UdpSocket;

use crate::cpm::CpmDialect;
use crate::framing::{frame_to_area_into, Framing, Gbc, GeoArea, GnSequence, GnSource, MessageKind};
use crate::message::{decode_datagram, Received, RejectKind, Rejected, V2xMessage};
use crate::pcap::PcapWriter;
use crate::units::TimestampIts;

/// Parses `udp://HOST:PORT` (or plain `HOST:PORT`) into a socket address.
pub fn parse_udp_url(url: &str) -> Result<SocketAddr, String> {
    let rest = url.strip_prefix("udp://").unwrap_or(url);
    if rest.contains("://") {
        return Err(format!("'{url}': only udp:// endpoints are supported"));
    }
    rest.to_socket_addrs()
        .map_err(|e| format!("'{url}': not a HOST:PORT address ({e})"))?
        .next()
        .ok_or_else(|| format!("'{url}': host resolves to no address"))
}

/// An OBU endpoint: a UDP address, or a network interface for raw Ethernet frames.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ObuUrl {
    Udp(SocketAddr),
    Ethernet(String),
}

impl std::fmt::Display for ObuUrl {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Udp(a) => write!(f, "udp://{a}"),
            Self::Ethernet(i) => write!(f, "eth://{i}"),
        }
    }
}

/// Parses `udp://HOST:PORT` (or plain `HOST:PORT`) or `eth://IFACE`.
pub fn parse_obu_url(url: &str) -> Result<ObuUrl, String> {
    if let Some(iface) = url.strip_prefix("eth://") {
        if iface.is_empty()
            || iface.len() > 15
            || !iface.bytes().all(|b| b.is_ascii_alphanumeric() || b"-_.@".contains(&b))
        {
            return Err(format!("'{url}': eth:// needs a network interface name (1..15 of A-Z a-z 0-9 - _ . @)"));
        }
        return Ok(ObuUrl::Ethernet(iface.to_owned()));
    }
    if url.contains("://") && !url.starts_with("udp://") {
        return Err(format!("'{url}': only udp://HOST:PORT and eth://IFACE OBU endpoints are supported"));
    }
    parse_udp_url(url).map(ObuUrl::Udp)
}

/// Checks that `framing` can travel over `url`: raw Ethernet frames carry whole GN packets.
pub fn check_framing(url: &ObuUrl, framing: Framing) -> Result<(), String> {
    match (url, framing) {
        (ObuUrl::Ethernet(_), f) if f != Framing::Gn => {
            Err(format!("{url} carries GeoNetworking packets: framing must be \"gn\", not {f:?}"))
        }
        _ => Ok(()),
    }
}

/// Where a received datagram or frame came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Peer {
    Udp(SocketAddr),
    /// Source MAC of an Ethernet frame.
    Ethernet([u8; 6]),
}

impl std::fmt::Display for Peer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Udp(a) => write!(f, "{a}"),
            Self::Ethernet(m) => {
                write!(f, "{:02x}:{:02x}:{:02x}:{:02x}:{:02x}:{:02x}", m[0], m[1], m[2], m[3], m[4], m[5])
            }
        }
    }
}

enum Transport {
    Udp(UdpSocket),
    Ethernet(crate::ethernet::PacketSocket),
}

/// The wildcard address with an ephemeral port, of the same family as `target`: where a socket
/// that only sends to `target` binds.
pub fn ephemeral_bind_for(target: SocketAddr) -> SocketAddr {
    match target {
        SocketAddr::V4(_) => SocketAddr::from(([0, 0, 0, 0], 0)),
        SocketAddr::V6(_) => SocketAddr::from(([0u16; 8], 0)),
    }
}

/// Seconds between two log lines about rejections of the same kind.
const REJECT_LOG_INTERVAL_S: u64 = 60;

/// Counters shared with health and metrics.
#[derive(Debug, Default)]
pub struct LinkStats {
    pub sent: AtomicU64,
    pub sent_bytes: AtomicU64,
    pub send_errors: AtomicU64,
    pub received: AtomicU64,
    rejected: [AtomicU64; RejectKind::ALL.len()],
    /// Security rejections by reason (TS 103 097 verification).
    security_rejected: [AtomicU64; crate::security::SecurityReject::ALL.len()],
    /// Messages that verified.
    pub verified: AtomicU64,
    /// Unix second after which the next rejection of each kind may be logged.
    next_log_s: [AtomicU64; RejectKind::ALL.len()],
    /// CPMs accepted only in the asn1c dialect, per sending station.
    asn1c_compat_by_station: Mutex<BTreeMap<u32, u64>>,
    last_send_error_logged: AtomicU64,
}

impl LinkStats {
    pub fn rejected(&self, kind: RejectKind) -> u64 {
        self.rejected[kind as usize].load(Ordering::Relaxed)
    }

    pub fn security_rejected(&self, reason: crate::security::SecurityReject) -> u64 {
        self.security_rejected[reason as usize].load(Ordering::Relaxed)
    }

    pub fn rejected_total(&self) -> u64 {
        RejectKind::ALL.iter().map(|&k| self.rejected(k)).sum()
    }

    pub fn asn1c_compat_by_station(&self) -> BTreeMap<u32, u64> {
        self.asn1c_compat_by_station.lock().map(|m| m.clone()).unwrap_or_default()
    }

    /// Counts a rejection; logs one line per kind at most once a minute (with the count so
    /// far), so that hostile traffic at line rate cannot fill the journal.
    fn reject(&self, from: &str, r: &Rejected) {
        let n = self.rejected[r.kind as usize].fetch_add(1, Ordering::Relaxed) + 1;
        if let Some(reason) = r.security {
            self.security_rejected[reason as usize].fetch_add(1, Ordering::Relaxed);
        }
        let now_s = crate::units::unix_duration(SystemTime::now()).as_secs();
        let slot = &self.next_log_s[r.kind as usize];
        let due = slot.load(Ordering::Relaxed);
        if now_s >= due
            && slot.compare_exchange(due, now_s + REJECT_LOG_INTERVAL_S, Ordering::Relaxed, Ordering::Relaxed).is_ok()
        {
            tracing::warn!(from = %from, kind = r.kind.as_str(), count = n, "rejected datagram: {} ('{}' rejections are counted, logged at most once a minute)", r.detail, r.kind.as_str());
        }
    }

    fn accept(&self, received: &Received<'_>) {
        self.received.fetch_add(1, Ordering::Relaxed);
        if let V2xMessage::Cpm { dialect: CpmDialect::Asn1cCompat, cpm } = &received.message {
            if let Ok(mut m) = self.asn1c_compat_by_station.lock() {
                let n = m.entry(cpm.station_id).or_insert(0);
                if *n == 0 {
                    tracing::warn!(
                        station_id = cpm.station_id,
                        "accepting CPMs in the asn1c dialect (container count without extension bit) from this station"
                    );
                }
                *n += 1;
            }
        }
    }
}

/// Sends framed messages to the OBU: over a connected UDP socket, so that ICMP "port
/// unreachable" comes back as a counted send error instead of silence, or as Ethernet frames.
pub struct ObuSender {
    transport: Transport,
    target: ObuUrl,
    framing: Framing,
    source: GnSource,
    buf: Vec<u8>,
    stats: Arc<LinkStats>,
    pcap: Option<PcapWriter>,
    /// Signs every GN packet (TS 103 097) when set; see [`Self::sign_with`].
    signer: Option<crate::security::SigningIdentity>,
    secured: Vec<u8>,
    /// This station's GeoBroadcast sequence numbers (one counter per source).
    gbc_sequence: GnSequence,
}

impl ObuSender {
    /// Signs what this sender sends from now on. Only GN framing carries the security header
    /// (with `btp-b` or `uper` the OBU builds the GN packet, so the OBU signs).
    pub fn sign_with(&mut self, signer: crate::security::SigningIdentity) -> Result<(), String> {
        if self.framing != Framing::Gn {
            return Err(format!("signing needs framing = \"gn\" (or an eth:// link); with {:?} the OBU builds the GN packet and signs it", self.framing));
        }
        self.signer = Some(signer);
        Ok(())
    }

    pub async fn connect(
        target: SocketAddr,
        framing: Framing,
        source: GnSource,
        stats: Arc<LinkStats>,
        pcap: Option<PcapWriter>,
    ) -> std::io::Result<Self> {
        Self::open(&ObuUrl::Udp(target), framing, source, stats, pcap).await
    }

    /// Opens a sender to any [`ObuUrl`]; `eth://` needs `framing = gn`.
    pub async fn open(
        target: &ObuUrl,
        framing: Framing,
        source: GnSource,
        stats: Arc<LinkStats>,
        pcap: Option<PcapWriter>,
    ) -> std::io::Result<Self> {
        check_framing(target, framing).map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e))?;
        let transport = match target {
            ObuUrl::Udp(a) => {
                let socket = UdpSocket::bind(ephemeral_bind_for(*a)).await?;
                socket.connect(a).await?;
                Transport::Udp(socket)
            }
            ObuUrl::Ethernet(iface) => Transport::Ethernet(crate::ethernet::PacketSocket::open(iface)?),
        };
        // On the air ourselves, the GN address carries the interface's own MAC (§6.3).
        let source = match &transport {
            Transport::Ethernet(s) => source.with_link_address(s.mac()),
            Transport::Udp(_) => source,
        };
        Ok(Self {
            transport,
            target: target.clone(),
            framing,
            source,
            buf: Vec::with_capacity(2048),
            stats,
            pcap,
            signer: None,
            secured: Vec::with_capacity(2048),
            gbc_sequence: GnSequence::default(),
        })
    }

    pub fn target(&self) -> &ObuUrl {
        &self.target
    }

    pub fn stats(&self) -> &Arc<LinkStats> {
        &self.stats
    }

    /// Makes the next signed packet carry the full certificate (TS 103 097: a new station).
    pub fn request_full_certificate(&mut self) {
        if let Some(s) = self.signer.as_mut() {
            s.request_full_certificate();
        }
    }

    /// Frames and sends one message. Failures are counted and logged at most once a minute;
    /// they never stop the caller: the next cycle simply tries again.
    pub async fn send(&mut self, kind: MessageKind, message: &[u8], at: SystemTime) -> bool {
        self.send_to_area(kind, message, at, None).await
    }

    /// [`Self::send`] as a GeoBroadcast to `area` (with the GN framing; other framings leave the
    /// area to the OBU).
    pub async fn send_to_area(
        &mut self,
        kind: MessageKind,
        message: &[u8],
        at: SystemTime,
        area: Option<&GeoArea>,
    ) -> bool {
        let now = TimestampIts::from_system_time(at);
        let gbc = area.map(|area| Gbc { area, sequence_number: self.gbc_sequence.take_next() });
        if let Err(e) = frame_to_area_into(&mut self.buf, self.framing, kind, message, &self.source, now, gbc) {
            self.count_error(&format!("framing: {e}"));
            return false;
        }
        if let Some(signer) = self.signer.as_mut() {
            // EN 302 636-4-1 §9.4: basic header (next header = secured packet), then the
            // signed data over the common header, extended header and payload. DENMs carry
            // their generation location (TS 103 097 §7.1.2).
            self.secured.clear();
            self.secured.extend_from_slice(&self.buf[..4]);
            self.secured[0] = crate::framing::GN_BASIC_SECURED;
            let location =
                (kind == MessageKind::Denm).then_some((self.source.position.lat_deg, self.source.position.lon_deg));
            signer.sign_into(&mut self.secured, &self.buf[4..], kind.its_aid(), now, location);
            std::mem::swap(&mut self.buf, &mut self.secured);
        }
        if let Some(p) = self.pcap.as_mut() {
            let gn = (self.framing == Framing::Gn).then_some(&self.buf[..]);
            if let Err(e) = p.record(at, kind, message, gn, &self.source) {
                tracing::warn!("pcap {}: {e}; pcap output stopped", p.path().display());
                self.pcap = None;
            }
        }
        let sent = match &mut self.transport {
            Transport::Udp(s) => s.send(&self.buf).await,
            Transport::Ethernet(s) => s.send(&self.buf).await,
        };
        match sent {
            Ok(n) => {
                self.stats.sent.fetch_add(1, Ordering::Relaxed);
                self.stats.sent_bytes.fetch_add(n as u64, Ordering::Relaxed);
                true
            }
            Err(e) => {
                self.count_error(&format!("send to {}: {e}", self.target));
                false
            }
        }
    }

    fn count_error(&self, what: &str) {
        let n = self.stats.send_errors.fetch_add(1, Ordering::Relaxed);
        let now_s = crate::units::unix_duration(SystemTime::now()).as_secs();
        let last = self.stats.last_send_error_logged.load(Ordering::Relaxed);
        if n == 0 || now_s >= last + 60 {
            self.stats.last_send_error_logged.store(now_s, Ordering::Relaxed);
            tracing::warn!("OBU link: {what} ({} send errors so far)", n + 1);
        }
    }
}

/// Receives datagrams (or Ethernet frames) in any framing. Owns a 64 KiB buffer reused for
/// every one.
pub struct ObuReceiver {
    transport: Transport,
    buf: Vec<u8>,
    stats: Arc<LinkStats>,
    pcap: Option<PcapWriter>,
    verifier: Option<crate::security::Verifier>,
}

impl ObuReceiver {
    /// Verifies every message from now on: only signed packets that verify are taken.
    pub fn verify_with(&mut self, verifier: crate::security::Verifier) {
        self.verifier = Some(verifier);
    }

    /// Stations newly heard by the verifier (0 without one); see [`crate::security::Verifier::newcomers`].
    pub fn newcomers(&self) -> u64 {
        self.verifier.as_ref().map_or(0, |v| v.newcomers())
    }

    pub async fn bind(addr: SocketAddr, stats: Arc<LinkStats>, pcap: Option<PcapWriter>) -> std::io::Result<Self> {
        Self::open(&ObuUrl::Udp(addr), stats, pcap).await
    }

    pub async fn open(url: &ObuUrl, stats: Arc<LinkStats>, pcap: Option<PcapWriter>) -> std::io::Result<Self> {
        let transport = match url {
            ObuUrl::Udp(addr) => Transport::Udp(
                UdpSocket::bind(addr).await.map_err(|e| std::io::Error::new(e.kind(), format!("bind {addr}: {e}")))?,
            ),
            ObuUrl::Ethernet(iface) => Transport::Ethernet(crate::ethernet::PacketSocket::open(iface)?),
        };
        Ok(Self { transport, buf: vec![0; 65_536], stats, pcap, verifier: None })
    }

    /// What the receiver listens on, with the port a `:0` bind got.
    pub fn local_url(&self) -> std::io::Result<ObuUrl> {
        match &self.transport {
            Transport::Udp(s) => s.local_addr().map(ObuUrl::Udp),
            Transport::Ethernet(s) => Ok(ObuUrl::Ethernet(s.iface().to_owned())),
        }
    }

    /// The UDP address bound (an error for `eth://`).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        match &self.transport {
            Transport::Udp(s) => s.local_addr(),
            Transport::Ethernet(s) => Err(std::io::Error::other(format!("eth://{} has no socket address", s.iface()))),
        }
    }

    pub fn stats(&self) -> &Arc<LinkStats> {
        &self.stats
    }

    /// Waits for the next datagram and decodes it. A rejected datagram is counted and returned
    /// as `Err`; only a socket error ends the loop of a caller.
    pub async fn recv(&mut self) -> std::io::Result<(Peer, Result<Received<'_>, Rejected>)> {
        let (n, from) = match &self.transport {
            Transport::Udp(s) => s.recv_from(&mut self.buf).await.map(|(n, a)| (n, Peer::Udp(a)))?,
            Transport::Ethernet(s) => s.recv(&mut self.buf).await.map(|(mac, n)| (n, Peer::Ethernet(mac)))?,
        };
        let datagram = &self.buf[..n];
        let mut result = decode_datagram(datagram);
        if let Ok(r) = result.as_mut() {
            if let Err(rej) = crate::message::verify_received(r, self.verifier.as_ref()) {
                result = Err(rej);
            } else if r.security == crate::message::SecurityStatus::Verified {
                self.stats.verified.fetch_add(1, Ordering::Relaxed);
            }
        }
        match &result {
            Ok(r) => {
                self.stats.accept(r);
                if let Some(p) = self.pcap.as_mut() {
                    let kind = match &r.message {
                        V2xMessage::Cpm { .. } => MessageKind::Cpm,
                        V2xMessage::Cam { .. } => MessageKind::Cam,
                        V2xMessage::Denm { .. } => MessageKind::Denm,
                    };
                    let src = GnSource::new(0, 0, crate::GeoPosition::new(0.0, 0.0));
                    let gn = (r.framing == Framing::Gn).then_some(datagram);
                    if let Err(e) = p.record(SystemTime::now(), kind, r.payload, gn, &src) {
                        tracing::warn!("pcap {}: {e}; pcap output stopped", p.path().display());
                        self.pcap = None;
                    }
                }
            }
            Err(rej) => self.stats.reject(&from.to_string(), rej),
        }
        Ok((from, result))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GeoPosition;

    #[test]
    fn urls() {
        assert_eq!(parse_udp_url("udp://127.0.0.1:4000").unwrap().port(), 4000);
        assert!(parse_udp_url("tcp://127.0.0.1:4000").unwrap_err().contains("only udp"));
        assert!(parse_udp_url("udp://nohostport").is_err());
    }

    #[tokio::test(flavor = "current_thread")]
    async fn loopback_send_receive_and_bad_datagrams() {
        let stats = Arc::new(LinkStats::default());
        let mut rx = ObuReceiver::bind("127.0.0.1:0".parse().unwrap(), stats.clone(), None).await.unwrap();
        let addr = rx.local_addr().unwrap();
        let src = GnSource::new(3, 15, GeoPosition::new(1.0, 1.0));
        let mut tx = ObuSender::connect(addr, Framing::Gn, src, Arc::new(LinkStats::default()), None).await.unwrap();
        let cam = crate::cam::encode_cam(&crate::cam::Cam {
            station_id: 3,
            station_type: 15,
            generation_delta_time: 0,
            position: GeoPosition::new(1.0, 1.0),
            heading_deg: None,
            heading_confidence_deg: None,
            speed_mps: None,
            speed_confidence_mps: None,
            length_m: None,
            width_m: None,
            path_history: None,
        })
        .unwrap();
        // Garbage first: the receiver must count it and go on.
        let raw = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        raw.send_to(&[0xde, 0xad], addr).unwrap();
        raw.send_to(&[0x07, 0xd1, 0, 0], addr).unwrap();
        assert!(tx.send(MessageKind::Cam, &cam, SystemTime::now()).await);
        let mut got_cam = false;
        for _ in 0..3 {
            let (_, r) = rx.recv().await.unwrap();
            if let Ok(r) = r {
                got_cam = matches!(r.message, V2xMessage::Cam { .. });
            }
        }
        assert!(got_cam);
        assert_eq!(stats.rejected(RejectKind::UnknownFraming), 1);
        assert_eq!(stats.rejected(RejectKind::Truncated), 1);
        assert_eq!(stats.received.load(Ordering::Relaxed), 1);
    }

    #[test]
    fn obu_urls() {
        assert_eq!(parse_obu_url("eth://veth0").unwrap(), ObuUrl::Ethernet("veth0".into()));
        assert_eq!(parse_obu_url("udp://127.0.0.1:4400").unwrap().to_string(), "udp://127.0.0.1:4400");
        assert!(parse_obu_url("eth://").unwrap_err().contains("interface name"));
        assert!(parse_obu_url("eth://a/b").is_err());
        assert!(parse_obu_url("tcp://x:1").unwrap_err().contains("eth://IFACE"));
        assert!(check_framing(&ObuUrl::Ethernet("lo".into()), Framing::BtpB)
            .unwrap_err()
            .contains("framing must be \"gn\""));
    }

    /// Raw Ethernet on the loopback interface: what one packet socket sends, another receives
    /// (and a socket never hears its own frames). Needs CAP_NET_RAW, which CI (root) has.
    #[tokio::test(flavor = "current_thread")]
    async fn ethernet_frames_over_loopback() {
        let url = ObuUrl::Ethernet("lo".into());
        let stats = Arc::new(LinkStats::default());
        let mut rx = match ObuReceiver::open(&url, stats.clone(), None).await {
            Err(e) if e.kind() == std::io::ErrorKind::PermissionDenied && std::env::var_os("CI").is_none() => {
                eprintln!("skipped outside CI: {e}");
                return;
            }
            r => r.unwrap(),
        };
        let src = GnSource::new(0x0bad_cafe, 15, GeoPosition::new(52.27, 10.52));
        let mut tx = ObuSender::open(&url, Framing::Gn, src, Arc::new(LinkStats::default()), None).await.unwrap();
        let cam = crate::cam::encode_cam(&crate::cam::sample_cam()).unwrap();
        assert!(tx.send(MessageKind::Cam, &cam, SystemTime::now()).await);
        let (from, r) = tokio::time::timeout(std::time::Duration::from_secs(2), rx.recv())
            .await
            .expect("a frame within 2 s")
            .unwrap();
        assert_eq!(from, Peer::Ethernet([0; 6]), "lo's MAC");
        let r = r.unwrap();
        assert_eq!((r.framing, r.payload), (Framing::Gn, &cam[..]));
        // The GN address carries the sending interface's own MAC (EN 302 636-4-1 §6.3): lo's is all zero.
        assert_eq!(r.gn.unwrap().source_address, [0; 6]);
        assert_eq!(stats.received.load(Ordering::Relaxed), 1);
        assert!(ObuSender::open(&url, Framing::BtpB, src, Arc::new(LinkStats::default()), None).await.is_err());
        let missing = ObuReceiver::open(&ObuUrl::Ethernet("nosuchif0".into()), stats, None)
            .await
            .err()
            .expect("no such interface");
        assert!(missing.to_string().contains("no such network interface"), "{missing}");
    }
}
