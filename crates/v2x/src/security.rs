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

// ---------------------------------------------------------------------------------------------
// COER primitives (ITU-T X.696)

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(b: &'a [u8]) -> Self {
        Self { b, at: 0 }
    }
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], SecurityError> {
        match self.b.get(self.at..self.at.saturating_add(n)) {
            Some(s) if self.at.checked_add(n).is_some() => {
                self.at += n;
                Ok(s)
            }
            _ => malformed(format!("{what}: needs {n} bytes at offset {}, {} left", self.at, self.b.len().saturating_sub(self.at))),
        }
    }
    fn u8(&mut self, what: &str) -> Result<u8, SecurityError> {
        Ok(self.take(1, what)?[0])
    }
    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], SecurityError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }
    fn u16(&mut self, what: &str) -> Result<u16, SecurityError> {
        Ok(u16::from_be_bytes(self.array(what)?))
    }
    fn u32(&mut self, what: &str) -> Result<u32, SecurityError> {
        Ok(u32::from_be_bytes(self.array(what)?))
    }
    fn u64(&mut self, what: &str) -> Result<u64, SecurityError> {
        Ok(u64::from_be_bytes(self.array(what)?))
    }
    /// Length determinant (§8.6): short form < 128, long form 0x80|n then n bytes.
    fn length(&mut self, what: &str) -> Result<usize, SecurityError> {
        let first = self.u8(what)?;
        if first < 0x80 {
            return Ok(first as usize);
        }
        let n = (first & 0x7f) as usize;
        if n == 0 || n > 4 {
            return malformed(format!("{what}: length of {n} length bytes"));
        }
        let mut v = 0usize;
        for &b in self.take(n, what)? {
            v = (v << 8) | b as usize;
        }
        if v < 0x80 {
            return malformed(format!("{what}: long-form length {v} (COER uses the short form below 128)"));
        }
        Ok(v)
    }
    fn octets(&mut self, what: &str) -> Result<&'a [u8], SecurityError> {
        let n = self.length(what)?;
        self.take(n, what)
    }
    /// A non-negative INTEGER without upper bound (Psid, SEQUENCE OF quantity): length + bytes.
    fn uint(&mut self, what: &str) -> Result<u64, SecurityError> {
        let bytes = self.octets(what)?;
        if bytes.is_empty() || bytes.len() > 8 {
            return malformed(format!("{what}: integer of {} bytes", bytes.len()));
        }
        Ok(bytes.iter().fold(0u64, |v, &b| (v << 8) | b as u64))
    }
    /// A CHOICE tag (§8.7): context-specific class, number < 63; returns the number.
    fn choice(&mut self, what: &str) -> Result<u8, SecurityError> {
        let t = self.u8(what)?;
        if t & 0xc0 != 0x80 || t & 0x3f == 0x3f {
            return malformed(format!("{what}: tag 0x{t:02x} is not a context-specific choice"));
        }
        Ok(t & 0x3f)
    }
    fn done(&self, what: &str) -> Result<(), SecurityError> {
        if self.at != self.b.len() {
            return malformed(format!("{what}: {} trailing bytes", self.b.len() - self.at));
        }
        Ok(())
    }
}

fn put_length(out: &mut Vec<u8>, n: usize) {
    if n < 0x80 {
        out.push(n as u8);
    } else {
        let bytes = (n as u32).to_be_bytes();
        let skip = bytes.iter().take_while(|&&b| b == 0).count();
        out.push(0x80 | (4 - skip) as u8);
        out.extend_from_slice(&bytes[skip..]);
    }
}
fn put_uint(out: &mut Vec<u8>, v: u64) {
    let bytes = v.to_be_bytes();
    let skip = bytes.iter().take_while(|&&b| b == 0).count().min(7);
    put_length(out, 8 - skip);
    out.extend_from_slice(&bytes[skip..]);
}
fn put_octets(out: &mut Vec<u8>, b: &[u8]) {
    put_length(out, b.len());
    out.extend_from_slice(b);
}

/// IEEE 1609.2 §6.3.34 HashedId8 of a COER certificate.
fn hashed_id8(certificate: &[u8]) -> [u8; 8] {
    let h = sha256(&[certificate]);
    let mut d = [0u8; 8];
    d.copy_from_slice(&h[24..]);
    d
}

fn sha256(parts: &[&[u8]]) -> [u8; 32] {
    let mut h = Sha256::new();
    for p in parts {
        h.update(p);
    }
    h.finalize().into()
}

/// The 1609.2 signing input: SHA-256(tbs) ‖ SHA-256(signer certificate, or "" when self-signed).
fn signing_input(tbs: &[u8], signer_cert: Option<&[u8]>) -> [u8; 64] {
    let mut m = [0u8; 64];
    m[..32].copy_from_slice(&sha256(&[tbs]));
    m[32..].copy_from_slice(&sha256(&[signer_cert.unwrap_or(&[])]));
    m
}

