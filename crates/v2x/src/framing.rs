//! How a message travels between this host and the OBU: bare UPER, BTP-B + UPER, or
//! GeoNetworking (basic + common + single-hop broadcast) + BTP-B + UPER.
//!
//! OBUs differ: some take the facilities-layer message alone and add GN/BTP themselves, some
//! (the ROS `etsi_its_messages` UDP bridge) expect a BTP-B header, some want the whole GN
//! packet. [`Framing`] names the three; [`unframe`] recognises them by their first byte.
//!
//! GN headers are built with the `geonetworking` crate (EN 302 636-4-1). On receive they are
//! parsed here from their fixed layouts and validated field by field, because that crate's
//! decoder panics on some malformed input (integer overflow in `arbitrary-int`, `todo!()` on
//! secured paths).

use c_its_parser::gn::{self, en302636_4_1 as gnh, Encode as _};
use serde::Serialize;

use crate::units::TimestampIts;
use crate::{GeoPosition, V2xError};

/// BTP-B well-known destination ports (ETSI TS 103 248).
pub const BTP_PORT_CAM: u16 = 2001;
pub const BTP_PORT_DENM: u16 = 2002;
pub const BTP_PORT_CPM: u16 = 2009;

/// Basic header: version 1 (EN 302 636-4-1 V1.3.1 §9.6), next header = common (1).
const GN_BASIC_UNSECURED: u8 = 0x11;
/// Basic header: version 1, next header = secured packet (2).
pub(crate) const GN_BASIC_SECURED: u8 = 0x12;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Framing {
    /// The UPER message alone.
    Uper,
    /// 4-byte BTP-B header (destination port, destination port info), then the message.
    #[default]
    BtpB,
    /// GeoNetworking basic + common + SHB extended header, BTP-B, then the message.
    Gn,
}

impl std::str::FromStr for Framing {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "uper" => Ok(Self::Uper),
            "btp-b" => Ok(Self::BtpB),
            "gn" => Ok(Self::Gn),
            other => Err(format!("framing '{other}' is not one of uper, btp-b, gn")),
        }
    }
}

/// The kind of facilities message, as the BTP port or the ITS PDU header tells it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, serde::Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum MessageKind {
    Cam,
    Denm,
    Cpm,
}

impl MessageKind {
    pub fn btp_port(self) -> u16 {
        match self {
            Self::Cam => BTP_PORT_CAM,
            Self::Denm => BTP_PORT_DENM,
            Self::Cpm => BTP_PORT_CPM,
        }
    }
    /// GN traffic class ID (DCC profile, TS 102 636-4-2): DENMs DP0, the highest, as safety
    /// events; CAMs and CPMs DP2.
    pub fn traffic_class_id(self) -> u8 {
        match self {
            Self::Denm => 0,
            Self::Cam | Self::Cpm => 2,
        }
    }

    /// The ITS-AID (PSID, TS 102 965) a message of this kind is signed with.
    pub fn its_aid(self) -> u64 {
        match self {
            Self::Cam => crate::security::PSID_CAM,
            Self::Denm => crate::security::PSID_DENM,
            Self::Cpm => crate::security::PSID_CPM,
        }
    }

    pub fn from_btp_port(port: u16) -> Option<Self> {
        match port {
            BTP_PORT_CAM => Some(Self::Cam),
            BTP_PORT_DENM => Some(Self::Denm),
            BTP_PORT_CPM => Some(Self::Cpm),
            _ => None,
        }
    }
}

/// What the GN header says about its sender (only present for [`Framing::Gn`]).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct GnInfo {
    pub source_address: [u8; 6],
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub remaining_hop_limit: u8,
    /// Common header MHL: the hops a packet has made through GeoAdhoc routers is
    /// MHL − RHL (EN 302 636-4-1 §9.7.4).
    pub max_hop_limit: u8,
    /// GeoBroadcast: the destination area.
    pub destination_area: Option<GeoArea>,
}

impl GnInfo {
    /// Hops through GeoAdhoc routers so far.
    pub fn hops(&self) -> u8 {
        self.max_hop_limit.saturating_sub(self.remaining_hop_limit)
    }
}

/// A GeoBroadcast destination area (EN 302 931; EN 302 636-4-1 Annex D): a circle (radius
/// `a_m`), a rectangle or an ellipse (half-axes `a_m`, `b_m`) centred on (lat, lon), its `a`
/// axis at `angle_deg` clockwise from North.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct GeoArea {
    pub shape: AreaShape,
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub a_m: f64,
    pub b_m: f64,
    pub angle_deg: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AreaShape {
    Circle,
    Rectangle,
    Ellipse,
}

