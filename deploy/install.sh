#!/usr/bin/env bash
# Lays out polecam / moderator on a Debian-like system:
#   binaries -> $ROOT/usr/local/bin, units -> $ROOT/etc/systemd/system,
#   configs/calibrations -> $ROOT/etc/polecam and $ROOT/etc/moderator (existing files kept),
#   udev rule -> $ROOT/etc/udev/rules.d, README + docs/ + the reference config -> $ROOT/usr/local/share/doc/NAME.
# Usage: deploy/install.sh [--root DIR] [--no-users] polecam|moderator|both
# With --root, nothing outside DIR is touched (used by the tests); without it, run as root,
# then: systemctl daemon-reload && systemctl enable --now polecam.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"; repo="$(dirname "$here")"
ROOT=""; USERS=1; WHAT=""
while [ $# -gt 0 ]; do
  case "$1" in
    --root) ROOT="$2"; shift 2 ;;
    --no-users) USERS=0; shift ;;
    polecam|moderator|both) WHAT="$1"; shift ;;
    *) echo "usage: $0 [--root DIR] [--no-users] polecam|moderator|both" >&2; exit 2 ;;
  esac
done
[ -n "$WHAT" ] || { echo "usage: $0 [--root DIR] [--no-users] polecam|moderator|both" >&2; exit 2; }
[ -n "$ROOT" ] && USERS=0
bin="$repo/target/release"
install_one() {
  local name="$1" cfgdir="$2" cfgsrc="$3"
  [ -x "$bin/$name" ] || { echo "$bin/$name missing: cargo build --release first" >&2; exit 1; }
  install -D -m 0755 "$bin/$name" "$ROOT/usr/local/bin/$name"
  install -D -m 0644 "$here/systemd/$name.service" "$ROOT/etc/systemd/system/$name.service"
  install -d -m 0755 "$ROOT$cfgdir"
  [ -e "$ROOT$cfgdir/$name.env" ] || install -m 0644 "$here/$name.env" "$ROOT$cfgdir/$name.env"
  [ -e "$ROOT$cfgdir/$(basename "$cfgsrc")" ] || install -m 0644 "$cfgsrc" "$ROOT$cfgdir/$(basename "$cfgsrc")"
  # The pages the unit's Documentation= line and its log messages name.
  install -D -m 0644 "$repo/README.md" "$ROOT/usr/local/share/doc/$name/README.md"
  install -d -m 0755 "$ROOT/usr/local/share/doc/$name/docs"
  install -m 0644 "$repo"/docs/*.md "$ROOT/usr/local/share/doc/$name/docs/"
  install -m 0644 "$repo/configs/reference-$( [ "$name" = polecam ] && echo polecam || echo robot ).toml" "$ROOT/usr/local/share/doc/$name/"
  if [ "$USERS" = 1 ] && ! id "$name" >/dev/null 2>&1; then useradd --system --no-create-home --shell /usr/sbin/nologin "$name"; fi
}
if [ "$WHAT" = polecam ] || [ "$WHAT" = both ]; then
  install_one polecam /etc/polecam "$repo/configs/site-example.toml"
  [ -e "$ROOT/etc/polecam/polecam.toml" ] || mv "$ROOT/etc/polecam/site-example.toml" "$ROOT/etc/polecam/polecam.toml"
  install -d -m 0755 "$ROOT/etc/polecam/calibration" "$ROOT/var/cache/polecam/tensorrt"
  install -D -m 0644 "$here/udev/99-realsense-d455.rules" "$ROOT/etc/udev/rules.d/99-realsense-d455.rules"
fi
if [ "$WHAT" = moderator ] || [ "$WHAT" = both ]; then
  install_one moderator /etc/moderator "$repo/configs/robot.toml"
  install -d -m 0755 "$ROOT/var/lib/moderator"
  sed -i "s|^path = \"../out/moderator.jsonl\"|path = \"/var/lib/moderator/moderator.jsonl\"|" "$ROOT/etc/moderator/robot.toml"
fi
echo "installed $WHAT under ${ROOT:-/}"
