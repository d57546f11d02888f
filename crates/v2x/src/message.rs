//! One entry point for untrusted datagrams: take the framing off, find the message type,
//! decode it. [`decode_datagram`] never panics and says why it rejects a datagram in a
//! [`RejectKind`] that receivers count.

use serde::Serialize;

use crate::cam::{self, Cam};
use crate::cpm::{self, Cpm, CpmDialect};
use crate::denm::{self, Denm, DenmVersion};
use crate::framing::{self, FrameError, Framing, GnInfo, MessageKind};

/// A decoded facilities-layer message.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "type")]
pub enum V2xMessage {
    #[serde(rename = "CPM")]
    Cpm { dialect: CpmDialect, cpm: Cpm },
    #[serde(rename = "CAM")]
    Cam { cam: Cam },
    #[serde(rename = "DENM")]
    Denm { denm: Denm },
}

/// A datagram that decoded, with where it came from on the wire.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<'a> {
    pub framing: Framing,
    pub gn: Option<GnInfo>,
    /// The UPER message bytes as received (what a DENM repeater forwards unchanged).
    pub payload: &'a [u8],
    pub message: V2xMessage,
    /// A secured packet's signed data; [`verify_received`] decides what it is worth.
    pub signed: Option<crate::security::SignedView<'a>>,
    pub security: SecurityStatus,
}

/// What a received message's security amounts to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SecurityStatus {
    /// Not a secured packet.
    Unsecured,
    /// Signed, but this receiver verifies nothing (`[security] mode = "off"`).
    Unverified,
    /// Signed, and the signature, chain, validity, region and ITS-AID checked out.
    Verified,
}

impl V2xMessage {
    pub fn kind(&self) -> MessageKind {
        match self {
            Self::Cpm { .. } => MessageKind::Cpm,
            Self::Cam { .. } => MessageKind::Cam,
            Self::Denm { .. } => MessageKind::Denm,
        }
    }
}

/// Applies the receiver's security policy to a decoded message: without a verifier, secured
/// packets are marked unverified and taken; with one (`verify`), only packets that verify are
/// taken — unsigned ones and every failure are rejections with their reason.
pub fn verify_received(r: &mut Received<'_>, verifier: Option<&crate::security::Verifier>) -> Result<(), Rejected> {
    use crate::security::SecurityReject;
    let Some(v) = verifier else {
        r.security = if r.signed.is_some() { SecurityStatus::Unverified } else { SecurityStatus::Unsecured };
        return Ok(());
    };
    let refuse = |reason: SecurityReject, detail: String| Rejected {
        kind: RejectKind::Security,
        detail,
        security: Some(reason),
    };
    let Some(view) = &r.signed else {
        return Err(refuse(
            SecurityReject::Unsigned,
            format!("unsigned {:?} while verification is on", r.message.kind()),
        ));
    };
    let location = r.gn.as_ref().map(|g| (g.lat_deg, g.lon_deg));
    v.verify(view, r.message.kind().its_aid(), location).map_err(|e| refuse(e.reason, e.to_string()))?;
    r.security = SecurityStatus::Verified;
    Ok(())
}

/// Why a datagram was not accepted; one counter per kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum RejectKind {
    Empty,
    Truncated,
    WrongPort,
    Secured,
    UnknownFraming,
    BadHeader,
    UnknownMessage,
    Undecodable,
    Invalid,
    /// A decoder panicked on this input (a bug in generated code, caught by [`crate::guard`]).
    DecoderPanic,
    /// Refused by the security policy (reason in [`Rejected::security`]).
    Security,
}

impl RejectKind {
    pub const ALL: [RejectKind; 11] = [
        Self::Empty,
        Self::Truncated,
        Self::WrongPort,
        Self::Secured,
        Self::UnknownFraming,
        Self::BadHeader,
        Self::UnknownMessage,
        Self::Undecodable,
        Self::Invalid,
        Self::DecoderPanic,
        Self::Security,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Empty => "empty",
            Self::Truncated => "truncated",
            Self::WrongPort => "wrong_port",
            Self::Secured => "secured",
            Self::UnknownFraming => "unknown_framing",
            Self::BadHeader => "bad_header",
            Self::UnknownMessage => "unknown_message",
            Self::Undecodable => "undecodable",
            Self::Invalid => "invalid",
            Self::DecoderPanic => "decoder_panic",
            Self::Security => "security",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, thiserror::Error)]
#[error("{}: {detail}", kind.as_str())]
pub struct Rejected {
    pub kind: RejectKind,
    pub detail: String,
    /// Why the security policy refused it (kind `security`).
    pub security: Option<crate::security::SecurityReject>,
}

impl From<FrameError> for Rejected {
    fn from(e: FrameError) -> Self {
        let kind = match e {
            FrameError::Empty => RejectKind::Empty,
            FrameError::Truncated(_) => RejectKind::Truncated,
            FrameError::WrongPort(_) => RejectKind::WrongPort,
            FrameError::Secured(_) => RejectKind::Secured,
            FrameError::UnknownFraming(_) => RejectKind::UnknownFraming,
            FrameError::BadHeader(_) => RejectKind::BadHeader,
        };
        Rejected { kind, detail: e.to_string(), security: None }
    }
}

