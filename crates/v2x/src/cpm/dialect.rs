//! The asn1c dialect of the CPM container list (see the module above): Vanetza and ROS
//! `etsi_its_messages` write `WrappedCpmContainers SIZE(1..8,...)` without its extension bit.
//! The bit is found with the codec itself and removed on send / put back on receive.

use c_its_parser::standards::cdd_2_2_1::etsi_its_cdd as cdd;
use c_its_parser::standards::cpm_2_1_1::cpm_pdu_descriptions as pdu;
use rasn::types::Any;
use serde::Serialize;

use super::{decode_cpm, Cpm};
use crate::V2xError;

/// How a CPM was accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum CpmDialect {
    Conformant,
    Asn1cCompat,
}

/// Decodes a CPM; when the conformant decode fails, retries with the container-count extension
/// bit inserted (the asn1c dialect) and reports which dialect matched.
pub fn decode_cpm_tolerant(bytes: &[u8]) -> Result<(Cpm, CpmDialect), V2xError> {
    let first = match decode_cpm(bytes) {
        Ok(c) => return Ok((c, CpmDialect::Conformant)),
        Err(e) => e,
    };
    // The header and management container precede the bit and are the same in both dialects.
    let prefix: CpmPrefix = rasn::uper::decode(bytes).map_err(|_| first.clone())?;
    let bit = container_count_ext_bit_offset(&prefix.header, &prefix.payload.management_container)
        .map_err(|_| first.clone())?;
    let patched = insert_zero_bit(bytes, bit);
    match decode_cpm(&patched) {
        Ok(c) => Ok((c, CpmDialect::Asn1cCompat)),
        Err(_) => Err(first),
    }
}

/// The part of a CPM before its container list: enough to locate the extension bit.
/// Declared with rasn's derive, in ASN.1 terms: `SEQUENCE { header, payload SEQUENCE {
/// managementContainer, ... } }`, i.e. CPM-PDU-Descriptions cut before `cpmContainers`.
mod prefix {
    use super::{cdd, pdu};
    use rasn::prelude::*;

    #[derive(AsnType, Decode, Encode, Debug, Clone, PartialEq)]
    #[rasn(automatic_tags)]
    pub(super) struct CpmPrefix {
        pub(super) header: cdd::ItsPduHeader,
        pub(super) payload: CpmPayloadPrefix,
    }
    #[derive(AsnType, Decode, Encode, Debug, Clone, PartialEq)]
    #[rasn(automatic_tags)]
    #[non_exhaustive]
    pub(super) struct CpmPayloadPrefix {
        #[rasn(identifier = "managementContainer")]
        pub(super) management_container: pdu::ManagementContainer,
    }
}
use prefix::CpmPrefix;

/// Bit offset of the `SIZE(1..8,...)` extension bit of the container list, found with the codec
/// itself: two encodings with one and with two containers differ first in the last bit of the
/// 3-bit count, which follows the extension bit.
pub(super) fn container_count_ext_bit_offset(
    header: &cdd::ItsPduHeader,
    mc: &pdu::ManagementContainer,
) -> Result<usize, V2xError> {
    let probe = |n: usize| -> Result<Vec<u8>, V2xError> {
        let c = pdu::WrappedCpmContainer::new(pdu::SENSOR_INFORMATION_CONTAINER, Any::new(vec![0]));
        let cpm = pdu::CollectivePerceptionMessage::new(
            header.clone(),
            pdu::CpmPayload::new(
                mc.clone(),
                pdu::ConstraintWrappedCpmContainers(pdu::WrappedCpmContainers(vec![c; n])),
            ),
        );
        rasn::uper::encode(&cpm).map_err(|e| V2xError::Encode(format!("CPM probe: {e}")))
    };
    let (a, b) = (probe(1)?, probe(2)?);
    let first_diff = (0..a.len().min(b.len()) * 8)
        .find(|&i| get_bit(&a, i) != get_bit(&b, i))
        .ok_or_else(|| V2xError::Encode("CPM probe encodings do not differ".into()))?;
    first_diff.checked_sub(3).ok_or_else(|| V2xError::Encode("CPM probe: count bit too early".into()))
}

fn get_bit(bytes: &[u8], i: usize) -> bool {
    bytes.get(i / 8).is_some_and(|b| b & (0x80 >> (i % 8)) != 0)
}

/// Removes bit `at` (MSB-first), shifting the rest left; the result is padded with zero bits.
pub(super) fn remove_bit(bytes: &[u8], at: usize) -> Vec<u8> {
    let total = bytes.len() * 8;
    let mut out = vec![0u8; bytes.len()];
    let mut j = 0;
    for i in 0..total {
        if i == at {
            continue;
        }
        if get_bit(bytes, i) {
            out[j / 8] |= 0x80 >> (j % 8);
        }
        j += 1;
    }
    out
}

/// Inserts a zero bit at `at` (MSB-first), shifting the rest right; grows by one byte.
pub(super) fn insert_zero_bit(bytes: &[u8], at: usize) -> Vec<u8> {
    let total = bytes.len() * 8;
    let mut out = vec![0u8; bytes.len() + 1];
    let mut j = 0;
    for i in 0..total {
        if i == at {
            j += 1;
        }
        if get_bit(bytes, i) {
            out[j / 8] |= 0x80 >> (j % 8);
        }
        j += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpm::*;

    #[test]
    fn asn1c_dialect_differs_in_exactly_one_bit_and_is_accepted() {
        let cpm = sample_cpm(5);
        let conformant = encode_cpm(&cpm, CpmEncoding::Conformant).unwrap();
        let compat = encode_cpm(&cpm, CpmEncoding::Asn1cCompat).unwrap();
        // Same bits once the extension bit is put back.
        let asn = to_asn(&cpm).unwrap();
        let at = container_count_ext_bit_offset(&asn.header, &asn.payload.management_container).unwrap();
        assert_eq!(insert_zero_bit(&compat, at)[..conformant.len()], conformant[..]);
        // 48 header bits + payload extension bit + management container precede it.
        assert!(at > 49, "{at}");
        let (back, dialect) = decode_cpm_tolerant(&compat).unwrap();
        assert_eq!(dialect, CpmDialect::Asn1cCompat);
        assert_eq!(back.objects.len(), 5);
        let (_, dialect) = decode_cpm_tolerant(&conformant).unwrap();
        assert_eq!(dialect, CpmDialect::Conformant);
    }

    #[test]
    fn bit_helpers_invert() {
        let b = [0b1011_0110u8, 0b0101_1100];
        for at in 0..16 {
            let removed = remove_bit(&insert_zero_bit(&b, at), at);
            assert_eq!(&removed[..2], &b);
        }
    }
}
