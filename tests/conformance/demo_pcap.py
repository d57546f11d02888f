#!/usr/bin/env python3
"""Conformance of a recorded pole pcap, decoded independently of the product: the Ethernet,
GeoNetworking and BTP headers walked here byte by byte from the standards, the CPMs decoded
by asn1tools over the official ETSI ASN.1 modules (../shared/asn1). Each rule names its clause.

    python3 tests/conformance/demo_pcap.py --asn1 ../shared/asn1 --pcap run.pcap [--pai 1] \
        [--lanes 1=calibration/left-points.csv --lanes 2=calibration/right-points.csv]

Prints one line per rule with its count of violations and exits 1 if any rule is violated.
"""
import argparse
import csv
import math
import statistics
import os
import struct
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "asn1"))
from crosscheck import compile_sets  # noqa: E402  (the same patched ASN.1 set)

ETHERTYPE_GN = 0x8947
BTP_PORT_CPM = 2009
EARTH_RADIUS_M = 6371008.8
# Positions travel in centimetres and the product fits its road line through the calibrated
# lane's points alone (this one through all of them): a stated allowance at the band's edges.
LANE_BAND_TOLERANCE_M = 0.1


class RoadAxis:
    """One camera's road across, from its calibration points alone (lat, lon, lane of each;
    independent of the product's geometry code): the line fitted (total least squares) through
    the calibrated lane's points (lane 0: the other lanes' points cover only part of the range,
    and would tilt a line through all of them), each lane's centre the mean lateral offset of
    its points, and the band from the outermost centres half the median lane spacing farther out."""

    def __init__(self, path):
        rows = list(csv.reader(line for line in open(path) if not line.startswith("#")))[1:]
        pts = [(float(lat), float(lon), int(lane)) for lat, lon, _, _, lane in rows]
        self.lat0, self.lon0 = pts[0][0], pts[0][1]
        xy = [self.local(lat, lon) for lat, lon, lane in pts if lane == 0]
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
        spacing = statistics.median(b - a for a, b in zip(centres, centres[1:])) if len(centres) > 1 else 3.5
        self.lanes = len(centres)
        self.band_m = (centres[0] - spacing / 2, centres[-1] + spacing / 2)

    def local(self, lat, lon):
        return (math.radians(lon - self.lon0) * EARTH_RADIUS_M * math.cos(math.radians(self.lat0)), math.radians(lat - self.lat0) * EARTH_RADIUS_M)

    def lateral_m(self, lat, lon):
        x, y = self.local(lat, lon)
        return -(x - self.mx) * self.uy + (y - self.my) * self.ux

    def holds(self, lat, lon):
        lo, hi = self.band_m
        return lo - LANE_BAND_TOLERANCE_M <= self.lateral_m(lat, lon) <= hi + LANE_BAND_TOLERANCE_M


def records(path):
    b = open(path, "rb").read()
    if struct.unpack("<I", b[:4])[0] != 0xA1B2C3D4:
        raise SystemExit(f"{path}: not a microsecond pcap")
    i = 24
    while i + 16 <= len(b):
        s, us, incl, _ = struct.unpack("<IIII", b[i:i + 16])
        i += 16
        yield s + us / 1e6, b[i:i + incl]
        i += incl


class Rules:
    def __init__(self):
        self.violations = {}
        self.checked = {}

    def check(self, rule, ok, detail):
        self.checked[rule] = self.checked.get(rule, 0) + 1
        if not ok:
            v = self.violations.setdefault(rule, [])
            if len(v) < 5:
                v.append(detail)
            else:
                v.append(None)


def walk_gn(frame, rules, n):
    """EN 302 636-4-1 V1.4.1 §9.6-9.8: basic (4) + common (8) + SHB/GBC extended header."""
    dst, src, ethertype = frame[:6], frame[6:12], struct.unpack(">H", frame[12:14])[0]
    rules.check("Ethernet II EtherType 0x8947 (GeoNetworking)", ethertype == ETHERTYPE_GN, f"packet {n}: 0x{ethertype:04x}")
    gn = frame[14:]
    version, nh_basic = gn[0] >> 4, gn[0] & 0x0F
    rules.check("GN basic header: version 1, next header common (EN 302 636-4-1 §9.6)", version == 1 and nh_basic == 1, f"packet {n}: 0x{gn[0]:02x}")
    nh_common, ht, hst = gn[4] >> 4, gn[5] >> 4, gn[5] & 0x0F
    payload_len = struct.unpack(">H", gn[8:10])[0]
    ext = gn[12:]
    if ht == 5 and hst == 0:  # TSB single hop
        pv, after = ext[:24], ext[28:]
    elif ht == 4:  # GBC
        pv, after = ext[4:28], ext[44:]
    else:
        rules.check("GN header type SHB or GBC", False, f"packet {n}: HT {ht} HST {hst}")
        return None
    rules.check("GN common header: next header BTP-B (§9.7.2)", nh_common == 2, f"packet {n}: NH {nh_common}")
    rules.check("GN payload length = BTP + message (§9.7.2)", payload_len == len(after), f"packet {n}: {payload_len} vs {len(after)}")
    # §6.3 GN_ADDR = M(1) | ST(5) | reserved(10) | MID(48): MID is the link-layer address.
    station_type, mid = pv[0] >> 2 & 0x1F, pv[2:8]
    rules.check("GN address MID = the frame's link-layer source (EN 302 636-4-1 §6.3)", mid == src, f"packet {n}: MID {mid.hex(':')} vs MAC {src.hex(':')}")
    rules.check("GN station type roadSideUnit (15) for the pole", station_type == 15, f"packet {n}: {station_type}")
    pai = pv[20] >> 7
    return dst, pai, after


