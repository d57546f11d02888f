//! GPS inputs of the calibration wizard: a CSV of points (`lat,lon[,timestamp][,u,v]`, header
//! naming the columns) or an NMEA log (`$GPRMC`, `$GNRMC`, `$GPGGA`, `$GNGGA`, …). Every error
//! names the file and the line.

use std::path::Path;

use geographiclib_rs::{DirectGeodesic, Geodesic, InverseGeodesic};

/// One GPS fix of the test vehicle, optionally with its pixel (bottom-centre) in the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GpsPoint {
    /// Line in the input file (1-based), for messages.
    pub line: usize,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// Seconds since midnight UTC (NMEA) or as given in the CSV `timestamp` column.
    pub t_s: Option<f64>,
    pub pixel: Option<(f64, f64)>,
}

#[derive(Debug, thiserror::Error)]
#[error("{path}:{line}: {why}")]
pub struct GpsError {
    pub path: String,
    pub line: usize,
    pub why: String,
}

fn err(path: &Path, line: usize, why: impl Into<String>) -> GpsError {
    GpsError { path: path.display().to_string(), line, why: why.into() }
}

/// Geodesic distance on the WGS84 ellipsoid (Karney's algorithm), metres.
pub fn geodesic_distance_m(lat1: f64, lon1: f64, lat2: f64, lon2: f64) -> f64 {
    Geodesic::wgs84().inverse(lat1, lon1, lat2, lon2)
}

/// The point `distance_m` from (lat, lon) along azimuth `azimuth_deg` (clockwise from North).
pub fn geodesic_destination(lat: f64, lon: f64, azimuth_deg: f64, distance_m: f64) -> (f64, f64) {
    Geodesic::wgs84().direct(lat, lon, azimuth_deg, distance_m)
}

/// Parses `HH:MM:SS(.sss)`, an ISO time `…THH:MM:SS(.sss)(Z)`, or plain seconds.
fn parse_time(s: &str) -> Option<f64> {
    let s = s.trim();
    if let Ok(v) = s.parse::<f64>() {
        return Some(v);
    }
    let t = s.rsplit_once('T').map_or(s, |(_, t)| t).trim_end_matches('Z');
    let parts: Vec<&str> = t.split(':').collect();
    if parts.len() != 3 {
        return None;
    }
    let h: f64 = parts[0].parse().ok()?;
    let m: f64 = parts[1].parse().ok()?;
    let sec: f64 = parts[2].parse().ok()?;
    Some(h * 3600.0 + m * 60.0 + sec)
}

/// Reads a points CSV. The header names the columns; `lat` and `lon` are required, `u`, `v`
/// and `timestamp` (or `t`) optional. Blank lines and lines starting with `#` are skipped.
pub fn read_csv(path: &Path) -> Result<Vec<GpsPoint>, GpsError> {
    let text = std::fs::read_to_string(path).map_err(|e| err(path, 0, e.to_string()))?;
    parse_csv(&text, path)
}

pub fn parse_csv(text: &str, path: &Path) -> Result<Vec<GpsPoint>, GpsError> {
    let mut lines = text.lines().enumerate().filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'));
    let (hline, header) = lines.next().ok_or_else(|| err(path, 1, "empty file: a header `lat,lon[,timestamp][,u,v]` is needed"))?;
    let cols: Vec<String> = header.split(',').map(|c| c.trim().to_ascii_lowercase()).collect();
    let col = |names: &[&str]| cols.iter().position(|c| names.contains(&c.as_str()));
    let (lat, lon) = match (col(&["lat", "latitude"]), col(&["lon", "lng", "longitude"])) {
        (Some(a), Some(b)) => (a, b),
        _ => return Err(err(path, hline + 1, format!("header {header:?} must name `lat` and `lon` columns"))),
    };
    let (u, v, t) = (col(&["u"]), col(&["v"]), col(&["timestamp", "t", "time"]));
    if u.is_some() != v.is_some() {
        return Err(err(path, hline + 1, "header names only one of `u` and `v`"));
    }
    let mut out = Vec::new();
    for (i, l) in lines {
        let f: Vec<&str> = l.split(',').map(str::trim).collect();
        if f.len() != cols.len() {
            return Err(err(path, i + 1, format!("{} fields, the header has {}", f.len(), cols.len())));
        }
        let num = |idx: usize, name: &str| -> Result<f64, GpsError> {
            f[idx].parse::<f64>().ok().filter(|x| x.is_finite()).ok_or_else(|| err(path, i + 1, format!("`{name}` = {:?} is not a number", f[idx])))
        };
        let (la, lo) = (num(lat, "lat")?, num(lon, "lon")?);
        if la.abs() > 90.0 || lo.abs() > 180.0 {
            return Err(err(path, i + 1, format!("({la}, {lo}) is not a WGS84 position in degrees")));
        }
        let pixel = match (u, v) {
            (Some(a), Some(b)) => Some((num(a, "u")?, num(b, "v")?)),
            _ => None,
        };
        let t_s = match t {
            Some(ti) => Some(parse_time(f[ti]).ok_or_else(|| err(path, i + 1, format!("`timestamp` = {:?} is neither seconds nor HH:MM:SS", f[ti])))?),
            None => None,
        };
        out.push(GpsPoint { line: i + 1, lat_deg: la, lon_deg: lo, t_s, pixel });
    }
    Ok(out)
}

