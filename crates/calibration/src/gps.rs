//! GPS inputs of the calibration wizard: a CSV of points (`lat,lon[,timestamp][,u,v]`, header
//! naming the columns) or an NMEA log (`$GPRMC`, `$GNRMC`, `$GPGGA`, `$GNGGA`, …). Every error
//! names the file and the line.

use std::path::Path;

/// One GPS fix of the test vehicle, optionally with its pixel (bottom-centre) in the frame.
#[derive(Debug, Clone, PartialEq)]
pub struct GpsPoint {
    /// Line in the input file (1-based), for messages.
    pub line: usize,
    pub lat_deg: f64,
    pub lon_deg: f64,
    /// NMEA: seconds since midnight UTC of the log's first day (the RMC dates carry it across
    /// midnight); CSV: as given in the `timestamp` column.
    pub t_s: Option<f64>,
    pub pixel: Option<(f64, f64)>,
    /// CSV `lane`: 0 (or absent) = the calibrated lane the reference line follows; other
    /// integers = lanes beside it (positive to the left of the direction of travel away from
    /// the camera). Points in other lanes feed the ground-plane homography only.
    pub lane: Option<i32>,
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
    let (hline, header) =
        lines.next().ok_or_else(|| err(path, 1, "empty file: a header `lat,lon[,timestamp][,u,v]` is needed"))?;
    let cols: Vec<String> = header.split(',').map(|c| c.trim().to_ascii_lowercase()).collect();
    let col = |names: &[&str]| cols.iter().position(|c| names.contains(&c.as_str()));
    let (lat, lon) = match (col(&["lat", "latitude"]), col(&["lon", "lng", "longitude"])) {
        (Some(a), Some(b)) => (a, b),
        _ => return Err(err(path, hline + 1, format!("header {header:?} must name `lat` and `lon` columns"))),
    };
    let (u, v, t) = (col(&["u"]), col(&["v"]), col(&["timestamp", "t", "time"]));
    let lane_col = col(&["lane"]);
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
            f[idx]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| err(path, i + 1, format!("`{name}` = {:?} is not a number", f[idx])))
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
            Some(ti) => Some(parse_time(f[ti]).ok_or_else(|| {
                err(path, i + 1, format!("`timestamp` = {:?} is neither seconds nor HH:MM:SS", f[ti]))
            })?),
            None => None,
        };
        let lane = match lane_col {
            Some(li) => Some(
                f[li]
                    .parse::<i32>()
                    .map_err(|_| err(path, i + 1, format!("`lane` = {:?} is not an integer", f[li])))?,
            ),
            None => None,
        };
        out.push(GpsPoint { line: i + 1, lat_deg: la, lon_deg: lo, t_s, pixel, lane });
    }
    Ok(out)
}

/// Reads an NMEA log: RMC sentences (status A or D) and GGA sentences (a valid fix quality)
/// give fixes; a sentence with a bad checksum or malformed field is an error naming its line;
/// other sentence types are skipped. Fixes at the same time from RMC and GGA count once.
pub fn read_nmea(path: &Path) -> Result<Vec<GpsPoint>, GpsError> {
    let text = std::fs::read_to_string(path).map_err(|e| err(path, 0, e.to_string()))?;
    parse_nmea(&text, path)
}

/// The day a fix belongs to, counted from the log's first RMC date: RMC sentences carry the
/// date, GGA sentences take the last one seen (and a time of day that jumps back by more than
/// 12 h without a date means midnight was crossed), so a log across midnight UTC stays in order.
#[derive(Default)]
struct NmeaDays {
    first_date: Option<chrono::NaiveDate>,
    day: i64,
    last_time_s: Option<f64>,
}

impl NmeaDays {
    fn seconds(&mut self, date: Option<chrono::NaiveDate>, time_of_day_s: f64) -> f64 {
        match (date, self.first_date) {
            (Some(d), Some(first)) => self.day = (d - first).num_days(),
            (Some(d), None) => self.first_date = Some(d),
            (None, _) if self.last_time_s.is_some_and(|last| time_of_day_s < last - 43_200.0) => self.day += 1,
            (None, _) => {}
        }
        self.last_time_s = Some(time_of_day_s);
        self.day as f64 * 86_400.0 + time_of_day_s
    }
}

