//! ETSI ITS units and time, in one place for the whole workspace.
//!
//! Every conversion between SI values and the integer encodings of ETSI TS 102 894-2 (CDD)
//! lives here, so that the CPM, CAM and DENM builders cannot disagree on a scale factor; so do
//! the wall-clock conversions every other module needs (Unix milliseconds, RFC 3339 text), so
//! that no module does its own epoch arithmetic.
//! Values outside a data element's range are clamped to the range's "out of range" value
//! where the CDD defines one, or to the nearest valid value otherwise; never a panic.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// Time since the Unix epoch of a wall-clock instant (zero before 1970: a clock that far off is
/// a fault the callers report elsewhere, not a reason to panic).
pub fn unix_duration(t: SystemTime) -> Duration {
    t.duration_since(UNIX_EPOCH).unwrap_or(Duration::ZERO)
}

/// Whole Unix milliseconds of a wall-clock instant (truncated, as TimestampIts is).
pub fn unix_ms(t: SystemTime) -> u64 {
    unix_duration(t).as_millis() as u64
}

/// The wall-clock instant of Unix milliseconds.
pub fn from_unix_ms(ms: u64) -> SystemTime {
    UNIX_EPOCH + Duration::from_millis(ms)
}

/// RFC 3339 UTC with milliseconds, e.g. `2026-12-14T05:06:43.123Z` (via `humantime`).
pub fn rfc3339_millis(t: SystemTime) -> String {
    humantime::format_rfc3339_millis(t).to_string()
}

/// Unix time of the ITS epoch, 2004-01-01T00:00:00 UTC (TS 102 894-2, DE_TimestampIts).
pub const ITS_EPOCH_UNIX_S: u64 = 1_072_915_200;

/// Leap seconds inserted since the ITS epoch, as the Unix time (seconds, UTC) just after each
/// one. TimestampIts counts elapsed SI milliseconds (TAI-like), so each leap second adds 1000 ms
/// to the naive UTC difference. Source: IERS Bulletin C; none announced after 2016-12-31.
const LEAP_SECONDS_AFTER_2004_UNIX_S: [u64; 5] = [
    1_136_073_600, // 2006-01-01 (leap second 2005-12-31T23:59:60)
    1_230_768_000, // 2009-01-01
    1_341_100_800, // 2012-07-01
    1_435_708_800, // 2015-07-01
    1_483_228_800, // 2017-01-01
];

/// Largest TimestampIts value (42 bits, 0..4398046511103).
pub const TIMESTAMP_ITS_MAX: u64 = 4_398_046_511_103;

/// Milliseconds since 2004-01-01T00:00:00.000 UTC, leap seconds counted (DE_TimestampIts).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, serde::Serialize, serde::Deserialize)]
pub struct TimestampIts(pub u64);

impl TimestampIts {
    /// Converts a UTC wall-clock time. Times before the ITS epoch map to 0.
    pub fn from_system_time(t: SystemTime) -> Self {
        Self::from_unix_ms(unix_ms(t))
    }

    /// Converts Unix milliseconds (UTC, POSIX: no leap seconds) to TimestampIts.
    pub fn from_unix_ms(unix_ms: u64) -> Self {
        let epoch_ms = ITS_EPOCH_UNIX_S * 1000;
        if unix_ms < epoch_ms {
            return Self(0);
        }
        let leaps = LEAP_SECONDS_AFTER_2004_UNIX_S.iter().filter(|&&s| unix_ms >= s * 1000).count() as u64;
        Self(((unix_ms - epoch_ms) + leaps * 1000).min(TIMESTAMP_ITS_MAX))
    }

    /// Back to Unix milliseconds (UTC). Inverse of [`TimestampIts::from_unix_ms`] except inside a
    /// leap second itself, which POSIX time cannot name.
    pub fn to_unix_ms(self) -> u64 {
        let epoch_ms = ITS_EPOCH_UNIX_S * 1000;
        let mut unix_ms = self.0 + epoch_ms;
        // Walk the table: each leap second already passed in TAI pushes UTC back one second.
        let mut leaps = 0u64;
        for &s in LEAP_SECONDS_AFTER_2004_UNIX_S.iter() {
            if unix_ms.saturating_sub((leaps + 1) * 1000) >= s * 1000 {
                leaps += 1;
            }
        }
        unix_ms -= leaps * 1000;
        unix_ms
    }

