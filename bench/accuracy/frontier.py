#!/usr/bin/env python3
"""The speed/range frontier: polecam's input layouts (bench/accuracy/run.py's FRONTIER variants,
scored and timed by it) beside Ultralytics `track()` at 640 and 1280 (ultralytics_tracks.py),
all on the same rendered scenes, scored against the same ground truth with the same
association (run.score_rows: image-box IoU >= 0.3). Prints the table and plots frame rate
against first-detection distance (bench/frontier.png).

    python bench/accuracy/frontier.py --polecam out/frontier/polecam.json --out out/accuracy
"""
import argparse
import json
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import run  # noqa: E402

SCENES = ["pole6.5m-d455", "pole4m-narrow", "pole8m-d455-dim"]


def detection_metrics(results):
    """Recall by range band and the mean first-detection distance of approaching vehicles."""
    recall, first = {b: [0, 0] for b in run.BANDS}, []
    for truth, objects in results:
        _, r, f, _ = run.score_rows(truth, objects, run.drive_by.FPS)
        for b in run.BANDS:
            recall[b][0] += r[b][0]
            recall[b][1] += r[b][1]
        first += [d for d, v in f.values() if v < 0]
    out = {f"recall_{b[0]}_{b[1]}": round(recall[b][0] / recall[b][1], 4) if recall[b][1] else None for b in run.BANDS}
    n80 = sum(recall[b][1] for b in run.BANDS[:2])
    out["recall_0_80"] = round(sum(recall[b][0] for b in run.BANDS[:2]) / n80, 4) if n80 else None
    out["first_detection_m"] = round(float(np.mean(first)), 1) if first else None
    out["first_detection_sd_m"] = round(float(np.std(first)), 1) if first else None
    return out


def lane_recall(results):
    """Recall within 80 m per lane (0-1 recede, 2-3 approach; same association and counting as
    run.score_rows): every lane, not only the calibrated one, is what issue 30 asks for."""
    hit, total = {}, {}
    for truth, objects in results:
        by_frame = {}
        for o in objects:
            by_frame.setdefault(o["frame"], []).append(o)
        for t in truth:
            matched = run.match_frame(by_frame.get(t["frame"], []), t["vehicles"])
            for j, g in enumerate(t["vehicles"]):
                if g["truncated"] or g["occlusion"] >= 0.5 or not (0 <= g["along_m"] < 80):
                    continue
                total[g["lane"]] = total.get(g["lane"], 0) + 1
                o = matched.get(j)
                hit[g["lane"]] = hit.get(g["lane"], 0) + int(o is not None and o["reportable"])
    return {lane: round(hit.get(lane, 0) / n, 3) for lane, n in sorted(total.items())}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--polecam", required=True, help="run.py --json output (last line)")
    ap.add_argument("--out", default=os.path.join(run.REPO, "out", "accuracy"))
    ap.add_argument("--scenes", default="0,1,2")
    ap.add_argument("--plot", default=os.path.join(run.REPO, "bench", "frontier.png"))
    a = ap.parse_args()
    scenes = [SCENES[int(i)] for i in a.scenes.split(",")]
    pc = json.loads(open(a.polecam).read().strip().splitlines()[-1])["variants"]
    speed = json.load(open(os.path.join(a.out, "ultralytics-speed.json")))
    rows = []
    def scene_results(name):
        return [(run.load_jsonl(os.path.join(a.out, s, "truth.jsonl")), run.load_jsonl(os.path.join(a.out, s, f"{name}.objects.jsonl"))) for s in scenes]

    for v in run.FRONTIER:
        if v in pc:
            m = pc[v]
            lanes = lane_recall(scene_results(v))
            rows.append(dict(name=f"polecam {v}", fps=m["fps"], inference_ms=m["inference_ms"], input=m["input"], **{k: m[k] for k in
                        ["recall_0_40", "recall_40_80", "recall_80_120", "recall_120_160", "recall_0_80", "first_detection_m", "first_detection_sd_m"]},
                             recall_0_80_by_lane="/".join(str(x) for x in lanes.values())))
    for size in sorted(speed, key=int):
        res = []
        for s in scenes:
            d = os.path.join(a.out, s)
            res.append((run.load_jsonl(os.path.join(d, "truth.jsonl")), run.load_jsonl(os.path.join(d, f"ultralytics-{size}.objects.jsonl"))))
        lanes = lane_recall(res)
        rows.append(dict(name=f"Ultralytics track() imgsz {size}", fps=round(float(np.median(speed[size])), 1), inference_ms=None, input=f"letterbox {size}",
                         **detection_metrics(res), recall_0_80_by_lane="/".join(str(x) for x in lanes.values())))
    keys = ["fps", "inference_ms", "input", "first_detection_m", "first_detection_sd_m", "recall_0_40", "recall_40_80", "recall_80_120", "recall_120_160",
            "recall_0_80", "recall_0_80_by_lane"]
    print("| layout | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys))
    for r in rows:
        print(f"| {r['name']} | " + " | ".join(str(r.get(k)) for k in keys) + " |")
    u640 = next((r for r in rows if r["name"].endswith("imgsz 640")), None)
    u1280 = next((r for r in rows if r["name"].endswith("imgsz 1280")), None)
    if u640 and u1280:
        print(f"\ngoal: first detection >= {u1280['first_detection_m']} m (Ultralytics 1280) at >= {2 * u640['fps']:.1f} fps (2x Ultralytics 640)")
        for r in rows:
            if r["name"].startswith("polecam"):
                ok = (r["first_detection_m"] or 0) >= u1280["first_detection_m"] and r["fps"] >= 2 * u640["fps"]
                print(f"  {r['name']}: {r['first_detection_m']} m at {r['fps']} fps ({r['fps'] / u640['fps']:.2f}x): {'met' if ok else 'missed'}")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for r in rows:
        ours = r["name"].startswith("polecam")
        ax.scatter(r["first_detection_m"], r["fps"], marker="o" if ours else "s", s=60, color="tab:blue" if ours else "tab:red")
        ax.annotate(r["name"].replace("polecam ", "").replace("Ultralytics track() imgsz", "Ultralytics"), (r["first_detection_m"], r["fps"]),
                    textcoords="offset points", xytext=(5, 4), fontsize=8)
    ax.set_xlabel("mean first-detection distance of approaching vehicles (m)")
    ax.set_ylabel("frames per second (1 stream, CPU)")
    ax.set_title("Speed/range frontier: polecam layouts (o) vs Ultralytics track() (s)")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(a.plot, dpi=110)
    print(f"\nplot: {a.plot}")
    json.dump(rows, open(os.path.join(a.out, "frontier.json"), "w"), indent=1)


if __name__ == "__main__":
    main()
