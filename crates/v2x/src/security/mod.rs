//! ETSI TS 103 097 security over IEEE 1609.2: signed GeoNetworking packets, explicit
//! certificates, a trust store, and the test PKI of a site.
//!
//! What is here, and why it is written by hand: the profile TS 103 097 uses is a small, fixed
//! subset of IEEE 1609.2 (Ieee1609Dot2Data → signedData with SHA-256 and ECDSA NIST P-256;
//! explicit certificates with a P-256 verification key), and its canonical OER (COER)
//! encoding is a byte layout. The `geonetworking` crate has 1609.2 types, but its decoder
//! panics on malformed input and reaches `todo!()` on paths an attacker chooses, so received
//! bytes never go there. This module parses strictly — every length checked, anything outside
//! the profile refused with a named reason — and computes signatures with the `p256` crate.
//! Brainpool and P-384 signatures, implicit certificates, encrypted data and CRLs are refused
//! as unsupported (counted, named).
//!
//! The signature (IEEE 1609.2-2016 §5.3.1.2.2) is ECDSA-P256 over
//! `SHA-256(tbsData) ‖ SHA-256(signer's certificate COER)`, with `SHA-256("")` in place of the
//! second hash for a self-signed root; `HashedId8` of a certificate is the last 8 bytes of
//! SHA-256 over its COER encoding (§6.3.34). Times are TAI since 2004-01-01 (Time32 in
//! seconds, Time64 in µs) — the same scale as [`TimestampIts`].

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use p256::ecdsa::signature::{Signer as _, Verifier as _};
use p256::ecdsa::{Signature, SigningKey, VerifyingKey};
use sha2::{Digest, Sha256};

use crate::TimestampIts;

/// ITS-AIDs (PSIDs) of the messages this product signs and accepts (TS 102 965).
pub const PSID_CAM: u64 = 36;
pub const PSID_DENM: u64 = 37;
pub const PSID_CPM: u64 = 639;

/// Why a secured packet was refused; one counter each.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum SecurityReject {
    /// Verification is on and the packet is not signed.
    Unsigned,
    /// Not a well-formed Ieee1609Dot2Data of the TS 103 097 profile.
    Malformed,
    /// A valid 1609.2 feature this station does not implement (brainpool, implicit certs...).
    Unsupported,
    /// Signed by a certificate digest that is neither in the trust store nor in the cache.
    UnknownSigner,
    /// The signer's issuer is not in the trust store, or a certificate's signature fails.
    ChainInvalid,
    /// Generation time outside the signer's validity period.
    Expired,
    /// Generation location outside the signer's region.
    OutsideRegion,
    /// The signer may not sign this ITS-AID, or the ITS-AID does not match the BTP port.
    NoPermission,
    /// The signature does not verify: the packet was altered or signed with another key.
    BadSignature,
}

impl SecurityReject {
    pub const ALL: [SecurityReject; 9] = [
        Self::Unsigned,
        Self::Malformed,
        Self::Unsupported,
        Self::UnknownSigner,
        Self::ChainInvalid,
        Self::Expired,
        Self::OutsideRegion,
        Self::NoPermission,
        Self::BadSignature,
    ];
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Unsigned => "unsigned",
            Self::Malformed => "malformed",
            Self::Unsupported => "unsupported",
            Self::UnknownSigner => "unknown_signer",
            Self::ChainInvalid => "chain_invalid",
            Self::Expired => "expired",
            Self::OutsideRegion => "outside_region",
            Self::NoPermission => "no_permission",
            Self::BadSignature => "bad_signature",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{}: {detail}", reason.as_str())]
pub struct SecurityError {
    pub reason: SecurityReject,
    pub detail: String,
}

fn err<T>(reason: SecurityReject, detail: impl Into<String>) -> Result<T, SecurityError> {
    Err(SecurityError { reason, detail: detail.into() })
}
fn malformed<T>(detail: impl Into<String>) -> Result<T, SecurityError> {
    err(SecurityReject::Malformed, detail)
}
fn unsupported<T>(detail: impl Into<String>) -> Result<T, SecurityError> {
    err(SecurityReject::Unsupported, detail)
}

mod certificate;
mod coer;
mod pki;
mod signed;
mod verify;

pub use certificate::*;
use coer::*;
pub use pki::*;
pub use signed::*;
pub use verify::*;

// ---------------------------------------------------------------------------------------------
// Configuration (`[security]`, the same section in both binaries)

/// `[security] mode`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Deserialize, serde::Serialize)]
pub enum SecurityMode {
    /// Send unsigned; take everything (signed packets are marked "unverified").
    #[default]
    #[serde(rename = "off")]
    Off,
    /// Send unsigned; take only what verifies against `trust_dir`.
    #[serde(rename = "verify")]
    Verify,
    /// Sign what we send with `certificate` + `key`; take only what verifies.
    #[serde(rename = "sign+verify")]
    SignVerify,
}

/// `[security]`: paths are resolved by the binary's config loader.
#[derive(Debug, Clone, Default, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SecurityConfig {
    #[serde(default)]
    pub mode: SecurityMode,
    /// The authorization ticket (COER, as `pki init` writes it).
    pub certificate: Option<String>,
    /// Its private key: the raw 32-byte P-256 scalar.
    pub key: Option<String>,
    /// A folder of root and authorization-authority certificates (`*.cert`).
    pub trust_dir: Option<String>,
}

