//! ETSI ITS-G5 messages for the pole unit and the robot: CPM, CAM and DENM in UPER, the ETSI
//! units and time they use, the UDP link to an On-Board Unit with its framings, and pcap output.
//!
//! What it is for: everything that goes on air or comes off it, and the few things both
//! binaries (`polecam` and `moderator`) share beside it: ETSI units and wall-clock time
//! ([`units`]), WGS84 geodesy ([`geo`]), the UDP link ([`link`]) and the merge signal
//! ([`merge`]). It knows nothing about cameras, models or the robot.
//!
//! What it is not: a UPER codec. Encoding and decoding is done by `rasn` through the types that
//! `c-its-parser` generated from the official ASN.1 modules. This crate adds a small typed layer
//! ([`cpm::Cpm`], [`cam::Cam`], [`denm::Denm`]) that enforces the ETSI rules the generated types
//! leave open, and hides their long positional constructors.
//!
//! Untrusted input (anything received over UDP) goes through [`message::decode_datagram`], which
//! never panics: GeoNetworking headers are parsed here from their fixed layouts (EN 302 636-4-1)
//! and validated before anything else sees them (the `geonetworking` crate only writes ours), and
//! the UPER decoders run under [`guard::quietly`] as a last line of defence that counts a panic
//! as a rejection without printing a backtrace.

pub mod broker;
pub mod cam;
pub mod cpm;
pub mod denm;
pub mod ethernet;
pub mod framing;
pub mod geo;
pub mod guard;
pub mod link;
pub mod merge;
pub mod message;
pub mod mqtt;
pub mod pcap;
mod position;
pub mod problems;
pub mod recording;
pub mod road_class;
pub mod security;
pub mod sync;
pub mod tile;
pub mod units;

pub use units::TimestampIts;

/// A WGS84 position with its 95 % confidence ellipse.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct GeoPosition {
    pub lat_deg: f64,
    pub lon_deg: f64,
    #[serde(default)]
    pub altitude_m: Option<f64>,
    #[serde(default = "default_semi_axis_m")]
    pub semi_major_m: f64,
    #[serde(default = "default_semi_axis_m")]
    pub semi_minor_m: f64,
    #[serde(default)]
    pub semi_major_orientation_deg: f64,
}

fn default_semi_axis_m() -> f64 {
    1.0
}

impl GeoPosition {
    pub fn new(lat_deg: f64, lon_deg: f64) -> Self {
        Self {
            lat_deg,
            lon_deg,
            altitude_m: None,
            semi_major_m: 1.0,
            semi_minor_m: 1.0,
            semi_major_orientation_deg: 0.0,
        }
    }
}

/// Errors of this crate. Each message names the message type and field at fault.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum V2xError {
    #[error("encode: {0}")]
    Encode(String),
    #[error("decode: {0}")]
    Decode(String),
    #[error("invalid: {0}")]
    Invalid(String),
    #[error("header: {0}")]
    Header(String),
}