// ---------------------------------------------------------------------------------------------
// Certificates

/// A circular region (1609.2 CircularRegion): centre in 1/10 µdeg, radius in metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CircularRegion {
    pub lat_deg: f64,
    pub lon_deg: f64,
    pub radius_m: f64,
}

/// What a CA may issue: any ITS-AID, or the ones listed.
#[derive(Debug, Clone, PartialEq)]
pub enum IssuePermissions {
    All,
    Psids(Vec<u64>),
}

/// An explicit certificate of the TS 103 097 profile, with its COER bytes.
#[derive(Debug, Clone)]
pub struct Certificate {
    pub bytes: Vec<u8>,
    tbs: std::ops::Range<usize>,
    /// `None` for a self-signed (root) certificate, else the issuer's HashedId8.
    pub issuer: Option<[u8; 8]>,
    pub name: Option<String>,
    /// TAI seconds since 2004 (Time32) and the validity's length.
    pub valid_from_s: u64,
    pub valid_for_s: u64,
    pub region: Option<CircularRegion>,
    pub app_permissions: Vec<u64>,
    pub issue_permissions: Option<IssuePermissions>,
    pub key: VerifyingKey,
    signature: Option<Signature>,
}

impl Certificate {
    /// HashedId8: the last 8 bytes of SHA-256 over the certificate's COER encoding.
    pub fn digest(&self) -> [u8; 8] {
        hashed_id8(&self.bytes)
    }

    fn valid_at(&self, its: TimestampIts) -> bool {
        let s = its.0 / 1000;
        s >= self.valid_from_s && s < self.valid_from_s.saturating_add(self.valid_for_s)
    }

    /// Parses one certificate from `r`, keeping its bytes.
    fn read(r: &mut Reader<'_>) -> Result<Self, SecurityError> {
        let start = r.at;
        let preamble = r.u8("Certificate preamble")?;
        if preamble & 0x7f != 0 {
            return malformed("Certificate: preamble padding bits set");
        }
        let has_signature = preamble & 0x80 != 0;
        if r.u8("Certificate.version")? != 3 {
            return unsupported("Certificate.version is not 3");
        }
        if r.u8("Certificate.type")? != 0 {
            return unsupported("implicit certificates");
        }
        let issuer = match r.choice("Certificate.issuer")? {
            0 => Some(r.array::<8>("issuer sha256AndDigest")?),
            1 => {
                if r.u8("issuer self hashAlgorithm")? != 0 {
                    return unsupported("self-signed with a hash other than SHA-256");
                }
                None
            }
            t => return unsupported(format!("issuer choice {t} (SHA-384 digests)")),
        };
        let tbs_start = r.at;
        let p = r.u8("ToBeSignedCertificate preamble")?;
        if p & 0x80 != 0 {
            return unsupported("ToBeSignedCertificate extensions");
        }
        // Optional bits after the extension bit: region, assuranceLevel, appPermissions,
        // certIssuePermissions, certRequestPermissions, canRequestRollover, encryptionKey.
        let opt = |i: u8| p & (0x40 >> i) != 0;
        let name = match r.choice("toBeSigned.id")? {
            1 => Some(String::from_utf8_lossy(r.octets("id name")?).into_owned()),
            3 => None,
            t => return unsupported(format!("certificate id choice {t}")),
        };
        r.take(3, "cracaId")?;
        r.take(2, "crlSeries")?;
        let valid_from_s = r.u32("validityPeriod.start")? as u64;
        let unit_s: u64 = match r.choice("validityPeriod.duration")? {
            2 => 1,
            3 => 60,
            4 => 3600,
            5 => 60 * 3600,
            6 => 31_556_952,
            t => return unsupported(format!("duration choice {t} (sub-second)")),
        };
        let valid_for_s = r.u16("duration")? as u64 * unit_s;
        let region = if opt(0) {
            match r.choice("region")? {
                0 => {
                    let lat = r.u32("region latitude")? as i32;
                    let lon = r.u32("region longitude")? as i32;
                    let radius = r.u16("region radius")?;
                    Some(CircularRegion { lat_deg: lat as f64 * 1e-7, lon_deg: lon as f64 * 1e-7, radius_m: radius as f64 })
                }
                t => return unsupported(format!("region choice {t} (only circular regions)")),
            }
        } else {
            None
        };
        if opt(1) {
            r.u8("assuranceLevel")?;
        }
        let mut app_permissions = Vec::new();
        if opt(2) {
            let n = r.uint("appPermissions quantity")?;
            for i in 0..n.min(64) {
                let pp = r.u8("PsidSsp preamble")?;
                app_permissions.push(r.uint("PsidSsp.psid")?);
                if pp & 0x80 != 0 {
                    match r.choice("ssp")? {
                        0 | 1 => {
                            r.octets("ssp")?;
                        }
                        t => return unsupported(format!("appPermissions[{i}] ssp choice {t}")),
                    }
                }
            }
            if n > 64 {
                return malformed(format!("appPermissions: {n} entries"));
            }
        }
        let issue_permissions = if opt(3) {
            let n = r.uint("certIssuePermissions quantity")?;
            if n != 1 {
                return unsupported(format!("certIssuePermissions with {n} groups"));
            }
            let gp = r.u8("PsidGroupPermissions preamble")?;
            let perms = match r.choice("subjectPermissions")? {
                1 => IssuePermissions::All,
                0 => {
                    let k = r.uint("explicit quantity")?;
                    let mut v = Vec::new();
                    for _ in 0..k.min(64) {
                        if r.u8("PsidSspRange preamble")? & 0x80 != 0 {
                            return unsupported("SSP ranges in issue permissions");
                        }
                        v.push(r.uint("PsidSspRange.psid")?);
                    }
                    IssuePermissions::Psids(v)
                }
                t => return unsupported(format!("subjectPermissions choice {t}")),
            };
            if gp & 0x80 != 0 {
                r.uint("minChainLength")?;
            }
            if gp & 0x40 != 0 {
                r.uint("chainLengthRange")?;
            }
            if gp & 0x20 != 0 {
                r.take(1, "eeType")?; // BIT STRING (SIZE (8)): fixed, no length
            }
            Some(perms)
        } else {
            None
        };
        if opt(4) || opt(6) {
            return unsupported("certRequestPermissions / encryptionKey");
        }
        // canRequestRollover is NULL: no content.
        let key = match r.choice("verifyKeyIndicator")? {
            0 => match r.choice("PublicVerificationKey")? {
                0 => {
                    let tag = r.choice("EccP256CurvePoint")?;
                    let mut sec1 = [0u8; 33];
                    sec1[0] = match tag {
                        2 => 0x02,
                        3 => 0x03,
                        t => return unsupported(format!("verification key point form {t} (only compressed)")),
                    };
                    sec1[1..].copy_from_slice(r.take(32, "key x")?);
                    VerifyingKey::from_sec1_bytes(&sec1).map_err(|_| SecurityError { reason: SecurityReject::Malformed, detail: "verification key is not a P-256 point".into() })?
                }
                t => return unsupported(format!("verification key algorithm {t} (only NIST P-256)")),
            },
            _ => return unsupported("implicit certificate reconstruction value"),
        };
        let tbs_end = r.at;
        let signature = if has_signature { Some(read_signature(r)?) } else { None };
        Ok(Self {
            bytes: r.b[start..r.at].to_vec(),
            tbs: tbs_start - start..tbs_end - start,
            issuer,
            name,
            valid_from_s,
            valid_for_s,
            region,
            app_permissions,
            issue_permissions,
            key,
            signature,
        })
    }

