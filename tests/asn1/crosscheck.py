#!/usr/bin/env python3
"""Independent decoder check of our UPER bytes, with Python asn1tools and the official ETSI
ASN.1 modules (../shared/asn1). Nothing of this project's codec is used here.

Input (stdin): a JSON list of cases {"type": "CPM"|"CAM"|"DENM1"|"DENM2", "hex": "...",
"expect": {...}}; `expect` holds the field values the sender put in, in ETSI integer units.
For every case: decode, compare the fields, re-encode and require the very same bytes.
asn1tools does not check `WITH COMPONENTS` rules, so the ones that matter are asserted here.

    python3 tests/asn1/crosscheck.py --asn1 ../shared/asn1 < cases.json
"""
import argparse
import glob
import json
import math
import os
import sys

import asn1tools

# asn1tools 0.169 reads `(unknown|passengerCar..tram|agricultural)` (CDD V2.2.1) as 0..0.
# Substitute the PER-effective range in memory; the files stay untouched.
VEHICLE_SUBCLASS_FIX = ("(unknown|passengerCar..tram|agricultural)", "(0..14)")
VEHICLE_SUBCLASSES = {0, 5, 6, 7, 8, 9, 10, 11, 14}


def read(path):
    with open(path, encoding="utf-8") as f:
        return f.read()


def compile_sets(root):
    cdd2 = read(os.path.join(root, "cdd_ts102894_2_v2.2.1", "ETSI-ITS-CDD.asn"))
    assert cdd2.count(VEHICLE_SUBCLASS_FIX[0]) == 1, "CDD V2.2.1 constraint to patch not found"
    cdd2 = cdd2.replace(*VEHICLE_SUBCLASS_FIX)
    cdd1 = read(os.path.join(root, "cdd_ts102894_2_v1.3.1", "ITS-Container.asn"))
    cpm = [read(p) for p in sorted(glob.glob(os.path.join(root, "cpm_ts103324_v2.1.1", "*.asn")))]
    return {
        "CPM": asn1tools.compile_string(cdd2 + "".join(cpm), "uper"),
        "CAM": asn1tools.compile_string(cdd1 + read(os.path.join(root, "cam_en302637_2_v1.4.1", "CAM-PDU-Descriptions.asn")), "uper"),
        "DENM1": asn1tools.compile_string(cdd1 + read(os.path.join(root, "denm_en302637_3_v1.3.1", "DENM-PDU-Descriptions.asn")), "uper"),
        "DENM2": asn1tools.compile_string(cdd2 + read(os.path.join(root, "denm_ts103831_v2.2.1", "DENM-PDU-Description.asn")), "uper"),
    }


class Mismatch(Exception):
    pass


SKIP = object()


def eq(what, got, want):
    """Fields the caller did not state (want is SKIP) are decoded but not compared."""
    if want is SKIP:
        return
    if got != want:
        raise Mismatch(f"{what}: decoded {got!r}, sent {want!r}")


def near(what, got, want, tol):
    """Integers (or lists of them) equal to within `tol` units; a list element the sender left
    `None` is not compared (a value its rounded record cannot pin down)."""
    if want is SKIP:
        return
    g, w = (got, want) if isinstance(want, list) else ([got], [want])
    if len(g) != len(w) or any(b is not None and abs(a - b) > tol for a, b in zip(g, w)):
        raise Mismatch(f"{what}: decoded {got!r}, sent {want!r} (tolerance {tol})")


