//! A pcap file of everything sent and received, readable by Wireshark as ITS: each record is an
//! Ethernet II frame with EtherType 0x8947 (GeoNetworking) carrying GN + BTP-B + the message,
//! whatever framing the OBU link itself used.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::SystemTime;

use crate::framing::{frame_into, Framing, GnSource, MessageKind};
use crate::units::TimestampIts;

/// EtherType of GeoNetworking (EN 302 636-4-1 annex, IEEE registration).
pub const ETHERTYPE_GEONETWORKING: u16 = 0x8947;
const LINKTYPE_ETHERNET: u32 = 1;

/// A pcap file being written. Clones write to the same file (records stay whole and in the
/// order they were written), so that a receiver and a sender can share one capture — what a
/// station sent, interleaved with what it heard, as a sniffer on the air would see it.
#[derive(Clone)]
pub struct PcapWriter {
    path: PathBuf,
    inner: Arc<Mutex<Inner>>,
}

struct Inner {
    out: BufWriter<File>,
    frame: Vec<u8>,
    gn: Vec<u8>,
}

impl PcapWriter {
    /// Creates (truncates) the file and writes the pcap global header.
    pub fn create(path: &Path) -> std::io::Result<Self> {
        let file = File::create(path)
            .map_err(|e| std::io::Error::new(e.kind(), format!("pcap file {}: {e}", path.display())))?;
        let mut out = BufWriter::new(file);
        out.write_all(&0xa1b2_c3d4u32.to_le_bytes())?; // magic, microsecond timestamps
        out.write_all(&2u16.to_le_bytes())?;
        out.write_all(&4u16.to_le_bytes())?;
        out.write_all(&0i32.to_le_bytes())?; // thiszone
        out.write_all(&0u32.to_le_bytes())?; // sigfigs
        out.write_all(&65_535u32.to_le_bytes())?; // snaplen
        out.write_all(&LINKTYPE_ETHERNET.to_le_bytes())?;
        out.flush()?;
        let inner = Inner { out, frame: Vec::with_capacity(2048), gn: Vec::with_capacity(2048) };
        Ok(Self { path: path.to_owned(), inner: Arc::new(Mutex::new(inner)) })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Records one message. `gn_packet` is the GN packet as it went on the wire when the link
    /// used GN framing; otherwise a GN + BTP-B packet is built around `message` from `source`.
    pub fn record(
        &mut self,
        at: SystemTime,
        kind: MessageKind,
        message: &[u8],
        gn_packet: Option<&[u8]>,
        source: &GnSource,
    ) -> std::io::Result<()> {
        let mut guard = self.inner.lock().map_err(|_| std::io::Error::other("pcap writer poisoned"))?;
        let inner = &mut *guard;
        let gn: &[u8] = match gn_packet {
            Some(p) => p,
            None => {
                frame_into(&mut inner.gn, Framing::Gn, kind, message, source, TimestampIts::from_system_time(at))
                    .map_err(|e| std::io::Error::other(e.to_string()))?;
                &inner.gn
            }
        };
        inner.frame.clear();
        inner.frame.extend_from_slice(&[0xff; 6]); // broadcast destination
        inner.frame.extend_from_slice(&source.link_address); // the address the GN header carries
        inner.frame.extend_from_slice(&ETHERTYPE_GEONETWORKING.to_be_bytes());
        inner.frame.extend_from_slice(gn);
        let t = crate::units::unix_duration(at);
        let len = inner.frame.len() as u32;
        inner.out.write_all(&(t.as_secs() as u32).to_le_bytes())?;
        inner.out.write_all(&t.subsec_micros().to_le_bytes())?;
        inner.out.write_all(&len.to_le_bytes())?;
        inner.out.write_all(&len.to_le_bytes())?;
        inner.out.write_all(&inner.frame)?;
        inner.out.flush()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GeoPosition;

    #[test]
    fn writes_header_and_ethernet_gn_record() {
        let dir = std::env::temp_dir().join(format!("v2x-pcap-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.pcap");
        let src = GnSource::new(7, 15, GeoPosition::new(1.0, 1.0));
        let mut w = PcapWriter::create(&path).unwrap();
        w.record(SystemTime::now(), MessageKind::Cam, &[2, 2, 0, 0, 0, 7], None, &src).unwrap();
        let b = std::fs::read(&path).unwrap();
        assert_eq!(&b[..4], &0xa1b2_c3d4u32.to_le_bytes());
        let rec = &b[24 + 16..];
        assert_eq!(&rec[12..14], &[0x89, 0x47]);
        let gn = crate::framing::unframe(&rec[14..]).unwrap();
        assert_eq!(gn.message, &[2, 2, 0, 0, 0, 7]);
    }
}