    /// Parses a whole file's worth of COER certificate.
    pub fn from_coer(bytes: &[u8]) -> Result<Self, SecurityError> {
        let mut r = Reader::new(bytes);
        let c = Self::read(&mut r)?;
        r.done("Certificate")?;
        Ok(c)
    }

    pub fn load(path: &Path) -> Result<Self, String> {
        let b = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
        Self::from_coer(&b).map_err(|e| format!("{}: not a TS 103 097 certificate: {e}", path.display()))
    }

    fn tbs(&self) -> &[u8] {
        &self.bytes[self.tbs.clone()]
    }

    /// Checks this certificate's signature by `issuer` (None: self-signed).
    fn signed_by(&self, issuer: Option<&Certificate>) -> bool {
        let Some(sig) = &self.signature else { return false };
        let key = issuer.map_or(&self.key, |i| &i.key);
        key.verify(&signing_input(self.tbs(), issuer.map(|i| &i.bytes[..])), sig).is_ok()
    }
}

fn read_signature(r: &mut Reader<'_>) -> Result<Signature, SecurityError> {
    match r.choice("Signature")? {
        0 => {}
        t => return unsupported(format!("signature algorithm choice {t} (only ECDSA NIST P-256)")),
    }
    let rx = match r.choice("rSig")? {
        0 | 2 | 3 => r.array::<32>("rSig x")?,
        t => return unsupported(format!("rSig point form {t}")),
    };
    let s = r.array::<32>("sSig")?;
    Signature::from_scalars(rx, s).map_err(|_| SecurityError { reason: SecurityReject::BadSignature, detail: "r or s is not a valid scalar".into() })
}

fn write_signature(out: &mut Vec<u8>, sig: &Signature) {
    let (r, s) = sig.split_bytes();
    out.push(0x80); // ecdsaNistP256Signature
    out.push(0x80); // rSig x-only
    out.extend_from_slice(&r);
    out.extend_from_slice(&s);
}