/// NMEA 0183 `ddmm.mmmm` + hemisphere to degrees.
fn nmea_coord(value: &str, hemi: &str, deg_digits: usize) -> Option<f64> {
    if value.len() < deg_digits + 2 {
        return None;
    }
    let d: f64 = value.get(..deg_digits)?.parse().ok()?;
    let m: f64 = value.get(deg_digits..)?.parse().ok()?;
    if m >= 60.0 {
        return None;
    }
    let v = d + m / 60.0;
    match hemi {
        "N" | "E" => Some(v),
        "S" | "W" => Some(-v),
        _ => None,
    }
}

/// Reads an NMEA log: RMC sentences (status A) and GGA sentences (fix quality > 0) give fixes;
/// a sentence with a bad checksum or malformed field is an error naming its line; other
/// sentence types are skipped. Fixes at the same time from RMC and GGA count once.
pub fn read_nmea(path: &Path) -> Result<Vec<GpsPoint>, GpsError> {
    let text = std::fs::read_to_string(path).map_err(|e| err(path, 0, e.to_string()))?;
    parse_nmea(&text, path)
}

pub fn parse_nmea(text: &str, path: &Path) -> Result<Vec<GpsPoint>, GpsError> {
    let mut out: Vec<GpsPoint> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let l = raw.trim();
        if l.is_empty() {
            continue;
        }
        let n = i + 1;
        let body = l.strip_prefix('$').ok_or_else(|| err(path, n, "an NMEA sentence starts with `$`"))?;
        let (body, checksum) = match body.split_once('*') {
            Some((b, c)) => (b, Some(c)),
            None => (body, None),
        };
        if let Some(c) = checksum {
            let want = u8::from_str_radix(c.trim(), 16).map_err(|_| err(path, n, format!("checksum `{c}` is not hex")))?;
            let got = body.bytes().fold(0u8, |a, b| a ^ b);
            if got != want {
                return Err(err(path, n, format!("checksum {got:02X} ≠ {want:02X}")));
            }
        }
        let f: Vec<&str> = body.split(',').collect();
        let kind = f[0].get(2..).unwrap_or("");
        let (time, lat, lat_h, lon, lon_h, valid) = match kind {
            "RMC" if f.len() >= 7 => (f[1], f[3], f[4], f[5], f[6], f[2] == "A"),
            "GGA" if f.len() >= 7 => (f[1], f[2], f[3], f[4], f[5], f[6].parse::<u8>().unwrap_or(0) > 0),
            "RMC" | "GGA" => return Err(err(path, n, format!("{kind} sentence with {} fields", f.len()))),
            _ => continue,
        };
        if !valid {
            continue;
        }
        let t = parse_nmea_time(time).ok_or_else(|| err(path, n, format!("time `{time}` is not hhmmss.ss")))?;
        let la = nmea_coord(lat, lat_h, 2).ok_or_else(|| err(path, n, format!("latitude `{lat},{lat_h}` is not ddmm.mmmm,N|S")))?;
        let lo = nmea_coord(lon, lon_h, 3).ok_or_else(|| err(path, n, format!("longitude `{lon},{lon_h}` is not dddmm.mmmm,E|W")))?;
        if out.last().is_some_and(|p| p.t_s == Some(t)) {
            continue;
        }
        out.push(GpsPoint { line: n, lat_deg: la, lon_deg: lo, t_s: Some(t), pixel: None });
    }
    Ok(out)
}

fn parse_nmea_time(s: &str) -> Option<f64> {
    if s.len() < 6 {
        return None;
    }
    let h: f64 = s.get(0..2)?.parse().ok()?;
    let m: f64 = s.get(2..4)?.parse().ok()?;
    let sec: f64 = s.get(4..)?.parse().ok()?;
    (h < 24.0 && m < 60.0 && sec < 61.0).then_some(h * 3600.0 + m * 60.0 + sec)
}

