//! Explicit certificates (IEEE 1609.2 `Certificate`, TS 103 097 profile): parsing every field
//! of the profile, issuing them, and the P-256 keys they carry.

use super::*;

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
    pub(super) tbs: std::ops::Range<usize>,
    /// `None` for a self-signed (root) certificate, else the issuer's HashedId8.
    pub issuer: Option<[u8; 8]>,
    pub name: Option<String>,
    /// TAI seconds since 2004 (Time32) and the validity's length.
    pub valid_from_s: u64,
    pub valid_for_s: u64,
    pub region: Option<CircularRegion>,
    pub app_permissions: Vec<u64>,
    pub issue_permissions: Option<IssuePermissions>,
    /// A CA's `minChainLength` and `chainLengthRange` (IEEE 1609.2 §6.4.28
    /// PsidGroupPermissions, DEFAULT 1 and 0): how many certificates below it a chain holds
    /// — at least `min`, at most `min + range` (`range` −1: no upper bound). A CA that issues
    /// end-entity tickets directly has 1; a root over such CAs, 2.
    pub min_chain_length: u64,
    pub chain_length_range: i64,
    pub key: VerifyingKey,
    pub(super) signature: Option<Signature>,
}

impl Certificate {
    /// HashedId8: the last 8 bytes of SHA-256 over the certificate's COER encoding.
    pub fn digest(&self) -> [u8; 8] {
        hashed_id8(&self.bytes)
    }

    pub(super) fn valid_at(&self, its: TimestampIts) -> bool {
        let s = its.0 / 1000;
        s >= self.valid_from_s && s < self.valid_from_s.saturating_add(self.valid_for_s)
    }

    /// Parses one certificate from `r`, keeping its bytes.
    pub(super) fn read(r: &mut Reader<'_>) -> Result<Self, SecurityError> {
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
        let issuer = read_issuer(r)?;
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
        let (valid_from_s, valid_for_s) = read_validity(r)?;
        let region = if opt(0) { Some(read_region(r)?) } else { None };
        if opt(1) {
            r.u8("assuranceLevel")?;
        }
        let app_permissions = if opt(2) { read_app_permissions(r)? } else { Vec::new() };
        let (issue_permissions, min_chain_length, chain_length_range) = match opt(3) {
            true => {
                let (p, min, range) = read_issue_permissions(r)?;
                (Some(p), min, range)
            }
            false => (None, 1, 0),
        };
        if opt(4) || opt(6) {
            return unsupported("certRequestPermissions / encryptionKey");
        }
        // canRequestRollover is NULL: no content.
        let key = read_verification_key(r)?;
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
            min_chain_length,
            chain_length_range,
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

    pub(super) fn tbs(&self) -> &[u8] {
        &self.bytes[self.tbs.clone()]
    }

    /// Whether a chain with `below` certificates under this CA fits its chain-length
    /// constraints (IEEE 1609.2 §5.1.2.4 chain consistency).
    pub(super) fn allows_chain_below(&self, below: u64) -> bool {
        below >= self.min_chain_length
            && (self.chain_length_range < 0
                || below <= self.min_chain_length.saturating_add(self.chain_length_range as u64))
    }

    /// Checks this certificate's signature by `issuer` (None: self-signed).
    pub(super) fn signed_by(&self, issuer: Option<&Certificate>) -> bool {
        let Some(sig) = &self.signature else { return false };
        let key = issuer.map_or(&self.key, |i| &i.key);
        key.verify(&signing_input(self.tbs(), issuer.map(|i| &i.bytes[..])), sig).is_ok()
    }
}

/// IEEE 1609.2 `IssuerIdentifier`: the issuer's HashedId8, or None for self-signed.
pub(super) fn read_issuer(r: &mut Reader<'_>) -> Result<Option<[u8; 8]>, SecurityError> {
    Ok(match r.choice("Certificate.issuer")? {
        0 => Some(r.array::<8>("issuer sha256AndDigest")?),
        1 => {
            if r.u8("issuer self hashAlgorithm")? != 0 {
                return unsupported("self-signed with a hash other than SHA-256");
            }
            None
        }
        t => return unsupported(format!("issuer choice {t} (SHA-384 digests)")),
    })
}

/// IEEE 1609.2 `ValidityPeriod`: (start, length) in seconds.
pub(super) fn read_validity(r: &mut Reader<'_>) -> Result<(u64, u64), SecurityError> {
    let valid_from_s = r.u32("validityPeriod.start")? as u64;
    let unit_s: u64 = match r.choice("validityPeriod.duration")? {
        2 => 1,
        3 => 60,
        4 => 3600,
        5 => 60 * 3600,
        6 => 31_556_952,
        t => return unsupported(format!("duration choice {t} (sub-second)")),
    };
    Ok((valid_from_s, r.u16("duration")? as u64 * unit_s))
}

/// IEEE 1609.2 `GeographicRegion`, circular only.
pub(super) fn read_region(r: &mut Reader<'_>) -> Result<CircularRegion, SecurityError> {
    match r.choice("region")? {
        0 => {
            let lat = r.u32("region latitude")? as i32;
            let lon = r.u32("region longitude")? as i32;
            let radius = r.u16("region radius")?;
            Ok(CircularRegion { lat_deg: lat as f64 * 1e-7, lon_deg: lon as f64 * 1e-7, radius_m: radius as f64 })
        }
        t => unsupported(format!("region choice {t} (only circular regions)")),
    }
}

/// `appPermissions` (IEEE 1609.2 `SequenceOfPsidSsp`): the PSIDs, SSPs skipped.
pub(super) fn read_app_permissions(r: &mut Reader<'_>) -> Result<Vec<u64>, SecurityError> {
    let mut app_permissions = Vec::new();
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
    Ok(app_permissions)
}

/// `certIssuePermissions` (IEEE 1609.2 `SequenceOfPsidGroupPermissions`), one group.
pub(super) fn read_issue_permissions(r: &mut Reader<'_>) -> Result<(IssuePermissions, u64, i64), SecurityError> {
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
    let min_chain_length = if gp & 0x80 != 0 { r.uint("minChainLength")? } else { 1 };
    let chain_length_range = if gp & 0x40 != 0 { r.int("chainLengthRange")? } else { 0 };
    if gp & 0x20 != 0 {
        r.take(1, "eeType")?; // BIT STRING (SIZE (8)): fixed, no length
    }
    Ok((perms, min_chain_length, chain_length_range))
}

/// IEEE 1609.2 `VerificationKeyIndicator`: a compressed NIST P-256 verification key.
pub(super) fn read_verification_key(r: &mut Reader<'_>) -> Result<VerifyingKey, SecurityError> {
    match r.choice("verifyKeyIndicator")? {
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
                VerifyingKey::from_sec1_bytes(&sec1).map_err(|_| SecurityError {
                    reason: SecurityReject::Malformed,
                    detail: "verification key is not a P-256 point".into(),
                })
            }
            t => unsupported(format!("verification key algorithm {t} (only NIST P-256)")),
        },
        _ => unsupported("implicit certificate reconstruction value"),
    }
}

