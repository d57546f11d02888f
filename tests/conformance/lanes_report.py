"""Where the demo's CPM objects lie across the road, against the lanes each camera was calibrated
on, from the pcap alone (independent of the product's geometry code): the calibration points
(calibration/<camera>-points.csv: lat, lon, lane) give each camera's road axis (a line fitted
through them) and its lane band (lane centres ± half the lane spacing); every object decoded
with asn1tools is placed in WGS84 from the CPM's reference position and compared with its
sensor's band. A report for issue 27, not a test: it prints and always exits 0.

    polecam run --config configs/demo.toml --frames 300 --fast --obu udp://127.0.0.1:9 --pcap P
    python3 tests/conformance/lanes_report.py ../shared/asn1 P
"""
import sys, math, csv, statistics
sys.path.insert(0, __import__('os').path.dirname(__file__))
import demo_pcap as d
R = 6371008.8
def enu(lat, lon, lat0, lon0):
    return (math.radians(lon - lon0) * R * math.cos(math.radians(lat0)), math.radians(lat - lat0) * R)
def band(path):
    pts = [r for r in csv.reader(l for l in open(path) if not l.startswith('#'))][1:]
    pts = [(float(a), float(b), int(l)) for a, b, _, _, l in pts]
    lat0, lon0 = pts[0][0], pts[0][1]
    xy = [enu(a, b, lat0, lon0) + (l,) for a, b, l in pts]
    mx = statistics.mean(p[0] for p in xy); my = statistics.mean(p[1] for p in xy)
    sxx = sum((p[0]-mx)**2 for p in xy); syy = sum((p[1]-my)**2 for p in xy); sxy = sum((p[0]-mx)*(p[1]-my) for p in xy)
    ang = 0.5 * math.atan2(2*sxy, sxx - syy)
    ux, uy = math.cos(ang), math.sin(ang)
    lat_of = lambda x, y: -(x - mx) * uy + (y - my) * ux
    by_lane = {}
    for x, y, l in xy: by_lane.setdefault(l, []).append(lat_of(x, y))
    centres = sorted(statistics.mean(v) for v in by_lane.values())
    w = statistics.median([b - a for a, b in zip(centres, centres[1:])]) if len(centres) > 1 else 3.5
    return (lat0, lon0, mx, my, ux, uy, min(centres) - w / 2, max(centres) + w / 2, w, len(centres))
bands = {1: band(__import__('os').path.join(__import__('os').path.dirname(__file__), '../../calibration/left-points.csv')), 2: band(__import__('os').path.join(__import__('os').path.dirname(__file__), '../../calibration/right-points.csv'))}
print({k: (round(v[6],2), round(v[7],2), round(v[8],2), v[9]) for k, v in bands.items()})
db = d.compile_sets(sys.argv[1])["CPM"]
worst = {1: [], 2: []}
for n, (_, frame) in enumerate(d.records(sys.argv[2])):
    w = d.walk_gn(frame, d.Rules(), n)
    if w is None: continue
    _, _, after = w
    top = db.decode("CollectivePerceptionMessage", after[4:])
    rp = top["payload"]["managementContainer"]["referencePosition"]
    lat_r, lon_r = rp["latitude"] / 1e7, rp["longitude"] / 1e7
    for c in top["payload"]["cpmContainers"]:
        if c["containerId"] != 5: continue
        for o in db.decode("PerceivedObjectContainer", c["containerData"])["perceivedObjects"]:
            x, y = o["position"]["xCoordinate"]["value"] / 100, o["position"]["yCoordinate"]["value"] / 100
            lat = lat_r + math.degrees(y / R); lon = lon_r + math.degrees(x / (R * math.cos(math.radians(lat_r))))
            for sid in o.get("sensorIdList", []):
                b = bands[sid]
                ex, ey = enu(lat, lon, b[0], b[1])
                lat_m = -(ex - b[2]) * b[5] + (ey - b[3]) * b[4]
                worst[sid].append(lat_m)
for sid, v in worst.items():
    lo, hi = bands[sid][6], bands[sid][7]
    out = [x for x in v if x < lo or x > hi]
    print(sid, len(v), 'outside band', len(out), 'range', round(min(v),2) if v else None, round(max(v),2) if v else None, 'band', round(lo,2), round(hi,2), sorted(round(x,1) for x in out)[:10])
