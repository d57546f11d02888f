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

/// Frames `message` of `kind` into `out` (cleared first), reusing its allocation.
pub fn frame_into(
    out: &mut Vec<u8>,
    framing: Framing,
    kind: MessageKind,
    message: &[u8],
    source: &GnSource,
    now: TimestampIts,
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
            let packet = gn::Packet::Unsecured {
                // Lifetime 0x50: multiplier 20 × base 50 ms = 1 s; single hop.
                basic: gnh::BasicHeader::try_new(1, gnh::NextAfterBasic::CommonHeader, gnh::Lifetime(0x50), 1)
                    .map_err(|e| V2xError::Header(format!("GN basic header: {e:?}")))?,
                common: gnh::CommonHeader::new(
                    gnh::NextAfterCommon::BTPB,
                    gnh::HeaderType::TopologicallyScopedBroadcast(gnh::BroadcastType::SingleHop),
                    gnh::TrafficClass::try_new(false, false, 2)
                        .map_err(|e| V2xError::Header(format!("GN traffic class: {e:?}")))?,
                    [false; 8],
                    payload_len,
                    1,
                ),
                extended: Some(gnh::ExtendedHeader::SHB(gnh::SingleHopBroadcast {
                    source_position_vector: lpv,
                    media_dependent_data: [0; 4],
                })),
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
    let header_type = datagram[5] >> 4;
    if header_type != 5 {
        return Err(FrameError::BadHeader(format!("header type {header_type} is not a topologically-scoped broadcast (5)")));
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
    let lpv = match &extended {
        Some(gnh::ExtendedHeader::SHB(s)) => Some(&s.source_position_vector),
        Some(gnh::ExtendedHeader::TSB(t)) => Some(&t.source_position_vector),
        _ => None,
    };
    let gn = lpv.map(|p| GnInfo {
        source_address: p.gn_address.address,
        lat_deg: p.latitude as f64 * 1e-7,
        lon_deg: p.longitude as f64 * 1e-7,
        remaining_hop_limit: basic.remaining_hop_limit,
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