def check_cpm(db, data, e):
    # Expectations computed from rounded values (e.g. the pipeline's JSON) may differ by one unit.
    tol = e.get("tolerance", 0)
    top = db.decode("CollectivePerceptionMessage", data)
    reenc = db.encode("CollectivePerceptionMessage", top)
    eq("re-encoded CPM bytes", reenc.hex(), data.hex())
    h = top["header"]
    eq("header.messageId", h["messageId"], 14)
    eq("header.protocolVersion", h["protocolVersion"], 2)
    eq("header.stationId", h["stationId"], e.get("station_id", SKIP))
    mc = top["payload"]["managementContainer"]
    eq("referenceTime", mc["referenceTime"], e.get("reference_time", SKIP))
    eq("referencePosition.latitude", mc["referencePosition"]["latitude"], e.get("lat", SKIP))
    eq("referencePosition.longitude", mc["referencePosition"]["longitude"], e.get("lon", SKIP))
    if "segment" in e:
        seg = mc.get("segmentationInfo")
        eq("segmentationInfo", [seg["thisMsgNo"], seg["totalMsgNo"]] if seg else None, e["segment"])
    containers = top["payload"]["cpmContainers"]
    sensors, objects, rsu = [], [], False
    for c in containers:
        raw = c["containerData"]
        if c["containerId"] == 2:
            # originatingRsuContainer (TS 103 324 V2.1.1 clause 6.1.3.3).
            rsu_c = db.decode("OriginatingRsuContainer", raw)
            eq("re-encoded originating RSU container", db.encode("OriginatingRsuContainer", rsu_c).hex(), raw.hex())
            rsu = True
        elif c["containerId"] == 3:
            sensors = db.decode("SensorInformationContainer", raw)
            eq("re-encoded sensor container", db.encode("SensorInformationContainer", sensors).hex(), raw.hex())
        elif c["containerId"] == 5:
            poc = db.decode("PerceivedObjectContainer", raw)
            eq("re-encoded perceived object container", db.encode("PerceivedObjectContainer", poc).hex(), raw.hex())
            eq("numberOfPerceivedObjects", poc["numberOfPerceivedObjects"], e.get("total_objects", SKIP))
            objects = poc["perceivedObjects"]
    eq("sensor ids", [s["sensorId"] for s in sensors], [s["id"] for s in e["sensors"]] if "sensors" in e else SKIP)
    for s, want in zip(sensors, e.get("sensors", [])):
        eq(f"sensor {want['id']} type", s["sensorType"], want["type"])
        kind, shape = s["perceptionRegionShape"]
        eq(f"sensor {want['id']} shape", kind, "radial")
        eq(f"sensor {want['id']} range", shape["range"], want["range"])
        eq(f"sensor {want['id']} opening", [shape["horizontalOpeningAngleStart"], shape["horizontalOpeningAngleEnd"]], want["opening"])
    eq("originatingRsuContainer present", rsu, e.get("rsu", SKIP))
    # Consistency the standard implies: an object perceived by a sensor of this message lies
    # inside that sensor's declared radial range (range in 0.1 m, positions in 0.01 m).
    ranges = {s["sensorId"]: s["perceptionRegionShape"][1]["range"] * 10 for s in sensors if s["perceptionRegionShape"][0] == "radial"}
    for o in objects:
        r_cm = math.hypot(o["position"]["xCoordinate"]["value"], o["position"]["yCoordinate"]["value"])
        for sid in o.get("sensorIdList", []):
            if sid in ranges and r_cm > ranges[sid] + 1:
                raise Mismatch(f"object {o.get('objectId')}: {r_cm / 100:.2f} m from the reference position, beyond sensor {sid}'s range {ranges[sid] / 100:.1f} m")
        # objectAge counts from the first detection to the reference time, so it is at least
        # the age of this measurement (-measurementDeltaTime), unless capped at 1500 (CDD
        # V2.2.1: "1500 indicates that the object has been observed for more than 1.5 s").
        if "objectAge" in o and o["objectAge"] > 1500:
            raise Mismatch(f"object {o.get('objectId')}: objectAge {o['objectAge']} beyond 1500, which already means 'more than 1.5 s'")
        if "objectAge" in o and o["objectAge"] < min(1500, -o["measurementDeltaTime"]):
            raise Mismatch(f"object {o.get('objectId')}: objectAge {o['objectAge']} ms is younger than its own measurement ({o['measurementDeltaTime']} ms)")
    eq("object count", len(objects), len(e["objects"]))
    for o, want in zip(objects, e["objects"]):
        oid = want["id"]
        # TS 103 324 V2.1.1: every perceived object carries an objectId (WITH COMPONENTS).
        eq(f"object {oid}: objectId", o.get("objectId"), oid)
        eq(f"object {oid}: measurementDeltaTime", o["measurementDeltaTime"], want.get("dt", SKIP))
        near(f"object {oid}: x", o["position"]["xCoordinate"]["value"], want.get("x", SKIP), tol)
        near(f"object {oid}: y", o["position"]["yCoordinate"]["value"], want.get("y", SKIP), tol)
        eq(f"object {oid}: objectAge", o.get("objectAge"), want.get("age", SKIP))
        if "v" not in want:
            pass
        elif want["v"] is None:
            eq(f"object {oid}: velocity", o.get("velocity"), None)
        else:
            kind, v = o["velocity"]
            eq(f"object {oid}: velocity kind", kind, "polarVelocity")
            near(f"object {oid}: velocity", [v["velocityMagnitude"]["speedValue"], v["velocityDirection"]["value"]], want["v"], tol)
        near(f"object {oid}: position confidence", [o["position"]["xCoordinate"]["confidence"], o["position"]["yCoordinate"]["confidence"]],
             [want["pos_conf"]] * 2 if "pos_conf" in want else SKIP, tol)
        if want.get("v_conf") is not None and o.get("velocity"):
            v = o["velocity"][1]
            near(f"object {oid}: velocity confidences (speed, direction)", [v["velocityMagnitude"]["speedConfidence"], v["velocityDirection"]["confidence"]], want["v_conf"], tol)
        if "dims" in want:
            got = [o["objectDimensionX"]["value"], o["objectDimensionY"]["value"]] if "objectDimensionX" in o else None
            eq(f"object {oid}: objectDimensionX/Y", got, want["dims"])
        if "heading" in want:
            near(f"object {oid}: angles.zAngle", o["angles"]["zAngle"]["value"] if "angles" in o else None, want["heading"], tol)
        (cls, conf), = [(c["objectClass"], c["confidence"]) for c in o["classification"]]
        eq(f"object {oid}: class", [cls[0], cls[1] if cls[0] == "vehicleSubClass" else list(cls[1])], want.get("class", SKIP))
        if cls[0] == "vehicleSubClass" and cls[1] not in VEHICLE_SUBCLASSES:
            raise Mismatch(f"object {oid}: vehicleSubClass {cls[1]} outside {{0, 5..11, 14}}")
        eq(f"object {oid}: class confidence", conf, want.get("class_conf", SKIP))


