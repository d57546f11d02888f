//! How a message travels between this host and the OBU: bare UPER, BTP-B + UPER, or
//! GeoNetworking (basic + common + single-hop broadcast) + BTP-B + UPER.
//!
//! OBUs differ: some take the facilities-layer message alone and add GN/BTP themselves, some
//! (the ROS `etsi_its_messages` UDP bridge) expect a BTP-B header, some want the whole GN
//! packet. [`Framing`] names the three; [`unframe`] recognises them by their first byte.
//!
//! GN headers are built with the `geonetworking` crate (EN 302 636-4-1). On receive, only
//! unsecured GN packets whose basic and common headers we have checked ourselves are handed
//! to that crate, because its secured-packet paths reach `todo!()`.

use c_its_parser::gn::{self, en302636_4_1 as gnh, Decode as _, Encode as _};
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
const GN_BASIC_SECURED: u8 = 0x12;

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
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize)]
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
#[derive(Debug, Clone, PartialEq, Serialize)]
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

/// Where the sending station is, for the GN long position vector.
#[derive(Debug, Clone, Copy)]
pub struct GnSource {
    pub station_id: u32,
    pub station_type: u8,
    pub position: GeoPosition,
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

/// [`frame_into`], with a GeoBroadcast to `area` instead of a single-hop broadcast when
/// `area` is given and the framing is [`Framing::Gn`] (other framings carry no area).
pub fn frame_to_area_into(
    out: &mut Vec<u8>,
    framing: Framing,
    kind: MessageKind,
    message: &[u8],
    source: &GnSource,
    now: TimestampIts,
    area: Option<&GeoArea>,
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
            let mut address = [0u8; 6];
            address[2..].copy_from_slice(&source.station_id.to_be_bytes());
            let lpv = gnh::LongPositionVector::try_new(
                gnh::Address::new(false, gn_station_type(source.station_type), address),
                gnh::Timestamp((now.0 % (1u64 << 32)) as u32),
                crate::units::latitude_to_etsi(source.position.lat_deg),
                crate::units::longitude_to_etsi(source.position.lon_deg),
                false,
                0,
                0,
            )
            .map_err(|e| V2xError::Header(format!("GN position vector: {e:?}")))?;
            let payload_len = u16::try_from(payload.len())
                .map_err(|_| V2xError::Header(format!("GN payload of {} bytes is too long", payload.len())))?;
            let hops = if area.is_some() { GBC_MAX_HOP_LIMIT } else { 1 };
            let (header_type, extended) = match area {
                None => (
                    gnh::HeaderType::TopologicallyScopedBroadcast(gnh::BroadcastType::SingleHop),
                    gnh::ExtendedHeader::SHB(gnh::SingleHopBroadcast { source_position_vector: lpv, media_dependent_data: [0; 4] }),
                ),
                Some(a) => {
                    let metres = |m: f64| (m.round().clamp(0.0, 65_535.0)) as u16;
                    (
                        gnh::HeaderType::GeoBroadcast(a.area_type()),
                        gnh::ExtendedHeader::GBC(gnh::GeoBroadcast {
                            sequence_number: (now.0 % 65_536) as u16,
                            reserved_1: 0,
                            source_position_vector: lpv,
                            geo_area_position_latitude: crate::units::latitude_to_etsi(a.lat_deg),
                            geo_area_position_longitude: crate::units::longitude_to_etsi(a.lon_deg),
                            distance_a: metres(a.a_m),
                            distance_b: if a.shape == AreaShape::Circle { 0 } else { metres(a.b_m) },
                            angle: if a.shape == AreaShape::Circle { 0 } else { (a.angle_deg.rem_euclid(360.0).round() as u16) % 360 },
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
            let bytes = packet
                .encode_to_vec()
                .map_err(|e| V2xError::Header(format!("GN encode: {e:?}")))?;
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
    #[error("secured GeoNetworking packets are not supported")]
    Secured,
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
        Some(&GN_BASIC_SECURED) => Err(FrameError::Secured),
        Some(0x07) => {
            let (port, msg) = split_btp(datagram)?;
            Ok(Unframed { framing: Framing::BtpB, kind: MessageKind::from_btp_port(port), btp_port: Some(port), gn: None, message: msg })
        }
        Some(1) | Some(2) => Ok(Unframed { framing: Framing::Uper, kind: kind_from_pdu_header(datagram), btp_port: None, gn: None, message: datagram }),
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

fn unframe_gn(datagram: &[u8]) -> Result<Unframed<'_>, FrameError> {
    // Basic (4) + common (8) headers; check what we can before the library sees the bytes.
    if datagram.len() < 12 {
        return Err(FrameError::Truncated(format!("GN: {} bytes, shorter than basic + common header", datagram.len())));
    }
    let next_after_common = datagram[4] >> 4;
    if next_after_common != 2 {
        return Err(FrameError::BadHeader(format!("next header {next_after_common} is not BTP-B (2)")));
    }
    // Header type and subtype (EN 302 636-4-1 §9.7.4 Table 9): GeoBroadcast (4) with a circle,
    // rectangle or ellipse (0..2), or a topologically-scoped broadcast (5) single- or multi-hop.
    let (header_type, subtype) = (datagram[5] >> 4, datagram[5] & 0x0f);
    match (header_type, subtype) {
        (4, 0..=2) | (5, 0..=1) => {}
        (4, _) => return Err(FrameError::BadHeader(format!("GeoBroadcast area subtype {subtype} is not circle, rectangle or ellipse"))),
        _ => return Err(FrameError::BadHeader(format!("header type {header_type} is neither a GeoBroadcast (4) nor a topologically-scoped broadcast (5)"))),
    }
    let decoded = std::panic::catch_unwind(|| gn::Packet::decode(datagram))
        .map_err(|_| FrameError::BadHeader("decoder panicked".into()))?
        .map_err(|e| FrameError::Truncated(format!("GN: {e:?}")))?;
    let (basic, common, extended, payload) = match decoded.decoded {
        gn::Packet::Unsecured { basic, common, extended, payload } => (basic, common, extended, payload),
        gn::Packet::Secured { .. } => return Err(FrameError::Secured),
    };
    let declared = common.payload_length as usize;
    if declared > payload.len() {
        return Err(FrameError::Truncated(format!("GN: payload length {declared} but {} bytes follow", payload.len())));
    }
    let (lpv, destination_area) = match &extended {
        Some(gnh::ExtendedHeader::SHB(s)) => (Some(&s.source_position_vector), None),
        Some(gnh::ExtendedHeader::TSB(t)) => (Some(&t.source_position_vector), None),
        Some(gnh::ExtendedHeader::GBC(g)) => {
            let shape = match subtype {
                0 => AreaShape::Circle,
                1 => AreaShape::Rectangle,
                _ => AreaShape::Ellipse,
            };
            let area = GeoArea {
                shape,
                lat_deg: g.geo_area_position_latitude as f64 * 1e-7,
                lon_deg: g.geo_area_position_longitude as f64 * 1e-7,
                a_m: g.distance_a as f64,
                b_m: if shape == AreaShape::Circle { g.distance_a as f64 } else { g.distance_b as f64 },
                angle_deg: g.angle as f64,
            };
            (Some(&g.source_position_vector), Some(area))
        }
        _ => (None, None),
    };
    let gn = lpv.map(|p| GnInfo {
        source_address: p.gn_address.address,
        lat_deg: p.latitude as f64 * 1e-7,
        lon_deg: p.longitude as f64 * 1e-7,
        remaining_hop_limit: basic.remaining_hop_limit,
        max_hop_limit: common.maximum_hop_limit,
        destination_area,
    });
    let (port, msg) = split_btp(&payload[..declared])?;
    Ok(Unframed { framing: Framing::Gn, kind: MessageKind::from_btp_port(port), btp_port: Some(port), gn, message: msg })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn source() -> GnSource {
        GnSource { station_id: 0x0102_0304, station_type: 15, position: GeoPosition::new(48.1, 11.5) }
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
                assert_eq!(gn.source_address, [0, 0, 1, 2, 3, 4]);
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
        let src = GnSource { station_id: 0x1b21_000b, station_type: 15, position: GeoPosition::new(52.2681, 10.519) };
        let mut ours = Vec::new();
        frame_to_area_into(&mut ours, Framing::Gn, MessageKind::Denm, &denm, &src, TimestampIts(7), Some(&area)).unwrap();
        assert_eq!(&ours[..4], &[0x11, 0x00, 0x50, GBC_MAX_HOP_LIMIT]);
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
    fn geo_area_function_of_annex_d() {
        let c = GeoArea { shape: AreaShape::Circle, lat_deg: 52.0, lon_deg: 10.0, a_m: 100.0, b_m: 100.0, angle_deg: 0.0 };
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
    }
}