fn rejected(kind: RejectKind, e: impl std::fmt::Display) -> Rejected {
    Rejected { kind, detail: e.to_string(), security: None }
}

/// Decodes a datagram in any of the three framings. Never panics: the UPER decoders run under
/// [`crate::guard::quietly`], so a bug in generated code on some odd input becomes a counted
/// `decoder_panic` rejection, without a backtrace in the log.
pub fn decode_datagram(datagram: &[u8]) -> Result<Received<'_>, Rejected> {
    let u = framing::unframe(datagram)?;
    let kind = u.kind.or_else(|| framing::kind_from_pdu_header(u.message)).ok_or_else(|| {
        rejected(RejectKind::UnknownMessage, "neither BTP port nor ITS PDU header names CAM, DENM or CPM")
    })?;
    let header_kind = framing::kind_from_pdu_header(u.message);
    if header_kind != Some(kind) {
        return Err(rejected(
            RejectKind::UnknownMessage,
            format!("BTP port says {kind:?} but the ITS PDU header says {header_kind:?}"),
        ));
    }
    let payload = u.message;
    let message = crate::guard::quietly(|| decode_message(kind, payload))
        .map_err(|_| rejected(RejectKind::DecoderPanic, format!("{kind:?} decoder panicked")))??;
    let security = if u.secured.is_some() { SecurityStatus::Unverified } else { SecurityStatus::Unsecured };
    Ok(Received { framing: u.framing, gn: u.gn, payload, message, signed: u.secured, security })
}

/// Decodes a bare UPER message of a known kind.
pub fn decode_message(kind: MessageKind, bytes: &[u8]) -> Result<V2xMessage, Rejected> {
    let classify = |e: crate::V2xError| match e {
        crate::V2xError::Invalid(_) => rejected(RejectKind::Invalid, e),
        _ => rejected(RejectKind::Undecodable, e),
    };
    match kind {
        MessageKind::Cpm => {
            cpm::decode_cpm_tolerant(bytes).map(|(cpm, dialect)| V2xMessage::Cpm { dialect, cpm }).map_err(classify)
        }
        MessageKind::Cam => cam::decode_cam(bytes).map(|cam| V2xMessage::Cam { cam }).map_err(classify),
        MessageKind::Denm => {
            let version = match bytes.first() {
                Some(1) => DenmVersion::V1,
                Some(2) => DenmVersion::V2,
                other => {
                    return Err(rejected(
                        RejectKind::Undecodable,
                        format!("DENM protocolVersion {other:?} is neither 1 nor 2"),
                    ))
                }
            };
            denm::decode_denm(bytes, version).map(|denm| V2xMessage::Denm { denm }).map_err(classify)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::framing::{frame_into, GnSource};
    use crate::{GeoPosition, TimestampIts};
    use proptest::prelude::*;

    fn framed_samples() -> Vec<Vec<u8>> {
        let cam = cam::encode_cam(&Cam {
            station_id: 5,
            station_type: 5,
            generation_delta_time: 1,
            position: GeoPosition::new(1.0, 2.0),
            heading_deg: Some(10.0),
            heading_confidence_deg: Some(1.0),
            speed_mps: Some(3.0),
            speed_confidence_mps: None,
            length_m: None,
            width_m: None,
            path_history: None,
        })
        .unwrap();
        let src = GnSource::new(5, 5, GeoPosition::new(1.0, 2.0));
        let mut out = Vec::new();
        for framing in [Framing::Uper, Framing::BtpB, Framing::Gn] {
            let mut b = Vec::new();
            frame_into(&mut b, framing, MessageKind::Cam, &cam, &src, TimestampIts(99)).unwrap();
            out.push(b);
        }
        out
    }

    #[test]
    fn recognises_each_framing() {
        for (b, f) in framed_samples().iter().zip([Framing::Uper, Framing::BtpB, Framing::Gn]) {
            let r = decode_datagram(b).unwrap();
            assert_eq!(r.framing, f);
            assert!(matches!(r.message, V2xMessage::Cam { .. }));
        }
    }

    #[test]
    fn rejections_are_classified() {
        assert_eq!(decode_datagram(&[]).unwrap_err().kind, RejectKind::Empty);
        assert_eq!(decode_datagram(&[0x07, 0xd3, 0, 0, 1, 2]).unwrap_err().kind, RejectKind::WrongPort);
        assert_eq!(decode_datagram(&[0xff]).unwrap_err().kind, RejectKind::UnknownFraming);
        assert_eq!(decode_datagram(&[0x02, 0x02]).unwrap_err().kind, RejectKind::Undecodable);
        assert_eq!(decode_datagram(&[0x02, 0x33, 1, 2]).unwrap_err().kind, RejectKind::UnknownMessage);
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 3000, .. ProptestConfig::default() })]
        #[test]
        fn random_bytes_never_panic(bytes in proptest::collection::vec(any::<u8>(), 0..300)) {
            let _ = decode_datagram(&bytes);
        }

        #[test]
        fn mutated_messages_never_panic(which in 0usize..3, flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..6), cut in any::<usize>()) {
            let mut b = framed_samples()[which].clone();
            for (i, x) in flips { let n = b.len(); b[i % n] ^= x; }
            let n = b.len();
            b.truncate(cut % (n + 1));
            let _ = decode_datagram(&b);
        }
    }
}