/// Reads CSV or NMEA by content: a first non-blank line starting with `$` means NMEA.
pub fn read_any(path: &Path) -> Result<Vec<GpsPoint>, GpsError> {
    let text = std::fs::read_to_string(path).map_err(|e| err(path, 0, e.to_string()))?;
    if text.lines().find(|l| !l.trim().is_empty()).is_some_and(|l| l.trim_start().starts_with('$')) {
        parse_nmea(&text, path)
    } else {
        parse_csv(&text, path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geodesy_against_known_distances() {
        // Karney's test: JFK to LHR... here two classic pairs with published WGS84 values.
        // 1° of latitude at the equator on WGS84: 110 574.389 m.
        assert!((geodesic_distance_m(0.0, 0.0, 1.0, 0.0) - 110_574.389).abs() < 0.01);
        // 1° of longitude on the equator: 111 319.491 m.
        assert!((geodesic_distance_m(0.0, 0.0, 0.0, 1.0) - 111_319.491).abs() < 0.01);
        let (lat, lon) = geodesic_destination(52.2671, 10.521, 90.0, 120.0);
        assert!((geodesic_distance_m(52.2671, 10.521, lat, lon) - 120.0).abs() < 1e-6);
    }

    #[test]
    fn csv_with_pixels_and_errors_naming_lines() {
        let p = Path::new("pts.csv");
        let ok = "lat,lon,u,v\n# comment\n52.1,10.2,300,200\n\n52.2,10.3,310.5,180\n";
        let v = parse_csv(ok, p).unwrap();
        assert_eq!(v.len(), 2);
        assert_eq!(v[1].line, 5);
        assert_eq!(v[1].pixel, Some((310.5, 180.0)));
        for (text, needle) in [
            ("lat,lon\n52.1,abc\n", "pts.csv:2: `lon`"),
            ("lat,lon,u,v\n52.1,10.2,3\n", "pts.csv:2: 3 fields"),
            ("x,y\n1,2\n", "pts.csv:1: header"),
            ("lat,lon\n152.1,10.2\n", "pts.csv:2"),
            ("lat,lon,u\n1,2,3\n", "only one of `u` and `v`"),
            ("lat,lon,timestamp\n1,2,noon\n", "pts.csv:2: `timestamp`"),
            ("", "empty file"),
        ] {
            let e = parse_csv(text, p).unwrap_err().to_string();
            assert!(e.contains(needle), "{needle}: {e}");
        }
        let t = parse_csv("lat,lon,timestamp\n1,2,12:00:01.5\n1,2,2026-12-14T12:00:02Z\n", p).unwrap();
        assert_eq!((t[0].t_s, t[1].t_s), (Some(43_201.5), Some(43_202.0)));
    }

    #[test]
    fn nmea_rmc_gga_and_malformed_lines() {
        let p = Path::new("drive.nmea");
        let log = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6A\n\
                   $GPGGA,123520,4807.040,N,01131.010,E,1,08,0.9,545.4,M,46.9,M,,*43\n\
                   $GPGSV,3,1,11,03,03,111,00,04,15,270,00,06,01,010,00,13,06,292,00*74\n\
                   $GNRMC,123521,V,4807.040,N,01131.010,E,,,230394,,*11\n";
        let v = parse_nmea(log, p).unwrap();
        assert_eq!(v.len(), 2, "{v:?}");
        assert!((v[0].lat_deg - (48.0 + 7.038 / 60.0)).abs() < 1e-9);
        assert!((v[0].lon_deg - (11.0 + 31.0 / 60.0)).abs() < 1e-9);
        assert_eq!(v[0].t_s, Some(12.0 * 3600.0 + 35.0 * 60.0 + 19.0));
        let bad_sum = "$GPRMC,123519,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W*6B\n";
        assert!(parse_nmea(bad_sum, p).unwrap_err().to_string().contains("drive.nmea:1: checksum"));
        let bad_lat = "$GPRMC,123519,A,48x7.038,N,01131.000,E,022.4,084.4,230394,003.1,W\n";
        assert!(parse_nmea(&format!("\n{bad_lat}"), p).unwrap_err().to_string().contains("drive.nmea:2: latitude"));
        assert!(parse_nmea("GPRMC,1\n", p).unwrap_err().to_string().contains("starts with `$`"));
        assert!(parse_nmea("$GPRMC,1,A\n", p).unwrap_err().to_string().contains("fields"));
    }
}