/// Which field of an RMC/GGA sentence the parser would have stumbled on, for the message.
fn malformed_field(kind: &str, f: &[&str]) -> Option<String> {
    let (time, lat, lat_h, lon, lon_h) = match kind {
        "RMC" => (f[1], f[3], f[4], f[5], f[6]),
        _ => (f[1], f[2], f[3], f[4], f[5]),
    };
    let number = |v: &str| v.is_empty() || v.parse::<f64>().is_ok();
    if !number(time) {
        return Some(format!("time `{time}` is not hhmmss.ss"));
    }
    if !number(lat) || !["N", "S", ""].contains(&lat_h) {
        return Some(format!("latitude `{lat},{lat_h}` is not ddmm.mmmm,N|S"));
    }
    if !number(lon) || !["E", "W", ""].contains(&lon_h) {
        return Some(format!("longitude `{lon},{lon_h}` is not dddmm.mmmm,E|W"));
    }
    None
}

/// Parses an NMEA log with the `nmea` crate. The framing (`$`, checksum, field count) is
/// checked here first, so that each error names what is wrong on which line.
pub fn parse_nmea(text: &str, path: &Path) -> Result<Vec<GpsPoint>, GpsError> {
    use chrono::Timelike;
    let mut out: Vec<GpsPoint> = Vec::new();
    let mut days = NmeaDays::default();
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
        let got = body.bytes().fold(0u8, |a, b| a ^ b);
        if let Some(c) = checksum {
            let want =
                u8::from_str_radix(c.trim(), 16).map_err(|_| err(path, n, format!("checksum `{c}` is not hex")))?;
            if got != want {
                return Err(err(path, n, format!("checksum {got:02X} ≠ {want:02X}")));
            }
        }
        let f: Vec<&str> = body.split(',').collect();
        let kind = f[0].get(2..).unwrap_or("");
        match kind {
            "RMC" | "GGA" if f.len() < 7 => {
                return Err(err(path, n, format!("{kind} sentence with {} fields", f.len())))
            }
            "RMC" | "GGA" => {}
            _ => continue,
        }
        // The crate wants the checksum; a log without one was accepted above.
        let sentence = format!("${body}*{got:02X}");
        let fix = match nmea::parse_str(&sentence) {
            Ok(nmea::ParseResult::RMC(r)) => (r.status_of_fix != nmea::sentences::rmc::RmcStatusOfFix::Invalid)
                .then_some((r.fix_date, r.fix_time, r.lat, r.lon)),
            Ok(nmea::ParseResult::GGA(g)) => {
                g.fix_type.is_some_and(|t| t.is_valid()).then_some((None, g.fix_time, g.latitude, g.longitude))
            }
            Ok(_) => None,
            Err(e) => {
                return Err(err(path, n, malformed_field(kind, &f).unwrap_or_else(|| format!("{kind} sentence: {e}"))))
            }
        };
        let Some((date, time, lat, lon)) = fix else { continue };
        let (Some(time), Some(la), Some(lo)) = (time, lat, lon) else {
            return Err(err(path, n, format!("{kind} fix without time or position")));
        };
        let time_of_day_s = time.num_seconds_from_midnight() as f64 + time.nanosecond() as f64 * 1e-9;
        let t = days.seconds(date, time_of_day_s);
        if out.last().is_some_and(|p| p.t_s == Some(t)) {
            continue;
        }
        out.push(GpsPoint { line: n, lat_deg: la, lon_deg: lo, t_s: Some(t), pixel: None, lane: None });
    }
    Ok(out)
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

    #[test]
    fn nmea_log_across_midnight_keeps_its_order() {
        // The date field (DDMMYY) moves from 23 to 24 March 1994; a GGA after midnight without a
        // date follows the last RMC's day.
        let p = Path::new("night.nmea");
        let with_sum = |body: &str| format!("${body}*{:02X}\n", body.bytes().fold(0u8, |a, b| a ^ b));
        let log = [
            with_sum("GPRMC,235959,A,4807.038,N,01131.000,E,022.4,084.4,230394,003.1,W"),
            with_sum("GPRMC,000001,A,4807.040,N,01131.010,E,022.4,084.4,240394,003.1,W"),
            with_sum("GPGGA,000002,4807.041,N,01131.011,E,1,08,0.9,545.4,M,46.9,M,,"),
        ]
        .concat();
        let v = parse_nmea(&log, p).unwrap();
        let t: Vec<f64> = v.iter().map(|q| q.t_s.unwrap()).collect();
        assert_eq!(t, vec![86_399.0, 86_401.0, 86_402.0]);
        // Without dates, a time of day that jumps back past midnight still moves forward.
        let log = [
            with_sum("GPGGA,235959,4807.041,N,01131.011,E,1,08,0.9,545.4,M,46.9,M,,"),
            with_sum("GPGGA,000001,4807.041,N,01131.011,E,1,08,0.9,545.4,M,46.9,M,,"),
        ]
        .concat();
        let t: Vec<f64> = parse_nmea(&log, p).unwrap().iter().map(|q| q.t_s.unwrap()).collect();
        assert_eq!(t, vec![86_399.0, 86_401.0]);
    }
}