pub(super) fn read_signature(r: &mut Reader<'_>) -> Result<Signature, SecurityError> {
    match r.choice("Signature")? {
        0 => {}
        t => return unsupported(format!("signature algorithm choice {t} (only ECDSA NIST P-256)")),
    }
    let rx = match r.choice("rSig")? {
        0 | 2 | 3 => r.array::<32>("rSig x")?,
        t => return unsupported(format!("rSig point form {t}")),
    };
    let s = r.array::<32>("sSig")?;
    Signature::from_scalars(rx, s).map_err(|_| SecurityError {
        reason: SecurityReject::BadSignature,
        detail: "r or s is not a valid scalar".into(),
    })
}

pub(super) fn write_signature(out: &mut Vec<u8>, sig: &Signature) {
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
    /// For a CA: how many certificates its chains hold below it (1: it issues tickets; 2: it
    /// issues CAs that issue tickets). Encoded only when it is not the DEFAULT 1 (canonical
    /// OER leaves a DEFAULT value out).
    pub min_chain_length: u64,
    pub key: &'a VerifyingKey,
}

/// Issues a certificate signed by `issuer` (its certificate and key), or self-signed.
pub fn issue(
    spec: &CertificateSpec<'_>,
    issuer: Option<(&Certificate, &SigningKey)>,
    self_key: Option<&SigningKey>,
) -> Result<Certificate, String> {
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
        tbs.push(if spec.min_chain_length != 1 { 0x80 } else { 0x00 }); // minChainLength present?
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
        if spec.min_chain_length != 1 {
            put_uint(&mut tbs, spec.min_chain_length);
        }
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
        return Err(format!(
            "{}: {} bytes; a P-256 private key file is the raw 32-byte scalar",
            path.display(),
            b.len()
        ));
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