impl GeoArea {
    /// EN 302 636-4-1 Annex D, F(x, y) for a point at (east, north) metres from the area's
    /// centre: 1 at the centre, 0 on the border, negative outside.
    pub fn f(&self, east_m: f64, north_m: f64) -> f64 {
        // Into the area's own axes: x along the `a` axis (azimuth `angle`), y across it.
        let t = self.angle_deg.to_radians();
        let x = east_m * t.sin() + north_m * t.cos();
        let y = east_m * t.cos() - north_m * t.sin();
        let (a, b) = (self.a_m.max(1e-9), if self.shape == AreaShape::Circle { self.a_m } else { self.b_m }.max(1e-9));
        match self.shape {
            AreaShape::Circle | AreaShape::Ellipse => 1.0 - (x / a).powi(2) - (y / b).powi(2),
            AreaShape::Rectangle => (1.0 - (x / a).powi(2)).min(1.0 - (y / b).powi(2)),
        }
    }

    /// Whether a WGS84 point lies inside or on the border (F ≥ 0), in the area's local plane.
    pub fn contains(&self, lat_deg: f64, lon_deg: f64) -> bool {
        let (e, n) = crate::geo::LocalFrame::new(self.lat_deg, self.lon_deg).to_local(lat_deg, lon_deg);
        self.f(e, n) >= 0.0
    }

    fn area_type(&self) -> gnh::AreaType {
        match self.shape {
            AreaShape::Circle => gnh::AreaType::Circular,
            AreaShape::Rectangle => gnh::AreaType::Rectangular,
            AreaShape::Ellipse => gnh::AreaType::Ellipsoidal,
        }
    }
}

/// The sending station, for the GN long position vector (EN 302 636-4-1 §9.5.2).
#[derive(Debug, Clone, Copy)]
pub struct GnSource {
    pub station_id: u32,
    pub station_type: u8,
    pub position: GeoPosition,
    /// The station's link-layer (MAC) address: the GN address's MID field carries it
    /// (EN 302 636-4-1 §6.3: GN_ADDR = M | ST | reserved | MID, MID the link-layer address),
    /// and the Ethernet frames of the pcap and of `eth://` links come from it.
    pub link_address: [u8; 6],
    /// The 95 % semi-major confidence of `position` (m), when it is known: a surveyed pole,
    /// a GNSS fix. It sets the position accuracy indicator.
    pub position_accuracy_m: Option<f64>,
}

/// itsGnPaiInterval (EN 302 636-4-1 Annex H, default 80 m): the position accuracy indicator is
/// set when the position's semi-major confidence is below half of it (§9.5.2, PAI).
pub const GN_PAI_INTERVAL_M: f64 = 80.0;

impl GnSource {
    /// A station with a locally administered link address derived from its station id (what
    /// a UDP link to an OBU uses, the OBU owning the radio's MAC) and an unknown accuracy.
    pub fn new(station_id: u32, station_type: u8, position: GeoPosition) -> Self {
        let id = station_id.to_be_bytes();
        Self {
            station_id,
            station_type,
            position,
            link_address: [0x02, 0x00, id[0], id[1], id[2], id[3]],
            position_accuracy_m: None,
        }
    }

    /// The position is known to `m` metres (95 %).
    pub fn with_position_accuracy_m(self, m: f64) -> Self {
        Self { position_accuracy_m: Some(m), ..self }
    }

    /// The station sends from this link-layer address (an `eth://` interface's MAC).
    pub fn with_link_address(self, mac: [u8; 6]) -> Self {
        Self { link_address: mac, ..self }
    }

    fn position_accuracy_indicator(&self) -> bool {
        self.position_accuracy_m.is_some_and(|m| m < GN_PAI_INTERVAL_M / 2.0)
    }
}

/// A GeoBroadcast's destination area and its sequence number: a counter per source,
/// incremented for every new GBC packet it originates (EN 302 636-4-1 §10.3.11.2 with the
/// duplicate packet detection of Annex A.2, which drops a second packet from one source with
/// the same number).
#[derive(Debug, Clone, Copy)]
pub struct Gbc<'a> {
    pub area: &'a GeoArea,
    pub sequence_number: u16,
}

/// The per-source GeoBroadcast sequence counter (wraps at 2^16, §8.3.2 SN).
#[derive(Debug, Clone, Default)]
pub struct GnSequence(u16);

impl GnSequence {
    /// The sequence number of the next packet (this one), then one more.
    pub fn take_next(&mut self) -> u16 {
        let n = self.0;
        self.0 = self.0.wrapping_add(1);
        n
    }
}

fn gn_station_type(t: u8) -> gnh::StationType {
    match t {
        1 => gnh::StationType::Pedestrian,
        2 => gnh::StationType::Cyclist,
        3 => gnh::StationType::Moped,
        5 => gnh::StationType::PassengerCar,
        15 => gnh::StationType::RoadSideUnit,
        _ => gnh::StationType::Unknown,
    }
}

