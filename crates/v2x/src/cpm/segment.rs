//! CPM message segmentation (TS 103 324 V2.1.1 clause 6.1.4).

use super::{encode_cpm, Cpm, CpmEncoding};
use crate::V2xError;

/// Encodes one cycle's objects as one or more CPMs of at most `max_bytes` each (clause 6.1.4
/// message segmentation): objects are never dropped to fit; the sensor information container
/// travels in the first segment. Fails only if a single object cannot fit, or more than 8
/// segments would be needed.
pub fn encode_cpm_segmented(cpm: &Cpm, max_bytes: usize, encoding: CpmEncoding) -> Result<Vec<Vec<u8>>, V2xError> {
    let mut whole = cpm.clone();
    whole.total_objects = cpm.objects.len().min(255) as u8;
    whole.segment = None;
    let bytes = encode_cpm(&whole, encoding)?;
    if bytes.len() <= max_bytes {
        return Ok(vec![bytes]);
    }
    // Greedy packing: grow each segment until the next object would overflow it.
    let mut segments: Vec<(usize, usize)> = Vec::new(); // [start, end) ranges of objects
    let mut start = 0;
    while start < cpm.objects.len() {
        let mut end = start + 1;
        let fits = |s: usize, e: usize| -> Result<bool, V2xError> {
            let part = segment_message(&whole, s, e, s == 0, (1, 8));
            Ok(encode_cpm(&part, encoding)?.len() <= max_bytes)
        };
        if !fits(start, end)? {
            return Err(V2xError::Invalid(format!(
                "objects[{start}] alone does not fit in max_message_bytes = {max_bytes}"
            )));
        }
        while end < cpm.objects.len() && fits(start, end + 1)? {
            end += 1;
        }
        segments.push((start, end));
        start = end;
    }
    if segments.len() > 8 {
        return Err(V2xError::Invalid(format!(
            "{} objects need {} CPM segments of {max_bytes} bytes; the CPM allows 8",
            cpm.objects.len(),
            segments.len()
        )));
    }
    let total = segments.len() as u8;
    segments
        .iter()
        .enumerate()
        .map(|(i, &(s, e))| encode_cpm(&segment_message(&whole, s, e, i == 0, (i as u8 + 1, total)), encoding))
        .collect()
}

fn segment_message(whole: &Cpm, start: usize, end: usize, with_sensors: bool, seg: (u8, u8)) -> Cpm {
    Cpm {
        sensors: if with_sensors { whole.sensors.clone() } else { Vec::new() },
        objects: whole.objects[start..end].to_vec(),
        segment: Some(seg),
        ..whole.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpm::*;

    #[test]
    fn segmentation_keeps_every_object() {
        let cpm = sample_cpm(40);
        let whole = encode_cpm(&cpm, CpmEncoding::Conformant).unwrap();
        let parts = encode_cpm_segmented(&cpm, whole.len() / 3, CpmEncoding::Conformant).unwrap();
        assert!(parts.len() >= 3, "{}", parts.len());
        let mut ids = Vec::new();
        for (i, p) in parts.iter().enumerate() {
            assert!(p.len() <= whole.len() / 3);
            let d = decode_cpm(p).unwrap();
            assert_eq!(d.segment, Some((i as u8 + 1, parts.len() as u8)));
            assert_eq!(d.total_objects, 40);
            assert_eq!(d.sensors.is_empty(), i != 0);
            ids.extend(d.objects.iter().map(|o| o.object_id));
        }
        assert_eq!(ids, (100..140).collect::<Vec<u16>>());
    }
}