impl SecurityConfig {
    /// Adds the keys missing for the mode to `out`.
    pub fn validate(&self, out: &mut crate::problems::Problems) {
        if self.mode != SecurityMode::Off && self.trust_dir.is_none() {
            out.push("security.trust_dir", "absent", "verification needs a folder of trusted root/AA certificates");
        }
        if self.mode == SecurityMode::SignVerify {
            if self.certificate.is_none() {
                out.push("security.certificate", "absent", "signing needs the station's authorization ticket");
            }
            if self.key.is_none() {
                out.push("security.key", "absent", "signing needs the ticket's private key");
            }
        }
    }

    /// The signing identity of `sign+verify`, loaded and checked against its key and chain.
    pub fn signer(&self, resolve: impl Fn(&str) -> PathBuf) -> Result<Option<SigningIdentity>, String> {
        if self.mode != SecurityMode::SignVerify {
            return Ok(None);
        }
        let (Some(c), Some(k)) = (&self.certificate, &self.key) else {
            return Err("security.certificate and security.key are required with sign+verify".into());
        };
        let id = SigningIdentity::load(&resolve(c), &resolve(k))?;
        if let Some(v) = self.verifier(&resolve)? {
            v.check_ticket(id.certificate())
                .map_err(|e| format!("security.certificate {c}: does not chain to security.trust_dir: {e}"))?;
        }
        Ok(Some(id))
    }