    pub fn to_system_time(self) -> SystemTime {
        from_unix_ms(self.to_unix_ms())
    }

    /// generationDeltaTime = TimestampIts mod 65 536 (EN 302 637-2 §B.3, CAM; also DENM/CPM v1).
    pub fn generation_delta_time(self) -> u16 {
        (self.0 % 65_536) as u16
    }

    /// The full timestamp of a generationDeltaTime (TimestampIts mod 65 536) seen at `reference`
    /// (EN 302 637-2 §B.3): the latest time at most `future_ms` after `reference` whose remainder
    /// is `gdt`. A message can be at most ~65 s old before the remainder wraps.
    pub fn resolve_generation_delta_time(gdt: u16, reference: TimestampIts, future_ms: u64) -> TimestampIts {
        let limit = reference.0 + future_ms;
        let candidate = limit - limit % 65_536 + gdt as u64;
        TimestampIts(if candidate > limit { candidate.saturating_sub(65_536) } else { candidate })
    }

    /// Signed difference `self - other` in milliseconds.
    pub fn delta_ms(self, other: TimestampIts) -> i64 {
        self.0 as i64 - other.0 as i64
    }
}

/// WGS84 latitude in degrees to DE_Latitude (0.1 microdegree; 900000001 = unavailable).
pub fn latitude_to_etsi(lat_deg: f64) -> i32 {
    if !lat_deg.is_finite() || lat_deg.abs() > 90.0 {
        return 900_000_001;
    }
    (lat_deg * 1e7).round() as i32
}

/// WGS84 longitude in degrees to DE_Longitude (0.1 microdegree; 1800000001 = unavailable).
pub fn longitude_to_etsi(lon_deg: f64) -> i32 {
    if !lon_deg.is_finite() || lon_deg.abs() > 180.0 {
        return 1_800_000_001;
    }
    (lon_deg * 1e7).round() as i32
}

/// DE_Latitude / DE_Longitude back to degrees; `None` for the "unavailable" values.
pub fn latitude_from_etsi(v: i32) -> Option<f64> {
    (v != 900_000_001).then_some(v as f64 * 1e-7)
}
pub fn longitude_from_etsi(v: i32) -> Option<f64> {
    (v != 1_800_000_001).then_some(v as f64 * 1e-7)
}

/// Metres to 0.01 m, clamped to `[min, max]` (e.g. CartesianCoordinateLarge -131072..131071).
pub fn metres_to_cm(m: f64, min: i32, max: i32) -> i32 {
    if !m.is_finite() {
        return if m > 0.0 { max } else { min };
    }
    ((m * 100.0).round() as i64).clamp(min as i64, max as i64) as i32
}

/// Speed in m/s to DE_SpeedValue (0.01 m/s, 0..16382; 16383 = unavailable).
pub fn speed_to_etsi(speed_mps: f64) -> u16 {
    if !speed_mps.is_finite() {
        return 16_383;
    }
    ((speed_mps.abs() * 100.0).round() as i64).clamp(0, 16_382) as u16
}
pub fn speed_from_etsi(v: u16) -> Option<f64> {
    (v != 16_383).then_some(v as f64 / 100.0)
}

/// Signed velocity component in m/s to DE_VelocityComponentValue (0.01 m/s, -16383..16382;
/// 16383 = unavailable).
pub fn velocity_component_to_etsi(v_mps: f64) -> i16 {
    if !v_mps.is_finite() {
        return 16_383;
    }
    ((v_mps * 100.0).round() as i64).clamp(-16_383, 16_382) as i16
}

/// Heading in degrees (clockwise from WGS84 North) to DE_HeadingValue / Wgs84AngleValue
/// (0.1 degree, 0..3599; 3601 = unavailable).
pub fn heading_to_etsi(heading_deg: f64) -> u16 {
    if !heading_deg.is_finite() {
        return 3_601;
    }
    let h = heading_deg.rem_euclid(360.0);
    ((h * 10.0).round() as u16) % 3_600
}
pub fn heading_from_etsi(v: u16) -> Option<f64> {
    (v < 3_600).then_some(v as f64 / 10.0)
}

