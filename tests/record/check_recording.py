#!/usr/bin/env python3
"""A polecam recording read by the independent Python `mcap` reader (Foxglove's), end to end:

- the image channels' schema is foxglove.CompressedImage and their data JPEG (PIL decodes it);
- a channel whose topic names the CPM holds the CPMs, equal (bytes, order) to the CPM payloads
  of the run's pcap (GN and BTP walked by tests/conformance/demo_pcap.py), and, with
  --replay-pcap, so are the payloads `polecam replay` wrote;
- privacy: in every recorded image, each person box and vehicle plate band (lower half) of the
  detector (the same frame's /<camera>/detections) is pixelated: every 16-px block of the
  frame's grid that it touches is flat (grey standard deviation <= FLAT_STD; the product masks
  whole blocks of that grid, the JPEG encoder's macroblocks) — and, so that the check can fail,
  the unmasked upper parts of vehicle boxes are not (their median share of flat blocks is low).

    python3 tests/record/check_recording.py --asn1 ../shared/asn1 --mcap run.mcap --pcap run.pcap [--replay-pcap replay.pcap] \
        [--annotated DIR] [--live DIR]

Prints what it checked; exits 1 on any failure.
"""
import argparse
import base64
import io
import json
import math
import os
import struct
import sys

import numpy as np
from mcap.reader import make_reader
from PIL import Image

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "conformance"))
import demo_pcap  # noqa: E402

BLOCK_PX = 16
FLAT_STD = 3.0
PIXELATED = 0.95
OVERLAY_MEDIAN = 0.75
OVERLAY_LOW_SHARE = 0.35
CONTROL_MEDIAN = 0.35
ROBUST_LEVELS = 4
ROBUST_SHARE = 0.6
OUTLINE_PX = 3
PERSON, PLATED = 0, (2, 3, 5, 7)


def cpm_payloads(path):
    out = []
    rules = demo_pcap.Rules()
    for n, (_, frame) in enumerate(demo_pcap.records(path)):
        walked = demo_pcap.walk_gn(frame, rules, n)
        if walked is None:
            continue
        after = walked[2]
        if struct.unpack(">H", after[:2])[0] == demo_pcap.BTP_PORT_CPM:
            out.append(bytes(after[4:]))
    return out


def flat_share(grey, box, robust=False):
    """Share of the grid's blocks touched by the box whose touched pixels are flat: standard
    deviation <= FLAT_STD, or (robust, for frames with an overlay drawn over the mask: lines
    and label text cover part of a block) at least ROBUST_SHARE of them within ROBUST_LEVELS
    of the block's median."""
    h, w = grey.shape
    x1, y1 = max(0, int(box[0])), max(0, int(box[1]))
    x2, y2 = min(w, int(math.ceil(box[2]))), min(h, int(math.ceil(box[3])))
    if x2 <= x1 or y2 <= y1:
        return None
    flat = total = 0
    for by in range(y1 - y1 % BLOCK_PX, y2, BLOCK_PX):
        for bx in range(x1 - x1 % BLOCK_PX, x2, BLOCK_PX):
            part = grey[max(by, y1):min(by + BLOCK_PX, y2), max(bx, x1):min(bx + BLOCK_PX, x2)]
            if part.size < 4:
                continue
            total += 1
            if robust:
                flat += float((np.abs(part - np.median(part)) <= ROBUST_LEVELS).mean()) >= ROBUST_SHARE
            else:
                flat += float(part.std()) <= FLAT_STD
    return flat / total if total else None


