#!/usr/bin/env bash
# Installs what polecam needs on Debian 12 (idempotent): OpenCV 4.6 + clang for the opencv
# crate, ffmpeg, and a Python venv (.venv) with the onnxruntime wheel (its
# libonnxruntime.so.1.* is the runtime library on development machines and CI), numpy and
# Pillow (golden reference), asn1tools (independent ASN.1 decoder for the tests) and paho-mqtt
# (the independent MQTT subscriber of the broker tests).
set -euo pipefail
cd "$(dirname "$0")/.."

APT_PACKAGES="libopencv-dev clang libclang-dev ffmpeg python3-venv pkg-config libfontconfig1-dev libfreetype-dev fonts-dejavu-core chromium chromium-driver openssl sumo"
# The MQTT broker of the broker tests and the fleet benchmark (each test starts its own on a
# free port; Debian's package also starts one on 1883 where systemd runs, for the demo), and
# NATS for the three-node cluster test (tests/nats_cluster.rs starts its own nodes).
BROKER_PACKAGES="mosquitto nats-server"
# libfaketime: the soak under faults steps the running pole's wall clock with it (no privilege).
TEST_PACKAGES="faketime"
# ROS 1 (ros_comm 1.15) for the robot-side rig (tests/ros/rosbridge.sh), without recommends.
ROS_PACKAGES="ros-core python3-rospy python3-std-msgs python3-geometry-msgs python3-nav-msgs python3-sensor-msgs python3-tornado python3-bson python3-twisted python3-autobahn python3-pil libnav-msgs-dev libsensor-msgs-dev"
apt_install() { # [--no-install-recommends] packages...
  local opts="" missing=""
  if [ "$1" = "--no-install-recommends" ]; then opts="$1"; shift; fi
  for p in "$@"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing="$missing $p"
  done
  [ -z "$missing" ] && return 0
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  for attempt in 1 2 3 4 5; do
    # Another apt may hold the dpkg lock for a while: wait and retry.
    if $SUDO apt-get update -q && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q $opts $missing; then return 0; fi
    echo "apt-get failed (attempt $attempt); retrying in 20 s" >&2; sleep 20
  done
  echo "could not install:$missing" >&2; exit 1
}
apt_install $APT_PACKAGES
apt_install --no-install-recommends $ROS_PACKAGES
apt_install --no-install-recommends $BROKER_PACKAGES
apt_install --no-install-recommends $TEST_PACKAGES

if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check \
  "onnxruntime>=1.20,<2" "numpy>=1.24" "pillow>=9" "asn1tools==0.169.0" "cryptography>=41" "paho-mqtt>=2,<3" "mcap>=1.1,<2" "onnx>=1.16,<2"

command -v cargo >/dev/null || { echo "cargo is not installed (https://rustup.rs)" >&2; exit 1; }
# scripts/test.sh checks the format and runs clippy: rustup's default profile has both.
for tool in fmt clippy; do
  cargo "$tool" --version >/dev/null 2>&1 || rustup component add "$( [ "$tool" = fmt ] && echo rustfmt || echo clippy )" \
    || { echo "cargo $tool is missing and rustup could not add it" >&2; exit 1; }
done
echo "setup done; ONNX Runtime: $(bash scripts/ort-path.sh)"
