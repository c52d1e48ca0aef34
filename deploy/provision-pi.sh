#!/usr/bin/env bash
# Provision a Raspberry Pi (Raspberry Pi OS bookworm or later, Python >= 3.11) as an inhand
# edge agent: a system user in the 'video' group, a virtual environment under /opt/inhand
# with the package and ONLY its `edge` extra, the systemd unit and a config.
#
#   sudo deploy/provision-pi.sh --config FILE --hub ADDRESS [--picamera] [--source DIR] [--stage DIR]
#
#   --config FILE  the agent config to install as /etc/inhand/edge.toml, one of
#                  deploy/rigs/<rig>/edge-<sensor>-opencv.toml or -picamera.toml (an existing
#                  /etc/inhand/edge.toml is kept; the new one goes beside it as edge.toml.new)
#   --hub ADDRESS  the hub desktop's IPv4 address or host name, written into the config's
#                  [zenoh] connect in place of the shipped 192.168.1.10
#   --picamera     a CSI camera: install python3-picamera2 from apt and let the venv see it;
#                  numpy, scipy and OpenCV then come from apt too (see below)
#   --source DIR   the inhand source tree to install (default: the tree holding this script)
#   --stage DIR    only write the config it would install (DIR/edge.toml) and stop (no root
#                  needed, nothing else changes): to review it first
#
# Then check /etc/inhand/edge.toml (exposure), take the reference with nothing touching the
# sensor, and start the service (the script prints the commands; docs/bringup.md has the rest).
set -euo pipefail

PREFIX=/opt/inhand
VENV="$PREFIX/venv"
CONF_DIR=/etc/inhand
STATE_DIR=/var/lib/inhand
SERVICE_USER=inhand
UNIT=/etc/systemd/system/inhand-edge.service

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
source_dir="$(cd "$here/.." && pwd)"
config=""
hub=""
stage=""
picamera=0

die() { echo "provision-pi: $*" >&2; exit 1; }

while [ $# -gt 0 ]; do
    case "$1" in
        --config) [ $# -ge 2 ] || die "--config needs a file"; config="$2"; shift 2 ;;
        --hub) [ $# -ge 2 ] || die "--hub needs the hub's address"; hub="$2"; shift 2 ;;
        --source) [ $# -ge 2 ] || die "--source needs a folder"; source_dir="$2"; shift 2 ;;
        --picamera) picamera=1; shift ;;
        --stage) [ $# -ge 2 ] || die "--stage needs a folder"; stage="$2"; shift 2 ;;
        -h|--help) sed -n '2,20p' "$0"; exit 0 ;;
        *) die "unknown option $1 (see --help)" ;;
    esac
done

[ -n "$config" ] || die "--config FILE is needed: deploy/rigs/<rig>/edge-<sensor>-opencv.toml or -picamera.toml"
[ -f "$config" ] || die "config $config not found"
[ -n "$hub" ] || die "--hub ADDRESS is needed: the hub desktop's IP address or host name"
case "$hub" in *[!A-Za-z0-9.-]*) die "--hub $hub: give an IPv4 address or a host name" ;; esac
if grep -q '^kind = "picamera"' "$config" && [ "$picamera" -eq 0 ]; then
    die "$config reads a CSI camera (picamera2): add --picamera"
fi

# The config, written to $1: the shipped configs connect to the hub at 192.168.1.10; this hub's
# address goes in its place.
write_config() {
    sed "s|/192\\.168\\.1\\.10:7447|/$hub:7447|" "$config" > "$1"
    grep -q "/$hub:7447" "$1" || die "$config has no [zenoh] connect to 192.168.1.10:7447 to point at $hub"
}

if [ -n "$stage" ]; then
    install -d "$stage"
    write_config "$stage/edge.toml"
    echo "provision-pi: the config is $stage/edge.toml (nothing installed)"
    exit 0
fi

[ "$(id -u)" -eq 0 ] || die "run as root (sudo $0 ...)"
[ -f "$source_dir/pyproject.toml" ] || die "$source_dir is not the inhand source tree (no pyproject.toml)"
[ -f "$here/systemd/inhand-edge.service" ] || die "unit file $here/systemd/inhand-edge.service not found"

