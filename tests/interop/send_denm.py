#!/usr/bin/env python3
"""Sends the moderator one road-works DENM v1 from an RSU, encoded by asn1tools from the
official ASN.1 and wrapped in a GeoNetworking GeoBroadcast (circle of 500 m around the robot)
written byte by byte from EN 302 636-4-1, for the Vanetza interop run to see it repeated.
Usage: send_denm.py HOST PORT ASN1_DIR"""
import json, socket, struct, subprocess, sys, time, pathlib

host, port, asn1 = sys.argv[1], int(sys.argv[2]), sys.argv[3]
LEAPS_2004 = 5  # leap seconds between 2004-01-01 and now (2005, 2008, 2012, 2015, 2016)
now_its = int((time.time() - 1072915200 + LEAPS_2004) * 1000)
value = {
    "header": {"protocolVersion": 1, "messageID": 1, "stationID": 3003},
    "denm": {
        "management": {
            "actionID": {"originatingStationID": 3003, "sequenceNumber": 1},
            "detectionTime": now_its, "referenceTime": now_its,
            "eventPosition": {"latitude": 522_671_000, "longitude": 105_210_000,
                              "positionConfidenceEllipse": {"semiMajorConfidence": 100, "semiMinorConfidence": 100, "semiMajorOrientation": 0},
                              "altitude": {"altitudeValue": 800_001, "altitudeConfidence": "unavailable"}},
            "validityDuration": 600, "transmissionInterval": 500, "stationType": 15,
        },
        "situation": {"informationQuality": 3, "eventType": {"causeCode": 3, "subCauseCode": 0}},
    },
}
script = pathlib.Path(__file__).resolve().parents[1] / "asn1" / "crosscheck.py"
hexed = subprocess.run([sys.executable, str(script), "--asn1", asn1, "--encode", "DENM1"], input=json.dumps(value),
                       capture_output=True, text=True, check=True).stdout.strip()
denm = bytes.fromhex(hexed)
e7 = lambda d: struct.pack(">i", round(d * 1e7))
p = bytes([0x11, 0x00, 0x50, 10])                      # basic: v1, NH common, LT 1 s, RHL 10
p += bytes([0x20, 0x40, 0x00, 0x00])                   # common: NH BTP-B, GBC circle, TC 0, flags
p += struct.pack(">H", 4 + len(denm)) + bytes([10, 0])  # PL, MHL 10
p += bytes([0, 1, 0, 0])                               # SN, reserved
p += bytes([0x3C, 0x00, 0x02, 0x11, 0x22, 0x33, 0x44, 0x55])  # ST RSU, MID a MAC address
p += struct.pack(">I", 1) + e7(52.2681) + e7(10.5190) + bytes(4)
p += e7(52.2670) + e7(10.5210) + struct.pack(">H", 500) + bytes(6)  # area: 500 m around the robot
p += bytes([0x07, 0xD2, 0, 0]) + denm                  # BTP-B port 2002
socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto(p, (host, port))
print(f"sent DENM v1 ({len(denm)} bytes) as a GBC to {host}:{port}")
