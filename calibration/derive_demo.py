#!/usr/bin/env python3
"""Demo calibrations for the two public videos, from stated assumptions (no GPS exists).

Each camera gets a flat-road pinhole model, distance d(v) = K / (v - v_h) for image row v,
with v_h (horizon row) and K read off visible features of the footage under the assumptions
written below. Points at every metre of distance along the reference line become a
`lat,lon,u,v` CSV (positions laid out from the demo pole along the camera's heading), and the
calibration wizard itself (`polecam calibrate`) fits and writes calibration/<camera>.toml,
choosing the model by leave-one-out cross-validation. At a real site the CSV holds measured
GPS fixes instead.

    cargo build --release && ORT_DYLIB_PATH=... python3 calibration/derive_demo.py
"""
import math
import os
import subprocess

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ASSETS = os.path.abspath(os.environ.get("POLECAM_ASSETS", os.path.join(HERE, "..", "..", "shared")))
POLECAM = os.path.abspath(os.path.join(HERE, "..", "target", "release", "polecam"))
# The demo pole (configs/demo.toml [pole]); both camera origins are the pole.
POLE = (52.2671, 10.5210)

CAMERAS = {
    "left": dict(
        video="roadside-along-road-1.mp4",
        size=(640, 352),
        # Lane centre of the near lane (between the left kerb and the yellow centre line).
        line=[(470.0, 352.0), (420.0, 300.0), (266.0, 175.0), (232.0, 116.0)],
        v_h=92.0,
        K=968.0,
        v_far=108.0,
        heading=90.0,
        f=381.0,
        lane_width=3.3,
        # The rest of the road right of the near lane's yellow line (image right): two lanes of
        # 3.3 m for the painted median, the opposite lane and the cars parked at its kerb.
        lanes=[-1, -2],
        assumptions=(
            "Horizon row v_h = 92: where the left kerb and the yellow centre line meet when extended "
            "(kerb through (285,300),(212,175); centre line through (555,300),(320,175)). "
            "Lane width 3.3 m (US residential lane) over 270 px at row 300 gives camera height "
            "H = 3.3 * (300 - 92) / 270 = 2.54 m (the same from row 175: 2.54 m). "
            "Horizontal field of view assumed 80 deg (a typical security camera), so f = 320 / tan(40 deg) = 381 px "
            "and d(v) = f * H / (v - v_h) = 968 / (v - 92) m. This puts the T-junction (row ~105) at ~74 m, "
            "inside the 50-80 m the footage's description gives. Points to row 108 (~60 m). "
            "Right of the near lane's single yellow line the road (a painted median widening toward the junction, the "
            "double yellow centre line, the opposite lane, cars parked at the right kerb) measures 220 px at row 240 "
            "(yellow line x = 420, kerb x = 640) and 150 px at row 165 (x = 278..427): 3.8 m and 5.2 m at the pinhole's "
            "lateral scale H / (v - v_h). It is calibrated as two lanes of 3.3 m (lanes -1 and -2, 6.6 m: the whole "
            "road to the kerb, and 1.4-2.8 m of pavement); a car in a driveway beyond lies off the calibrated road. "
            "Their points from the same pinhole: u = u_centre + f * 3.3 * k / Z, Z the depth along the optical axis "
            "(pitch atan((176 - 92) / 381) = 12.4 deg)."
        ),
    ),
    "right": dict(
        video="elevated-along-road-1.mp4",
        size=(640, 360),
        # Lane centre of the lane the silver car drives in (main carriageway, receding traffic).
        line=[(247.0, 360.0), (263.0, 188.0), (272.0, 60.0)],
        v_h=-45.0,
        K=14500.0,
        v_far=122.0,
        heading=270.0,
        # Focal length from the lanes measured on frame 100, not from an assumed field of view:
        # 125 px between dashes at row 300 (x = 189, 314, 440; d = 42.0 m) and 92 px at row 188
        # (x = 216, 309, 400; d = 62.2 m) give f = w_px * d / 3.4 = 1545 and 1683 px.
        f=1610.0,
        lane_width=3.4,
        # Every lane of the main carriageway that the ROI holds: the one by the median (+1,
        # image left), the two to the silver car's right and the bus lane by the kerb (-1..-3);
        # objects seen there are then inside the calibrated lanes, not beyond them.
        lanes=[1, -1, -2, -3],
        assumptions=(
            "Lane markings follow GB 5768.3 for roads of 60 km/h and above: 6 m dash + 9 m gap, a 15 m period. "
            "The near ends of successive dashes of the lane line at x~310 lie at rows 320, 220, 163 and 128; "
            "equal 15 m steps in d = K / (v - v_h) fit these rows with v_h = -45 (horizon above the frame, "
            "camera tilted down) and K = 15 / (1/265 - 1/365) = 14500. So d(v) = 14500 / (v + 45) m: "
            "35.8 m at the bottom row, 100 m at row 100. Lane width check: 3.4 m from the car width (1.8 m "
            "over 50 px at row 188 in a 94 px lane). Points to row 122 (~87 m). Focal length measured from the lanes "
            "on frame 100 (125 px between the dashes at row 300, 92 px at row 188: f = w_px * d / 3.4 = 1545 and 1683 px), "
            "f = 1610 px (a 22 deg horizontal field of view: a zoomed elevated camera, height K / f = 9.0 m); "
            "the other lanes of the carriageway (one by the median, two to the right, the bus lane; 3.4 m) from the same pinhole: u = u_centre -+ f * 3.4 / Z."
        ),
    ),
}


