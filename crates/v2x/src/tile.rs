//! Geographic tiles for broker topics: the quadkey of the Bing Maps tile system (Web Mercator,
//! EPSG:3857; the same tiles as OpenStreetMap's `z/x/y`). A tile at zoom `z` is named by `z`
//! digits 0–3, each digit choosing one quarter of its parent, so a tile's key is a prefix of
//! every key inside it. As topic levels (`1/2/0/3/…`) that makes "everything in this area" a
//! single MQTT wildcard subscription (`its/v1/cpm/1/2/0/#`), at whatever zoom the subscriber
//! wants, coarser than the publisher's.
//!
//! Default zoom: 16 — a tile is 611 m × 611 m at the equator, 376 m wide at 52° N. That is about
//! the reach of a pole's two cameras (≈ 120 m each way), so a pole's messages sit in one tile
//! and a robot's area of interest (Zone of Danger plus approach, a few hundred metres) is a
//! handful of tiles.

/// The zoom level the topics use unless a site configures another.
pub const DEFAULT_ZOOM: u8 = 16;
/// Deepest zoom accepted (Bing's maximum level of detail: 23; 2.4 cm tiles at 23 are useless).
pub const MAX_ZOOM: u8 = 23;
/// Web Mercator's latitude limit (the map is square there).
const MAX_LAT_DEG: f64 = 85.051_128_78;

/// Tile column and row of a position at `zoom` (x East from 180° W, y South from the top).
pub fn tile_xy(lat_deg: f64, lon_deg: f64, zoom: u8) -> (u32, u32) {
    let n = (1u64 << zoom) as f64;
    let lat = lat_deg.clamp(-MAX_LAT_DEG, MAX_LAT_DEG).to_radians();
    let x = (lon_deg.clamp(-180.0, 180.0) + 180.0) / 360.0 * n;
    let y = (1.0 - (lat.tan() + 1.0 / lat.cos()).ln() / std::f64::consts::PI) / 2.0 * n;
    let last = n - 1.0;
    (x.floor().clamp(0.0, last) as u32, y.floor().clamp(0.0, last) as u32)
}

/// The quadkey of tile (x, y) at `zoom`: one digit per level, most significant first
/// (digit = x bit + 2 × y bit).
pub fn quadkey_of_tile(x: u32, y: u32, zoom: u8) -> String {
    (1..=zoom)
        .rev()
        .map(|level| {
            let mask = 1u32 << (level - 1);
            let digit = u8::from(x & mask != 0) + 2 * u8::from(y & mask != 0);
            char::from(b'0' + digit)
        })
        .collect()
}

/// The quadkey of the tile a position lies in.
pub fn quadkey(lat_deg: f64, lon_deg: f64, zoom: u8) -> String {
    let (x, y) = tile_xy(lat_deg, lon_deg, zoom);
    quadkey_of_tile(x, y, zoom)
}

/// A quadkey as topic levels: `"1203"` → `"1/2/0/3"`.
pub fn topic_levels(quadkey: &str) -> String {
    let mut out = String::with_capacity(quadkey.len() * 2);
    for (i, c) in quadkey.chars().enumerate() {
        if i > 0 {
            out.push('/');
        }
        out.push(c);
    }
    out
}

/// The quadkeys at `zoom` of every tile that overlaps the box [south, north] × [west, east],
/// with each complete set of four siblings merged into their parent (so that a subscriber
/// needs as few wildcards as possible). `None` when that would be more than `max_tiles` tiles
/// (a box too big for the zoom).
pub fn tiles_covering(
    south_deg: f64,
    west_deg: f64,
    north_deg: f64,
    east_deg: f64,
    zoom: u8,
    max_tiles: usize,
) -> Option<Vec<String>> {
    let (x0, y0) = tile_xy(north_deg, west_deg, zoom);
    let (x1, y1) = tile_xy(south_deg, east_deg, zoom);
    let count = (x1 as u64 - x0 as u64 + 1) * (y1 as u64 - y0 as u64 + 1);
    if count > max_tiles as u64 {
        return None;
    }
    let mut keys: std::collections::BTreeSet<String> =
        (y0..=y1).flat_map(|y| (x0..=x1).map(move |x| quadkey_of_tile(x, y, zoom))).collect();
    // Merge siblings bottom-up: a parent whose four children are all present replaces them.
    loop {
        let parents: Vec<String> = keys
            .iter()
            .filter(|k| k.len() > 1 && k.ends_with('0'))
            .map(|k| k[..k.len() - 1].to_string())
            .filter(|p| (b'1'..=b'3').all(|d| keys.contains(&format!("{p}{}", char::from(d)))))
            .collect();
        if parents.is_empty() {
            break;
        }
        for p in parents {
            for d in b'0'..=b'3' {
                keys.remove(&format!("{p}{}", char::from(d)));
            }
            keys.insert(p);
        }
    }
    Some(keys.into_iter().collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadkeys_match_the_bing_maps_reference() {
        // Bing Maps Tile System (MSDN, "Bing Maps Tile System"): tile (3, 5) at level 3 is "213".
        assert_eq!(quadkey_of_tile(3, 5, 3), "213");
        // OSM's tile of Brunswick centre (52.2689 N, 10.5268 E) at z16 is x 34684, y 21567
        // (OSM wiki "Slippy map tilenames": x = ⌊(lon+180)/360·2^z⌋, y = ⌊(1 − asinh(tan lat)/π)/2·2^z⌋).
        assert_eq!(tile_xy(52.2689, 10.5268, 16), (34684, 21567));
        assert_eq!(quadkey(52.2689, 10.5268, 16).len(), 16);
        // A tile's key is a prefix of the key of any point inside it.
        let fine = quadkey(52.2689, 10.5268, 20);
        assert!(fine.starts_with(&quadkey(52.2689, 10.5268, 12)));
        assert_eq!(topic_levels("1203"), "1/2/0/3");
    }

    #[test]
    fn covering_tiles_merge_complete_siblings() {
        // A box strictly inside one z16 tile needs just that tile.
        let one = tiles_covering(52.2688, 10.5267, 52.2689, 10.5268, 16, 64).unwrap();
        assert_eq!(one, vec![quadkey(52.2689, 10.5268, 16)]);
        // A whole z15 tile's box becomes the z15 key itself.
        let parent = quadkey(52.2689, 10.5268, 15);
        let (x, y) = tile_xy(52.2689, 10.5268, 15);
        let n = (1u64 << 15) as f64;
        let lon = |x: f64| x / n * 360.0 - 180.0;
        let lat = |y: f64| (std::f64::consts::PI * (1.0 - 2.0 * y / n)).sinh().atan().to_degrees();
        let eps = 1e-7;
        let all = tiles_covering(
            lat(y as f64 + 1.0) + eps,
            lon(x as f64) + eps,
            lat(y as f64) - eps,
            lon(x as f64 + 1.0) - eps,
            16,
            64,
        )
        .unwrap();
        assert_eq!(all, vec![parent]);
        assert!(tiles_covering(40.0, 0.0, 60.0, 20.0, 16, 64).is_none());
    }
}