/// Frames `message` of `kind` into `out` (cleared first), reusing its allocation; with
/// [`Framing::Gn`] as a single-hop broadcast.
pub fn frame_into(
    out: &mut Vec<u8>,
    framing: Framing,
    kind: MessageKind,
    message: &[u8],
    source: &GnSource,
    now: TimestampIts,
) -> Result<(), V2xError> {
    frame_to_area_into(out, framing, kind, message, source, now, None)
}

/// GN hop limit of GeoBroadcast packets we send (EN 302 636-4-1 default itsGnDefaultHopLimit).
pub const GBC_MAX_HOP_LIMIT: u8 = 10;

/// [`frame_into`], with a GeoBroadcast to `gbc`'s area instead of a single-hop broadcast when
/// it is given and the framing is [`Framing::Gn`] (other framings carry no area).
pub fn frame_to_area_into(
    out: &mut Vec<u8>,
    framing: Framing,
    kind: MessageKind,
    message: &[u8],
    source: &GnSource,
    now: TimestampIts,
    gbc: Option<Gbc<'_>>,
) -> Result<(), V2xError> {
    out.clear();
    let btp = |out: &mut Vec<u8>| {
        out.extend_from_slice(&kind.btp_port().to_be_bytes());
        out.extend_from_slice(&[0, 0]);
        out.extend_from_slice(message);
    };
    match framing {
        Framing::Uper => out.extend_from_slice(message),
        Framing::BtpB => btp(out),
        Framing::Gn => {
            let mut payload = Vec::with_capacity(4 + message.len());
            btp(&mut payload);
            let lpv = gnh::LongPositionVector::try_new(
                gnh::Address::new(false, gn_station_type(source.station_type), source.link_address),
                gnh::Timestamp((now.0 % (1u64 << 32)) as u32),
                crate::units::latitude_to_etsi(source.position.lat_deg),
                crate::units::longitude_to_etsi(source.position.lon_deg),
                source.position_accuracy_indicator(),
                0,
                0,
            )
            .map_err(|e| V2xError::Header(format!("GN position vector: {e:?}")))?;
            let payload_len = u16::try_from(payload.len())
                .map_err(|_| V2xError::Header(format!("GN payload of {} bytes is too long", payload.len())))?;
            let hops = if gbc.is_some() { GBC_MAX_HOP_LIMIT } else { 1 };
            let (header_type, extended) = match gbc {
                None => (
                    gnh::HeaderType::TopologicallyScopedBroadcast(gnh::BroadcastType::SingleHop),
                    gnh::ExtendedHeader::SHB(gnh::SingleHopBroadcast {
                        source_position_vector: lpv,
                        media_dependent_data: [0; 4],
                    }),
                ),
                Some(Gbc { area: a, sequence_number }) => {
                    let metres = |m: f64| (m.round().clamp(0.0, 65_535.0)) as u16;
                    (
                        gnh::HeaderType::GeoBroadcast(a.area_type()),
                        gnh::ExtendedHeader::GBC(gnh::GeoBroadcast {
                            sequence_number,
                            reserved_1: 0,
                            source_position_vector: lpv,
                            geo_area_position_latitude: crate::units::latitude_to_etsi(a.lat_deg),
                            geo_area_position_longitude: crate::units::longitude_to_etsi(a.lon_deg),
                            distance_a: metres(a.a_m),
                            distance_b: if a.shape == AreaShape::Circle { 0 } else { metres(a.b_m) },
                            angle: if a.shape == AreaShape::Circle {
                                0
                            } else {
                                (a.angle_deg.rem_euclid(360.0).round() as u16) % 360
                            },
                            reserved_2: 0,
                        }),
                    )
                }
            };
            let packet = gn::Packet::Unsecured {
                // Lifetime 0x50: multiplier 20 × base 50 ms = 1 s.
                basic: gnh::BasicHeader::try_new(1, gnh::NextAfterBasic::CommonHeader, gnh::Lifetime(0x50), hops)
                    .map_err(|e| V2xError::Header(format!("GN basic header: {e:?}")))?,
                common: gnh::CommonHeader::new(
                    gnh::NextAfterCommon::BTPB,
                    header_type,
                    gnh::TrafficClass::try_new(false, false, kind.traffic_class_id())
                        .map_err(|e| V2xError::Header(format!("GN traffic class: {e:?}")))?,
                    [false; 8],
                    payload_len,
                    hops,
                ),
                extended: Some(extended),
                payload: &payload,
            };
            let bytes = packet.encode_to_vec().map_err(|e| V2xError::Header(format!("GN encode: {e:?}")))?;
            out.extend_from_slice(&bytes);
        }
    }
    Ok(())
}

