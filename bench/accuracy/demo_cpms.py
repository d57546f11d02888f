#!/usr/bin/env python3
"""What the demo puts on the air, read by an independent decoder: every CPM in a pcap of
`polecam run` (Ethernet + GeoNetworking + BTP-B, as v2x::pcap writes it) decoded with
asn1tools over ../shared/asn1, and the figures the truthful-perception issue measured:
implausible speeds, objects beyond their own sensor's declared range, constant confidences,
the object reference point's dimensions, objectAge, the originatingRsuContainer.

    ./target/release/polecam run --config configs/demo.toml --fast --obu udp://127.0.0.1:4400 --pcap out/cpm.pcap
    .venv/bin/python bench/accuracy/demo_cpms.py out/cpm.pcap
"""
import json
import math
import os
import struct
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.abspath(os.path.join(HERE, "..", ".."))
sys.path.insert(0, os.path.join(REPO, "tests", "asn1"))
import crosscheck  # noqa: E402  (the same asn1tools compilation the tests use)

BTP_PORT_CPM = 2009


def records(path):
    data = open(path, "rb").read()
    off = 24
    while off + 16 <= len(data):
        _, _, incl, _ = struct.unpack_from("<IIII", data, off)
        yield data[off + 16: off + 16 + incl]
        off += 16 + incl


def cpm_payload(frame):
    """The CPM after the BTP-B header (destination port 2009), found by its ITS PDU header."""
    for i in range(14, len(frame) - 6):
        if frame[i:i + 2] == BTP_PORT_CPM.to_bytes(2, "big") and frame[i + 4] == 2 and frame[i + 5] == 14:
            return frame[i + 4:]
    return None


def main():
    db = crosscheck.compile_sets(os.path.join(os.path.abspath(os.environ.get("POLECAM_ASSETS", os.path.join(REPO, "..", "shared"))), "asn1"))["CPM"]
    n_cpm = n_obj = fast45 = fast70 = beyond = dims = rsu = young = 0
    pos_conf, vel_conf, speeds = set(), set(), []
    for frame in records(sys.argv[1]):
        p = cpm_payload(frame)
        if p is None:
            continue
        top = db.decode("CollectivePerceptionMessage", p)
        n_cpm += 1
        ranges, objects = {}, []
        for c in top["payload"]["cpmContainers"]:
            if c["containerId"] == 2:
                rsu += 1
            elif c["containerId"] == 3:
                for s in db.decode("SensorInformationContainer", c["containerData"]):
                    ranges[s["sensorId"]] = s["perceptionRegionShape"][1]["range"] / 10.0
            elif c["containerId"] == 5:
                objects = db.decode("PerceivedObjectContainer", c["containerData"])["perceivedObjects"]
        for o in objects:
            n_obj += 1
            x, y = o["position"]["xCoordinate"]["value"] / 100, o["position"]["yCoordinate"]["value"] / 100
            pos_conf.add(o["position"]["xCoordinate"]["confidence"])
            if any(math.hypot(x, y) > ranges.get(s, math.inf) + 0.01 for s in o.get("sensorIdList", [])):
                beyond += 1
            if "velocity" in o:
                v = o["velocity"][1]
                sp = math.hypot(v["xVelocity"]["value"], v["yVelocity"]["value"]) / 100
                speeds.append(sp)
                fast45 += sp > 45
                fast70 += sp > 70
                vel_conf.add(v["xVelocity"]["confidence"])
            dims += "objectDimensionX" in o and "objectDimensionY" in o
            young += o.get("objectAge", 0) < min(2047, -o["measurementDeltaTime"])
    out = dict(cpms=n_cpm, objects=n_obj, with_velocity=len(speeds), faster_than_45_mps=fast45, faster_than_70_mps=fast70,
               beyond_own_sensor_range=beyond, distinct_position_confidences=len(pos_conf), distinct_velocity_confidences=len(vel_conf),
               velocity_confidence_out_of_range_126=sum(1 for c in vel_conf if c == 126), with_dimensions=dims, with_rsu_container=rsu,
               object_age_younger_than_measurement=young, max_speed_mps=round(max(speeds), 2) if speeds else None)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