echo "== packages"
apt-get update -q
pkgs=(python3 python3-venv python3-pip v4l-utils)
# apt's picamera2 imports simplejpeg, built for the system's numpy (1.x on bookworm); a numpy 2
# from PyPI in the venv breaks that import ("numpy.dtype size changed", raspberrypi/picamera2
# #1088, #1211), and current opencv-python-headless wheels need numpy 2. So with --picamera the
# numeric stack is the system's: numpy, scipy and OpenCV from apt, only the pure additions
# (Zenoh, msgpack) from PyPI, pinned against the system's numpy.
[ "$picamera" -eq 1 ] && pkgs+=(python3-picamera2 python3-numpy python3-scipy python3-opencv)
apt-get install -y -q --no-install-recommends "${pkgs[@]}"
python3 -c 'import sys; sys.exit(sys.version_info < (3, 11))' \
    || die "Python >= 3.11 is needed (Raspberry Pi OS bookworm has 3.11)"

echo "== user $SERVICE_USER"
if ! id -u "$SERVICE_USER" >/dev/null 2>&1; then
    useradd --system --home-dir "$STATE_DIR" --no-create-home --shell /usr/sbin/nologin "$SERVICE_USER"
fi
usermod -a -G video "$SERVICE_USER"

echo "== virtual environment $VENV (the edge extra only)"
install -d -m 0755 "$PREFIX"
venv_opts=()
# picamera2 comes from apt, built against the system's libcamera: the venv must see it.
[ "$picamera" -eq 1 ] && venv_opts+=(--system-site-packages)
[ -x "$VENV/bin/python" ] || python3 -m venv "${venv_opts[@]}" "$VENV"
"$VENV/bin/python" -m pip install --quiet --upgrade pip
if [ "$picamera" -eq 1 ]; then
    pins="$(mktemp)"
    "$VENV/bin/python" -c 'import numpy, scipy, cv2; print(f"numpy=={numpy.__version__}")' > "$pins" \
        || die "the system's numpy, scipy or OpenCV does not import (apt install python3-numpy python3-scipy python3-opencv)"
    "$VENV/bin/python" -m pip install --quiet --constraint "$pins" "eclipse-zenoh>=1.10,<2" "msgpack>=1.0"
    "$VENV/bin/python" -m pip install --quiet --no-deps "$source_dir"
    rm -f "$pins"
    "$VENV/bin/python" -c 'import picamera2' \
        || die "picamera2 does not import in $VENV: see the error above"
else
    "$VENV/bin/python" -m pip install --quiet "${source_dir}[edge]"
fi
"$VENV/bin/inhand-edge" --version

echo "== config $CONF_DIR, state $STATE_DIR"
install -d -m 0750 -o root -g "$SERVICE_USER" "$CONF_DIR"
target="$CONF_DIR/edge.toml"
if [ -e "$target" ]; then
    echo "keeping the existing $target (new one: $target.new)"
    target="$target.new"
fi
write_config "$target.tmp"
install -m 0640 -o root -g "$SERVICE_USER" "$target.tmp" "$target"
rm -f "$target.tmp"
install -d -m 0750 -o "$SERVICE_USER" -g "$SERVICE_USER" "$STATE_DIR"

echo "== systemd unit $UNIT"
install -m 0644 "$here/systemd/inhand-edge.service" "$UNIT"
systemctl daemon-reload
systemctl enable inhand-edge.service

cat <<NEXT

Done. Next:
  1. check $CONF_DIR/edge.toml: the exposure for this sensor's LEDs ($hub is its hub)
  2. with nothing touching the sensor and the service stopped (the camera has one owner),
     take its reference pins:
       sudo systemctl stop inhand-edge
       sudo -u $SERVICE_USER $VENV/bin/inhand-edge calibrate --config $CONF_DIR/edge.toml
  3. start it and watch:
       sudo systemctl start inhand-edge && journalctl -u inhand-edge -f
NEXT