/// Why a datagram's framing could not be taken off.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FrameError {
    #[error("empty datagram")]
    Empty,
    #[error("truncated: {0}")]
    Truncated(String),
    #[error("BTP-B destination port {0} is not CAM 2001, DENM 2002 or CPM 2009")]
    WrongPort(u16),
    #[error("secured GeoNetworking packet: {0}")]
    Secured(String),
    #[error("first byte 0x{0:02x} starts no known framing")]
    UnknownFraming(u8),
    #[error("GN header: {0}")]
    BadHeader(String),
}

/// A received datagram with its framing taken off.
#[derive(Debug, Clone, PartialEq)]
pub struct Unframed<'a> {
    pub framing: Framing,
    /// From the BTP port when there is one, else from the ITS PDU header.
    pub kind: Option<MessageKind>,
    pub btp_port: Option<u16>,
    pub gn: Option<GnInfo>,
    pub message: &'a [u8],
    /// A secured GN packet's signed data (TS 103 097), not yet verified.
    pub secured: Option<crate::security::SignedView<'a>>,
}

/// Recognises the framing by the first byte and removes it. Never panics on any input.
///
/// - `0x11` / `0x12`: GN basic header v1 (unsecured / secured);
/// - `0x07`: high byte of a BTP-B destination port 2001..2009;
/// - `0x01` / `0x02`: ITS PDU header protocolVersion of a bare message.
pub fn unframe(datagram: &[u8]) -> Result<Unframed<'_>, FrameError> {
    match datagram.first() {
        None => Err(FrameError::Empty),
        Some(&GN_BASIC_UNSECURED) => unframe_gn(datagram),
        Some(&GN_BASIC_SECURED) => {
            // EN 302 636-4-1 §9.4: basic header, then the secured packet (TS 103 097), whose
            // signed payload is the common header, extended header and payload.
            if datagram.len() < 4 {
                return Err(FrameError::Truncated(format!(
                    "GN: {} bytes, shorter than the basic header",
                    datagram.len()
                )));
            }
            let view = match crate::security::parse(&datagram[4..]) {
                Ok(Ok(v)) => v,
                Ok(Err(_)) => return Err(FrameError::Secured("unsecuredData inside a secured packet".into())),
                Err(e) => return Err(FrameError::Secured(e.to_string())),
            };
            let mut u = unframe_gn_after_basic(datagram[3], view.payload)?;
            u.secured = Some(view);
            Ok(u)
        }
        Some(0x07) => {
            let (port, msg) = split_btp(datagram)?;
            Ok(Unframed {
                framing: Framing::BtpB,
                kind: MessageKind::from_btp_port(port),
                btp_port: Some(port),
                gn: None,
                message: msg,
                secured: None,
            })
        }
        Some(1) | Some(2) => Ok(Unframed {
            framing: Framing::Uper,
            kind: kind_from_pdu_header(datagram),
            btp_port: None,
            gn: None,
            message: datagram,
            secured: None,
        }),
        Some(&b) => Err(FrameError::UnknownFraming(b)),
    }
}

fn split_btp(bytes: &[u8]) -> Result<(u16, &[u8]), FrameError> {
    if bytes.len() < 5 {
        return Err(FrameError::Truncated(format!("BTP-B: {} bytes, need at least 5", bytes.len())));
    }
    let port = u16::from_be_bytes([bytes[0], bytes[1]]);
    if MessageKind::from_btp_port(port).is_none() {
        return Err(FrameError::WrongPort(port));
    }
    Ok((port, &bytes[4..]))
}

/// The messageId byte of an ITS PDU header (second byte in both CDD versions).
pub fn kind_from_pdu_header(msg: &[u8]) -> Option<MessageKind> {
    match msg.get(1) {
        Some(1) => Some(MessageKind::Denm),
        Some(2) => Some(MessageKind::Cam),
        Some(14) => Some(MessageKind::Cpm),
        _ => None,
    }
}

/// Big-endian readers over a slice whose length the caller has checked.
fn be_u16(b: &[u8], at: usize) -> u16 {
    u16::from_be_bytes([b[at], b[at + 1]])
}
fn be_u32(b: &[u8], at: usize) -> u32 {
    u32::from_be_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}
fn be_i32(b: &[u8], at: usize) -> i32 {
    be_u32(b, at) as i32
}

/// Basic (4) + common (8) header bytes (EN 302 636-4-1 V1.4.1 §9.6, §9.7).
const GN_BASIC_COMMON_LEN: usize = 12;
/// Long position vector (§9.5.2): GN_ADDR 8, TST 4, latitude 4, longitude 4, PAI+speed 2, heading 2.
const GN_LONG_PV_LEN: usize = 24;

