#!/usr/bin/env python3
"""Demo calibrations for the two public videos, from stated assumptions (no GPS exists).

Each camera gets a flat-road pinhole model, distance d(v) = K / (v - v_h) for image row v,
with v_h (horizon row) and K read off visible features of the footage under the assumptions
written below; points are then sampled along the reference line and the seed paper's
polynomial d = w0 + w1 s + w2 s^2 is fitted to them by least squares (SVD). The calibration
wizard (`polecam calibrate`) replaces these files at a real site.

    python3 calibration/derive_demo.py        # rewrites calibration/left.toml and right.toml
"""
import datetime
import os

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

CAMERAS = {
    "left": dict(
        video="roadside-along-road-1.mp4",
        size=(640, 352),
        # Lane centre of the near lane (between the left kerb and the yellow centre line).
        line=[(470.0, 352.0), (420.0, 300.0), (266.0, 175.0), (232.0, 116.0)],
        v_h=92.0,
        K=968.0,
        v_far=108.0,
        # A quadratic in s fits this low, far-looking camera only to ~9 m; 1/d is linear in s.
        basis="inverse",
        assumptions=(
            "Horizon row v_h = 92: where the left kerb and the yellow centre line meet when extended "
            "(kerb through (285,300),(212,175); centre line through (555,300),(320,175)). "
            "Lane width 3.3 m (US residential lane) over 270 px at row 300 gives camera height "
            "H = 3.3 * (300 - 92) / 270 = 2.54 m (the same from row 175: 2.54 m). "
            "Horizontal field of view assumed 80 deg (a typical security camera), so f = 320 / tan(40 deg) = 381 px "
            "and d(v) = f * H / (v - v_h) = 968 / (v - 92) m. This puts the T-junction (row ~105) at ~74 m, "
            "inside the 50-80 m the footage's description gives. Calibrated to row 108 (~60 m). Basis inverse: 1/d is fitted, exact for a flat road."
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
        basis="polynomial",
        assumptions=(
            "Lane markings follow GB 5768.3 for roads of 60 km/h and above: 6 m dash + 9 m gap, a 15 m period. "
            "The near ends of successive dashes of the lane line at x~310 lie at rows 320, 220, 163 and 128; "
            "equal 15 m steps in d = K / (v - v_h) fit these rows with v_h = -45 (horizon above the frame, "
            "camera tilted down) and K = 15 / (1/265 - 1/365) = 14500. So d(v) = 14500 / (v + 45) m: "
            "35.8 m at the bottom row, 100 m at row 100. Lane width check: 3.4 m from the car width (1.8 m "
            "over 50 px at row 188 in a 94 px lane). Calibrated to row 122 (~87 m): beyond it the quadratic errs by more than 6 %."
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
        # Least squares with an SVD-based solver on a scaled basis (s / s_max) for conditioning.
        scale = s.max()
        phi = np.stack([np.ones_like(s), s / scale, (s / scale) ** 2], 1)
        target = 1.0 / d if c["basis"] == "inverse" else d
        w, *_ = np.linalg.lstsq(phi, target, rcond=None)
        coeffs = [w[0], w[1] / scale, w[2] / scale ** 2]
        fit = coeffs[0] + coeffs[1] * s + coeffs[2] * s ** 2
        if c["basis"] == "inverse":
            fit = 1.0 / fit
        res = fit - d
        now = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")
        text = f"""# Demo calibration of camera '{name}' ({c['video']}).
# NO GPS EXISTS FOR THIS PUBLIC VIDEO. The distances are derived from stated assumptions,
# not measured; treat them as good to perhaps +-20 %. Written by calibration/derive_demo.py.
format_version = 1
camera = "{name}"
image_width = {c['size'][0]}
image_height = {c['size'][1]}

[reference_line]
points = [{', '.join(f'[{x:.1f}, {y:.1f}]' for x, y in c['line'])}]

[distance]
basis = "{c['basis']}"
order = 2
coefficients = [{coeffs[0]:.8e}, {coeffs[1]:.8e}, {coeffs[2]:.8e}]
s_min = 0.0
s_max = {s.max():.2f}

[residuals]
points = {len(s)}
rmse_m = {np.sqrt((res ** 2).mean()):.3f}
max_abs_m = {np.abs(res).max():.3f}

[provenance]
method = "assumptions"
created_utc = "{now}"
inputs = ["../shared/data/videos/{c['video']}"]
notes = "{c['assumptions']}"
"""
        with open(os.path.join(HERE, f"{name}.toml"), "w") as f:
            f.write(text)
        print(f"{name}: d(s={s[0]:.0f}) = {fit[0]:.1f} m, d(s_max={s.max():.0f}) = {fit[-1]:.1f} m, rmse {np.sqrt((res**2).mean()):.2f} m")


if __name__ == "__main__":
    main()
