//! The trust store and the verifier: chains up to a trusted root, validity, regions and
//! permissions, with a bounded cache of tickets seen.

use super::*;

/// Verifies signed packets against a trust store of roots and authorization authorities.
pub struct Verifier {
    /// Trusted CA certificates by digest (roots self-verified, AAs verified against a root).
    pub(super) cas: HashMap<[u8; 8], Certificate>,
    /// Authorization tickets seen in full and verified, by digest (bounded).
    pub(super) tickets: Mutex<HashMap<[u8; 8], std::sync::Arc<Certificate>>>,
    /// Stations heard for the first time: a ticket learned, or a digest not known yet. A sender
    /// answers with its own full certificate in its next packet, so that the newcomer need not
    /// wait up to a second to verify us.
    pub(super) newcomers: std::sync::atomic::AtomicU64,
}

/// At most this many authorization tickets are remembered for digest-signed packets.
pub(super) const TICKET_CACHE: usize = 4096;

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
            return Err(format!(
                "trust_dir {}: no root or authority certificate (*.cert with issue permissions) verifies",
                dir.display()
            ));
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
    pub fn verify(
        &self,
        v: &SignedView<'_>,
        expected_psid: u64,
        location: Option<(f64, f64)>,
    ) -> Result<(), SecurityError> {
        if v.psid != expected_psid {
            return err(
                SecurityReject::NoPermission,
                format!("headerInfo.psid {} but the BTP port is for ITS-AID {expected_psid}", v.psid),
            );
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
                    return err(
                        SecurityReject::UnknownSigner,
                        format!("signer digest {} not seen in full yet", hex(d)),
                    );
                }
            },
        };
        if !ticket.app_permissions.contains(&v.psid) {
            return err(
                SecurityReject::NoPermission,
                format!("the signer's certificate does not permit ITS-AID {}", v.psid),
            );
        }
        let Some(t) = v.generation_time else { return malformed("headerInfo.generationTime is absent") };
        if !ticket.valid_at(t) {
            return err(
                SecurityReject::Expired,
                format!("generated at {} s outside the certificate's validity", t.0 / 1000),
            );
        }
        if let (Some(region), Some((lat, lon))) = (ticket.region, v.generation_location.or(location)) {
            let d = crate::geo::geodesic_distance_m(region.lat_deg, region.lon_deg, lat, lon);
            if !(d <= region.radius_m) {
                return err(
                    SecurityReject::OutsideRegion,
                    format!("generated {d:.0} m from the region's centre, radius {} m", region.radius_m),
                );
            }
        }
        if ticket.key.verify(&signing_input(v.tbs, Some(&ticket.bytes)), &v.signature).is_err() {
            return err(SecurityReject::BadSignature, "ECDSA P-256 signature does not verify");
        }
        Ok(())
    }

    pub(super) fn check_ticket(&self, cert: &Certificate) -> Result<(), SecurityError> {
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
        // Every CA up the chain must allow the number of certificates below it (IEEE 1609.2
        // §5.1.2.4, minChainLength/chainLengthRange): a root that says 2 may not sign tickets
        // itself, an AA that says 2 may not sign them directly.
        let mut ca = issuer;
        for below in 1..=8u64 {
            if !ca.allows_chain_below(below) {
                return err(
                    SecurityReject::ChainInvalid,
                    format!(
                        "{} has {below} certificate(s) below it but minChainLength {} / chainLengthRange {}",
                        ca.name.as_deref().unwrap_or("a CA"),
                        ca.min_chain_length,
                        ca.chain_length_range
                    ),
                );
            }
            match ca.issuer.and_then(|d| self.cas.get(&d)) {
                Some(up) => ca = up,
                None => break,
            }
        }
        Ok(())
    }
}

/// A certificate's validity lies within its issuer's (1609.2 §5.1.2.4 consistency).
pub(super) fn within(c: &Certificate, issuer: &Certificate) -> bool {
    c.valid_from_s >= issuer.valid_from_s && c.valid_from_s + c.valid_for_s <= issuer.valid_from_s + issuer.valid_for_s
}

pub(super) fn hex(b: &[u8]) -> String {
    b.iter().map(|x| format!("{x:02x}")).collect()
}