def arc_lengths(points):
    p = np.array(points)
    seg = np.sqrt(((p[1:] - p[:-1]) ** 2).sum(1))
    return p, np.concatenate([[0.0], np.cumsum(seg)])


def point_at(points, s):
    p, cum = arc_lengths(points)
    i = min(np.searchsorted(cum, s, side="right") - 1, len(p) - 2)
    t = (s - cum[i]) / (cum[i + 1] - cum[i])
    return p[i] + t * (p[i + 1] - p[i])


def main():
    for name, c in CAMERAS.items():
        p, cum = arc_lengths(c["line"])
        total = cum[-1]
        # Points at even steps of distance, as a drive-by with GPS fixes every few metres gives them.
        s_all = np.linspace(0.0, total, 4000)
        rows = np.array([point_at(c["line"], s)[1] for s in s_all])
        keep = rows >= c["v_far"]
        d_all = c["K"] / (rows[keep] - c["v_h"])
        targets = np.arange(np.ceil(d_all.min()), d_all.max(), 1.0)
        idx = [int(np.argmin(np.abs(d_all - t))) for t in targets]
        s = s_all[keep][idx]
        d = d_all[idx]
        # Synthetic GPS fixes: the stated distances, laid out from the demo pole along the
        # camera's road heading (configs/demo.toml), each with its pixel on the reference line.
        csv_path = os.path.abspath(os.path.join(HERE, f"{name}-points.csv"))
        with open(csv_path, "w") as f:
            f.write(f"# {name}: points derived from assumptions, NOT measured GPS (see derive_demo.py)\n")
            f.write("lat,lon,u,v,lane\n")
            w, h = c["size"]
            pitch = math.atan((h / 2 - c["v_h"]) / c["f"])
            height = c["K"] / c["f"]
            for i, (si, di) in enumerate(zip(s, d)):
                lat, lon = destination(POLE[0], POLE[1], c["heading"], di)
                u, v = point_at(c["line"], si)
                f.write(f"{lat:.9f},{lon:.9f},{u:.2f},{v:.2f},0\n")
                if i % 3:
                    continue
                # The same row in the lanes beside: lateral offset over depth, at focal length f.
                depth = di * math.cos(pitch) + height * math.sin(pitch)
                for lane in c["lanes"]:
                    lu = u - lane * c["lane_width"] * c["f"] / depth
                    if not 0 <= lu <= w:
                        continue
                    la, lo = destination(lat, lon, c["heading"] - 90.0 * (1 if lane > 0 else -1), abs(lane) * c["lane_width"])
                    f.write(f"{la:.9f},{lo:.9f},{lu:.2f},{v:.2f},{lane}\n")
        line = ";".join(f"{x:.1f},{y:.1f}" for x, y in c["line"])
        cmd = [POLECAM, "calibrate", "--video", os.path.join(ASSETS, "data", "videos", c["video"]), "--frame-index", "100",
               "--line", line, "--origin", f"{POLE[0]},{POLE[1]}", "--points", csv_path, "--camera", name,
               "--out", os.path.join(HERE, f"{name}.toml"), "--report", os.path.join(HERE, "..", "out", f"calibration-{name}")]
        repo = os.path.join(HERE, "..")
        cmd = [os.path.relpath(a, repo) if os.path.isabs(a) else a for a in cmd]
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, cwd=repo)
        # The wizard does not know the assumptions: add them to the file's provenance notes.
        path = os.path.join(HERE, f"{name}.toml")
        text = open(path).read().replace('method = "gps-points"', 'method = "assumptions (synthetic GPS points, no measured GPS exists for this public video)"')
        text = "# NO GPS EXISTS FOR THIS PUBLIC VIDEO: the points are derived from stated assumptions\n" \
               f"# (calibration/derive_demo.py): {c['assumptions']}\n" + text
        open(path, "w").write(text)
        print(f"{name}: {len(s)} points from {d.min():.1f} to {d.max():.1f} m -> {path}")


def destination(lat, lon, azimuth_deg, dist_m):
    """Point dist_m from (lat, lon) along azimuth on a sphere (good to mm over 100 m)."""
    R = 6371008.8
    p1, l1, a = math.radians(lat), math.radians(lon), math.radians(azimuth_deg)
    dr = dist_m / R
    p2 = math.asin(math.sin(p1) * math.cos(dr) + math.cos(p1) * math.sin(dr) * math.cos(a))
    l2 = l1 + math.atan2(math.sin(a) * math.sin(dr) * math.cos(p1), math.cos(dr) - math.sin(p1) * math.sin(p2))
    return math.degrees(p2), math.degrees(l2)


if __name__ == "__main__":
    main()