def check_cam(db, data, e):
    top = db.decode("CAM", data)
    eq("re-encoded CAM bytes", db.encode("CAM", top).hex(), data.hex())
    eq("header.messageID", top["header"]["messageID"], 2)
    eq("header.stationID", top["header"]["stationID"], e["station_id"])
    cam = top["cam"]
    eq("generationDeltaTime", cam["generationDeltaTime"], e["gdt"])
    p = cam["camParameters"]
    eq("stationType", p["basicContainer"]["stationType"], e["station_type"])
    eq("latitude", p["basicContainer"]["referencePosition"]["latitude"], e["lat"])
    eq("longitude", p["basicContainer"]["referencePosition"]["longitude"], e["lon"])
    kind, hf = p["highFrequencyContainer"]
    eq("high frequency container", kind, "basicVehicleContainerHighFrequency")
    eq("heading", hf["heading"]["headingValue"], e["heading"])
    eq("headingConfidence", hf["heading"]["headingConfidence"], e["heading_confidence"])
    eq("speedConfidence", hf["speed"]["speedConfidence"], e["speed_confidence"])
    eq("speed", hf["speed"]["speedValue"], e["speed"])
    # The low-frequency container: present or not as sent, with the path history as successive
    # [deltaLatitude, deltaLongitude, pathDeltaTime or null] (EN 302 637-2 §6.1.3).
    want_path = e.get("path", SKIP)
    if want_path is not SKIP:
        lf = p.get("lowFrequencyContainer")
        if want_path is None:
            eq("low frequency container", lf, None)
        else:
            if lf is None:
                raise Mismatch("low frequency container: absent, sent one")
            kind, lfc = lf
            eq("low frequency container", kind, "basicVehicleContainerLowFrequency")
            got = [[pp["pathPosition"]["deltaLatitude"], pp["pathPosition"]["deltaLongitude"], pp.get("pathDeltaTime")] for pp in lfc["pathHistory"]]
            eq("path history", got, want_path)


