//! COER (ITU-T X.696) primitives of the TS 103 097 profile: a strict reader and the writers,
//! HashedId8 and the signature input.

use super::*;

// ---------------------------------------------------------------------------------------------
// COER primitives (ITU-T X.696)

pub(super) struct Reader<'a> {
    pub(super) b: &'a [u8],
    pub(super) at: usize,
}

impl<'a> Reader<'a> {
    pub(super) fn new(b: &'a [u8]) -> Self {
        Self { b, at: 0 }
    }
    pub(super) fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8], SecurityError> {
        match self.b.get(self.at..self.at.saturating_add(n)) {
            Some(s) if self.at.checked_add(n).is_some() => {
                self.at += n;
                Ok(s)
            }
            _ => malformed(format!(
                "{what}: needs {n} bytes at offset {}, {} left",
                self.at,
                self.b.len().saturating_sub(self.at)
            )),
        }
    }
    pub(super) fn u8(&mut self, what: &str) -> Result<u8, SecurityError> {
        Ok(self.take(1, what)?[0])
    }
    pub(super) fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N], SecurityError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }
    pub(super) fn u16(&mut self, what: &str) -> Result<u16, SecurityError> {
        Ok(u16::from_be_bytes(self.array(what)?))
    }
    pub(super) fn u32(&mut self, what: &str) -> Result<u32, SecurityError> {
        Ok(u32::from_be_bytes(self.array(what)?))
    }
    pub(super) fn u64(&mut self, what: &str) -> Result<u64, SecurityError> {
        Ok(u64::from_be_bytes(self.array(what)?))
    }
    /// Length determinant (§8.6): short form < 128, long form 0x80|n then n bytes.
    pub(super) fn length(&mut self, what: &str) -> Result<usize, SecurityError> {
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
    pub(super) fn octets(&mut self, what: &str) -> Result<&'a [u8], SecurityError> {
        let n = self.length(what)?;
        self.take(n, what)
    }
    /// A non-negative INTEGER without upper bound (Psid, SEQUENCE OF quantity): length + bytes.
    pub(super) fn uint(&mut self, what: &str) -> Result<u64, SecurityError> {
        let bytes = self.octets(what)?;
        if bytes.is_empty() || bytes.len() > 8 {
            return malformed(format!("{what}: integer of {} bytes", bytes.len()));
        }
        Ok(bytes.iter().fold(0u64, |v, &b| (v << 8) | b as u64))
    }
    /// A signed INTEGER without bounds (OER §10.4: length + two's complement bytes).
    pub(super) fn int(&mut self, what: &str) -> Result<i64, SecurityError> {
        let bytes = self.octets(what)?;
        if bytes.is_empty() || bytes.len() > 8 {
            return malformed(format!("{what}: integer of {} bytes", bytes.len()));
        }
        let negative = bytes[0] & 0x80 != 0;
        Ok(bytes.iter().fold(if negative { -1i64 } else { 0 }, |v, &b| (v << 8) | b as i64))
    }
    /// A CHOICE tag (§8.7): context-specific class, number < 63; returns the number.
    pub(super) fn choice(&mut self, what: &str) -> Result<u8, SecurityError> {
        let t = self.u8(what)?;
        if t & 0xc0 != 0x80 || t & 0x3f == 0x3f {
            return malformed(format!("{what}: tag 0x{t:02x} is not a context-specific choice"));
        }
        Ok(t & 0x3f)
    }
    pub(super) fn done(&self, what: &str) -> Result<(), SecurityError> {
        if self.at != self.b.len() {
            return malformed(format!("{what}: {} trailing bytes", self.b.len() - self.at));
        }
        Ok(())
    }
}

pub(super) fn put_length(out: &mut Vec<u8>, n: usize) {
    if n < 0x80 {
        out.push(n as u8);
    } else {
        let bytes = (n as u32).to_be_bytes();
        let skip = bytes.iter().take_while(|&&b| b == 0).count();
        out.push(0x80 | (4 - skip) as u8);
        out.extend_from_slice(&bytes[skip..]);
    }
}
pub(super) fn put_uint(out: &mut Vec<u8>, v: u64) {
    let bytes = v.to_be_bytes();
    let skip = bytes.iter().take_while(|&&b| b == 0).count().min(7);
    put_length(out, 8 - skip);
    out.extend_from_slice(&bytes[skip..]);
}
pub(super) fn put_octets(out: &mut Vec<u8>, b: &[u8]) {
    put_length(out, b.len());
    out.extend_from_slice(b);
}

/// IEEE 1609.2 §6.3.34 HashedId8 of a COER certificate.
pub(super) fn hashed_id8(certificate: &[u8]) -> [u8; 8] {
    let h = sha256(&[certificate]);
    let mut d = [0u8; 8];
    d.copy_from_slice(&h[24..]);
    d
}

pub(super) fn sha256(parts: &[&[u8]]) -> [u8; 32] {
    let mut h = Sha256::new();
    for p in parts {
        h.update(p);
    }
    h.finalize().into()
}

/// The 1609.2 signing input: SHA-256(tbs) ‖ SHA-256(signer certificate, or "" when self-signed).
pub(super) fn signing_input(tbs: &[u8], signer_cert: Option<&[u8]>) -> [u8; 64] {
    let mut m = [0u8; 64];
    m[..32].copy_from_slice(&sha256(&[tbs]));
    m[32..].copy_from_slice(&sha256(&[signer_cert.unwrap_or(&[])]));
    m
}