/// Cartesian angle (0.1 degree, 0..3599, counter-clockwise from the x axis as in the CDD's
/// CartesianAngleValue; 3601 = unavailable).
pub fn cartesian_angle_to_etsi(angle_deg: f64) -> u16 {
    heading_to_etsi(angle_deg)
}

/// A received confidence code in `unit` steps: `unavailable` reads as NaN (JSON `null`), so that
/// no receiver mistakes it for a number; `out_of_range` ("more than the largest step") reads as
/// +∞: the sender said only that its interval is wider than the code can carry, so the one
/// bound a receiver may use is none (CDD V2.2.1, e.g. SpeedConfidence 126 "outOfRange").
/// Reading it as its lower bound would make the receiver surer than the sender.
pub fn confidence_from_etsi(code: u16, unit: f64, out_of_range: u16, unavailable: u16) -> f64 {
    if code == unavailable {
        f64::NAN
    } else if code == out_of_range {
        f64::INFINITY
    } else {
        code as f64 * unit
    }
}

/// DE_SemiAxisLength (0.01 m; 4094 = out of range, 4095 = unavailable) in metres.
pub fn semi_axis_from_etsi(code: u16) -> f64 {
    confidence_from_etsi(code, 0.01, 4094, 4095)
}

/// A 95 % confidence in metres to a CDD confidence in `unit_m` steps: the smallest n with
/// confidence ≤ n·unit (the CDD's "equal to or less than n × unit"), `out_of_range` above
/// `max_n`, `unavailable` for a value that is not known (NaN or negative).
pub fn confidence_to_etsi(conf: f64, unit: f64, max_n: u16, out_of_range: u16, unavailable: u16) -> u16 {
    if !(conf >= 0.0) {
        return unavailable;
    }
    if !conf.is_finite() {
        return out_of_range;
    }
    // A hair of tolerance so that 0.5 m in 0.01 m steps is 50, not 51.
    let n = (conf / unit - 1e-9).ceil().max(1.0);
    if n > max_n as f64 {
        out_of_range
    } else {
        n as u16
    }
}

/// The CartesianAngle (degrees, counter-clockwise from East) of a direction (East, North).
pub fn cartesian_from_vector(east: f64, north: f64) -> f64 {
    north.atan2(east).to_degrees().rem_euclid(360.0)
}

