"""Where the demo's CPM objects lie across the road, against the lanes each camera was calibrated
on, from the pcap alone (independent of the product's geometry code): the calibration points
(calibration/<camera>-points.csv: lat, lon, lane) give each camera's road axis (a line fitted
through them) and its lane band (lane centres ± half the lane spacing); every object decoded
with asn1tools is placed in WGS84 from the CPM's reference position and compared with its
sensor's band. A report for issue 27, not a test: it prints and always exits 0.

    polecam run --config configs/demo.toml --frames 300 --fast --obu udp://127.0.0.1:9 --pcap P
    python3 tests/conformance/lanes_report.py ../shared/asn1 P
"""
import csv
import math
import os
import statistics
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import demo_pcap  # noqa: E402  (the same GN walker and asn1tools set as the conformance test)

EARTH_RADIUS_M = 6371008.8
# configs/demo.toml: sensor_id 1 is the left camera, 2 the right one.
SENSOR_POINTS = {1: "left-points.csv", 2: "right-points.csv"}


class RoadAxis:
    """The line fitted (total least squares) through one camera's calibration points, and the
    lateral band their lanes cover."""

    def __init__(self, path):
        rows = list(csv.reader(line for line in open(path) if not line.startswith("#")))[1:]
        pts = [(float(lat), float(lon), int(lane)) for lat, lon, _, _, lane in rows]
        self.lat0, self.lon0 = pts[0][0], pts[0][1]
        xy = [self.local(lat, lon) for lat, lon, _ in pts]
        self.mx, self.my = statistics.mean(p[0] for p in xy), statistics.mean(p[1] for p in xy)
        sxx = sum((x - self.mx) ** 2 for x, _ in xy)
        syy = sum((y - self.my) ** 2 for _, y in xy)
        sxy = sum((x - self.mx) * (y - self.my) for x, y in xy)
        a = 0.5 * math.atan2(2 * sxy, sxx - syy)
        self.ux, self.uy = math.cos(a), math.sin(a)
        by_lane = {}
        for (lat, lon, lane) in pts:
            by_lane.setdefault(lane, []).append(self.lateral_m(lat, lon))
        centres = sorted(statistics.mean(v) for v in by_lane.values())
        self.spacing_m = statistics.median(b - a for a, b in zip(centres, centres[1:])) if len(centres) > 1 else 3.5
        self.lanes = len(centres)
        self.band_m = (centres[0] - self.spacing_m / 2, centres[-1] + self.spacing_m / 2)

    def local(self, lat, lon):
        return (math.radians(lon - self.lon0) * EARTH_RADIUS_M * math.cos(math.radians(self.lat0)), math.radians(lat - self.lat0) * EARTH_RADIUS_M)

    def lateral_m(self, lat, lon):
        x, y = self.local(lat, lon)
        return -(x - self.mx) * self.uy + (y - self.my) * self.ux


def main():
    asn1, pcap = sys.argv[1], sys.argv[2]
    axes = {sid: RoadAxis(os.path.join(HERE, "../../calibration", f)) for sid, f in SENSOR_POINTS.items()}
    db = demo_pcap.compile_sets(asn1)["CPM"]
    lateral = {sid: [] for sid in axes}
    for n, (_, frame) in enumerate(demo_pcap.records(pcap)):
        walked = demo_pcap.walk_gn(frame, demo_pcap.Rules(), n)
        if walked is None:
            continue
        top = db.decode("CollectivePerceptionMessage", walked[2][4:])
        rp = top["payload"]["managementContainer"]["referencePosition"]
        lat_r, lon_r = rp["latitude"] / 1e7, rp["longitude"] / 1e7
        for c in top["payload"]["cpmContainers"]:
            if c["containerId"] != 5:
                continue
            for o in db.decode("PerceivedObjectContainer", c["containerData"])["perceivedObjects"]:
                # x east, y north from the reference position (cm).
                x, y = o["position"]["xCoordinate"]["value"] / 100, o["position"]["yCoordinate"]["value"] / 100
                lat = lat_r + math.degrees(y / EARTH_RADIUS_M)
                lon = lon_r + math.degrees(x / (EARTH_RADIUS_M * math.cos(math.radians(lat_r))))
                for sid in o.get("sensorIdList", []):
                    if sid in axes:
                        lateral[sid].append(axes[sid].lateral_m(lat, lon))
    for sid, v in lateral.items():
        lo, hi = axes[sid].band_m
        outside = sorted(round(x, 1) for x in v if x < lo or x > hi)
        span = f"lateral {min(v):.1f}..{max(v):.1f} m" if v else "no objects"
        print(f"sensor {sid} ({SENSOR_POINTS[sid]}, {axes[sid].lanes} lanes, band {lo:.2f}..{hi:.2f} m): "
              f"{len(outside)} of {len(v)} objects outside; {span}; outside: {outside[:10]}")


if __name__ == "__main__":
    main()