/// A long position vector at `at`, its latitude and longitude checked against the ranges of
/// §9.5.2 (1/10 µdeg, ±90° / ±180°).
fn long_position_vector(b: &[u8], at: usize, what: &str) -> Result<([u8; 6], f64, f64), FrameError> {
    let mut mid = [0u8; 6];
    mid.copy_from_slice(&b[at + 2..at + 8]);
    let (lat, lon) = (be_i32(b, at + 12), be_i32(b, at + 16));
    if !(-900_000_000..=900_000_000).contains(&lat) || !(-1_800_000_000..=1_800_000_000).contains(&lon) {
        return Err(FrameError::BadHeader(format!(
            "{what}: latitude {lat} / longitude {lon} (1/10 µdeg) out of range"
        )));
    }
    Ok((mid, lat as f64 * 1e-7, lon as f64 * 1e-7))
}

/// Takes the GN headers off an unsecured packet. The layouts are fixed, so they are parsed
/// and validated here field by field; no other code sees the bytes first (the
/// `geonetworking` crate panics on some malformed packets — 349 in 100,000 mutated frames).
fn unframe_gn(datagram: &[u8]) -> Result<Unframed<'_>, FrameError> {
    if datagram.len() < GN_BASIC_COMMON_LEN {
        return Err(FrameError::Truncated(format!("GN: {} bytes, shorter than basic + common header", datagram.len())));
    }
    // Basic header §9.6: version (4 bits) = 1, next header = common (checked by the caller's
    // first-byte match), reserved, lifetime, remaining hop limit.
    unframe_gn_after_basic(datagram[3], &datagram[4..])
}