def sector_contains(shape, x_cm, y_cm):
    """TS 103 324 V2.1.1 RadialShape, about the reference point: range in 0.1 m, angles in 0.1°
    counter-clockwise from East (CartesianAngleValue), from start to end."""
    r_dm = math.hypot(x_cm, y_cm) / 10.0
    a = math.degrees(math.atan2(y_cm, x_cm)) % 360.0
    start, end = shape["horizontalOpeningAngleStart"] / 10.0, shape["horizontalOpeningAngleEnd"] / 10.0
    # 0.1° and 1 cm of rounding on either side.
    in_angle = (a - start + 0.1) % 360.0 <= (end - start) % 360.0 + 0.2
    return r_dm <= shape["range"] + 0.1 and in_angle


def check_cpm(db, cpm, n, rules, seen, axes):
    top = db.decode("CollectivePerceptionMessage", cpm)
    mc = top["payload"]["managementContainer"]
    seg = mc.get("segmentationInfo")
    key = (top["header"]["stationId"], mc["referenceTime"], seg["thisMsgNo"] if seg else 1)
    rules.check("one CPM (segment) per reference time (TS 103 324 §6.1.2: no repeated message)", key not in seen, f"packet {n}: reference time {mc['referenceTime']} again (first in packet {seen.get(key)})")
    seen.setdefault(key, n)
    sensors, objects = {}, []
    rp = mc["referencePosition"]
    lat_r, lon_r = rp["latitude"] / 1e7, rp["longitude"] / 1e7
    for c in top["payload"]["cpmContainers"]:
        if c["containerId"] == 3:
            for s in db.decode("SensorInformationContainer", c["containerData"]):
                sensors[s["sensorId"]] = s
        elif c["containerId"] == 5:
            objects = db.decode("PerceivedObjectContainer", c["containerData"])["perceivedObjects"]
    for o in objects:
        oid = o.get("objectId")
        if "objectAge" in o:
            rules.check("objectAge <= 1500 (CDD V2.2.1: 1500 = observed > 1.5 s)", o["objectAge"] <= 1500, f"packet {n} object {oid}: {o['objectAge']}")
        x, y = o["position"]["xCoordinate"]["value"], o["position"]["yCoordinate"]["value"]
        # x east, y north of the reference position (cm), into WGS84 for the road axis.
        lat = lat_r + math.degrees(y / 100 / EARTH_RADIUS_M)
        lon = lon_r + math.degrees(x / 100 / (EARTH_RADIUS_M * math.cos(math.radians(lat_r))))
        for sid in o.get("sensorIdList", []):
            if sid in axes:
                axis = axes[sid]
                rules.check("object on the road its sensor was calibrated on (its lanes; TS 103 324 §6.1.2: perceived road users)", axis.holds(lat, lon),
                            f"packet {n} object {oid}: lateral {axis.lateral_m(lat, lon):.2f} m, sensor {sid} band {axis.band_m[0]:.2f}..{axis.band_m[1]:.2f} m ({axis.lanes} lanes)")
            s = sensors.get(sid)
            if s is None or s["perceptionRegionShape"][0] != "radial":
                continue
            rules.check("object inside its sensor's declared sector (TS 103 324 §7.6.3 RadialShape)", sector_contains(s["perceptionRegionShape"][1], x, y),
                        f"packet {n} object {oid}: ({x / 100:.1f}, {y / 100:.1f}) m, {math.degrees(math.atan2(y, x)) % 360:.1f} deg, sensor {sid} {s['perceptionRegionShape'][1]}")
    return len(objects)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--asn1", required=True)
    ap.add_argument("--pcap", required=True)
    ap.add_argument("--pai", type=int, choices=[0, 1], help="the position accuracy indicator the pole's survey implies")
    ap.add_argument("--lanes", action="append", default=[], metavar="SENSOR=POINTS.csv",
                    help="a sensor's calibration points (lat,lon,u,v,lane): its objects must lie within those lanes")
    args = ap.parse_args()
    axes = {}
    for spec in args.lanes:
        sid, _, path = spec.partition("=")
        axes[int(sid)] = RoadAxis(path)
    db = compile_sets(args.asn1)["CPM"]
    rules, seen, cpms, objects, last_bytes, identical = Rules(), {}, 0, 0, None, 0
    for n, (_, frame) in enumerate(records(args.pcap)):
        walked = walk_gn(frame, rules, n)
        if walked is None:
            continue
        _, pai, after = walked
        if args.pai is not None:
            rules.check(f"GN PAI = {args.pai} from the survey (EN 302 636-4-1 §9.5.2, itsGnPaiInterval)", pai == args.pai, f"packet {n}: PAI {pai}")
        port = struct.unpack(">H", after[:2])[0]
        if port != BTP_PORT_CPM:
            continue
        cpm = after[4:]
        rules.check("no byte-identical consecutive CPMs", cpm != last_bytes, f"packet {n}")
        last_bytes = cpm
        cpms += 1
        objects += check_cpm(db, cpm, n, rules, seen, axes)
    bad = 0
    for rule, count in rules.checked.items():
        v = rules.violations.get(rule, [])
        bad += len(v)
        print(f"{'ok  ' if not v else 'FAIL'} {rule}: {count} checked, {len(v)} violated" + "".join(f"\n       {d}" for d in v if d))
    print(f"conformance: {cpms} CPMs, {objects} objects, {bad} violations")
    if cpms == 0:
        print("no CPM in the capture")
        sys.exit(1)
    sys.exit(1 if bad else 0)


if __name__ == "__main__":
    main()
