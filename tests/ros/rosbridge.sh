#!/usr/bin/env bash
# The ROS 1 test rig: a real roscore and rosbridge_websocket (rosbridge_suite, ROS 1 branch, from
# ../shared/interop) on 127.0.0.1, and the moderator talking to them (tests/ros/rig.py).
#
#   bash tests/ros/rosbridge.sh [--moderator target/release/moderator] [--toggles N] [--out DIR]
#
# Installs the Debian ROS 1 packages it needs (ros_comm 1.15, via scripts/setup.sh), unpacks rosbridge_suite into a
# cache once, generates its message classes with Debian's genpy (no catkin build), adds a
# one-service stand-in for `rosauth` (not packaged; imported by the server even with
# authentication off), and makes the server listen on the address it is given (upstream binds
# 0.0.0.0 whatever --address says). rig.py starts and stops roscore and rosbridge by PID.
set -euo pipefail
cd "$(dirname "$0")/../.."
REPO="$PWD"
MODERATOR="$REPO/target/release/moderator"
EXTRA=()
while [ $# -gt 0 ]; do
  case "$1" in
    --moderator) MODERATOR="$(realpath "$2")"; shift 2 ;;
    *) EXTRA+=("$1"); shift ;;
  esac
done
ASSETS="${POLECAM_ASSETS:-$REPO/../shared}"
TARBALL="$ASSETS/interop/rosbridge_suite-ros1-55a6bdb2.tar.gz"
SHA256="c2ba27369e1662a0a9cb42c814aadbfbb3e66e15e9da64bc414d93b2e5bbaaf7"
CACHE="${XDG_CACHE_HOME:-$HOME/.cache}/polecam-interop/rosbridge-55a6bdb2"
# The Debian ROS 1 packages come from scripts/setup.sh (its ROS_PACKAGES list).
if ! command -v roscore >/dev/null || ! /usr/bin/python3 -c "import rospy, sensor_msgs.msg, nav_msgs.msg, autobahn, twisted, bson" 2>/dev/null \
   || [ ! -f /usr/share/sensor_msgs/package.xml ] || [ ! -f /usr/share/nav_msgs/package.xml ]; then
  echo "rig: installing the ROS 1 packages (scripts/setup.sh)" >&2
  bash scripts/setup.sh >&2
fi
[ -x "$MODERATOR" ] || { echo "rig: no moderator binary at $MODERATOR (cargo build --release -p moderator-cli)" >&2; exit 1; }

SRC="$CACHE/rosbridge_suite-ros1"
GEN="$CACHE/gen"
T0=$(date +%s.%N)
if [ ! -f "$CACHE/.ready" ]; then
  [ -f "$TARBALL" ] || { echo "rig: $TARBALL not found (set POLECAM_ASSETS)" >&2; exit 1; }
  echo "$SHA256  $TARBALL" | sha256sum -c --quiet - || { echo "rig: $TARBALL: checksum differs from PROVENANCE.md" >&2; exit 1; }
  rm -rf "$CACHE"; mkdir -p "$GEN"
  tar -xzf "$TARBALL" -C "$CACHE"
  # Listen where --address says (the upstream script binds 0.0.0.0).
  /usr/bin/python3 - "$SRC/rosbridge_server/scripts/rosbridge_websocket.py" <<'EOF'
import sys
p = sys.argv[1]
s = open(p).read()
old = "listenWS(factory, context_factory)"
assert s.count(old) == 1, "listen call not found"
open(p, "w").write(s.replace(old, "listenWS(factory, context_factory, interface=address)"))
EOF
  gen() { # msg|srv, package, source dir, output dir: Debian's genpy, one file at a time
    local kind="$1" pkg="$2" dir="$3" out="$4"
    mkdir -p "$out"
    for f in "$dir"/*."$kind"; do
      /usr/bin/python3 "/usr/lib/genpy/gen${kind}_py.py" -p "$pkg" -I"$pkg:$dir" -Istd_msgs:/usr/share/std_msgs/msg -o "$out" "$f"
    done
    /usr/bin/python3 "/usr/lib/genpy/gen${kind}_py.py" --initpy -p "$pkg" -o "$out"
  }
  mkdir -p "$GEN/rosbridge_msgs" && touch "$GEN/rosbridge_msgs/__init__.py"
  gen msg rosbridge_msgs "$SRC/rosbridge_msgs/msg" "$GEN/rosbridge_msgs/msg"
  # rosauth stand-in: its one service, Authentication (fields as upstream rosauth's .srv).
  mkdir -p "$CACHE/rosauth/srv" "$GEN/rosauth"
  printf 'string mac\nstring client\nstring dest\nstring rand\ntime t\nstring level\ntime end\n---\nbool authenticated\n' > "$CACHE/rosauth/srv/Authentication.srv"
  printf '<package format="2"><name>rosauth</name><version>0.0.0</version><description>stand-in</description><maintainer email="x@example.org">x</maintainer><license>BSD</license></package>\n' > "$CACHE/rosauth/package.xml"
  touch "$GEN/rosauth/__init__.py"
  gen srv rosauth "$CACHE/rosauth/srv" "$GEN/rosauth/srv"
  touch "$CACHE/.ready"
fi
export RIG_CACHE_S="$(/usr/bin/python3 -c "import sys, time; print(time.time() - float(sys.argv[1]))" "$T0")"

export PYTHONPATH="$SRC/rosbridge_library/src:$SRC/rosbridge_server/src:$GEN${PYTHONPATH:+:$PYTHONPATH}"
export ROS_PACKAGE_PATH="$SRC:$CACHE:/usr/share"
export ROS_HOSTNAME=127.0.0.1 ROS_IP=127.0.0.1
export ROSBRIDGE_SCRIPT="$SRC/rosbridge_server/scripts/rosbridge_websocket.py"
# Debian's python3 has the ROS modules (a venv's python3 earlier on PATH may not).
exec /usr/bin/python3 "$REPO/tests/ros/rig.py" --moderator "$MODERATOR" "${EXTRA[@]}"