    /// The verifier of `verify` and `sign+verify`.
    pub fn verifier(&self, resolve: impl Fn(&str) -> PathBuf) -> Result<Option<Verifier>, String> {
        if self.mode == SecurityMode::Off {
            return Ok(None);
        }
        let dir = self.trust_dir.as_ref().ok_or("security.trust_dir is required to verify")?;
        Verifier::from_dir(&resolve(dir)).map(Some)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(super) fn pki() -> (tempfile_dir::Dir, Verifier) {
        let d = tempfile_dir::Dir::new();
        init_test_pki(&d.0, TimestampIts(700_000_000_000), 30, None).unwrap();
        let trust = d.0.join("trust");
        std::fs::create_dir_all(&trust).unwrap();
        for f in ["root.cert", "aa.cert"] {
            std::fs::copy(d.0.join(f), trust.join(f)).unwrap();
        }
        let v = Verifier::from_dir(&trust).unwrap();
        (d, v)
    }

    mod tempfile_dir {
        pub struct Dir(pub std::path::PathBuf);
        impl Dir {
            pub fn new() -> Self {
                static N: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
                let p = std::env::temp_dir().join(format!(
                    "v2x-pki-{}-{}",
                    std::process::id(),
                    N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
                ));
                std::fs::create_dir_all(&p).unwrap();
                Self(p)
            }
        }
        impl Drop for Dir {
            fn drop(&mut self) {
                let _ = std::fs::remove_dir_all(&self.0);
            }
        }
    }

    #[test]
    pub(super) fn the_test_pki_chains_and_signs() {
        let (d, v) = pki();
        assert_eq!(v.trusted_authorities(), 2, "root and AA");
        let mut pole = SigningIdentity::load(&d.0.join("pole.cert"), &d.0.join("pole.key")).unwrap();
        let now = TimestampIts(700_000_100_000);
        let mut first = Vec::new();
        pole.sign_into(&mut first, b"GN common + extended + BTP + CPM", PSID_CPM, now, None);
        let view = parse(&first).unwrap().unwrap();
        assert_eq!(view.payload, b"GN common + extended + BTP + CPM");
        v.verify(&view, PSID_CPM, None).unwrap();
        // Within the second: signed by digest, which the verifier now knows.
        let mut second = Vec::new();
        pole.sign_into(&mut second, b"next", PSID_CPM, TimestampIts(now.0 + 200), None);
        assert!(second.len() < first.len() - 50, "digest instead of the certificate");
        v.verify(&parse(&second).unwrap().unwrap(), PSID_CPM, None).unwrap();
        assert_eq!(v.newcomers(), 1, "the pole's ticket was learned once");
        // A newcomer heard: the next packet carries the certificate again, within the second.
        pole.request_full_certificate();
        let mut third = Vec::new();
        pole.sign_into(&mut third, b"GN common + extended + BTP + CPM", PSID_CPM, TimestampIts(now.0 + 300), None);
        assert_eq!(third.len(), first.len(), "full certificate on request");
        // The pole may not sign CAMs; a wrong port's PSID is refused.
        let mut cam = Vec::new();
        pole.sign_into(&mut cam, b"cam", PSID_CAM, TimestampIts(now.0 + 400), None);
        assert_eq!(
            v.verify(&parse(&cam).unwrap().unwrap(), PSID_CAM, None).unwrap_err().reason,
            SecurityReject::NoPermission
        );
        assert_eq!(
            v.verify(&parse(&second).unwrap().unwrap(), PSID_CAM, None).unwrap_err().reason,
            SecurityReject::NoPermission
        );
        // Every single-byte change of the signed packet is refused (or does not parse).
        for i in 0..first.len() {
            let mut t = first.clone();
            t[i] ^= 0x01;
            match parse(&t) {
                Ok(Ok(view)) => assert!(
                    Verifier::from_dir(&d.0.join("trust")).unwrap().verify(&view, PSID_CPM, None).is_err(),
                    "byte {i} flipped and accepted"
                ),
                Ok(Err(_)) => panic!("byte {i} turned it into unsecured data"),
                Err(_) => {}
            }
        }
        // After the validity: expired.
        let mut late = Vec::new();
        pole.sign_into(&mut late, b"late", PSID_CPM, TimestampIts(700_000_000_000 + 31 * 86_400_000), None);
        assert_eq!(
            v.verify(&parse(&late).unwrap().unwrap(), PSID_CPM, None).unwrap_err().reason,
            SecurityReject::Expired
        );
    }

    #[test]
    pub(super) fn a_foreign_pki_and_unknown_digests_are_refused() {
        let (d, v) = pki();
        let (other, _) = pki();
        let mut foreign = SigningIdentity::load(&other.0.join("robot.cert"), &other.0.join("robot.key")).unwrap();
        let mut b = Vec::new();
        foreign.sign_into(&mut b, b"x", PSID_CAM, TimestampIts(700_000_100_000), None);
        assert_eq!(
            v.verify(&parse(&b).unwrap().unwrap(), PSID_CAM, None).unwrap_err().reason,
            SecurityReject::ChainInvalid
        );
        let mut robot = SigningIdentity::load(&d.0.join("robot.cert"), &d.0.join("robot.key")).unwrap();
        let mut full = Vec::new();
        robot.sign_into(&mut full, b"x", PSID_CAM, TimestampIts(700_000_100_000), None);
        let mut digest = Vec::new();
        robot.sign_into(&mut digest, b"y", PSID_CAM, TimestampIts(700_000_100_100), None);
        let fresh = Verifier::from_dir(&d.0.join("trust")).unwrap();
        assert_eq!(
            fresh.verify(&parse(&digest).unwrap().unwrap(), PSID_CAM, None).unwrap_err().reason,
            SecurityReject::UnknownSigner
        );
        fresh.verify(&parse(&full).unwrap().unwrap(), PSID_CAM, None).unwrap();
        fresh.verify(&parse(&digest).unwrap().unwrap(), PSID_CAM, None).unwrap();
        // A key that is not the certificate's is refused when loading.
        assert!(SigningIdentity::load(&d.0.join("robot.cert"), &d.0.join("pole.key")).is_err());
    }

    #[test]
    pub(super) fn a_denm_always_carries_the_full_certificate() {
        // TS 103 097 V2.1.1 §7.1.2: the signer of a DENM is `certificate`, even right after a
        // CAM that carried it: a receiver that missed that CAM must still verify the warning.
        let (d, _) = pki();
        let mut robot = SigningIdentity::load(&d.0.join("robot.cert"), &d.0.join("robot.key")).unwrap();
        let now = TimestampIts(700_000_100_000);
        let mut cam = Vec::new();
        robot.sign_into(&mut cam, b"cam", PSID_CAM, now, None);
        let mut denm = Vec::new();
        robot.sign_into(&mut denm, b"denm", PSID_DENM, TimestampIts(now.0 + 10), Some((52.268, 10.52)));
        let view = parse(&denm).unwrap().unwrap();
        assert!(
            matches!(view.signer, SignerRef::Certificate(_)),
            "a DENM 10 ms after a full-certificate CAM is still signed by certificate"
        );
        let newcomer = Verifier::from_dir(&d.0.join("trust")).unwrap();
        newcomer.verify(&view, PSID_DENM, None).unwrap();
        // The DENM did not use up the CAM's once-a-second certificate: the next CAM within the
        // second is digest-signed, as before the DENM.
        let mut cam2 = Vec::new();
        robot.sign_into(&mut cam2, b"cam", PSID_CAM, TimestampIts(now.0 + 100), None);
        assert!(matches!(parse(&cam2).unwrap().unwrap().signer, SignerRef::Digest(_)));
    }

    #[test]
    pub(super) fn chain_lengths_follow_the_ca_roles() {
        let (d, v) = pki();
        let root = Certificate::load(&d.0.join("root.cert")).unwrap();
        let aa = Certificate::load(&d.0.join("aa.cert")).unwrap();
        assert_eq!((root.min_chain_length, aa.min_chain_length), (2, 1), "root over AAs: 2; the AA issues tickets: 1");
        // A ticket the root signs directly has one certificate below the root: refused.
        let root_key = SigningKey::from_slice(&[7u8; 32]).unwrap();
        let self_root = issue(
            &CertificateSpec {
                name: Some("root"),
                valid_from: TimestampIts(700_000_000_000),
                valid_for_hours: 720,
                region: None,
                app_permissions: &[],
                issue_permissions: Some(IssuePermissions::All),
                min_chain_length: 2,
                key: root_key.verifying_key(),
            },
            None,
            Some(&root_key),
        )
        .unwrap();
        let key = generate_key().unwrap();
        let ticket = issue(
            &CertificateSpec {
                name: None,
                valid_from: TimestampIts(700_000_000_000),
                valid_for_hours: 24,
                region: None,
                app_permissions: &[PSID_CAM],
                issue_permissions: None,
                min_chain_length: 1,
                key: key.verifying_key(),
            },
            Some((&self_root, &root_key)),
            None,
        )
        .unwrap();
        let direct = Verifier::from_certificates(vec![self_root]);
        assert_eq!(direct.check_ticket(&ticket).unwrap_err().reason, SecurityReject::ChainInvalid);
        // The test PKI's own chain (root 2 → AA 1 → ticket) verifies.
        let pole = Certificate::load(&d.0.join("pole.cert")).unwrap();
        v.check_ticket(&pole).unwrap();
    }

    #[test]
    pub(super) fn a_region_is_enforced() {
        let d = tempfile_dir::Dir::new();
        let region = CircularRegion { lat_deg: 52.267, lon_deg: 10.521, radius_m: 2000.0 };
        init_test_pki(&d.0, TimestampIts(700_000_000_000), 30, Some(region)).unwrap();
        let certs = ["root.cert", "aa.cert"].map(|f| Certificate::load(&d.0.join(f)).unwrap()).to_vec();
        let v = Verifier::from_certificates(certs);
        let mut robot = SigningIdentity::load(&d.0.join("robot.cert"), &d.0.join("robot.key")).unwrap();
        let mut b = Vec::new();
        robot.sign_into(&mut b, b"near", PSID_DENM, TimestampIts(700_000_100_000), Some((52.268, 10.52)));
        v.verify(&parse(&b).unwrap().unwrap(), PSID_DENM, None).unwrap();
        b.clear();
        robot.sign_into(&mut b, b"far", PSID_DENM, TimestampIts(700_000_100_100), Some((52.4, 10.52)));
        assert_eq!(
            v.verify(&parse(&b).unwrap().unwrap(), PSID_DENM, None).unwrap_err().reason,
            SecurityReject::OutsideRegion
        );
    }
}
