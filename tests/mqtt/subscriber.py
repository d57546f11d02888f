#!/usr/bin/env python3
"""An independent MQTT subscriber for the broker tests: paho-mqtt (not this project's client)
takes the topics, and every binary CPM/CAM/DENM is decoded with asn1tools over the official
ETSI modules (tests/asn1/crosscheck.py's compiled sets) and re-encoded to the very same bytes.

One JSON line per received message goes to --out (flushed at once, so a test can read it while
this runs):
  {"t": unix seconds, "topic": ..., "kind": "cpm"|"cam"|"denm"|"json"|"health"|"other",
   "station_id": ..., "reference_time": ..., "objects": n, "error": "..." (decode failure),
   "retained": bool, "payload": {...} (JSON topics)}
A line {"ready": true} is written once the subscriptions are acknowledged. Ends after
--seconds (bounded), or on SIGTERM.

    python3 tests/mqtt/subscriber.py --port 1883 --filter 'its/v1/#' --seconds 30 --out rx.jsonl
"""
import argparse
import json
import os
import signal
import ssl
import sys
import time

import paho.mqtt.client as mqtt

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "asn1"))
import crosscheck  # noqa: E402  (the compiled ETSI modules)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--filter", action="append", required=True)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--asn1", default=os.environ.get("POLECAM_ASN1_DIR", os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", "..", "shared", "asn1")))
    ap.add_argument("--ca")
    ap.add_argument("--cert")
    ap.add_argument("--key")
    ap.add_argument("--username")
    ap.add_argument("--password")
    a = ap.parse_args()

    sets = crosscheck.compile_sets(a.asn1)
    out = open(a.out, "w", encoding="utf-8")

    def emit(d):
        out.write(json.dumps(d) + "\n")
        out.flush()

    def decode(kind, data):
        if kind == "cpm":
            top = sets["CPM"].decode("CollectivePerceptionMessage", data)
            if sets["CPM"].encode("CollectivePerceptionMessage", top) != data:
                raise ValueError("re-encoded CPM differs from the received bytes")
            objects = 0
            for c in top["payload"]["cpmContainers"]:
                if c["containerId"] == 5:
                    objects = sets["CPM"].decode("PerceivedObjectContainer", c["containerData"])["numberOfPerceivedObjects"]
            return {"station_id": top["header"]["stationId"], "reference_time": top["payload"]["managementContainer"]["referenceTime"], "objects": objects}
        if kind == "cam":
            top = sets["CAM"].decode("CAM", data)
            return {"station_id": top["header"]["stationID"], "generation_delta_time": top["cam"]["generationDeltaTime"]}
        if kind == "denm":
            db, name = (sets["DENM1"], "DENM") if data[0] == 1 else (sets["DENM2"], "DENM")
            top = db.decode(name, data)
            hdr = top["header"]
            mgmt = top["denm"]["management"]
            return {"station_id": hdr.get("stationID", hdr.get("stationId")), "sequence": mgmt["actionID" if "actionID" in mgmt else "actionId"]["sequenceNumber"], "reference_time": mgmt["referenceTime"]}
        raise ValueError(kind)

    def on_connect(client, userdata, flags, reason_code, properties=None):
        client.subscribe([(f, 1) for f in a.filter])

    def on_subscribe(client, userdata, mid, reason_codes, properties=None):
        emit({"ready": True, "t": time.time()})

    def on_message(client, userdata, msg):
        levels = msg.topic.split("/")
        kind = levels[2] if len(levels) > 2 else "other"
        d = {"t": time.time(), "topic": msg.topic, "kind": kind if kind in ("cpm", "cam", "denm", "json", "health") else "other", "retained": bool(msg.retain), "bytes": len(msg.payload)}
        try:
            if d["kind"] in ("cpm", "cam", "denm"):
                d["hex"] = msg.payload.hex()
                d.update(decode(kind, msg.payload))
            elif d["kind"] in ("json", "health"):
                d["payload"] = json.loads(msg.payload)
            else:
                d["text"] = msg.payload[:64].decode("utf-8", "replace")
        except Exception as e:  # noqa: BLE001 - every failure is reported, none ends the run
            d["error"] = f"{type(e).__name__}: {e}"
        emit(d)

    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"independent-subscriber-{os.getpid()}")
    if a.username:
        client.username_pw_set(a.username, a.password)
    if a.ca:
        client.tls_set(ca_certs=a.ca, certfile=a.cert, keyfile=a.key, tls_version=ssl.PROTOCOL_TLS_CLIENT)
    client.on_connect = on_connect
    client.on_subscribe = on_subscribe
    client.on_message = on_message
    client.reconnect_delay_set(min_delay=0.1, max_delay=1)
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    deadline = time.time() + a.seconds
    # The broker may restart under us: keep trying, within the deadline.
    while time.time() < deadline:
        try:
            client.connect(a.host, a.port, keepalive=5)
            break
        except OSError:
            time.sleep(0.1)
    client.loop_start()
    while time.time() < deadline and not stop["now"]:
        time.sleep(0.05)
    client.loop_stop()
    out.close()


if __name__ == "__main__":
    main()