/// The common header onwards (`after_basic`), with the basic header's remaining hop limit.
fn unframe_gn_after_basic(rhl: u8, after_basic: &[u8]) -> Result<Unframed<'_>, FrameError> {
    const COMMON_LEN: usize = GN_BASIC_COMMON_LEN - 4;
    if after_basic.len() < COMMON_LEN {
        return Err(FrameError::Truncated(format!(
            "GN: {} bytes after the basic header, shorter than the common header",
            after_basic.len()
        )));
    }
    // Common header §9.7: NH (4) + reserved (4), HT (4) + HST (4), TC, flags, PL (16), MHL, reserved.
    let common = &after_basic[..COMMON_LEN];
    let next_after_common = common[0] >> 4;
    if next_after_common != 2 {
        return Err(FrameError::BadHeader(format!("next header {next_after_common} is not BTP-B (2)")));
    }
    let (header_type, subtype) = (common[1] >> 4, common[1] & 0x0f);
    let payload_len = be_u16(common, 4) as usize;
    let mhl = common[6];
    if rhl > mhl {
        return Err(FrameError::BadHeader(format!("remaining hop limit {rhl} exceeds the maximum hop limit {mhl}")));
    }
    // Header type and subtype (§9.7.4 Table 9): GeoBroadcast (4) with a circle, rectangle or
    // ellipse (0..2), or a topologically-scoped broadcast (5) single- (0) or multi-hop (1).
    let extended_len = match (header_type, subtype) {
        (4, 0..=2) => 44,
        (5, 0) => GN_LONG_PV_LEN + 4,
        (5, 1) => 4 + GN_LONG_PV_LEN,
        (4, _) => {
            return Err(FrameError::BadHeader(format!(
                "GeoBroadcast area subtype {subtype} is not circle, rectangle or ellipse"
            )))
        }
        _ => {
            return Err(FrameError::BadHeader(format!(
                "header type {header_type} is neither a GeoBroadcast (4) nor a topologically-scoped broadcast (5)"
            )))
        }
    };
    let ext = &after_basic[COMMON_LEN..];
    if ext.len() < extended_len {
        return Err(FrameError::Truncated(format!(
            "GN: extended header needs {extended_len} bytes, {} follow",
            ext.len()
        )));
    }
    let rest = &ext[extended_len..];
    if payload_len > rest.len() {
        return Err(FrameError::Truncated(format!("GN: payload length {payload_len} but {} bytes follow", rest.len())));
    }
    // SHB (§9.8.4): SO PV first; TSB (§9.8.3) and GBC (§9.8.5): SN (2) + reserved (2), then SO PV.
    let pv_at = if (header_type, subtype) == (5, 0) { 0 } else { 4 };
    let (source_address, lat_deg, lon_deg) = long_position_vector(ext, pv_at, "source position vector")?;
    let destination_area = if header_type == 4 {
        let at = 4 + GN_LONG_PV_LEN;
        let (lat, lon) = (be_i32(ext, at), be_i32(ext, at + 4));
        if !(-900_000_000..=900_000_000).contains(&lat) || !(-1_800_000_000..=1_800_000_000).contains(&lon) {
            return Err(FrameError::BadHeader(format!(
                "GeoBroadcast area centre {lat} / {lon} (1/10 µdeg) out of range"
            )));
        }
        let shape = match subtype {
            0 => AreaShape::Circle,
            1 => AreaShape::Rectangle,
            _ => AreaShape::Ellipse,
        };
        let (a, b, angle) = (be_u16(ext, at + 8) as f64, be_u16(ext, at + 10) as f64, be_u16(ext, at + 12));
        if angle >= 360 {
            return Err(FrameError::BadHeader(format!("GeoBroadcast area angle {angle}° is not 0..359")));
        }
        Some(GeoArea {
            shape,
            lat_deg: lat as f64 * 1e-7,
            lon_deg: lon as f64 * 1e-7,
            a_m: a,
            b_m: if shape == AreaShape::Circle { a } else { b },
            angle_deg: angle as f64,
        })
    } else {
        None
    };
    let gn =
        GnInfo { source_address, lat_deg, lon_deg, remaining_hop_limit: rhl, max_hop_limit: mhl, destination_area };
    let (port, msg) = split_btp(&rest[..payload_len])?;
    Ok(Unframed {
        framing: Framing::Gn,
        kind: MessageKind::from_btp_port(port),
        btp_port: Some(port),
        gn: Some(gn),
        message: msg,
        secured: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn source() -> GnSource {
        GnSource::new(0x0102_0304, 15, GeoPosition::new(48.1, 11.5))
    }

    #[test]
    fn every_framing_round_trips() {
        let msg = [0x02u8, 0x0e, 0, 0, 0x10, 0x92, 0xaa];
        for framing in [Framing::Uper, Framing::BtpB, Framing::Gn] {
            let mut buf = Vec::new();
            frame_into(&mut buf, framing, MessageKind::Cpm, &msg, &source(), TimestampIts(123_456)).unwrap();
            let u = unframe(&buf).unwrap();
            assert_eq!(u.framing, framing);
            assert_eq!(u.message, &msg);
            assert_eq!(u.kind, Some(MessageKind::Cpm));
            if framing == Framing::Gn {
                let gn = u.gn.unwrap();
                assert_eq!(gn.source_address, [0x02, 0, 1, 2, 3, 4], "the locally administered link address");
                assert!((gn.lat_deg - 48.1).abs() < 1e-6);
            }
        }
    }

    /// A GBC packet written byte by byte from EN 302 636-4-1 V1.4.1 §9.6–9.8.5 (basic, common
    /// and GBC extended header), not with the `geonetworking` crate.
    fn gbc_by_hand(payload: &[u8], rhl: u8, mhl: u8) -> Vec<u8> {
        let mut p = vec![0x11, 0x00, 0x50, rhl]; // basic: version 1, NH common; LT 1 s; RHL
        let pl = (4 + payload.len()) as u16;
        p.extend_from_slice(&[0x20, 0x40, 0x00, 0x00]); // common: NH BTP-B; HT 4 GBC, HST 0 circle; TC 0; flags
        p.extend_from_slice(&pl.to_be_bytes());
        p.extend_from_slice(&[mhl, 0x00]);
        p.extend_from_slice(&[0x12, 0x34, 0x00, 0x00]); // GBC: SN, reserved
        p.extend_from_slice(&[0x3c, 0x00, 0x00, 0x1b, 0x21, 0x00, 0x0b, 0xbb]); // SO GN_ADDR: ST 15 (RSU), MID
        p.extend_from_slice(&7u32.to_be_bytes()); // TST
        p.extend_from_slice(&522_681_000i32.to_be_bytes()); // source latitude 52.2681°
        p.extend_from_slice(&105_190_000i32.to_be_bytes()); // source longitude 10.5190°
        p.extend_from_slice(&[0x00, 0x00, 0x00, 0x00]); // PAI + speed, heading
        p.extend_from_slice(&522_670_000i32.to_be_bytes()); // area centre latitude 52.2670°
        p.extend_from_slice(&105_210_000i32.to_be_bytes()); // area centre longitude 10.5210°
        p.extend_from_slice(&500u16.to_be_bytes()); // distance a = radius 500 m
        p.extend_from_slice(&[0, 0, 0, 0, 0, 0]); // distance b, angle, reserved
        p.extend_from_slice(&[0x07, 0xd2, 0x00, 0x00]); // BTP-B: port 2002 (DENM), info 0
        p.extend_from_slice(payload);
        p
    }

    #[test]
    fn a_geobroadcast_built_from_the_standard_is_read_with_its_area_and_hops() {
        let denm = [0x01u8, 0x01, 0, 0, 0x0b, 0xbb, 0xab, 0xcd];
        let bytes = gbc_by_hand(&denm, 8, 10);
        let u = unframe(&bytes).unwrap();
        assert_eq!((u.framing, u.kind, u.message), (Framing::Gn, Some(MessageKind::Denm), &denm[..]));
        let gn = u.gn.unwrap();
        assert_eq!(gn.hops(), 2, "MHL 10 − RHL 8");
        let area = gn.destination_area.unwrap();
        assert_eq!((area.shape, area.a_m, area.b_m), (AreaShape::Circle, 500.0, 500.0));
        assert!((area.lat_deg - 52.267).abs() < 1e-9 && (area.lon_deg - 10.521).abs() < 1e-9);
        assert!((gn.lat_deg - 52.2681).abs() < 1e-9);
        // Our own GBC writer produces what the hand-written layout says (but for SN/TST/PV).
        let src = GnSource::new(0x1b21_000b, 15, GeoPosition::new(52.2681, 10.519));
        let mut ours = Vec::new();
        frame_to_area_into(
            &mut ours,
            Framing::Gn,
            MessageKind::Denm,
            &denm,
            &src,
            TimestampIts(7),
            Some(Gbc { area: &area, sequence_number: 0x1234 }),
        )
        .unwrap();
        assert_eq!(&ours[..4], &[0x11, 0x00, 0x50, GBC_MAX_HOP_LIMIT]);
        assert_eq!(&ours[12..14], &bytes[12..14], "the sequence number the caller's counter gave");
        assert_eq!(&ours[4..6], &[0x20, 0x40], "next header BTP-B, GBC circle");
        assert_eq!(ours[6], 0x00, "DENM traffic class DP0");
        assert_eq!(ours[10], GBC_MAX_HOP_LIMIT);
        assert_eq!(&ours[40..56], &bytes[40..56], "area centre, radius, angle");
        let back = unframe(&ours).unwrap().gn.unwrap();
        assert_eq!((back.hops(), back.destination_area), (0, Some(area)));
        // Other area subtypes and header types are refused with a reason.
        let mut bad = bytes.clone();
        bad[5] = 0x43;
        assert!(unframe(&bad).unwrap_err().to_string().contains("subtype 3"));
        bad[5] = 0x20;
        assert!(unframe(&bad).unwrap_err().to_string().contains("header type 2"));
    }

    #[test]
    fn the_position_vector_carries_the_link_address_and_the_accuracy_indicator() {
        // EN 302 636-4-1 §9.5.2: SO PV = GN_ADDR (8) | TST (4) | lat | lon | PAI+speed (2) | heading.
        let mac = [0x02, 0x11, 0x22, 0x33, 0x03, 0xe9];
        let surveyed = source().with_link_address(mac).with_position_accuracy_m(0.5);
        let mut buf = Vec::new();
        frame_into(&mut buf, Framing::Gn, MessageKind::Cpm, &[2, 0x0e, 0], &surveyed, TimestampIts(1)).unwrap();
        let pv = &buf[12..36];
        assert_eq!(&pv[2..8], &mac, "MID = the link-layer address");
        assert_eq!(pv[0] >> 2, 15, "station type RSU");
        assert_eq!(pv[20] & 0x80, 0x80, "PAI set: 0.5 m < itsGnPaiInterval / 2");
        for unknown in [source(), source().with_position_accuracy_m(45.0)] {
            frame_into(&mut buf, Framing::Gn, MessageKind::Cpm, &[2, 0x0e, 0], &unknown, TimestampIts(1)).unwrap();
            assert_eq!(buf[12 + 20] & 0x80, 0, "PAI clear when the accuracy is unknown or beyond 40 m");
        }
        let mut seq = GnSequence::default();
        assert_eq!(
            [seq.take_next(), seq.take_next(), seq.take_next()],
            [0, 1, 2],
            "one counter, incremented per packet"
        );
    }

    #[test]
    fn geo_area_function_of_annex_d() {
        let c =
            GeoArea { shape: AreaShape::Circle, lat_deg: 52.0, lon_deg: 10.0, a_m: 100.0, b_m: 100.0, angle_deg: 0.0 };
        assert_eq!(c.f(0.0, 0.0), 1.0);
        assert!(c.f(60.0, 70.0) > 0.0 && c.f(80.0, 70.0) < 0.0);
        assert!((c.f(100.0, 0.0)).abs() < 1e-12, "on the border F = 0");
        let (lat, lon) = crate::geo::LocalFrame::new(52.0, 10.0).to_wgs84(0.0, 99.0);
        assert!(c.contains(lat, lon));
        // A 200 m × 20 m rectangle along East (angle 90°): long in x, narrow in y.
        let r = GeoArea { shape: AreaShape::Rectangle, a_m: 100.0, b_m: 10.0, angle_deg: 90.0, ..c };
        assert!(r.f(90.0, 0.0) > 0.0 && r.f(0.0, 20.0) < 0.0 && r.f(0.0, 9.0) > 0.0);
        let e = GeoArea { shape: AreaShape::Ellipse, ..r };
        assert!(e.f(90.0, 5.0) < 0.0 && e.f(90.0, 4.0) > 0.0);
    }

    /// Our field-by-field parser reads valid packets exactly as the `geonetworking` crate's
    /// decoder does (which we no longer run on received bytes because it panics on bad ones).
    #[test]
    fn the_own_parser_agrees_with_the_geonetworking_crate_on_valid_packets() {
        use c_its_parser::gn::Decode as _;
        let area = GeoArea {
            shape: AreaShape::Rectangle,
            lat_deg: -33.9,
            lon_deg: 151.2,
            a_m: 300.0,
            b_m: 20.0,
            angle_deg: 45.0,
        };
        for (i, area) in
            [None, Some(area), Some(GeoArea { shape: AreaShape::Circle, b_m: 300.0, angle_deg: 0.0, ..area })]
                .into_iter()
                .enumerate()
        {
            let src = GnSource::new(0xdead_0000 + i as u32, 5, GeoPosition::new(-33.85 - i as f64, 151.21));
            let mut buf = Vec::new();
            let gbc = area.as_ref().map(|area| Gbc { area, sequence_number: i as u16 });
            frame_to_area_into(&mut buf, Framing::Gn, MessageKind::Cam, &[2, 2, 0, 1], &src, TimestampIts(99), gbc)
                .unwrap();
            let ours = unframe(&buf).unwrap();
            let theirs = gn::Packet::decode(&buf[..]).unwrap().decoded;
            let gn::Packet::Unsecured { basic, common, extended, payload } = theirs else { panic!("unsecured") };
            let g = ours.gn.unwrap();
            assert_eq!((g.remaining_hop_limit, g.max_hop_limit), (basic.remaining_hop_limit, common.maximum_hop_limit));
            let (pv, their_area) = match extended.unwrap() {
                gnh::ExtendedHeader::SHB(s) => (s.source_position_vector, None),
                gnh::ExtendedHeader::GBC(b) => (
                    b.source_position_vector,
                    Some((b.geo_area_position_latitude, b.geo_area_position_longitude, b.distance_a, b.angle)),
                ),
                other => panic!("{other:?}"),
            };
            assert_eq!(g.source_address, pv.gn_address.address);
            assert_eq!((g.lat_deg, g.lon_deg), (pv.latitude as f64 * 1e-7, pv.longitude as f64 * 1e-7));
            assert_eq!(
                g.destination_area.map(|a| (
                    (a.lat_deg * 1e7).round() as i32,
                    (a.lon_deg * 1e7).round() as i32,
                    a.a_m as u16,
                    a.angle_deg as u16
                )),
                their_area
            );
            assert_eq!(&payload[4..], ours.message);
        }
    }

    #[test]
    fn malformed_headers_are_refused_with_the_field_named() {
        let mut buf = Vec::new();
        frame_into(&mut buf, Framing::Gn, MessageKind::Cam, &[2, 2, 0, 1], &source(), TimestampIts(1)).unwrap();
        let mut b = buf.clone();
        b[3] = 9; // RHL 9 > MHL 1
        assert!(unframe(&b).unwrap_err().to_string().contains("remaining hop limit 9"));
        let mut b = buf.clone();
        b[12 + 12..12 + 16].copy_from_slice(&950_000_000i32.to_be_bytes()); // SO latitude 95°
        assert!(unframe(&b).unwrap_err().to_string().contains("latitude"));
        let mut b = buf.clone();
        b[8..10].copy_from_slice(&0xffffu16.to_be_bytes()); // payload length beyond the datagram
        assert!(unframe(&b).unwrap_err().to_string().contains("payload length 65535"));
    }

    #[test]
    fn traffic_class_by_message_type() {
        for (kind, tc) in [(MessageKind::Denm, 0u8), (MessageKind::Cam, 2), (MessageKind::Cpm, 2)] {
            let mut buf = Vec::new();
            frame_into(&mut buf, Framing::Gn, kind, &[2, 2, 9], &source(), TimestampIts(0)).unwrap();
            assert_eq!(buf[6] & 0x3f, tc, "{kind:?}");
        }
    }

    #[test]
    fn btp_b_header_is_port_then_zero() {
        let mut buf = Vec::new();
        frame_into(&mut buf, Framing::BtpB, MessageKind::Cam, &[2, 2, 9], &source(), TimestampIts(0)).unwrap();
        assert_eq!(buf, [0x07, 0xd1, 0, 0, 2, 2, 9]);
    }

    #[test]
    fn truncations_and_wrong_ports_are_errors() {
        let mut buf = Vec::new();
        frame_into(&mut buf, Framing::Gn, MessageKind::Denm, &[1, 1, 5, 5, 5], &source(), TimestampIts(1)).unwrap();
        for n in 0..buf.len() {
            assert!(unframe(&buf[..n]).is_err(), "prefix of {n} bytes accepted");
        }
        assert!(unframe(&[0x07, 0xd5, 0, 0, 1]).unwrap_err().to_string().contains("port 2005"));
        assert!(unframe(&[0x12, 0, 0, 0]).unwrap_err().to_string().contains("secured"));
        assert!(unframe(&[0x12, 0, 0]).unwrap_err().to_string().contains("truncated"));
    }
}