/// Seconds to whole milliseconds, clamped to `[min, max]`.
pub fn seconds_to_ms(s: f64, min: i64, max: i64) -> i64 {
    if !s.is_finite() {
        return if s > 0.0 { max } else { min };
    }
    ((s * 1000.0).round() as i64).clamp(min, max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn confidences_round_up_and_use_the_special_codes() {
        // CoordinateConfidence: 0.01 m steps, 1..4094, 4095 out of range, 4096 unavailable.
        assert_eq!(confidence_to_etsi(0.5, 0.01, 4094, 4095, 4096), 50);
        assert_eq!(confidence_to_etsi(0.501, 0.01, 4094, 4095, 4096), 51);
        assert_eq!(confidence_to_etsi(0.0, 0.01, 4094, 4095, 4096), 1);
        assert_eq!(confidence_to_etsi(41.0, 0.01, 4094, 4095, 4096), 4095);
        assert_eq!(confidence_to_etsi(f64::NAN, 0.01, 4094, 4095, 4096), 4096);
        // SpeedConfidence: 0.01 m/s steps, 1..125, 126 out of range, 127 unavailable.
        assert_eq!(confidence_to_etsi(1.3, 0.01, 125, 126, 127), 126);
        // ... and back: out of range is unbounded, never its lower bound; unavailable is NaN.
        assert_eq!(confidence_from_etsi(126, 0.01, 126, 127), f64::INFINITY);
        assert!(confidence_from_etsi(127, 0.01, 126, 127).is_nan());
        assert_eq!(confidence_from_etsi(125, 0.01, 126, 127), 1.25);
        assert_eq!(semi_axis_from_etsi(4094), f64::INFINITY);
        assert_eq!(cartesian_from_vector(0.0, 1.0), 90.0);
        assert_eq!(cartesian_from_vector(-1.0, 0.0), 180.0);
    }

    #[test]
    fn generation_delta_time_resolves_against_the_receive_time() {
        let rx = TimestampIts(10 * 65_536 + 1_000);
        // Sent 400 ms before the receive time.
        assert_eq!(TimestampIts::resolve_generation_delta_time(600, rx, 100).0, 10 * 65_536 + 600);
        // Sent just before the remainder wrapped.
        assert_eq!(TimestampIts::resolve_generation_delta_time(65_000, rx, 100).0, 9 * 65_536 + 65_000);
        // 50 ms "in the future" (clock offset) stays in the future, within the tolerance.
        assert_eq!(TimestampIts::resolve_generation_delta_time(1_050, rx, 100).0, 10 * 65_536 + 1_050);
        // Beyond the tolerance it is taken as 65.5 s old.
        assert_eq!(TimestampIts::resolve_generation_delta_time(1_200, rx, 100).0, 9 * 65_536 + 1_200);
    }

    #[test]
    fn rfc3339_of_known_instants() {
        assert_eq!(rfc3339_millis(from_unix_ms(1_797_206_400_123)), "2026-12-14T00:00:00.123Z");
        assert_eq!(rfc3339_millis(UNIX_EPOCH + Duration::from_secs(951_782_400)), "2000-02-29T00:00:00.000Z"); // leap day
        assert_eq!(unix_ms(from_unix_ms(42)), 42);
        assert_eq!(unix_ms(UNIX_EPOCH - Duration::from_secs(1)), 0);
    }

    #[test]
    fn its_epoch_is_zero() {
        assert_eq!(TimestampIts::from_unix_ms(ITS_EPOCH_UNIX_S * 1000).0, 0);
    }

    /// TS 102 894-2 V2.2.1, DE_TimestampIts: "the timestamp value of 2007-01-01T00:00:00.000Z
    /// is 94 694 401 000 milliseconds, which includes one leap second insertion since 2004".
    #[test]
    fn cdd_worked_example_2007() {
        let unix_2007 = 1_167_609_600_000u64; // 2007-01-01T00:00:00Z
        assert_eq!(TimestampIts::from_unix_ms(unix_2007).0, 94_694_401_000);
        assert_eq!(TimestampIts(94_694_401_000).to_unix_ms(), unix_2007);
    }

    /// 2026-12-14T00:00:00Z: 8383 days after 2004-01-01 plus 5 leap seconds.
    #[test]
    fn today_has_five_leap_seconds() {
        let unix = 1_797_206_400_000u64;
        let days = (unix / 1000 - ITS_EPOCH_UNIX_S) / 86_400;
        assert_eq!(days, 8_383);
        let its = TimestampIts::from_unix_ms(unix);
        assert_eq!(its.0, days * 86_400_000 + 5_000);
        assert_eq!(its.to_unix_ms(), unix);
    }

    #[test]
    fn generation_delta_time_wraps() {
        assert_eq!(TimestampIts(65_536 * 3 + 17).generation_delta_time(), 17);
        assert_eq!(TimestampIts(94_694_401_000).generation_delta_time(), (94_694_401_000u64 % 65_536) as u16);
    }

    #[test]
    fn positions_and_units() {
        assert_eq!(latitude_to_etsi(52.520_008), 525_200_080);
        assert_eq!(longitude_to_etsi(-13.404_954), -134_049_540);
        assert_eq!(latitude_to_etsi(f64::NAN), 900_000_001);
        assert!((latitude_from_etsi(525_200_080).unwrap() - 52.520_008).abs() < 1e-12);
        assert_eq!(metres_to_cm(12.345, -131_072, 131_071), 1_235);
        assert_eq!(metres_to_cm(5_000.0, -131_072, 131_071), 131_071);
        assert_eq!(speed_to_etsi(9.35), 935);
        assert_eq!(speed_to_etsi(-3.0), 300);
        assert_eq!(speed_to_etsi(1e9), 16_382);
        assert_eq!(velocity_component_to_etsi(-12.5), -1_250);
        assert_eq!(heading_to_etsi(-90.0), 2_700);
        assert_eq!(heading_to_etsi(359.99), 0);
        assert_eq!(heading_from_etsi(3_601), None);
    }
}
