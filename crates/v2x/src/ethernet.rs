//! The raw-Ethernet GN link (`eth://IFACE`): GeoNetworking packets in Ethernet II frames with
//! EtherType 0x8947, sent and received on a named interface through an `AF_PACKET` socket —
//! for radios and OBUs that bridge 802.3 frames to ITS-G5 (EN 302 636-4-1 over an 802.3 access
//! layer, as Vanetza's `socktap` and most Linux OBU stacks use it).
//!
//! Needs `CAP_NET_RAW` (see `deploy/`); without it [`PacketSocket::open`] says so. Frames go to
//! the broadcast address from the interface's own MAC. Frames this host sent itself
//! (`PACKET_OUTGOING`, seen by every packet socket on the interface) are not handed back.

use std::ffi::CString;
use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd};

use tokio::io::unix::AsyncFd;

use crate::pcap::ETHERTYPE_GEONETWORKING;

/// Ethernet II header: destination, source, EtherType.
pub const ETHERNET_HEADER_LEN: usize = 14;
const BROADCAST: [u8; 6] = [0xff; 6];

/// A non-blocking `AF_PACKET`/`SOCK_RAW` socket bound to one interface and EtherType 0x8947.
pub struct PacketSocket {
    fd: AsyncFd<OwnedFd>,
    iface: String,
    mac: [u8; 6],
    frame: Vec<u8>,
}

fn last_error(what: &str, iface: &str) -> io::Error {
    let e = io::Error::last_os_error();
    let hint = if e.kind() == io::ErrorKind::PermissionDenied {
        " (raw packet sockets need CAP_NET_RAW; see deploy/README.md)"
    } else {
        ""
    };
    io::Error::new(e.kind(), format!("eth://{iface}: {what}: {e}{hint}"))
}

