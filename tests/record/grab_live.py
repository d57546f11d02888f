#!/usr/bin/env python3
"""Saves the frames of a polecam live stream (multipart/x-mixed-replace JPEG) for a while, each
as OUT/<camera>_<frame index>.jpg (the X-Frame-Index header of its part): what a browser
viewing /live/camera/NAME.mjpg is shown.

    python3 tests/record/grab_live.py http://127.0.0.1:9180 right OUT_DIR SECONDS
"""
import http.client
import os
import sys
import time
import urllib.request


def main():
    base, camera, out, seconds = sys.argv[1], sys.argv[2], sys.argv[3], float(sys.argv[4])
    os.makedirs(out, exist_ok=True)
    deadline = time.time() + seconds
    while time.time() < deadline:
        try:
            stream = urllib.request.urlopen(f"{base}/live/camera/{camera}.mjpg", timeout=5)
            break
        except OSError:
            time.sleep(0.2)
    else:
        sys.exit(f"no live stream at {base}")
    saved = 0
    try:
        while time.time() < deadline:
            line = stream.readline()
            if not line:
                break
            if line.strip() != b"--frame":
                continue
            headers = {}
            while True:
                h = stream.readline().strip()
                if not h:
                    break
                k, _, v = h.decode().partition(":")
                headers[k.strip().lower()] = v.strip()
            jpeg = stream.read(int(headers["content-length"]))
            if len(jpeg) < int(headers["content-length"]):
                break
            with open(os.path.join(out, f"{camera}_{int(headers['x-frame-index']):06d}.jpg"), "wb") as f:
                f.write(jpeg)
            saved += 1
    except (OSError, http.client.HTTPException):
        # The pole stopped mid-part (the run ended): what came whole is kept.
        pass
    print(f"{saved} live frames of {camera}")


if __name__ == "__main__":
    main()