def check_denm(db, data, e, v2):
    top = db.decode("DENM", data)
    eq("re-encoded DENM bytes", db.encode("DENM", top).hex(), data.hex())
    h = top["header"]
    eq("protocolVersion", h["protocolVersion"], 2 if v2 else 1)
    m = top["denm"]["management"]
    aid = m["actionId" if v2 else "actionID"]
    eq("actionId", [aid["originatingStationId" if v2 else "originatingStationID"], aid["sequenceNumber"]], e["action_id"])
    eq("detectionTime", m["detectionTime"], e["detection_time"])
    eq("referenceTime", m["referenceTime"], e["reference_time"])
    # Absent = DEFAULT defaultValidity (600 s); asn1tools reports the default by its name.
    validity = m.get("validityDuration", 600)
    eq("validityDuration", 600 if validity == "defaultValidity" else validity, e["validity"])
    eq("transmissionInterval", m.get("transmissionInterval"), e["interval"])
    eq("termination", m.get("termination"), e["termination"])
    sit = top["denm"].get("situation")
    if v2:
        # TS 103 831 DenmPayload presence rule.
        terminated = "termination" in m
        if terminated and (sit is not None or "location" in top["denm"] or "alacarte" in top["denm"]):
            raise Mismatch("terminated v2 DENM carries situation/location/alacarte")
        if not terminated and (sit is None or "location" not in top["denm"]):
            raise Mismatch("v2 DENM without termination lacks situation or location")
    if e["cause"] is None:
        eq("situation", sit, None)
    else:
        ev = sit["eventType"]
        if v2:
            alt, sub = ev["ccAndScc"]
            code = int("".join(ch for ch in alt if ch.isdigit()))
            eq("cause", [code, sub], e["cause"])
        else:
            eq("cause", [ev["causeCode"], ev["subCauseCode"]], e["cause"])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--asn1", required=True)
    ap.add_argument("--encode", choices=["CAM", "DENM1", "DENM2", "CPM"],
                    help="instead of checking: encode the JSON value on stdin (asn1tools' dict form) and print its hex")
    args = ap.parse_args()
    dbs = compile_sets(args.asn1)
    if args.encode:
        top = {"CAM": "CAM", "DENM1": "DENM", "DENM2": "DENM", "CPM": "CollectivePerceptionMessage"}[args.encode]
        print(dbs[args.encode].encode(top, json.load(sys.stdin)).hex())
        return
    cases = json.load(sys.stdin)
    failures = 0
    for i, case in enumerate(cases):
        data = bytes.fromhex(case["hex"])
        try:
            t = case["type"]
            if t == "CPM":
                check_cpm(dbs["CPM"], data, case["expect"])
            elif t == "CAM":
                check_cam(dbs["CAM"], data, case["expect"])
            elif t in ("DENM1", "DENM2"):
                check_denm(dbs[t], data, case["expect"], t == "DENM2")
            else:
                raise Mismatch(f"unknown case type {t}")
        except Exception as ex:  # a decode error is a failure too
            failures += 1
            print(f"case {i} ({case['type']}, {case.get('name', '')}): FAIL: {type(ex).__name__}: {ex}")
    print(f"crosscheck: {len(cases) - failures} passed, {failures} failed")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