/// What a certificate to be issued says.
pub struct CertificateSpec<'a> {
    pub name: Option<&'a str>,
    pub valid_from: TimestampIts,
    pub valid_for_hours: u16,
    pub region: Option<CircularRegion>,
    pub app_permissions: &'a [u64],
    pub issue_permissions: Option<IssuePermissions>,
    pub key: &'a VerifyingKey,
}

/// Issues a certificate signed by `issuer` (its certificate and key), or self-signed.
pub fn issue(spec: &CertificateSpec<'_>, issuer: Option<(&Certificate, &SigningKey)>, self_key: Option<&SigningKey>) -> Result<Certificate, String> {
    let mut tbs = Vec::with_capacity(128);
    let mut p = 0u8;
    if spec.region.is_some() {
        p |= 0x40;
    }
    if !spec.app_permissions.is_empty() {
        p |= 0x10;
    }
    if spec.issue_permissions.is_some() {
        p |= 0x08;
    }
    tbs.push(p);
    match spec.name {
        Some(n) => {
            tbs.push(0x81);
            put_octets(&mut tbs, n.as_bytes());
        }
        None => tbs.push(0x83),
    }
    tbs.extend_from_slice(&[0, 0, 0]); // cracaId
    tbs.extend_from_slice(&[0, 0]); // crlSeries
    tbs.extend_from_slice(&((spec.valid_from.0 / 1000) as u32).to_be_bytes());
    tbs.push(0x84); // hours
    tbs.extend_from_slice(&spec.valid_for_hours.to_be_bytes());
    if let Some(r) = spec.region {
        tbs.push(0x80);
        tbs.extend_from_slice(&crate::units::latitude_to_etsi(r.lat_deg).to_be_bytes());
        tbs.extend_from_slice(&crate::units::longitude_to_etsi(r.lon_deg).to_be_bytes());
        tbs.extend_from_slice(&(r.radius_m.round().clamp(0.0, 65_535.0) as u16).to_be_bytes());
    }
    if !spec.app_permissions.is_empty() {
        put_uint(&mut tbs, spec.app_permissions.len() as u64);
        for &psid in spec.app_permissions {
            tbs.push(0x00); // no SSP
            put_uint(&mut tbs, psid);
        }
    }
    if let Some(perms) = &spec.issue_permissions {
        put_uint(&mut tbs, 1);
        tbs.push(0x80); // minChainLength present
        match perms {
            IssuePermissions::All => tbs.push(0x81),
            IssuePermissions::Psids(v) => {
                tbs.push(0x80);
                put_uint(&mut tbs, v.len() as u64);
                for &psid in v {
                    tbs.push(0x00);
                    put_uint(&mut tbs, psid);
                }
            }
        }
        put_uint(&mut tbs, 2); // minChainLength: a root issues AAs that issue tickets
    }
    let point = spec.key.to_encoded_point(true);
    tbs.push(0x80); // verificationKey
    tbs.push(0x80); // ecdsaNistP256
    tbs.push(if point.as_bytes()[0] == 0x02 { 0x82 } else { 0x83 });
    tbs.extend_from_slice(&point.as_bytes()[1..]);

    let mut out = Vec::with_capacity(tbs.len() + 90);
    out.push(0x80); // signature present
    out.push(3);
    out.push(0); // explicit
    let (signer_key, signer_cert) = match issuer {
        Some((cert, key)) => {
            out.push(0x80);
            out.extend_from_slice(&cert.digest());
            (key, Some(&cert.bytes[..]))
        }
        None => {
            out.extend_from_slice(&[0x81, 0x00]);
            (self_key.ok_or("a self-signed certificate needs its own key")?, None)
        }
    };
    out.extend_from_slice(&tbs);
    let sig: Signature = signer_key.sign(&signing_input(&tbs, signer_cert));
    write_signature(&mut out, &sig);
    Certificate::from_coer(&out).map_err(|e| format!("issued certificate does not parse back: {e}"))
}

// ---------------------------------------------------------------------------------------------
// Keys

/// Reads a private key file: the 32-byte big-endian P-256 scalar, raw (what `pki init` writes;
/// Python: `ec.derive_private_key(int.from_bytes(k, "big"), ec.SECP256R1())`).
pub fn load_key(path: &Path) -> Result<SigningKey, String> {
    let b = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    if b.len() != 32 {
        return Err(format!("{}: {} bytes; a P-256 private key file is the raw 32-byte scalar", path.display(), b.len()));
    }
    SigningKey::from_slice(&b).map_err(|_| format!("{}: not a valid P-256 scalar", path.display()))
}

