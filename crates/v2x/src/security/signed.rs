//! Signed data (IEEE 1609.2 §6.3.4): parsing a secured packet and signing as a station.

use super::*;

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
    pub(super) tbs: &'a [u8],
    pub(super) signer: SignerRef<'a>,
    pub(super) signature: Signature,
}

#[derive(Debug, Clone, PartialEq)]
pub(super) enum SignerRef<'a> {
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
    pub(super) certificate: Certificate,
    pub(super) key: SigningKey,
    pub(super) digest: [u8; 8],
    /// When the full certificate last went out (TS 103 097 §7.1.1: once a second for CAMs).
    pub(super) last_full_ms: Option<u64>,
    pub(super) buf: Vec<u8>,
}

impl SigningIdentity {
    pub fn new(certificate: Certificate, key: SigningKey) -> Result<Self, String> {
        if certificate.key != *key.verifying_key() {
            return Err("the key does not belong to the certificate".into());
        }
        Ok(Self { digest: certificate.digest(), certificate, key, last_full_ms: None, buf: Vec::with_capacity(512) })
    }

    pub fn load(certificate: &Path, key: &Path) -> Result<Self, String> {
        Self::new(Certificate::load(certificate)?, load_key(key)?)
            .map_err(|e| format!("{} / {}: {e}", certificate.display(), key.display()))
    }

    pub fn certificate(&self) -> &Certificate {
        &self.certificate
    }

    /// The next packet carries the full certificate (a newcomer was heard).
    pub fn request_full_certificate(&mut self) {
        self.last_full_ms = None;
    }

    /// Wraps `payload` (GN common + extended header + payload) as signed data into `out`
    /// (appended). The signer, per TS 103 097 V2.1.1 §7.1: a DENM always carries the full
    /// certificate (§7.1.2: a receiver that never heard us must still verify a warning); a
    /// CAM or CPM carries it once a second and after a newcomer was heard (§7.1.1), else its
    /// digest. A DENM's certificate does not reset the once-a-second timer of the others.
    pub fn sign_into(
        &mut self,
        out: &mut Vec<u8>,
        payload: &[u8],
        psid: u64,
        now: TimestampIts,
        location: Option<(f64, f64)>,
    ) {
        let full = if psid == PSID_DENM {
            true
        } else {
            let due = self.last_full_ms.is_none_or(|t| now.0 >= t + 1000 || now.0 < t);
            if due {
                self.last_full_ms = Some(now.0);
            }
            due
        };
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