impl PacketSocket {
    /// Opens the socket on `iface` (must be up to send). Errors name the interface and why.
    pub fn open(iface: &str) -> io::Result<Self> {
        let name = CString::new(iface).map_err(|_| {
            io::Error::new(io::ErrorKind::InvalidInput, format!("eth://{iface}: interface name contains NUL"))
        })?;
        if iface.is_empty() || iface.len() >= libc::IFNAMSIZ {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("eth://{iface}: interface names are 1..15 bytes"),
            ));
        }
        let proto_be = ETHERTYPE_GEONETWORKING.to_be();
        // SAFETY: plain syscall; the result is checked and owned right after.
        let raw = unsafe {
            libc::socket(libc::AF_PACKET, libc::SOCK_RAW | libc::SOCK_NONBLOCK | libc::SOCK_CLOEXEC, proto_be as i32)
        };
        if raw < 0 {
            return Err(last_error("socket(AF_PACKET)", iface));
        }
        // SAFETY: `raw` is a fresh, valid descriptor that nothing else owns.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        // SAFETY: `name` is NUL-terminated.
        let ifindex = unsafe { libc::if_nametoindex(name.as_ptr()) };
        if ifindex == 0 {
            return Err(io::Error::new(io::ErrorKind::NotFound, format!("eth://{iface}: no such network interface")));
        }
        // The interface's MAC (SIOCGIFHWADDR), the source of the frames we send.
        // SAFETY: ifreq is plain old data; the name fits (checked above).
        let mut req: libc::ifreq = unsafe { std::mem::zeroed() };
        for (d, s) in req.ifr_name.iter_mut().zip(name.as_bytes()) {
            *d = *s as libc::c_char;
        }
        // SAFETY: SIOCGIFHWADDR fills `req.ifr_ifru.ifru_hwaddr`.
        if unsafe { libc::ioctl(fd.as_raw_fd(), libc::SIOCGIFHWADDR, &mut req) } < 0 {
            return Err(last_error("SIOCGIFHWADDR", iface));
        }
        let mut mac = [0u8; 6];
        // SAFETY: the ioctl succeeded, so the hwaddr member is the one written.
        let data = unsafe { req.ifr_ifru.ifru_hwaddr.sa_data };
        for (m, d) in mac.iter_mut().zip(data.iter()) {
            *m = *d as u8;
        }
        // SAFETY: sockaddr_ll is plain old data.
        let mut addr: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
        addr.sll_family = libc::AF_PACKET as u16;
        addr.sll_protocol = proto_be;
        addr.sll_ifindex = ifindex as i32;
        // SAFETY: `addr` is a valid sockaddr_ll of the size given.
        let rc = unsafe {
            libc::bind(
                fd.as_raw_fd(),
                &addr as *const libc::sockaddr_ll as *const libc::sockaddr,
                std::mem::size_of::<libc::sockaddr_ll>() as u32,
            )
        };
        if rc < 0 {
            return Err(last_error("bind", iface));
        }
        // SAFETY: `fd` is an open socket that this AsyncFd owns from here on; it is closed only
        // when the AsyncFd (and with it the registration) is dropped.
        let fd = unsafe { AsyncFd::register(fd) }.map_err(|e| e.into_parts().1)?;
        Ok(Self { fd, iface: iface.to_owned(), mac, frame: Vec::with_capacity(2048) })
    }

    pub fn iface(&self) -> &str {
        &self.iface
    }

    pub fn mac(&self) -> [u8; 6] {
        self.mac
    }

    /// Sends `gn_packet` as one broadcast Ethernet II frame.
    pub async fn send(&mut self, gn_packet: &[u8]) -> io::Result<usize> {
        self.frame.clear();
        self.frame.extend_from_slice(&BROADCAST);
        self.frame.extend_from_slice(&self.mac);
        self.frame.extend_from_slice(&ETHERTYPE_GEONETWORKING.to_be_bytes());
        self.frame.extend_from_slice(gn_packet);
        loop {
            let mut guard = self.fd.writable().await?;
            let frame = &self.frame;
            // SAFETY: the buffer is valid for its length.
            match guard.try_io(|fd| {
                match unsafe { libc::send(fd.as_raw_fd(), frame.as_ptr().cast(), frame.len(), 0) } {
                    n if n < 0 => Err(io::Error::last_os_error()),
                    n => Ok(n as usize),
                }
            }) {
                Ok(r) => return r.map(|n| n.saturating_sub(ETHERNET_HEADER_LEN)),
                Err(_would_block) => continue,
            }
        }
    }

    /// Waits for the next frame another host sent; returns the source MAC and the length of
    /// the GN packet written at the start of `buf` (the Ethernet header taken off).
    pub async fn recv(&self, buf: &mut [u8]) -> io::Result<([u8; 6], usize)> {
        loop {
            let mut guard = self.fd.readable().await?;
            let r = guard.try_io(|fd| {
                // SAFETY: sockaddr_ll is plain old data; recvfrom writes at most its size.
                let mut from: libc::sockaddr_ll = unsafe { std::mem::zeroed() };
                let mut len = std::mem::size_of::<libc::sockaddr_ll>() as u32;
                // SAFETY: buf is valid for its length; from/len as above.
                let n = unsafe {
                    libc::recvfrom(
                        fd.as_raw_fd(),
                        buf.as_mut_ptr().cast(),
                        buf.len(),
                        0,
                        &mut from as *mut libc::sockaddr_ll as *mut libc::sockaddr,
                        &mut len,
                    )
                };
                if n < 0 {
                    return Err(io::Error::last_os_error());
                }
                Ok((n as usize, from.sll_pkttype))
            });
            let (n, pkttype) = match r {
                Ok(r) => r?,
                Err(_would_block) => continue,
            };
            if pkttype == libc::PACKET_OUTGOING || n < ETHERNET_HEADER_LEN {
                continue;
            }
            let mut src = [0u8; 6];
            src.copy_from_slice(&buf[6..12]);
            buf.copy_within(ETHERNET_HEADER_LEN..n, 0);
            return Ok((src, n - ETHERNET_HEADER_LEN));
        }
    }
}