/// A fresh key from the OS's random source.
pub fn generate_key() -> Result<SigningKey, String> {
    use std::io::Read;
    let mut f = std::fs::File::open("/dev/urandom").map_err(|e| format!("/dev/urandom: {e}"))?;
    loop {
        let mut b = [0u8; 32];
        f.read_exact(&mut b).map_err(|e| format!("/dev/urandom: {e}"))?;
        if let Ok(k) = SigningKey::from_slice(&b) {
            return Ok(k);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Signed data

/// The parts of a received signed packet, borrowed from it.
#[derive(Debug, Clone, PartialEq)]
pub struct SignedView<'a> {
    /// What was signed: for GN, the common header, extended header and payload.
    pub payload: &'a [u8],
    pub psid: u64,
    pub generation_time: Option<TimestampIts>,
    pub generation_location: Option<(f64, f64)>,
    tbs: &'a [u8],
    signer: SignerRef<'a>,
    signature: Signature,
}

#[derive(Debug, Clone, PartialEq)]
enum SignerRef<'a> {
    Digest([u8; 8]),
    Certificate(&'a [u8]),
}

/// Parses an Ieee1609Dot2Data. Unsecured data gives `Ok(Err(payload))`.
pub fn parse(data: &[u8]) -> Result<Result<SignedView<'_>, &[u8]>, SecurityError> {
    let mut r = Reader::new(data);
    if r.u8("protocolVersion")? != 3 {
        return unsupported("Ieee1609Dot2Data.protocolVersion is not 3");
    }
    match r.choice("content")? {
        0 => {
            let p = r.octets("unsecuredData")?;
            r.done("Ieee1609Dot2Data")?;
            return Ok(Err(p));
        }
        1 => {}
        t => return unsupported(format!("content choice {t} (encrypted data, certificate requests)")),
    }
    if r.u8("hashId")? != 0 {
        return unsupported("hash algorithm other than SHA-256");
    }
    let tbs_start = r.at;
    let pp = r.u8("SignedDataPayload preamble")?;
    if pp != 0x40 {
        return unsupported(format!("SignedDataPayload preamble 0x{pp:02x} (only embedded data)"));
    }
    if r.u8("inner protocolVersion")? != 3 || r.choice("inner content")? != 0 {
        return unsupported("signed payload that is not unsecured data");
    }
    let payload = r.octets("inner unsecuredData")?;
    let hp = r.u8("HeaderInfo preamble")?;
    if hp & 0x80 != 0 {
        return unsupported("HeaderInfo extensions");
    }
    if hp & 0x07 != 0 {
        return unsupported("HeaderInfo missingCrlIdentifier / encryptionKey");
    }
    let psid = r.uint("headerInfo.psid")?;
    let generation_time = if hp & 0x40 != 0 { Some(TimestampIts(r.u64("generationTime")? / 1000)) } else { None };
    if hp & 0x20 != 0 {
        r.u64("expiryTime")?;
    }
    let generation_location = if hp & 0x10 != 0 {
        let lat = r.u32("generationLocation.latitude")? as i32;
        let lon = r.u32("generationLocation.longitude")? as i32;
        r.u16("generationLocation.elevation")?;
        Some((lat as f64 * 1e-7, lon as f64 * 1e-7))
    } else {
        None
    };
    if hp & 0x08 != 0 {
        r.take(3, "p2pcdLearningRequest")?;
    }
    let tbs = &data[tbs_start..r.at];
    let signer = match r.choice("signer")? {
        0 => SignerRef::Digest(r.array("signer digest")?),
        1 => {
            if r.uint("signer certificate quantity")? != 1 {
                return unsupported("a signer chain of more than one certificate");
            }
            let start = r.at;
            Certificate::read(&mut r)?;
            SignerRef::Certificate(&data[start..r.at])
        }
        t => return unsupported(format!("signer choice {t} (self-signed data)")),
    };
    let signature = read_signature(&mut r)?;
    r.done("Ieee1609Dot2Data")?;
    Ok(Ok(SignedView { payload, psid, generation_time, generation_location, tbs, signer, signature }))
}

/// Signs GN packets for one station: its authorization ticket and key.
pub struct SigningIdentity {
    certificate: Certificate,
    key: SigningKey,
    digest: [u8; 8],
    /// When the full certificate last went out (TS 103 097 §7.1.1: once a second for CAMs).
    last_full_ms: Option<u64>,
    buf: Vec<u8>,
}

impl SigningIdentity {
    pub fn new(certificate: Certificate, key: SigningKey) -> Result<Self, String> {
        if certificate.key != *key.verifying_key() {
            return Err("the key does not belong to the certificate".into());
        }
        Ok(Self { digest: certificate.digest(), certificate, key, last_full_ms: None, buf: Vec::with_capacity(512) })
    }

    pub fn load(certificate: &Path, key: &Path) -> Result<Self, String> {
        Self::new(Certificate::load(certificate)?, load_key(key)?).map_err(|e| format!("{} / {}: {e}", certificate.display(), key.display()))
    }

    pub fn certificate(&self) -> &Certificate {
        &self.certificate
    }

    /// The next packet carries the full certificate (a newcomer was heard).
    pub fn request_full_certificate(&mut self) {
        self.last_full_ms = None;
    }

    /// Wraps `payload` (GN common + extended header + payload) as signed data into `out`
    /// (appended). The signer is the full certificate at most once a second, else its digest.
    pub fn sign_into(&mut self, out: &mut Vec<u8>, payload: &[u8], psid: u64, now: TimestampIts, location: Option<(f64, f64)>) {
        let full = self.last_full_ms.is_none_or(|t| now.0 >= t + 1000 || now.0 < t);
        if full {
            self.last_full_ms = Some(now.0);
        }
        let tbs = &mut self.buf;
        tbs.clear();
        tbs.push(0x40); // SignedDataPayload: data present
        tbs.push(3);
        tbs.push(0x80); // unsecuredData
        put_octets(tbs, payload);
        tbs.push(if location.is_some() { 0x50 } else { 0x40 }); // generationTime (+ location)
        put_uint(tbs, psid);
        tbs.extend_from_slice(&(now.0 * 1000).to_be_bytes());
        if let Some((lat, lon)) = location {
            tbs.extend_from_slice(&crate::units::latitude_to_etsi(lat).to_be_bytes());
            tbs.extend_from_slice(&crate::units::longitude_to_etsi(lon).to_be_bytes());
            tbs.extend_from_slice(&0xf000u16.to_be_bytes()); // elevation unknown
        }
        let sig: Signature = self.key.sign(&signing_input(tbs, Some(&self.certificate.bytes)));
        out.extend_from_slice(&[3, 0x81, 0x00]);
        out.extend_from_slice(tbs);
        if full {
            out.push(0x81);
            put_uint(out, 1);
            out.extend_from_slice(&self.certificate.bytes);
        } else {
            out.push(0x80);
            out.extend_from_slice(&self.digest);
        }
        write_signature(out, &sig);
    }
}

/// Verifies signed packets against a trust store of roots and authorization authorities.
pub struct Verifier {
    /// Trusted CA certificates by digest (roots self-verified, AAs verified against a root).
    cas: HashMap<[u8; 8], Certificate>,
    /// Authorization tickets seen in full and verified, by digest (bounded).
    tickets: Mutex<HashMap<[u8; 8], std::sync::Arc<Certificate>>>,
    /// Stations heard for the first time: a ticket learned, or a digest not known yet. A sender
    /// answers with its own full certificate in its next packet, so that the newcomer need not
    /// wait up to a second to verify us.
    newcomers: std::sync::atomic::AtomicU64,
}

/// At most this many authorization tickets are remembered for digest-signed packets.
const TICKET_CACHE: usize = 4096;

impl Verifier {
    /// Loads every `*.cert` of `dir`: self-signed roots first, then the CAs they issued.
    pub fn from_dir(dir: &Path) -> Result<Self, String> {
        let mut paths: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(|e| format!("trust_dir {}: {e}", dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "cert"))
            .collect();
        paths.sort();
        let mut certs = Vec::new();
        for p in &paths {
            certs.push((p.clone(), Certificate::load(p)?));
        }
        let v = Self::from_certificates(certs.iter().map(|(_, c)| c.clone()).collect());
        if v.cas.is_empty() {
            return Err(format!("trust_dir {}: no root or authority certificate (*.cert with issue permissions) verifies", dir.display()));
        }
        Ok(v)
    }

    /// Keeps the CA certificates that chain to a self-signed root among `certs`.
    pub fn from_certificates(certs: Vec<Certificate>) -> Self {
        let mut cas: HashMap<[u8; 8], Certificate> = HashMap::new();
        for c in certs.iter().filter(|c| c.issuer.is_none() && c.issue_permissions.is_some() && c.signed_by(None)) {
            cas.insert(c.digest(), c.clone());
        }
        // AAs (possibly several levels): add those whose issuer is already trusted.
        for _ in 0..4 {
            for c in certs.iter().filter(|c| c.issue_permissions.is_some()) {
                if let Some(issuer) = c.issuer.and_then(|d| cas.get(&d)) {
                    if c.signed_by(Some(issuer)) && within(c, issuer) {
                        let c = c.clone();
                        cas.insert(c.digest(), c);
                    }
                }
            }
        }
        Self { cas, tickets: Mutex::new(HashMap::new()), newcomers: std::sync::atomic::AtomicU64::new(0) }
    }

    pub fn trusted_authorities(&self) -> usize {
        self.cas.len()
    }

    /// How many newcomers (see the field) were heard so far.
    pub fn newcomers(&self) -> u64 {
        self.newcomers.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Verifies a signed packet whose BTP port says `psid`; `location` is the GN source
    /// position when the header carries none.
    pub fn verify(&self, v: &SignedView<'_>, expected_psid: u64, location: Option<(f64, f64)>) -> Result<(), SecurityError> {
        if v.psid != expected_psid {
            return err(SecurityReject::NoPermission, format!("headerInfo.psid {} but the BTP port is for ITS-AID {expected_psid}", v.psid));
        }
        let ticket = match &v.signer {
            SignerRef::Certificate(bytes) => {
                // A ticket already verified is recognised by its digest, without parsing it again.
                let digest = hashed_id8(bytes);
                let known = self.tickets.lock().ok().and_then(|t| t.get(&digest).cloned());
                match known {
                    Some(c) => c,
                    None => {
                        let cert = std::sync::Arc::new(Certificate::from_coer(bytes)?);
                        self.check_ticket(&cert)?;
                        self.newcomers.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        if let Ok(mut t) = self.tickets.lock() {
                            if t.len() >= TICKET_CACHE {
                                t.clear();
                            }
                            t.insert(digest, cert.clone());
                        }
                        cert
                    }
                }
            }
            SignerRef::Digest(d) => match self.tickets.lock().ok().and_then(|t| t.get(d).cloned()) {
                Some(c) => c,
                None => {
                    self.newcomers.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    return err(SecurityReject::UnknownSigner, format!("signer digest {} not seen in full yet", hex(d)));
                }
            },
        };
        if !ticket.app_permissions.contains(&v.psid) {
            return err(SecurityReject::NoPermission, format!("the signer's certificate does not permit ITS-AID {}", v.psid));
        }
        let Some(t) = v.generation_time else { return malformed("headerInfo.generationTime is absent") };
        if !ticket.valid_at(t) {
            return err(SecurityReject::Expired, format!("generated at {} s outside the certificate's validity", t.0 / 1000));
        }
        if let (Some(region), Some((lat, lon))) = (ticket.region, v.generation_location.or(location)) {
            let d = crate::geo::geodesic_distance_m(region.lat_deg, region.lon_deg, lat, lon);
            if !(d <= region.radius_m) {
                return err(SecurityReject::OutsideRegion, format!("generated {d:.0} m from the region's centre, radius {} m", region.radius_m));
            }
        }
        if ticket.key.verify(&signing_input(v.tbs, Some(&ticket.bytes)), &v.signature).is_err() {
            return err(SecurityReject::BadSignature, "ECDSA P-256 signature does not verify");
        }
        Ok(())
    }

    fn check_ticket(&self, cert: &Certificate) -> Result<(), SecurityError> {
        let Some(issuer) = cert.issuer.and_then(|d| self.cas.get(&d)) else {
            return err(SecurityReject::ChainInvalid, "the certificate's issuer is not in the trust store");
        };
        if !cert.signed_by(Some(issuer)) {
            return err(SecurityReject::ChainInvalid, "the certificate's signature by its issuer does not verify");
        }
        if !within(cert, issuer) {
            return err(SecurityReject::ChainInvalid, "the certificate is valid outside its issuer's validity");
        }
        if let Some(IssuePermissions::Psids(allowed)) = &issuer.issue_permissions {
            if let Some(p) = cert.app_permissions.iter().find(|p| !allowed.contains(p)) {
                return err(SecurityReject::NoPermission, format!("the issuer may not grant ITS-AID {p}"));
            }
        }
        Ok(())
    }
}

/// A certificate's validity lies within its issuer's (1609.2 §5.1.2.4 consistency).
fn within(c: &Certificate, issuer: &Certificate) -> bool {
    c.valid_from_s >= issuer.valid_from_s && c.valid_from_s + c.valid_for_s <= issuer.valid_from_s + issuer.valid_for_s
}

fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}

/// Writes a site's test PKI: root → AA → authorization tickets for the pole (CPM, DENM) and
/// the robot (CAM, DENM), valid from `from` for `days`. Returns the files written.
pub fn init_test_pki(dir: &Path, from: TimestampIts, days: u16, region: Option<CircularRegion>) -> Result<Vec<PathBuf>, String> {
    std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let hours = days.saturating_mul(24);
    let root_key = generate_key()?;
    let root = issue(
        &CertificateSpec { name: Some("polecam test root"), valid_from: from, valid_for_hours: hours, region: None, app_permissions: &[], issue_permissions: Some(IssuePermissions::All), key: root_key.verifying_key() },
        None,
        Some(&root_key),
    )?;
    let aa_key = generate_key()?;
    let aa = issue(
        &CertificateSpec {
            name: Some("polecam test AA"),
            valid_from: from,
            valid_for_hours: hours,
            region,
            app_permissions: &[],
            issue_permissions: Some(IssuePermissions::Psids(vec![PSID_CAM, PSID_DENM, PSID_CPM])),
            key: aa_key.verifying_key(),
        },
        Some((&root, &root_key)),
        None,
    )?;
    let mut written = Vec::new();
    let mut write = |name: &str, bytes: &[u8]| -> Result<(), String> {
        let p = dir.join(name);
        std::fs::write(&p, bytes).map_err(|e| format!("{}: {e}", p.display()))?;
        written.push(p);
        Ok(())
    };
    write("root.cert", &root.bytes)?;
    write("aa.cert", &aa.bytes)?;
    for (who, psids) in [("pole", &[PSID_CPM, PSID_DENM][..]), ("robot", &[PSID_CAM, PSID_DENM][..])] {
        let key = generate_key()?;
        let at = issue(
            &CertificateSpec { name: None, valid_from: from, valid_for_hours: hours, region, app_permissions: psids, issue_permissions: None, key: key.verifying_key() },
            Some((&aa, &aa_key)),
            None,
        )?;
        write(&format!("{who}.cert"), &at.bytes)?;
        write(&format!("{who}.key"), &key.to_bytes())?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let _ = std::fs::set_permissions(dir.join(format!("{who}.key")), std::fs::Permissions::from_mode(0o600));
        }
    }
    Ok(written)
}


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
        let (Some(c), Some(k)) = (&self.certificate, &self.key) else { return Err("security.certificate and security.key are required with sign+verify".into()) };
        let id = SigningIdentity::load(&resolve(c), &resolve(k))?;
        if let Some(v) = self.verifier(&resolve)? {
            v.check_ticket(id.certificate()).map_err(|e| format!("security.certificate {c}: does not chain to security.trust_dir: {e}"))?;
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

    fn pki() -> (tempfile_dir::Dir, Verifier) {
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
                let p = std::env::temp_dir().join(format!("v2x-pki-{}-{}", std::process::id(), N.fetch_add(1, std::sync::atomic::Ordering::Relaxed)));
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
    fn the_test_pki_chains_and_signs() {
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
        assert_eq!(v.verify(&parse(&cam).unwrap().unwrap(), PSID_CAM, None).unwrap_err().reason, SecurityReject::NoPermission);
        assert_eq!(v.verify(&parse(&second).unwrap().unwrap(), PSID_CAM, None).unwrap_err().reason, SecurityReject::NoPermission);
        // Every single-byte change of the signed packet is refused (or does not parse).
        for i in 0..first.len() {
            let mut t = first.clone();
            t[i] ^= 0x01;
            match parse(&t) {
                Ok(Ok(view)) => assert!(Verifier::from_dir(&d.0.join("trust")).unwrap().verify(&view, PSID_CPM, None).is_err(), "byte {i} flipped and accepted"),
                Ok(Err(_)) => panic!("byte {i} turned it into unsecured data"),
                Err(_) => {}
            }
        }
        // After the validity: expired.
        let mut late = Vec::new();
        pole.sign_into(&mut late, b"late", PSID_CPM, TimestampIts(700_000_000_000 + 31 * 86_400_000), None);
        assert_eq!(v.verify(&parse(&late).unwrap().unwrap(), PSID_CPM, None).unwrap_err().reason, SecurityReject::Expired);
    }

    #[test]
    fn a_foreign_pki_and_unknown_digests_are_refused() {
        let (d, v) = pki();
        let (other, _) = pki();
        let mut foreign = SigningIdentity::load(&other.0.join("robot.cert"), &other.0.join("robot.key")).unwrap();
        let mut b = Vec::new();
        foreign.sign_into(&mut b, b"x", PSID_CAM, TimestampIts(700_000_100_000), None);
        assert_eq!(v.verify(&parse(&b).unwrap().unwrap(), PSID_CAM, None).unwrap_err().reason, SecurityReject::ChainInvalid);
        let mut robot = SigningIdentity::load(&d.0.join("robot.cert"), &d.0.join("robot.key")).unwrap();
        let mut full = Vec::new();
        robot.sign_into(&mut full, b"x", PSID_CAM, TimestampIts(700_000_100_000), None);
        let mut digest = Vec::new();
        robot.sign_into(&mut digest, b"y", PSID_CAM, TimestampIts(700_000_100_100), None);
        let fresh = Verifier::from_dir(&d.0.join("trust")).unwrap();
        assert_eq!(fresh.verify(&parse(&digest).unwrap().unwrap(), PSID_CAM, None).unwrap_err().reason, SecurityReject::UnknownSigner);
        fresh.verify(&parse(&full).unwrap().unwrap(), PSID_CAM, None).unwrap();
        fresh.verify(&parse(&digest).unwrap().unwrap(), PSID_CAM, None).unwrap();
        // A key that is not the certificate's is refused when loading.
        assert!(SigningIdentity::load(&d.0.join("robot.cert"), &d.0.join("pole.key")).is_err());
    }

    #[test]
    fn a_region_is_enforced() {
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
        assert_eq!(v.verify(&parse(&b).unwrap().unwrap(), PSID_DENM, None).unwrap_err().reason, SecurityReject::OutsideRegion);
    }
}