def check_image(label, jpeg, d, threshold, inset, masked, controls, failures, robust=False):
    """Every person box and plate band of detections `d` flat on the block grid (share >=
    threshold); the vehicle tops above the masked rows go to `controls`."""
    img = Image.open(io.BytesIO(jpeg))
    img.load()
    if img.width != d["width"]:
        failures.append(f"{label}: {img.width} px wide, the frame {d['width']}: the block grid check needs unscaled frames")
        return
    grey = np.asarray(img.convert("L")).astype(float)
    for det in d["detections"]:
        b = [det["x1"] + inset, det["y1"] + inset, det["x2"] - inset, det["y2"] - inset]
        if det["class_id"] == PERSON:
            s = flat_share(grey, b, robust)
            if s is not None:
                masked.append(s)
                if s < threshold:
                    failures.append(f"{label}: person box {[round(v) for v in b]} not pixelated (flat share {s:.2f})")
        elif det["class_id"] in PLATED:
            mid = det["y1"] + 0.5 * (det["y2"] - det["y1"])
            s = flat_share(grey, [b[0], mid, b[2], b[3]], robust)
            if s is not None:
                masked.append(s)
                if s < threshold:
                    failures.append(f"{label}: plate band of {[round(v) for v in b]} not pixelated (flat share {s:.2f})")
            # The top, above the grid row where the masked band starts.
            top_end = int(mid) - int(mid) % BLOCK_PX
            if top_end - b[1] >= BLOCK_PX:
                c = flat_share(grey, [b[0], b[1], b[2], top_end], robust)
                if c is not None:
                    controls.append(c)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--asn1", required=True)
    ap.add_argument("--mcap", required=True)
    ap.add_argument("--pcap", required=True)
    ap.add_argument("--replay-pcap")
    ap.add_argument("--annotated", help="a --annotate folder of the same run")
    ap.add_argument("--live", help="frames of the run's live stream (grab_live.py)")
    a = ap.parse_args()
    failures = []
    detections, images, cpms, schemas, count = {}, [], [], {}, 0
    with open(a.mcap, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            count += 1
            schemas[channel.topic] = schema.name if schema else ""
            if schema and schema.name == "polecam.FrameDetections":
                d = json.loads(message.data)
                detections[(d["camera"], message.log_time)] = d
            elif schema and "CompressedImage" in schema.name:
                images.append((channel.topic, message.log_time, json.loads(message.data)))
            elif "cpm" in channel.topic.lower() and channel.message_encoding == "etsi-uper":
                cpms.append(bytes(message.data))
    print(f"read {count} messages on {len(schemas)} channels: " + ", ".join(f"{t} ({s})" for t, s in sorted(schemas.items())))
    if not images:
        failures.append("no foxglove.CompressedImage channel")
    if not cpms:
        failures.append("no channel whose topic names the CPM")
    by_frame = {(d["camera"], d["frame"]): d for d in detections.values()}
    masked, controls, checked_images = [], [], 0
    for topic, t, doc in images:
        jpeg = base64.b64decode(doc["data"])
        if doc.get("format") != "jpeg" or jpeg[:2] != b"\xff\xd8":
            failures.append(f"{topic} at {t}: not JPEG")
            continue
        camera = topic.strip("/").split("/")[0]
        d = detections.get((camera, t))
        if d is None:
            failures.append(f"{topic} at {t}: no detections of the same frame")
            continue
        checked_images += 1
        check_image(f"{topic} at {t}", jpeg, d, PIXELATED, 0, masked, controls, failures)
    print(f"privacy, recorded: {checked_images} images, {len(masked)} person boxes and plate bands, flat share min {min(masked, default=float('nan')):.2f}; "
          f"{len(controls)} unmasked vehicle tops (control), median {float(np.median(controls)) if controls else float('nan'):.2f}")
    if not masked:
        failures.append("no person box or plate band in any recorded image: the privacy check saw nothing")
    if not controls or float(np.median(controls)) > CONTROL_MEDIAN:
        failures.append(f"the unmasked control regions (vehicle tops) are flat too (median {float(np.median(controls)) if controls else float('nan'):.2f}): the check cannot tell masked from unmasked")
    # Frames with the overlay drawn over the masked image (annotated, live): box outlines,
    # labels and lane lines cover blocks — a small box can lie wholly under another object's
    # label — so a region cannot be judged alone. Asked: the regions' median flat share at least
    # OVERLAY_MEDIAN, at most OVERLAY_LOW_SHARE of them below 0.5, and the control (vehicle
    # tops, under the same overlay) at most CONTROL_MEDIAN. Measured on 150 demo frames (one
    # run each way): masked, median 0.87 / 0.88 (annotated / live), 21 % / 11 % below 0.5;
    # the same run with privacy = "off", median 0.00, 95 % / 93 % below 0.5 — it fails.
    for what, folder in (("annotated", a.annotated), ("live", a.live)):
        if not folder:
            continue
        m, c, n, quiet = [], [], 0, []
        for name in sorted(os.listdir(folder)):
            camera, _, idx = name.rpartition(".")[0].rpartition("_")
            d = by_frame.get((camera, int(idx)))
            if d is None:
                continue
            n += 1
            check_image(f"{what} {name}", open(os.path.join(folder, name), "rb").read(), d, 0.0, OUTLINE_PX, m, c, quiet, robust=True)
        failures.extend(quiet)
        low = sum(x < 0.5 for x in m) / len(m) if m else 1.0
        med = float(np.median(m)) if m else float("nan")
        cmed = float(np.median(c)) if c else float("nan")
        print(f"privacy, {what}: {n} frames, {len(m)} person boxes and plate bands, flat share median {med:.2f}, {low:.1%} below 0.5; control median {cmed:.2f}")
        if not m or med < OVERLAY_MEDIAN or low > OVERLAY_LOW_SHARE:
            failures.append(f"{what}: person boxes and plate bands not pixelated (median flat share {med:.2f} < {OVERLAY_MEDIAN} or {low:.1%} > {OVERLAY_LOW_SHARE:.0%} below 0.5)")
        if not c or cmed > CONTROL_MEDIAN:
            failures.append(f"{what}: the unmasked control regions score {cmed:.2f} > {CONTROL_MEDIAN}: the check cannot tell masked from unmasked")
    sent = cpm_payloads(a.pcap)
    print(f"CPMs: {len(cpms)} recorded, {len(sent)} in {a.pcap}")
    if cpms != sent:
        first = next((i for i, (x, y) in enumerate(zip(cpms, sent)) if x != y), min(len(cpms), len(sent)))
        failures.append(f"the recorded CPMs are not the sent ones (first difference at {first})")
    if a.replay_pcap:
        replayed = cpm_payloads(a.replay_pcap)
        print(f"replay: {len(replayed)} CPMs in {a.replay_pcap}")
        if replayed != sent:
            first = next((i for i, (x, y) in enumerate(zip(replayed, sent)) if x != y), min(len(replayed), len(sent)))
            failures.append(f"the replayed CPMs are not the sent ones (first difference at {first} of {len(sent)})")
    for f in failures[:20]:
        print("FAIL", f)
    print(f"recording: {len(failures)} failures")
    sys.exit(1 if failures else 0)


if __name__ == "__main__":
    main()
